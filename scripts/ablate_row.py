"""One row of docs/results.md §3.31's tables: the photometric-only drift from the truth of a run
before and after one switch, over the pairs PnP and both runs solved.

    python scripts/ablate_row.py PNP/results.json BEFORE/results.json AFTER/results.json [LABEL]

Prints a markdown row: pairs, PnP's median error R (deg) / t (cm), the median drift before and
after (and each over PnP's median), the pairs whose drift fell (R / t), and how many pairs'
refinement returned ``fallback`` (its start, here the truth) before / after.
"""

from __future__ import annotations

import json
import sys

import numpy as np


def load(path: str) -> dict:
    return {(p["ref"], p["query"]): p for p in json.load(open(path))["pairs"]}


def main() -> None:
    pnp, before, after = (load(p) for p in sys.argv[1:4])
    keys = [k for k in pnp if all(k in r and r[k]["status"] == "ok" for r in (pnp, before, after))]

    def errors(run):
        return (np.array([run[k]["r_err_deg"] for k in keys]), np.array([100 * run[k]["t_err_m"] for k in keys]))

    def fallbacks(run) -> int:
        return sum((run[k].get("extras", {}).get("direct") or run[k].get("extras", {}).get("refine") or {})
                   .get("status", "ok") != "ok" for k in keys)

    (pr, pt), (br, bt), (ar, at) = errors(pnp), errors(before), errors(after)
    med = lambda r, t: f"{np.median(r):.3f} / {np.median(t):.2f}"  # noqa: E731
    ratio = lambda r, t: f"{np.median(r) / np.median(pr):.2f}x / {np.median(t) / np.median(pt):.2f}x"  # noqa: E731
    label = sys.argv[4] if len(sys.argv) > 4 else sys.argv[3]
    print(f"| {label} | {len(keys)} | {med(pr, pt)} | {med(br, bt)} ({ratio(br, bt)}) | {med(ar, at)} "
          f"({ratio(ar, at)}) | {int((ar < br).sum())} / {int((at < bt).sum())} | {fallbacks(before)} / {fallbacks(after)} |")


if __name__ == "__main__":
    main()
