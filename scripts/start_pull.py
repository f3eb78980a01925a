"""Does a term end near the truth from both starts, or near wherever it starts?
(docs/results.md §3.42).

For runs of one method started at the truth (``--start gt``) and at PnP (the default), over
the pairs PnP and every run solved: the median drift from the truth of each, the median
distance the PnP-started run moved from PnP's pose, how many pairs it ended nearer the truth
than PnP, and the median distance between the two runs' final poses (a term whose minimum
lies near the truth ends at one pose from both starts; a rough or flat one ends near each
start).

    python scripts/start_pull.py PNP/results.json GT-RUN/results.json PNP-RUN/results.json [GT2 PNP2 ...]
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def _load(path: str) -> dict:
    return {(p["ref"], p["query"]): p for p in json.loads(open(path).read())["pairs"]}


def _dist(A, B) -> tuple[float, float]:
    """(rotation angle in degrees, translation distance in cm) between two 4x4 poses."""
    A, B = np.asarray(A, np.float64), np.asarray(B, np.float64)
    c = np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2, -1.0, 1.0)
    return float(np.degrees(np.arccos(c))), 100 * float(np.linalg.norm(A[:3, 3] - B[:3, 3]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pnp")
    ap.add_argument("runs", nargs="+", help="pairs of runs: from the truth, then from PnP")
    a = ap.parse_args()
    if len(a.runs) % 2:
        ap.error("give the runs in pairs: from the truth, then from PnP")
    pnp = _load(a.pnp)
    pairs = [(a.runs[i], a.runs[i + 1]) for i in range(0, len(a.runs), 2)]
    loaded = [(_load(g), _load(p)) for g, p in pairs]
    keys = [k for k in pnp if pnp[k]["status"] == "ok"
            and all(k in g and k in p and g[k]["status"] == "ok" and p[k]["status"] == "ok" for g, p in loaded)]
    er = np.median([pnp[k]["r_err_deg"] for k in keys])
    et = np.median([100 * pnp[k]["t_err_m"] for k in keys])
    print(f"{len(keys)} pairs; PnP's error {er:.3f} deg / {et:.2f} cm")
    print("| runs (from the truth, from PnP) | drift from the truth R / t | from PnP: error R / t | "
          "from PnP: moved from PnP R / t | from PnP: nearer the truth than PnP R / t | "
          "between the two final poses R / t |")
    print("|---|---|---|---|---|---|")
    for (gp, pp), (g, p) in zip(pairs, loaded):
        moved = np.array([_dist(p[k]["T_query_ref"], pnp[k]["T_query_ref"]) for k in keys])
        between = np.array([_dist(p[k]["T_query_ref"], g[k]["T_query_ref"]) for k in keys])
        nr = sum(p[k]["r_err_deg"] < pnp[k]["r_err_deg"] for k in keys)
        nt = sum(p[k]["t_err_m"] < pnp[k]["t_err_m"] for k in keys)
        med = lambda key, run, s=1.0: float(np.median([s * run[k][key] for k in keys]))  # noqa: E731
        print(f"| {gp} , {pp} | {med('r_err_deg', g):.3f} / {med('t_err_m', g, 100):.2f} | "
              f"{med('r_err_deg', p):.3f} / {med('t_err_m', p, 100):.2f} | "
              f"{np.median(moved[:, 0]):.3f} / {np.median(moved[:, 1]):.2f} | {nr} / {nt} of {len(keys)} | "
              f"{np.median(between[:, 0]):.3f} / {np.median(between[:, 1]):.2f} |")


if __name__ == "__main__":
    main()
