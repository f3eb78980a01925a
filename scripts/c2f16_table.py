"""The basin rows of docs/results.md §3.70: per configuration, where its solve from PnP ends against
where the unsmoothed term's solve from the truth ends (is the minimum near the truth reached?), where its
own solve from the truth ends (does the smoothing move that minimum?), and how each stage stopped.

    python scripts/c2f16_table.py rows --pnp PNP_RUN --gt0 GT_RUN [--pairs PAIRS.csv] \
        LABEL=FROM_PNP_RUN[,FROM_TRUTH_RUN] ...
    python scripts/c2f16_table.py subset RUN PAIRS.csv OUT      # RUN's pairs listed in PAIRS.csv, as OUT

``rows`` works over the pairs PnP solved that every named run solved (and that ``--pairs`` lists):
per row the count, the median error of the from-PnP end (R deg / t cm) and its ratio to PnP's median,
the median distance (rotation angle of ``T_query_ref`` between the two poses, and the distance between
the two query camera centres, as ``/work/notes/agree.py``) from the from-PnP end to ``--gt0``'s end
("to the truth's minimum") and to the row's own from-truth end, the median distance of the row's
from-truth end from ``--gt0``'s (its "minimum moved"), and the pairs whose final solve, any
coarse-to-fine level (``extras.refine.levels``) or any secant stage (``extras.warm_starts``) ran all
``iters`` iterations (the solve's ``converged`` empty; a level's step count equal to ``iters``).

``subset`` writes OUT/results.json holding RUN's records of the pairs in PAIRS.csv (``ref,query``
columns) and nothing else, so that ``nerfels compare`` judges a saved 102-pair run on a subset.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
from pathlib import Path

import numpy as np


def load(run: str) -> dict:
    """``{(ref, query): pair}`` of the solved pairs of ``run/results.json``."""
    pairs = json.loads((Path(run) / "results.json").read_text())["pairs"]
    return {(p["ref"], p["query"]): p for p in pairs if p["status"] == "ok"}


def pair_keys(path: str) -> set:
    """The ``(ref, query)`` pairs of a pairs CSV (zero-padded strings as written)."""
    with open(path, newline="") as f:
        return {(r["ref"], r["query"]) for r in csv.DictReader(f)}


def distance(A, B) -> tuple[float, float]:
    """(deg, cm) between two ``T_query_ref``: the rotation angle of ``A B^-1`` and the distance
    between the query camera centres in the reference frame (``-R^T t``)."""
    A, B = np.asarray(A, np.float64), np.asarray(B, np.float64)
    c = np.clip((np.trace(A[:3, :3] @ B[:3, :3].T) - 1) / 2, -1.0, 1.0)
    ca, cb = -A[:3, :3].T @ A[:3, 3], -B[:3, :3].T @ B[:3, 3]
    return float(np.degrees(np.arccos(c))), 100 * float(np.linalg.norm(ca - cb))


def caps(p: dict) -> dict:
    """Which parts of the pair's refinement ran out of iterations: ``solve`` (the final solve's
    ``converged`` present and empty), ``levels`` (how many coarse-to-fine levels took ``iters``
    steps) and ``stages`` (how many secant stages' ``converged`` is empty)."""
    ex = p.get("extras") or {}
    ref = ex.get("refine") or {}
    iters = (ex.get("joint_config") or {}).get("iters")
    levels = ref.get("levels") or []
    starts = [lv["start_step"] for lv in levels] + [ref.get("iterations")]
    n_levels = sum(1 for a, b in zip(starts, starts[1:]) if iters is not None and b is not None and b - a >= iters)
    stages = sum(1 for w in ex.get("warm_starts") or [] if "converged" in w and not w["converged"])
    return {"solve": "converged" in ref and not ref["converged"], "levels": n_levels, "stages": stages}


def _med(xs):
    return statistics.median(xs) if xs else float("nan")


def row(pnp: dict, gt0: dict, run: dict, own_gt: dict | None, keys: list, twin: dict | None = None) -> dict:
    """One configuration's figures over ``keys`` (module docstring); with ``twin`` (the unsmoothed
    from-PnP run) also the pairs whose end lies nearer ``gt0``'s than the twin's does, in rotation
    (``nearer_r``: nearer, farther, exact sign p; ties dropped)."""
    from nerfels.eval.paired import sign_test

    d0 = [distance(run[k]["T_query_ref"], gt0[k]["T_query_ref"]) for k in keys]
    out = {
        "n": len(keys),
        "r": _med([run[k]["r_err_deg"] for k in keys]),
        "t": _med([100 * run[k]["t_err_m"] for k in keys]),
        "ratio_r": _med([run[k]["r_err_deg"] for k in keys]) / _med([pnp[k]["r_err_deg"] for k in keys]),
        "ratio_t": _med([run[k]["t_err_m"] for k in keys]) / _med([pnp[k]["t_err_m"] for k in keys]),
        "to_gt0_r": _med([d[0] for d in d0]), "to_gt0_t": _med([d[1] for d in d0]),
        "cap_solve": sum(caps(run[k])["solve"] for k in keys),
        "cap_any": sum(1 for k in keys if any(caps(run[k]).values())),
    }
    if twin is not None:
        dt = [distance(twin[k]["T_query_ref"], gt0[k]["T_query_ref"]) for k in keys]
        st = sign_test([a[0] - b[0] for a, b in zip(d0, dt)])
        out["nearer_r"] = (st.nearer, st.farther, st.p)
    if own_gt is not None:
        d1 = [distance(run[k]["T_query_ref"], own_gt[k]["T_query_ref"]) for k in keys]
        dm = [distance(own_gt[k]["T_query_ref"], gt0[k]["T_query_ref"]) for k in keys]
        out.update(to_own_r=_med([d[0] for d in d1]), to_own_t=_med([d[1] for d in d1]),
                   gt_moved_r=_med([d[0] for d in dm]), gt_moved_t=_med([d[1] for d in dm]),
                   gt_r=_med([own_gt[k]["r_err_deg"] for k in keys]),
                   gt_t=_med([100 * own_gt[k]["t_err_m"] for k in keys]))
    return out


def rows(a) -> None:
    pnp, gt0 = load(a.pnp), load(a.gt0)
    twin = load(a.twin) if a.twin else None
    specs = []
    for spec in a.rows:
        label, _, runs = spec.partition("=")
        paths = runs.split(",")
        specs.append((label, load(paths[0]), load(paths[1]) if len(paths) > 1 and paths[1] else None))
    keys = set(pnp) & set(gt0) & (set(twin) if twin is not None else set(pnp))
    for _, run, own in specs:
        keys &= set(run)
        if own is not None:
            keys &= set(own)
    if a.pairs:
        keys &= pair_keys(a.pairs)
    keys = sorted(keys)
    f = lambda x, d=3: "–" if x is None or x != x else f"{x:.{d}f}"  # noqa: E731
    print(f"{len(keys)} pairs; PnP {f(_med([pnp[k]['r_err_deg'] for k in keys]))} deg / "
          f"{f(_med([100 * pnp[k]['t_err_m'] for k in keys]), 2)} cm")
    print("| config | from PnP R / t | ratio to PnP R / t | from-PnP end to the unsmoothed from-truth end R / t "
          "| to its own from-truth end R / t | its from-truth end R / t | that end moved from the unsmoothed one R / t "
          "| final solve at the cap | any stage at the cap | nearer that end than the twin, R (sign p) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for label, run, own in specs:
        r = row(pnp, gt0, run, own, keys, twin)
        nr = r.get("nearer_r")
        nr = "–" if nr is None else f"{nr[0]} of {nr[0] + nr[1]} ({nr[2]:.2g})"
        g = lambda a_, b_: f"{f(r.get(a_))} / {f(r.get(b_), 2)}"  # noqa: E731
        print(f"| {label} | {g('r', 't')} | {f(r['ratio_r'], 2)} / {f(r['ratio_t'], 2)} | {g('to_gt0_r', 'to_gt0_t')} "
              f"| {g('to_own_r', 'to_own_t')} | {g('gt_r', 'gt_t')} | {g('gt_moved_r', 'gt_moved_t')} "
              f"| {r['cap_solve']} | {r['cap_any']} | {nr} |")


def subset(a) -> None:
    keys = pair_keys(a.pairs)
    res = json.loads((Path(a.run) / "results.json").read_text())
    res["pairs"] = [p for p in res["pairs"] if (p["ref"], p["query"]) in keys]
    res.pop("summary", None)
    found = {(p["ref"], p["query"]) for p in res["pairs"]}
    if found != keys:
        raise SystemExit(f"{a.run}: {len(keys - found)} of the {len(keys)} pairs of {a.pairs} are not in its results.json")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(res))
    print(f"wrote {out / 'results.json'}: {len(res['pairs'])} pairs")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("rows")
    r.add_argument("--pnp", required=True)
    r.add_argument("--gt0", required=True, help="the unsmoothed term's from-truth run")
    r.add_argument("--pairs", help="restrict to the pairs of this CSV")
    r.add_argument("--twin", help="the unsmoothed from-PnP run: count the pairs whose end is nearer --gt0's")
    r.add_argument("rows", nargs="+", metavar="LABEL=FROM_PNP[,FROM_TRUTH]")
    s = sub.add_parser("subset")
    s.add_argument("run")
    s.add_argument("pairs")
    s.add_argument("out")
    a = ap.parse_args()
    (rows if a.cmd == "rows" else subset)(a)


if __name__ == "__main__":
    main()
