"""Tables of docs/results.md §3.17 from the runs of scripts/results_coverage.sh.

For each sequence folder given (e.g. runs/cov/holo40-gt): PnP's own error and each run's
error, medians over the pairs PnP solved (and the run has), the ratio to PnP's median over
the same pairs, the pairs where the run's error exceeds PnP's own on that pair, the median
patches used, the median seconds a pair (whole pair; the select + invert + bake + refine
stages), and for nerfels runs the median inversion loss and alpha (mask) error of its Nerfels.

    python scripts/coverage_report.py runs/cov/holo40-gt runs/cov/holo40 ...
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def load(path: Path) -> tuple[dict, bool]:
    d = json.loads(path.read_text())
    return {(p["ref"], p["query"]): p for p in d["pairs"]}, bool(d.get("complete"))


def table(folder: Path) -> str:
    pnp, _ = load(folder / "pnp" / "results.json")
    solved = [k for k, p in pnp.items() if p["status"] == "ok"]
    lines = [f"{folder}: PnP solves {len(solved)} of {len(pnp)} pairs", "",
             "| run | pairs | median R (deg) | median t (cm) | ratio to PnP R / t | PnP's median R / t on these pairs "
             "| error > PnP's on the pair (R / t) | patches used, median (min-max) | s a pair: whole / patches | "
             "nerfels: inversion loss / alpha error, median |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for run in sorted(p.parent.name for p in folder.glob("*/results.json")):
        if run == "pnp" or run.startswith("pnp-"):
            continue
        recs, complete = load(folder / run / "results.json")
        keys = [k for k in solved if k in recs]
        ok = [k for k in keys if recs[k]["status"] == "ok"]
        if not keys:
            continue
        r = np.array([recs[k]["r_err_deg"] if recs[k]["status"] == "ok" else np.nan for k in keys])
        t = np.array([recs[k]["t_err_m"] * 100 if recs[k]["status"] == "ok" else np.nan for k in keys])
        pr = np.array([pnp[k]["r_err_deg"] for k in keys])
        pt = np.array([pnp[k]["t_err_m"] * 100 for k in keys])
        mr, mt = np.nanmedian(r), np.nanmedian(t)
        n_sel = [recs[k].get("extras", {}).get("n_selected", 0) for k in ok]
        secs = [recs[k]["seconds"].get("total", np.nan) for k in ok]
        stage = [sum(recs[k]["seconds"].get(s, 0.0) for s in ("select", "invert", "bake", "refine")) for k in ok]
        inv = [i for k in ok for i in recs[k].get("extras", {}).get("inversion", [])]
        inv_s = (f"{np.median([i['loss_final'] for i in inv]):.4f} / {np.median([i['alpha_error'] for i in inv]):.4f}"
                 if inv else "–")
        name = run + ("" if complete else " (incomplete)")
        lines.append(
            f"| {name} | {len(keys)} ({len(keys) - len(ok)} not ok) | {mr:.3f} | {mt:.2f} | {mr / np.median(pr):.2f} / "
            f"{mt / np.median(pt):.2f} | {np.median(pr):.3f} / {np.median(pt):.2f} | {int(np.sum(r > pr))} / "
            f"{int(np.sum(t > pt))} of {len(keys)} | {np.median(n_sel) if n_sel else 0:g} "
            f"({min(n_sel, default=0)}-{max(n_sel, default=0)}) | {np.median(secs):.1f} / {np.median(stage):.1f} | {inv_s} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path)
    args = ap.parse_args(argv)
    for f in args.folders:
        if not (f / "pnp" / "results.json").exists():
            print(f"{f}: no pnp/results.json", file=sys.stderr)
            continue
        print(table(f))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
