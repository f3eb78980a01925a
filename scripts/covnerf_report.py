"""Tables of docs/results.md §3.33 (coverage Nerfels against issue 20's goals).

For a folder of eval runs (each ``RUN/results.json``, optionally ``RUN.time`` written by
``/usr/bin/time -f "%U user %S sys %e wall"`` beside it) and the PnP run of the same pairs
and matches: each run's median R / t over the pairs PnP solved (a pair the run failed
counts as not solved by it and is left out of its medians, and said), the change of the
median against PnP's over the same pairs, the pairs worse than PnP, the median patches
used, and the CPU seconds a pair (user + sys of the whole eval over the pairs it ran).

    python scripts/covnerf_report.py PNP_RUN FOLDER/RUN [FOLDER/RUN ...] [--gt]

``--gt``: the runs started at the truth; the error is the drift, and the table gives the
ratio of the median drift to PnP's median error instead of the change.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def load(run: Path) -> dict:
    d = json.loads((run / "results.json").read_text())
    return {(p["ref"], p["query"]): p for p in d["pairs"]}


def cpu_seconds(run: Path) -> float | None:
    t = run.parent / (run.name + ".time")
    if not t.exists():
        return None
    words = t.read_text().split()
    try:
        return float(words[words.index("user") - 1]) + float(words[words.index("sys") - 1])
    except (ValueError, IndexError):
        return None


def row(pnp: dict, run: Path, gt: bool) -> str:
    recs = load(run)
    solved = [k for k, p in pnp.items() if p["status"] == "ok" and k in recs]
    ok = [k for k in solved if recs[k]["status"] == "ok"]
    r = np.array([recs[k]["r_err_deg"] for k in ok])
    t = np.array([100 * recs[k]["t_err_m"] for k in ok])
    pr = np.array([pnp[k]["r_err_deg"] for k in ok])
    pt = np.array([100 * pnp[k]["t_err_m"] for k in ok])
    mr, mt, pmr, pmt = np.median(r), np.median(t), np.median(pr), np.median(pt)
    if gt:
        change = f"{mr / pmr:.2f} / {mt / pmt:.2f}"
    else:
        change = f"{100 * (mr / pmr - 1):+.1f}% / {100 * (mt / pmt - 1):+.1f}%"
    n_sel = [recs[k].get("extras", {}).get("n_selected") for k in ok]
    n_sel = [n for n in n_sel if n is not None]
    sel = f"{np.median(n_sel):g} ({min(n_sel)}-{max(n_sel)})" if n_sel else "–"
    cpu = cpu_seconds(run)
    cpu_s = f"{cpu / len(recs):.1f}" if cpu is not None and recs else "–"
    failed = len(solved) - len(ok)
    pairs = f"{len(ok)}" + (f" ({failed} failed)" if failed else "")
    return (f"| {run.name} | {pairs} | {mr:.3f} | {mt:.2f} | {pmr:.3f} / {pmt:.2f} | {change} | "
            f"{int(np.sum(r > pr))} / {int(np.sum(t > pt))} | {sel} | {cpu_s} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pnp")
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--gt", action="store_true")
    args = ap.parse_args()
    pnp = load(Path(args.pnp))
    n_ok = sum(p["status"] == "ok" for p in pnp.values())
    print(f"PnP solves {n_ok} of {len(pnp)} pairs")
    what = "drift / PnP's error R / t" if args.gt else "change of the median R / t"
    print(f"| run | pairs | median R (deg) | median t (cm) | PnP's median on these pairs R / t | {what} "
          f"| worse than PnP R / t | patches, median (min-max) | CPU s a pair |")
    print("|---|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        path = Path(run)
        if (path / "results.json").exists():
            print(row(pnp, path, args.gt))


if __name__ == "__main__":
    main()
