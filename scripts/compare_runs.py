"""Medians of several runs over the pairs every one of them solved, and per-pair wins against
the first (docs/results.md §3.18: the same pairs whatever the intrinsics a run opened the
sequence with).

    python scripts/compare_runs.py BASE/results.json RUN/results.json [...] [--halves]

--halves: also the medians over the even-numbered and the odd-numbered pairs of the pairs
file (the fit and test halves of scripts/depth_registration.py --fit).
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--halves", action="store_true")
    args = ap.parse_args()
    runs = []
    for path in args.runs:
        d = json.loads(open(path).read())
        runs.append({(p["ref"], p["query"]): p for p in d["pairs"]})
    order = list(runs[0])  # the pairs file's order
    common = [k for k in order if all(k in r and r[k]["status"] == "ok" for r in runs)]
    subsets = {"all": common}
    if args.halves:
        subsets["fit half (even)"] = [k for k in common if order.index(k) % 2 == 0]
        subsets["test half (odd)"] = [k for k in common if order.index(k) % 2 == 1]
    for name, keys in subsets.items():
        print(f"{name}: {len(keys)} pairs every run solved")
        base_r = np.array([runs[0][k]["r_err_deg"] for k in keys])
        base_t = np.array([100 * runs[0][k]["t_err_m"] for k in keys])
        for path, r in zip(args.runs, runs):
            er = np.array([r[k]["r_err_deg"] for k in keys])
            et = np.array([100 * r[k]["t_err_m"] for k in keys])
            print(f"  {path}: median R {np.median(er):.3f} deg, t {np.median(et):.2f} cm; lower than the first on "
                  f"{int((er < base_r).sum())} (R) / {int((et < base_t).sum())} (t) of {len(keys)}")


if __name__ == "__main__":
    main()
