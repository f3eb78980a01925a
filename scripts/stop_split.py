"""Drift split by how the LM stopped (docs/results.md §3.63): per run, over the pairs that the
baseline (PnP) solved and the run solved, the pairs at the iteration cap ("ran every iteration")
against the pairs that stopped on a tolerance, with each group's count, median error R (deg) / t (cm)
and median distance moved from the start pose (the truth under ``--start gt``, where it is the drift
itself; else the baseline's pose, which is the PnP start of the refining methods).  A drift that stopped at the cap may still be walking
(§3.51-§3.52); one that stopped on a tolerance near its start proves nothing either, so both numbers
are shown.

    python scripts/stop_split.py BASELINE_RUN RUN [RUN ...]

Each RUN is a folder holding results.json; ``extras.refine.converged`` names the stop (empty at the cap).
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np

def load(run: str) -> dict:
    """``{(ref, query): pair}`` of the solved pairs of ``run/results.json``."""
    pairs = json.loads((Path(run) / "results.json").read_text())["pairs"]
    return {(p["ref"], p["query"]): p for p in pairs if p["status"] == "ok"}


def moved(p: dict, start: dict) -> tuple[float, float]:
    """(deg, cm) the pair moved from its start: its error under ``--start gt`` (``extras.start``),
    else its distance from ``start``'s pose (the baseline run's pair)."""
    if (p.get("extras") or {}).get("start") == "gt":
        return float(p["r_err_deg"]), 100 * float(p["t_err_m"])
    A, B = np.asarray(start["T_query_ref"], np.float64), np.asarray(p["T_query_ref"], np.float64)
    c = np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2, -1.0, 1.0)
    return float(np.degrees(np.arccos(c))), 100 * float(np.linalg.norm(A[:3, 3] - B[:3, 3]))


def at_cap(p: dict) -> bool:
    """Whether the pair's refinement ran out of iterations: ``extras.refine.converged`` present and
    empty (no tolerance met; ``scripts/refine_stops.py``'s "ran every iteration")."""
    ref = (p.get("extras") or {}).get("refine") or {}
    return "converged" in ref and not ref["converged"]


def split(base: dict, run: dict) -> dict:
    """Per group (``cap``: at the iteration cap, ``tol``: the others) over the pairs both solved: n,
    median R / t error and median moved R / t (None for an empty group)."""
    keys = sorted(set(base) & set(run))
    out = {}
    for name, want in (("cap", True), ("tol", False)):
        ks = [k for k in keys if at_cap(run[k]) == want]
        ps = [run[k] for k in ks]
        mv = [moved(run[k], base[k]) for k in ks]
        out[name] = {
            "n": len(ps),
            "r": statistics.median(p["r_err_deg"] for p in ps) if ps else None,
            "t": statistics.median(100 * p["t_err_m"] for p in ps) if ps else None,
            "moved_r": statistics.median(m[0] for m in mv) if mv else None,
            "moved_t": statistics.median(m[1] for m in mv) if mv else None,
        }
    return out


def _f(x, d):
    return "–" if x is None else f"{x:.{d}f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("baseline")
    ap.add_argument("runs", nargs="+")
    a = ap.parse_args()
    base = load(a.baseline)
    print("| run | at the cap: pairs | their R / t | moved R / t | on a tolerance: pairs | their R / t | moved R / t |")
    print("|---|---|---|---|---|---|---|")
    for r in a.runs:
        s = split(base, load(r))
        c, t = s["cap"], s["tol"]
        print(f"| {r} | {c['n']} | {_f(c['r'], 3)} / {_f(c['t'], 2)} | {_f(c['moved_r'], 3)} / {_f(c['moved_t'], 2)} "
              f"| {t['n']} | {_f(t['r'], 3)} / {_f(t['t'], 2)} | {_f(t['moved_r'], 3)} / {_f(t['moved_t'], 2)} |")


if __name__ == "__main__":
    main()
