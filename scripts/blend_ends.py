"""How far would any blend of two runs' poses be from the truth? (docs/results.md §3.68)

    python scripts/blend_ends.py DATASET A/results.json B/results.json [--steps 10] [--json OUT]

Over the pairs both runs solved (``status == "ok"``), each pair's pose blended from run A's
to run B's, ``T(w)``: the rotation on the geodesic (``slerp``), the translation of
``T_query_ref`` on the straight line, ``w`` from 0 (A) to 1 (B) in ``--steps`` equal steps;
the median rotation (deg) and translation (cm) error of ``T(w)`` against the dataset's truth
(the errors results.json reports, ``nerfels.geometry.numpy_ops.pose_errors_np``).

A is PnP and B a photometric term's end started at PnP: a joint objective whose minimum lay
between the two ends would land near some ``T(w)``, so if no ``w`` beats ``w = 0`` in both
medians, no weighting of the two terms is likely to lower PnP's error (a reading, not a
proof: the joint minimum need not lie on this path).  The best ``w`` is picked on the same
pairs it is reported on, so its row is labelled as picked after the fact.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from nerfels.data.readers import open_sequence  # noqa: E402
from nerfels.errors import NerfelsError  # noqa: E402
from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose  # noqa: E402


def load_poses(path: str) -> dict[tuple[str, str], np.ndarray]:
    """``(ref, query) -> T_query_ref`` of the pairs a results.json solved."""
    try:
        pairs = json.loads(Path(path).read_text())["pairs"]
        return {(p["ref"], p["query"]): np.asarray(p["T_query_ref"], np.float64)
                for p in pairs if p["status"] == "ok"}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SystemExit(f"blend_ends: {path}: not a readable results.json ({e})") from None


def blend(T_a: np.ndarray, T_b: np.ndarray, w: float) -> np.ndarray:
    """``T_a`` at ``w = 0``, ``T_b`` at 1: rotation on the geodesic, translation on the line."""
    R = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T_a[:3, :3], T_b[:3, :3]])))([w]).as_matrix()[0]
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (1.0 - w) * T_a[:3, 3] + w * T_b[:3, 3]
    return T


def blend_errors(A: dict, B: dict, truth: dict, weights: np.ndarray) -> tuple[list, np.ndarray]:
    """The common pairs and their errors ``[pairs, weights, 2]`` (rotation deg, translation m)."""
    keys = sorted(set(A) & set(B) & set(truth))
    errs = np.zeros((len(keys), len(weights), 2))
    for i, k in enumerate(keys):
        for j, w in enumerate(weights):
            t_err, r_err = pose_errors_np(blend(A[k], B[k], float(w)), truth[k])
            errs[i, j] = r_err, t_err
    return keys, errs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("a", help="run A's results.json (w = 0), e.g. PnP")
    ap.add_argument("b", help="run B's results.json (w = 1)")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--json", help="write the table here")
    args = ap.parse_args(argv)
    if args.steps < 1:
        raise SystemExit(f"blend_ends: --steps must be >= 1, got {args.steps}")
    A, B = load_poses(args.a), load_poses(args.b)
    try:
        seq = open_sequence(args.dataset)
    except NerfelsError as e:
        raise SystemExit(f"blend_ends: {e}") from None
    names = set(seq.names)
    truth = {k: relative_pose(seq[k[0]].T_world_cam, seq[k[1]].T_world_cam)
             for k in set(A) & set(B) if k[0] in names and k[1] in names}
    weights = np.linspace(0.0, 1.0, args.steps + 1)
    keys, errs = blend_errors(A, B, truth, weights)
    if not keys:
        raise SystemExit("blend_ends: the two runs share no solved pair of this dataset")
    med = np.median(errs, axis=0)
    best = int(np.argmin(med[:, 0] / med[0, 0] + med[:, 1] / med[0, 1]))
    print(f"{len(keys)} pairs both runs solved; w = 0: {args.a}, w = 1: {args.b}")
    print("| w | median R (deg) | median t (cm) | R / w=0 | t / w=0 | pairs nearer than w=0 (R / t) |")
    print("|---|---|---|---|---|---|")
    rows = []
    for j, w in enumerate(weights):
        nr = int(np.sum(errs[:, j, 0] < errs[:, 0, 0]))
        nt = int(np.sum(errs[:, j, 1] < errs[:, 0, 1]))
        mark = " (best, picked after the fact)" if j == best and j else ""
        print(f"| {w:.2f}{mark} | {med[j, 0]:.3f} | {100 * med[j, 1]:.2f} | {med[j, 0] / med[0, 0]:.2f} | "
              f"{med[j, 1] / med[0, 1]:.2f} | {nr} / {nt} of {len(keys)} |")
        rows.append({"w": float(w), "r_deg": float(med[j, 0]), "t_m": float(med[j, 1]),
                     "nearer_r": nr, "nearer_t": nt})
    if args.json:
        Path(args.json).write_text(json.dumps({"a": args.a, "b": args.b, "pairs": len(keys), "rows": rows,
                                               "best_w": float(weights[best])}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
