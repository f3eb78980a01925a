"""Runs' errors against the file truth and against a corrected truth (docs/results.md §3.84).

    python scripts/crops20_vs_truth.py DATASET POSES.txt FIT.json RUN... [--json OUT.json]

The corrected truth of a pair is the relative pose of its two frames' poses in POSES.txt (a pose
file, ``nerfels.data.io``); only the pairs whose two frames FIT.json (``scripts/crops20_fit.py
--json``) corrected are scored.  Per run: the pairs, and the median rotation (deg) and translation
(cm; ``|t - t_truth|`` of ``T_query_ref``, as results.json) against each truth, and on how many pairs
the corrected truth is the nearer one.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def errors(T: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    """Rotation (deg) and translation (cm) of ``T`` from ``T_ref`` (both ``[4, 4]``)."""
    R = T[:3, :3] @ T_ref[:3, :3].T
    c = float(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))
    return float(np.degrees(np.arccos(c))), float(100 * np.linalg.norm(T[:3, 3] - T_ref[:3, 3]))


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("poses")
    ap.add_argument("fit")
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    from nerfels.data.io import read_pose_file
    from nerfels.data.readers import open_sequence
    from nerfels.geometry.numpy_ops import nearest_rigid, relative_pose

    seq = open_sequence(a.dataset)
    fixed = read_pose_file(a.poses)
    fitted = set(json.load(open(a.fit))["xi"])
    out = {}
    for run in a.runs:
        pairs = json.load(open(f"{run}/results.json"))["pairs"]
        rows = []
        for p in pairs:
            if p.get("T_query_ref") is None or not (p["ref"] in fitted and p["query"] in fitted):
                continue
            T = np.asarray(p["T_query_ref"], np.float64)
            T_file = relative_pose(nearest_rigid(seq[p["ref"]].T_world_cam), nearest_rigid(seq[p["query"]].T_world_cam))
            T_fix = relative_pose(fixed[p["ref"]], fixed[p["query"]])
            rows.append(errors(T, T_file) + errors(T, T_fix))
        r = np.asarray(rows)
        out[run] = {"n": len(rows), "file_R_deg": float(np.median(r[:, 0])), "file_t_cm": float(np.median(r[:, 1])),
                    "fixed_R_deg": float(np.median(r[:, 2])), "fixed_t_cm": float(np.median(r[:, 3])),
                    "nearer_fixed_R": int((r[:, 2] < r[:, 0]).sum()), "nearer_fixed_t": int((r[:, 3] < r[:, 1]).sum())}
        o = out[run]
        print(f"{run}: {o['n']} pairs; file truth {o['file_R_deg']:.3f} deg / {o['file_t_cm']:.2f} cm, corrected truth "
              f"{o['fixed_R_deg']:.3f} / {o['fixed_t_cm']:.2f} (the corrected nearer on {o['nearer_fixed_R']} / "
              f"{o['nearer_fixed_t']})")
    if a.json:
        json.dump(out, open(a.json, "w"), indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
