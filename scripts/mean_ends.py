"""Is a run's error its model's noise?  The mean of several runs' poses, pair by pair.

    python scripts/mean_ends.py DATASET RUN [RUN ...] [--vs RUN [RUN ...]] [--json OUT.json]

Each RUN is a `nerfels eval --out` folder on the same pairs (e.g. the same method and options with models
fine-tuned to other lengths).  For every pair all of them solved, the runs' poses are averaged (rotation:
the chordal L2 mean, the projection of the summed rotation matrices onto SO(3); camera centre: the mean
centre), and the mean's error against the sequence's truth is set beside each run's own.  Also the
pairwise distance between the runs' poses.  If the runs' errors were independent noise around the truth,
the mean of K would err about 1/sqrt(K) as much; an error shared by every run stays.

With ``--vs``, a second group of runs (e.g. models trained from scratch against fine-tunes of one): on
the pairs every run of both groups solved, each group's mean, the distance between the two means, and
whether they err the same way: per pair the cosine between the two means' error vectors (rotation:
``log(R_mean R_gt^T)``, the truth's chart as in ``nerfels.eval.cornered_hat``; centre: the mean's camera
centre minus the truth's).  Two groups whose errors are a shared drift ``d`` plus independent noise of
variance ``s_A^2``, ``s_B^2`` err with a cosine near ``|d|^2 / sqrt((|d|^2 + s_A^2) (|d|^2 + s_B^2))``;
two groups with nothing shared, near 0.
"""
from __future__ import annotations

import argparse
import itertools
import json
import statistics
import sys
from pathlib import Path

import numpy as np


def truth(seq, key) -> np.ndarray:
    """The pair ``key`` = (ref, query)'s ground-truth ``T_query_ref`` from ``seq``'s poses."""
    from nerfels.geometry.numpy_ops import relative_pose

    return relative_pose(seq.find_frame(key[0]).T_world_cam, seq.find_frame(key[1]).T_world_cam)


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


def error_vectors(T: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The error of pose ``T`` against the truth ``G`` (both ``[4, 4]`` world-to-camera) as two vectors:
    the rotation ``log(R_T R_G^T)`` in degrees ``[3]`` (its norm is the geodesic error) and the camera
    centre's offset ``c_T - c_G`` in cm ``[3]``."""
    from scipy.spatial.transform import Rotation

    T, G = np.asarray(T, np.float64), np.asarray(G, np.float64)
    r = np.degrees(Rotation.from_matrix(T[:3, :3] @ G[:3, :3].T).as_rotvec())
    c = -T[:3, :3].T @ T[:3, 3] + G[:3, :3].T @ G[:3, 3]
    return r, 100.0 * c


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    """The cosine of the angle between vectors ``a`` and ``b`` (0 where either is zero)."""
    n = float(np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.dot(a, b) / n) if n > 0 else 0.0


def _ok_pairs(run: Path) -> dict[tuple[str, str], dict]:
    doc = json.loads((run / "results.json").read_text())
    return {(p["ref"], p["query"]): p for p in doc["pairs"] if p.get("status") == "ok"}


def report(dataset: str, runs: list[Path]) -> dict:
    from nerfels.data import open_sequence
    from nerfels.geometry.numpy_ops import pose_errors_np

    seq = open_sequence(dataset)
    solved = [_ok_pairs(r) for r in runs]
    keys = sorted(set.intersection(*(set(s) for s in solved)))
    if not keys:
        raise SystemExit("mean_ends.py: the runs share no solved pair")
    errors = {str(r): {"r_deg": [], "t_cm": []} for r in runs}
    errors["mean"] = {"r_deg": [], "t_cm": []}
    for key in keys:
        G = truth(seq, key)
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


def compare_groups(dataset: str, group_a: list[Path], group_b: list[Path]) -> dict:
    """Group A's mean pose against group B's on the pairs every run of both solved (``--vs``)."""
    from nerfels.data import open_sequence

    seq = open_sequence(dataset)
    solved_a = [_ok_pairs(r) for r in group_a]
    solved_b = [_ok_pairs(r) for r in group_b]
    keys = sorted(set.intersection(*(set(s) for s in solved_a + solved_b)))
    if not keys:
        raise SystemExit("mean_ends.py: the two groups share no solved pair")
    rows = []
    for key in keys:
        G = truth(seq, key)
        A = pose_mean(np.array([s[key]["T_query_ref"] for s in solved_a], np.float64))
        B = pose_mean(np.array([s[key]["T_query_ref"] for s in solved_b], np.float64))
        (ra, ca), (rb, cb) = error_vectors(A, G), error_vectors(B, G)
        d_r, d_t = distance(A, B)
        rows.append({"pair": list(key), "a_r_deg": float(np.linalg.norm(ra)), "a_c_cm": float(np.linalg.norm(ca)),
                     "b_r_deg": float(np.linalg.norm(rb)), "b_c_cm": float(np.linalg.norm(cb)),
                     "between_r_deg": d_r, "between_c_cm": d_t,
                     "cos_r": cosine(ra, rb), "cos_c": cosine(ca, cb)})
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0] if k != "pair"}
    same_way = {"cos_r_positive": sum(r["cos_r"] > 0 for r in rows), "cos_c_positive": sum(r["cos_c"] > 0 for r in rows)}
    return {"group_a": [str(r) for r in group_a], "group_b": [str(r) for r in group_b], "pairs": len(keys),
            "median": med, **same_way, "per_pair": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--vs", nargs="+", type=Path, metavar="RUN",
                    help="a second group: its mean against the first group's (distance, error directions)")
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
    if args.vs:
        vs = compare_groups(args.dataset, args.runs, args.vs)
        doc["vs"] = vs
        m, n = vs["median"], vs["pairs"]
        print(f"the mean of the {len(args.runs)} runs (A) against the mean of the {len(args.vs)} --vs runs (B), "
              f"{n} pairs every run solved:")
        print(f"  error A {m['a_r_deg']:.3f} deg / {m['a_c_cm']:.2f} cm, B {m['b_r_deg']:.3f} / {m['b_c_cm']:.2f}; "
              f"A to B {m['between_r_deg']:.3f} / {m['between_c_cm']:.2f}")
        print(f"  error directions: median cosine R {m['cos_r']:.2f} (positive on {vs['cos_r_positive']} / {n}), "
              f"centre {m['cos_c']:.2f} ({vs['cos_c_positive']} / {n})")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
