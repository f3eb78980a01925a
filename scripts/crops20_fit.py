"""A pose file of §3.38's per-frame corrections from the matches (docs/results.md §3.84):
``nerfels.eval.gt_calibrate.fit_frame_corrections`` on the pairs of one or more
``scripts/gt_floor.py collect`` files (their K, the fit's default prior), the mean twist over
the fitted frames removed (the training's gauge, ``nerfels.train.frame_poses``), every frame of
DATASET at ``T_world_cam Exp(xi_f)`` (the file pose where no pair covers it).

    python scripts/crops20_fit.py DATASET DATA.npz [DATA2.npz ...] --out POSES.txt [--json FIT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("data", nargs="+")
    ap.add_argument("--out", required=True)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import torch
    from gt_calibrate import load_pairs

    from nerfels.data.io import write_pose_file
    from nerfels.data.readers import open_sequence
    from nerfels.eval.gt_calibrate import CameraModel, fit_frame_corrections
    from nerfels.geometry.se3 import se3_exp
    from nerfels.train.frame_poses import sizes

    pairs, K = [], None
    for d in a.data:
        p, K = load_pairs(d)
        pairs += p
    fit = fit_frame_corrections(pairs, CameraModel.from_K(K))
    seq = open_sequence(a.dataset)
    names = sorted(fit.xi)
    X = np.array([fit.xi[n] for n in names])
    X0 = X - X.mean(0)
    xi = {n: x for n, x in zip(names, X0)}
    poses = np.stack([np.asarray(seq.poses[i], np.float64) @ (se3_exp(torch.as_tensor(xi[n])).numpy()
                                                              if n in xi else np.eye(4))
                      for i, n in enumerate(seq.names)])
    write_pose_file(a.out, seq.names, poses,
                    comment=f"§3.38's per-frame fit from the matches of {', '.join(a.data)} ({fit.status}), mean removed")
    rot, cm = sizes(X0)
    print(f"{a.out}: {len(seq)} frames, {len(names)} fitted from {fit.n_pairs} pairs ({fit.status}; scale "
          f"{fit.scale_px:.2f} px); rotation median {np.median(rot):.3f} / p90 {np.percentile(rot, 90):.3f} deg, "
          f"centre {np.median(cm):.2f} / {np.percentile(cm, 90):.2f} cm; mean removed {np.degrees(np.linalg.norm(X.mean(0)[:3])):.3f} deg")
    if a.json:
        json.dump({"n_pairs": fit.n_pairs, "status": fit.status, "scale_px": fit.scale_px,
                   "xi": {n: x.tolist() for n, x in xi.items()}}, open(a.json, "w"), indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
