"""A pose file of the frame poses a training learnt (docs/results.md §3.84): every frame of a
mined set at ``T_world_cam Exp(xi_f)`` (``nerfels.train.frame_poses``' convention), the file
pose where the model holds no correction (frames without training crops), for
``nerfels mine --poses FILE --replace-crops MINED``.

    python scripts/crops20_poses.py MODEL.pt DATASET MINED.npz --out POSES.txt

Prints how far the poses moved (median / p90 / max over the corrected frames, degrees and cm).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def compose(fc, names, T_world_cam: np.ndarray,  # [F, 4, 4] the file poses of ``names``
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``T_world_cam[f] Exp(xi_f)`` ``[F, 4, 4]`` for the frames ``fc`` (a ``FrameCorrections``)
    corrected, the file pose for the others; and each frame's correction, rotation (deg) and
    centre shift (cm) ``[F]`` (0 where none)."""
    from nerfels.train.frame_poses import sizes

    out, rot, cm = [], [], []
    for n, T in zip(names, np.asarray(T_world_cam, np.float64)):
        if n in fc.frame_names and fc.observed[fc.frame_names.index(n)]:
            r, t = sizes(fc.of(n)[None])
            out.append(T @ fc.T(n))
            rot.append(float(r[0]))
            cm.append(float(t[0]))
        else:
            out.append(T)
            rot.append(0.0)
            cm.append(0.0)
    return np.stack(out), np.asarray(rot), np.asarray(cm)


def corrected_poses(model, dataset, mined) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """Names, corrected ``T_world_cam [F, 4, 4]``, rotation (deg) and centre shift (cm) ``[F]``
    of the frames ``mined`` used, with the corrections learnt by ``model`` (:func:`compose`)."""
    from nerfels.data import open_sequence
    from nerfels.mining import MinedSet
    from nerfels.train.frame_poses import read_frame_poses

    fc = read_frame_poses(model)
    if fc is None:
        raise SystemExit(f"{model}: trained without frame corrections (--frame-pose-lr)")
    m = MinedSet.load(mined)
    seq = open_sequence(dataset)
    names = list(m.meta.get("frames_used") or m.frame_names)
    poses, rot, cm = compose(fc, names, np.stack([seq.poses[seq.index(n)] for n in names]))
    return names, poses, rot, cm


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model")
    ap.add_argument("dataset")
    ap.add_argument("mined")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    from nerfels.data.io import write_pose_file

    names, poses, rot, cm = corrected_poses(a.model, a.dataset, a.mined)
    moved = rot > 0
    write_pose_file(a.out, names, poses, comment=f"the frame poses learnt by {a.model} (T_world_cam Exp(xi_f))")
    r, c = rot[moved], cm[moved]
    print(f"{a.out}: {len(names)} frames, {int(moved.sum())} corrected; rotation median {np.median(r):.3f} / p90 "
          f"{np.percentile(r, 90):.3f} / max {r.max():.3f} deg, centre {np.median(c):.2f} / {np.percentile(c, 90):.2f} / "
          f"{c.max():.2f} cm")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
