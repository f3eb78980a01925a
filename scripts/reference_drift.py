"""Each run's final poses against the file's ground truth and against a re-estimated
reference (docs/results.md §3.36):

    python scripts/reference_drift.py REF.json --run NAME=results.json ... [--pnp NAME] [--json OUT]
    python scripts/reference_drift.py REF.json --offset DATA.npz [--deltas -0.5:0.5:0.05]
    python scripts/reference_drift.py REF.json --certify FLOOR.json [--name ref]

REF.json: ``scripts/reference_poses.py``'s output (its ``T_gt`` and ``T_query_ref`` per
pair).  Over the pairs where the reference is ``ok`` and every run is ``ok`` (the same pairs
for every row), per run the median translation (cm) and rotation (deg) distance of its
final pose from the truth and from the reference, and on how many pairs the reference is
the nearer; then issue 20's goal 1 restated against the reference: each photometric run's
median distance from the reference against 0.75x the ``--pnp`` run's (default ``pnp``).

``--offset``: is the reference the truth read at another time (a depth sensor whose frames
are not taken with the colour images)?  ``scripts/gt_floor.py collect``'s trajectory re-read
``delta`` frames later (``nerfels.eval.gt_check.shifted_trajectory``, both frames alike), the
median over the pairs of its rotation / translation distance from the reference per
``delta``, and each pair's own best ``delta`` (quartiles).

``--certify``: ``scripts/gt_floor.py floor ... --run NAME=REF.json --json FLOOR.json``'s
per-pair figures, the truth against the reference on the same pairs (those where the
reference is ok): median |Sampson|, rotation from the epipolar optimum, chi2 (5 dof), the
reprojection chi2 (6 dof), and on how many pairs the reference's chi2 is the lower.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _load(path: str) -> dict:
    try:
        recs = json.loads(Path(path).read_text())["pairs"]
    except (OSError, ValueError, KeyError) as e:
        raise SystemExit(f"{path}: not a results file with 'pairs' ({e})") from None
    return {(r["ref"], r["query"]): r for r in recs if r.get("status") == "ok" and r.get("T_query_ref") is not None}


def offset(ref: dict, data: str, deltas: str) -> int:
    from nerfels.eval.gt_check import scan_minimum, shifted_trajectory
    from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose

    z = np.load(data)
    index = {str(n): i for i, n in enumerate(z["names"])}
    lo, hi, step = (float(x) for x in deltas.split(":"))
    grid = np.arange(lo, hi + step / 2, step)
    keys = [k for k in sorted(ref) if k[0] in index and k[1] in index]
    cache = {}

    def dist(delta: float) -> np.ndarray:  # [P, 2] (t m, r deg) per pair
        if delta not in cache:
            P = shifted_trajectory(z["times"], z["poses"], delta)
            cache[delta] = np.array([pose_errors_np(relative_pose(P[index[a]], P[index[b]]),
                                                    np.asarray(ref[(a, b)]["T_query_ref"])) for a, b in keys])
        return cache[delta]

    print(f"{len(keys)} pairs; the truth re-read delta frames later against the reference\n")
    print("| delta (frames) | " + " | ".join(f"{d:+.2f}" for d in grid) + " |")
    print("|---|" + "---|" * len(grid))
    print("| median R from the reference (deg) | " + " | ".join(f"{np.median(dist(d)[:, 1]):.3f}" for d in grid) + " |")
    print("| median t from the reference (cm) | " + " | ".join(f"{100 * np.median(dist(d)[:, 0]):.2f}" for d in grid) + " |")
    best = [scan_minimum(grid, lambda d, i=i: float(dist(d)[i, 1]))[0] for i in range(len(keys))]
    dm, _ = scan_minimum(grid, lambda d: float(np.median(dist(d)[:, 1])))
    q = np.percentile(best, [25, 50, 75])
    print(f"\nthe median rotation distance's minimum at delta = {dm:+.3f} frames; each pair's own minimum (R): "
          f"quartiles {q[0]:+.3f} / {q[1]:+.3f} / {q[2]:+.3f}")
    return 0


def certify(floor_json: str, name: str) -> int:
    recs = [r for r in json.loads(Path(floor_json).read_text()) if name in r["epipolar"]]
    if not recs:
        raise SystemExit(f"{floor_json}: no pair has a pose named {name!r}")
    m = lambda xs: float(np.median(xs))  # noqa: E731
    print(f"{len(recs)} pairs where {name} is ok (the same pairs in every row)\n")
    print("| pose | median \\|Sampson\\| (px) | at the epipolar optimum | rotation from the epipolar optimum (deg) "
          "| chi2 (5 dof) | pairs chi2 > 11.07 | median reprojection (px) | chi2 (6 dof) |")
    print("|---|---|---|---|---|---|---|---|")
    for nm in ("gt", name, "pnp"):
        E = [r["epipolar"][nm] for r in recs]
        R = [r["reprojection"][nm] for r in recs]
        print(f"| {nm} | {m([e['median_px'] for e in E]):.3f} | {m([e['median_px_best'] for e in E]):.3f} "
              f"| {m([e['r_deg'] for e in E]):.3f} | {m([e['chi2'] for e in E]):.1f} | {sum(e['chi2'] > 11.07 for e in E)} "
              f"| {m([x['median_px'] for x in R]):.3f} | {m([x['chi2'] for x in R]):.1f} |")
    lower = sum(r["epipolar"][name]["chi2"] < r["epipolar"]["gt"]["chi2"] for r in recs)
    print(f"\n{name}'s epipolar chi2 is lower than the truth's on {lower} of {len(recs)} pairs")
    return 0


def main(argv: list[str]) -> int:
    from nerfels.geometry.numpy_ops import pose_errors_np

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("reference")
    p.add_argument("--run", action="append", default=[])
    p.add_argument("--pnp", default="pnp")
    p.add_argument("--json", default=None)
    p.add_argument("--offset", default=None, metavar="DATA.npz")
    p.add_argument("--deltas", default="-0.5:0.5:0.05")
    p.add_argument("--certify", default=None, metavar="FLOOR.json")
    p.add_argument("--name", default="ref")
    a = p.parse_args(argv)
    if a.certify:
        return certify(a.certify, a.name)
    ref = _load(a.reference)
    if a.offset:
        return offset(ref, a.offset, a.deltas)
    if not a.run:
        raise SystemExit("give --run NAME=results.json (one or more) or --offset DATA.npz")
    runs = {}
    for s in a.run:
        name, sep, path = s.partition("=")
        if not sep:
            raise SystemExit(f"--run {s!r}: expected NAME=results.json")
        runs[name] = _load(path)
    keys = sorted(set(ref).intersection(*runs.values()))
    if not keys:
        raise SystemExit("no pair is ok in the reference and in every run")
    out = {"n_pairs": len(keys), "n_reference_ok": len(ref), "runs": {}}
    m = lambda xs: float(np.median(xs))  # noqa: E731
    rows = []
    for name, r in runs.items():
        gt = np.array([pose_errors_np(np.asarray(r[k]["T_query_ref"]), np.asarray(ref[k]["T_gt"])) for k in keys])
        rf = np.array([pose_errors_np(np.asarray(r[k]["T_query_ref"]), np.asarray(ref[k]["T_query_ref"])) for k in keys])
        d = {"gt_t_cm": 100 * m(gt[:, 0]), "gt_r_deg": m(gt[:, 1]), "ref_t_cm": 100 * m(rf[:, 0]), "ref_r_deg": m(rf[:, 1]),
             "nearer_ref_r": int((rf[:, 1] < gt[:, 1]).sum()), "nearer_ref_t": int((rf[:, 0] < gt[:, 0]).sum()),
             "per_pair": {f"{k[0]}->{k[1]}": {"gt": gt[i].tolist(), "ref": rf[i].tolist()} for i, k in enumerate(keys)}}
        out["runs"][name] = d
        rows.append((name, d))
    gr = np.array([pose_errors_np(np.asarray(ref[k]["T_query_ref"]), np.asarray(ref[k]["T_gt"])) for k in keys])
    out["reference_vs_gt"] = {"t_cm": 100 * m(gr[:, 0]), "r_deg": m(gr[:, 1])}
    print(f"{len(keys)} pairs (reference ok on {len(ref)}); the reference is {out['reference_vs_gt']['r_deg']:.3f} deg / "
          f"{out['reference_vs_gt']['t_cm']:.2f} cm from the file's truth (medians)\n")
    print("| run | median R from the truth (deg) | t (cm) | median R from the reference (deg) | t (cm) "
          "| pairs nearer the reference R / t |")
    print("|---|---|---|---|---|---|")
    for name, d in rows:
        print(f"| {name} | {d['gt_r_deg']:.3f} | {d['gt_t_cm']:.2f} | {d['ref_r_deg']:.3f} | {d['ref_t_cm']:.2f} "
              f"| {d['nearer_ref_r']} / {d['nearer_ref_t']} of {len(keys)} |")
    if a.pnp in out["runs"]:
        P = out["runs"][a.pnp]
        print(f"\ngoal 1 against the reference: 0.75x {a.pnp}'s median = {0.75 * P['ref_r_deg']:.3f} deg / "
              f"{0.75 * P['ref_t_cm']:.2f} cm (against the truth: {0.75 * P['gt_r_deg']:.3f} deg / {0.75 * P['gt_t_cm']:.2f} cm)")
        out["goal"] = {}
        for name, d in rows:
            if name == a.pnp:
                continue
            ok_r, ok_t = d["ref_r_deg"] < 0.75 * P["ref_r_deg"], d["ref_t_cm"] < 0.75 * P["ref_t_cm"]
            out["goal"][name] = {"ratio_r": d["ref_r_deg"] / P["ref_r_deg"] if P["ref_r_deg"] > 0 else float("nan"),
                                 "ratio_t": d["ref_t_cm"] / P["ref_t_cm"] if P["ref_t_cm"] > 0 else float("nan"),
                                 "met_r": bool(ok_r), "met_t": bool(ok_t)}
            q = lambda x, y: x / y if y > 0 else float("nan")  # noqa: E731
            print(f"  {name}: {q(d['ref_r_deg'], P['ref_r_deg']):.2f}x in R ({'met' if ok_r else 'missed'}), "
                  f"{q(d['ref_t_cm'], P['ref_t_cm']):.2f}x in t ({'met' if ok_t else 'missed'}); against the truth "
                  f"{q(d['gt_r_deg'], P['gt_r_deg']):.2f}x / {q(d['gt_t_cm'], P['gt_t_cm']):.2f}x")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
