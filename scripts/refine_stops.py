"""How each run's refinement stopped (docs/results.md §3.44): per run, over its solved pairs,
the median iterations taken, the median LM steps rejected, and how many pairs stopped for each
reason (``extras.refine.converged``).  A term that is rough at the scale of the LM's steps rejects
most of them and stops on ``lm_step_tol`` near wherever it started.

    python scripts/refine_stops.py RUN/results.json [RUN2/results.json ...]
"""

from __future__ import annotations

import argparse
import collections
import json

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+")
    a = ap.parse_args()
    print("| run | pairs | iterations (median) | rejected steps (median) | stopped because (pairs) |")
    print("|---|---|---|---|---|")
    for path in a.runs:
        pairs = [p for p in json.loads(open(path).read())["pairs"] if p["status"] == "ok"]
        ref = [(p.get("extras") or {}).get("refine") or {} for p in pairs]
        its = [r["iterations"] for r in ref if "iterations" in r]
        rej = [r["rejected"] for r in ref if "rejected" in r]
        why = collections.Counter(r.get("converged") or "ran every iteration" for r in ref)
        med = lambda x: f"{np.median(x):g}" if x else "–"  # noqa: E731
        print(f"| {path} | {len(pairs)} | {med(its)} | {med(rej)} | "
              + "; ".join(f"{k}: {v}" for k, v in why.most_common()) + " |")


if __name__ == "__main__":
    main()
