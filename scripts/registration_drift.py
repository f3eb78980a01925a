"""Drift from the truth with a corrected colour focal length / depth registration (issue 20
item 5, docs/results.md §3.18): `nerfels eval` through the Python API with
``open_sequence(K=..., K_depth=...)``, PnP (from its own start) and the photometric-only
probes started at the truth.

    python scripts/registration_drift.py DATASET PAIRS.csv OUT [--focal F] [--scale S --dx DX --dy DY]
        [--methods pnp,direct,simulated] [--features sift] [--every 2 --offset 1] [--keypoint-noise PX]

--focal: the colour fx = fy (default: the file's); the depth camera keeps the file's K and
the depth map is then magnified by --scale and shifted by (--dx, --dy) colour pixels on top
of the focal ratio (``nerfels.methods.registration.DepthRegistration``).  --every/--offset:
every N-th pair from the offset (1 of 2: the test half of scripts/depth_registration.py --fit).
"""

from __future__ import annotations

import argparse

import numpy as np

from nerfels.data.pairs import read_pairs_csv
from nerfels.data.readers import open_sequence
from nerfels.eval.harness import run_evaluation
from nerfels.methods import MethodContext
from nerfels.methods.registration import DepthRegistration

PHOTO = {"pnp": {}, "direct": {"reprojection": False},
         "simulated": {"preset": "noise", "reprojection": False}, "planar": {"preset": "noise", "reprojection": False}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("pairs")
    ap.add_argument("out")
    ap.add_argument("--focal", type=float, default=None)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--dx", type=float, default=0.0)
    ap.add_argument("--dy", type=float, default=0.0)
    ap.add_argument("--methods", default="pnp,direct")
    ap.add_argument("--features", default="sift")
    ap.add_argument("--keypoint-noise", type=float, default=0.0)
    ap.add_argument("--every", type=int, default=1)
    ap.add_argument("--offset", type=int, default=0)
    args = ap.parse_args()

    K_file = np.asarray(open_sequence(args.dataset).K, np.float64)
    K = K_file.copy()
    if args.focal is not None:
        K[0, 0] = K[1, 1] = args.focal
    reg = DepthRegistration(K[0, 0] / K_file[0, 0] * args.scale, args.dx, args.dy)
    K_depth = reg.K_depth(K)
    pairs = [(p.ref, p.query) for p in read_pairs_csv(args.pairs)][args.offset::args.every]
    print(f"K = {K.tolist()}, K_depth = {K_depth.tolist()}, {len(pairs)} pairs", flush=True)
    for m in args.methods.split(","):
        ctx = MethodContext(features=args.features, keypoint_noise_px=args.keypoint_noise, options=PHOTO[m],
                            start="pnp" if m == "pnp" else "gt")
        r = run_evaluation(args.dataset, pairs, m, ctx, f"{args.out}/{m}", progress=False,
                           open_kwargs={"K": K, "K_depth": K_depth}, match_cache=f"{args.out}/../mcache")
        ok = [p for p in r["pairs"] if p["status"] == "ok"]
        print(f"{args.out} {m}: {len(ok)} ok, median R {np.median([p['r_err_deg'] for p in ok]):.3f} deg, "
              f"t {100 * np.median([p['t_err_m'] for p in ok]):.2f} cm", flush=True)


if __name__ == "__main__":
    main()
