"""translation_scale.py: is the depth that PnP and the splat share scaled wrong?  (docs/results.md §3.69's caveat)

PnP lifts the reference's keypoints with the reference depth, so a depth map scaled by
``s`` scales PnP's translation by ``s`` and leaves its rotation (and every reprojection
residual) unchanged: the pinhole model cannot tell ``(s X, s t)`` from ``(X, t)``.  A
global depth-scale error therefore shows in one place only: the length of PnP's
translation against the truth's.  Per pair solved (``status == ok``) this prints the
length ratio ``|t| / |t_gt|``, the projection ``t . t_gt / |t_gt|^2`` (the scale along the
truth's direction), the angle between the two directions, and the sign test of the
projection against 1 (a scale error moves every pair the same way).

    python scripts/translation_scale.py ../shared/data/hololens-000 /work/runs9/base/H150-pnp/results.json [...]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np


def scale_figures(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[float, float, float]:
    """(length ratio, projection, direction angle in degrees) of one pair's translation
    ``T_est[:3, 3]`` against ``T_gt[:3, 3]``; the truth's translation must not be zero."""
    t, tg = np.asarray(T_est, float)[:3, 3], np.asarray(T_gt, float)[:3, 3]
    n, ng = float(np.linalg.norm(t)), float(np.linalg.norm(tg))
    if not ng > 0:
        raise ValueError("the truth's translation is zero: no scale to compare")
    cos = float(np.clip(t @ tg / (max(n, 1e-300) * ng), -1.0, 1.0))
    return n / ng, float(t @ tg) / ng**2, math.degrees(math.acos(cos))


def sign_test(above: int, n: int) -> float:
    """Two-sided exact sign test of ``above`` of ``n`` against one half."""
    k = min(above, n - above)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def summarise(ratios: list[float], projections: list[float], angles: list[float]) -> dict:
    r, p, a = (np.asarray(v, float) for v in (ratios, projections, angles))
    above = int((p > 1.0).sum())
    return {"n": int(len(r)), "median_ratio": float(np.median(r)), "ratio_q25_q75": np.percentile(r, [25, 75]).tolist(),
            "median_projection": float(np.median(p)), "projection_above_1": above, "sign_p": sign_test(above, len(p)),
            "median_angle_deg": float(np.median(a))}


def run_figures(seq, results: dict) -> dict:
    from nerfels.geometry.numpy_ops import relative_pose

    ratios, projections, angles = [], [], []
    for rec in results["pairs"]:
        if rec.get("status") != "ok":
            continue
        T_gt = relative_pose(seq[rec["ref"]].T_world_cam, seq[rec["query"]].T_world_cam)
        r, p, a = scale_figures(np.asarray(rec["T_query_ref"], float), T_gt)
        ratios.append(r), projections.append(p), angles.append(a)
    if not ratios:
        raise ValueError("no pair with status ok")
    return summarise(ratios, projections, angles)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("results", nargs="+", help="results.json of eval runs on that dataset")
    args = ap.parse_args(argv)
    from nerfels.data.collection import open_dataset

    seq = open_dataset(args.dataset)
    print("| run | pairs | median \\|t\\| / \\|t_gt\\| (IQR) | median projection | projection > 1 (sign p) | median direction angle (deg) |")
    print("|---|---|---|---|---|---|")
    for path in args.results:
        try:
            s = run_figures(seq, json.loads(Path(path).read_text()))
        except (OSError, ValueError, KeyError) as exc:
            print(f"{path}: {exc}", file=sys.stderr)
            return 2
        q = s["ratio_q25_q75"]
        print(f"| {path} | {s['n']} | {s['median_ratio']:.4f} ({q[0]:.3f}-{q[1]:.3f}) | {s['median_projection']:.4f} "
              f"| {s['projection_above_1']} of {s['n']} ({s['sign_p']:.2g}) | {s['median_angle_deg']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
