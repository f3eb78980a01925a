"""Measure a sequence's depth-to-colour registration (and colour focal length) by the dense
photometric cost at the ground-truth poses (issue 20 item 5; docs/results.md §3.18).

    python scripts/depth_registration.py DATASET PAIRS.csv [--max-pairs N] [--fit] \
        [--scan-focal 500:600:5] [--out runs/reg/NAME.json]

--fit: `nerfels.methods.registration.fit_depth_registration` on the even-numbered pairs
(the fit half); reports the registration, its cost against the unregistered one on the
fit half and on the odd-numbered pairs (the test half), and the K_depth it means.
--scan-focal A:B:STEP: the summed cost at the truth over all pairs for colour focal lengths
A..B (fx = fy; the depth camera keeps the file's K, so depth is resampled by f / f_file),
i.e. whether the colour intrinsics the loader uses are those of the colour camera.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from nerfels.atomic import atomic_write
from nerfels.data.pairs import read_pairs_csv
from nerfels.data.readers import open_sequence
from nerfels.geometry.numpy_ops import relative_pose
from nerfels.methods.registration import (DepthRegistration, RegistrationPair, fit_depth_registration,
                                          pair_sigmas, registration_costs, search_margin)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("pairs")
    ap.add_argument("--max-pairs", type=int, default=None)
    ap.add_argument("--fit", action="store_true")
    ap.add_argument("--scan-focal", default=None, metavar="A:B:STEP")
    ap.add_argument("--focal", type=float, default=None,
                    help="colour focal length (fx = fy) to open the sequence with; the depth camera keeps the "
                         "file's K, so the depth map is resampled into the colour camera by focal / f_file")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    seq = open_sequence(args.dataset)
    if args.focal is not None:
        K_file = np.asarray(seq.K, np.float64)
        Kf = K_file.copy()
        Kf[0, 0] = Kf[1, 1] = args.focal
        seq = open_sequence(args.dataset, K=Kf, K_depth=K_file)
    K = np.asarray(seq.K, np.float64)
    if seq.K_depth is not None:  # a sequence whose depth is resampled: measure against the resampled map
        print(f"note: depth already resampled from K_depth={np.asarray(seq.K_depth).tolist()}")
    recs = read_pairs_csv(args.pairs)[: args.max_pairs]
    frames = {}

    def frame(name):
        if name not in frames:
            frames[name] = seq[name]
        return frames[name]

    pairs = []
    for p in recs:
        r, q = frame(p.ref), frame(p.query)
        pairs.append(RegistrationPair(r.rgb, r.depth, q.rgb, relative_pose(r.T_world_cam, q.T_world_cam)))
    report: dict = {"dataset": str(args.dataset), "pairs": str(args.pairs), "n_pairs": len(pairs), "K": K.tolist()}
    if args.fit:
        t0 = time.time()
        fit_half, test_half = pairs[0::2], pairs[1::2]
        fit = fit_depth_registration(fit_half, K)
        reg = fit.registration
        test = registration_costs(test_half, K, [DepthRegistration(), reg], margin=search_margin(K))  # the fit's samples
        ok = np.isfinite(test).all(0)
        report["fit"] = {
            "registration": {"scale": reg.scale, "dx": float(reg.dx), "dy": float(reg.dy)},
            "K_depth": reg.K_depth(K).tolist(),
            "fit_cost": fit.cost, "fit_cost_identity": fit.cost_identity, "n_fit": len(fit_half),
            "fit_pairs_better": int((fit.pair_costs < fit.pair_costs_identity).sum()),
            "test_cost": float(test[1, ok].sum()), "test_cost_identity": float(test[0, ok].sum()),
            "n_test": int(ok.sum()), "test_pairs_better": int((test[1, ok] < test[0, ok]).sum()),
            "seconds": time.time() - t0,
        }
        print(json.dumps(report["fit"], indent=1))
    if args.scan_focal:
        a, b, step = (float(x) for x in args.scan_focal.split(":"))
        f_file = K[0, 0]
        rows = []
        sig = pair_sigmas(pairs, K)  # one residual scale per pair, at the file's K, for every f
        for f in np.arange(a, b + 1e-9, step):
            Kf = K.copy()
            Kf[0, 0] = Kf[1, 1] = f
            # the depth camera keeps K: the depth map magnified by f / f_file into the colour camera
            c = registration_costs(pairs, Kf, [DepthRegistration(f / f_file, 0.0, 0.0)], sigmas=sig)[0]
            rows.append((float(f), float(np.nansum(c)), int(np.isfinite(c).sum())))
            print(f"f = {f:7.2f}: cost {rows[-1][1]:.4f} over {rows[-1][2]} pairs", flush=True)
        report["scan_focal"] = rows
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(args.out) as fh:
            fh.write(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
