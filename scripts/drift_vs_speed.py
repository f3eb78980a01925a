"""Does the drift from the truth follow the camera's speed (motion blur, rolling shutter)?
(issue 20 item 5, docs/results.md §3.18.)

For each pair of a run started at the truth: the query's and the reference's speed, the
ground-truth motion between the frame's two neighbours in the sequence (half of it: per
frame step), in cm and degrees; then Spearman's rank correlation of the drift (R and t)
with each speed, over the pairs the run solved, and the medians of the drift in the slower
and the faster half of the queries.

    python scripts/drift_vs_speed.py DATASET RUN/results.json [RUN2/results.json ...]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from nerfels.data.readers import open_sequence
from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("runs", nargs="+")
    args = ap.parse_args()
    seq = open_sequence(args.dataset)
    names = list(seq.names)
    poses = {n: np.asarray(seq.poses[i], np.float64) for i, n in enumerate(names)}

    def speed(name: str) -> tuple[float, float]:
        i = names.index(name)
        a, b = names[max(i - 1, 0)], names[min(i + 1, len(names) - 1)]
        steps = names.index(b) - names.index(a)
        t, r = pose_errors_np(relative_pose(poses[a], poses[b]), np.eye(4))
        return 100 * t / steps, r / steps

    for path in args.runs:
        d = json.loads(open(path).read())
        ok = [p for p in d["pairs"] if p["status"] == "ok"]
        dr = np.array([p["r_err_deg"] for p in ok])
        dt = np.array([100 * p["t_err_m"] for p in ok])
        q = np.array([speed(p["query"]) for p in ok])
        r = np.array([speed(p["ref"]) for p in ok])
        fast = q[:, 1] > np.median(q[:, 1])
        print(f"{path}: {len(ok)} pairs; query speed median {np.median(q[:, 0]):.2f} cm / {np.median(q[:, 1]):.3f} deg a frame")
        print(f"  Spearman(drift R, query rot speed) {spearman(dr, q[:, 1]):+.2f}, (drift t, query trans speed) "
              f"{spearman(dt, q[:, 0]):+.2f}, (drift R, ref rot speed) {spearman(dr, r[:, 1]):+.2f}, "
              f"(drift t, ref trans speed) {spearman(dt, r[:, 0]):+.2f}")
        print(f"  median drift, slower half of the queries (by rotation speed): {np.median(dr[~fast]):.3f} deg / "
              f"{np.median(dt[~fast]):.2f} cm; faster half: {np.median(dr[fast]):.3f} deg / {np.median(dt[fast]):.2f} cm")


if __name__ == "__main__":
    main()
