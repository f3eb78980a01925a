"""Drift-from-the-truth table of several eval runs against PnP on the same pairs (issue 20, docs/results.md §3.23).

usage: python scripts/blur_report.py PNP_RUN BASELINE_RUN RUN [RUN ...]

Each RUN is an ``nerfels eval --start gt`` output folder (its results.json): its final
error is the drift from the truth.  Medians are over the pairs PnP solved (status ok in
PNP_RUN) that every run finished; "nearer" counts the pairs whose drift is below the
baseline run's.  For runs with ``query_blur_match`` the median chosen blur (px) over the
patches of all pairs is printed too.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path


def _pairs(run: str) -> dict[tuple[str, str], dict]:
    d = json.loads((Path(run) / "results.json").read_text())
    return {(p["ref"], p["query"]): p for p in d["pairs"]}


def _chosen(p: dict) -> list[float]:
    info = p.get("extras", {}).get("refine", {})
    levels = info.get("query_blur_match") or []
    return [s for level in levels[-1:] for s in level]


def main(argv: list[str]) -> int:
    if len(argv) < 3:
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    pnp, runs = _pairs(argv[0]), [_pairs(r) for r in argv[1:]]
    keys = [k for k, p in pnp.items() if p["status"] == "ok" and all(k in r and r[k]["status"] != "failed"
                                                                      and r[k].get("r_err_deg") is not None
                                                                      for r in runs)]
    med = statistics.median
    pr, pt = med(pnp[k]["r_err_deg"] for k in keys), med(100 * pnp[k]["t_err_m"] for k in keys)
    print(f"{len(keys)} pairs; PnP's error {pr:.3f} deg / {pt:.2f} cm\n")
    print("| run | pairs | drift R (deg) / t (cm) | ratio R / t | nearer than the baseline R / t | > PnP R / t |"
          " median matched blur (px) |")
    print("|---|---|---|---|---|---|---|")
    base = runs[0]
    for name, r in zip(argv[1:], runs):
        R = [r[k]["r_err_deg"] for k in keys]
        t = [100 * r[k]["t_err_m"] for k in keys]
        nr = sum(r[k]["r_err_deg"] < base[k]["r_err_deg"] for k in keys)
        nt = sum(r[k]["t_err_m"] < base[k]["t_err_m"] for k in keys)
        gr = sum(r[k]["r_err_deg"] > pnp[k]["r_err_deg"] for k in keys)
        gt = sum(r[k]["t_err_m"] > pnp[k]["t_err_m"] for k in keys)
        blur = [s for k in keys for s in _chosen(r[k])]
        b = f"{med(blur):.2f}" if blur else "–"
        print(f"| {Path(name).name} | {len(keys)} | {med(R):.3f} / {med(t):.2f} | {med(R) / pr:.2f} / {med(t) / pt:.2f}"
              f" | {nr} / {nt} | {gr} / {gt} | {b} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
