"""Is a run's error its model's noise?  The mean of several runs' poses, pair by pair.

    python scripts/mean_ends.py DATASET RUN [RUN ...] [--json OUT.json]

Each RUN is a `nerfels eval --out` folder on the same pairs (e.g. the same method and options with models
fine-tuned to other lengths).  For every pair all of them solved, the runs' poses are averaged (rotation:
the chordal L2 mean, the projection of the summed rotation matrices onto SO(3); camera centre: the mean
centre), and the mean's error against the sequence's truth is set beside each run's own.  Also the
pairwise distance between the runs' poses.  If the runs' errors were independent noise around the truth,
the mean of K would err about 1/sqrt(K) as much; an error shared by every run stays.
"""
from __future__ import annotations

import argparse
import itertools
import json
import statistics
import sys
from pathlib import Path

import numpy as np


def rotation_mean(Rs: np.ndarray) -> np.ndarray:
    """The chordal L2 mean of rotations ``Rs [K, 3, 3]``: the nearest rotation to their sum."""
    U, _, Vt = np.linalg.svd(np.sum(np.asarray(Rs, np.float64), axis=0))
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))])
    return U @ D @ Vt


def pose_mean(Ts: np.ndarray) -> np.ndarray:
    """The mean of world-to-camera poses ``Ts [K, 4, 4]``: the chordal mean rotation, the mean camera centre."""
    Ts = np.asarray(Ts, np.float64)
    R = rotation_mean(Ts[:, :3, :3])
    centres = -np.einsum("kji,kj->ki", Ts[:, :3, :3], Ts[:, :3, 3])  # -R^T t
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ centres.mean(axis=0)
    return T


def distance(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(rotation degrees, camera-centre cm) between two poses."""
    from nerfels.geometry.numpy_ops import rotation_angle_deg

    ca = -A[:3, :3].T @ A[:3, 3]
    cb = -B[:3, :3].T @ B[:3, 3]
    return float(rotation_angle_deg(A[:3, :3] @ B[:3, :3].T)), 100.0 * float(np.linalg.norm(ca - cb))


def _ok_pairs(run: Path) -> dict[tuple[str, str], dict]:
    doc = json.loads((run / "results.json").read_text())
    return {(p["ref"], p["query"]): p for p in doc["pairs"] if p.get("status") == "ok"}


def report(dataset: str, runs: list[Path]) -> dict:
    from nerfels.data import open_sequence
    from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose

    seq = open_sequence(dataset)
    solved = [_ok_pairs(r) for r in runs]
    keys = sorted(set.intersection(*(set(s) for s in solved)))
    if not keys:
        raise SystemExit("mean_ends.py: the runs share no solved pair")
    errors = {str(r): {"r_deg": [], "t_cm": []} for r in runs}
    errors["mean"] = {"r_deg": [], "t_cm": []}
    for key in keys:
        G = relative_pose(seq.find_frame(key[0]).T_world_cam, seq.find_frame(key[1]).T_world_cam)
        Ts = np.array([s[key]["T_query_ref"] for s in solved], np.float64)
        for name, T in [*zip(map(str, runs), Ts), ("mean", pose_mean(Ts))]:
            t, r = pose_errors_np(T, G)
            errors[name]["r_deg"].append(float(r))
            errors[name]["t_cm"].append(100.0 * float(t))
    between = {}
    for (i, a), (j, b) in itertools.combinations(enumerate(runs), 2):
        d = [distance(np.array(solved[i][k]["T_query_ref"]), np.array(solved[j][k]["T_query_ref"])) for k in keys]
        between[f"{a.name} <-> {b.name}"] = [statistics.median(x[0] for x in d), statistics.median(x[1] for x in d)]
    medians = {k: [statistics.median(v["r_deg"]), statistics.median(v["t_cm"])] for k, v in errors.items()}
    return {"dataset": dataset, "runs": [str(r) for r in runs], "pairs": len(keys), "median_error": medians,
            "median_between": between, "per_pair": errors}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--json", type=Path, help="write the report here")
    args = ap.parse_args(argv)
    if len(args.runs) < 2:
        ap.error("give at least two runs")
    doc = report(args.dataset, args.runs)
    print(f"{doc['pairs']} pairs solved by every run; median error R (deg) / t (cm):")
    for name, (r, t) in doc["median_error"].items():
        print(f"  {r:.3f} / {t:.2f}  {name}")
    print("median distance between the runs' poses R (deg) / centre (cm):")
    for name, (r, t) in doc["median_between"].items():
        print(f"  {r:.3f} / {t:.2f}  {name}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
