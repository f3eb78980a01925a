"""docs/results.md §3.22: the tables of scripts/results_defaults.sh's runs.

    python scripts/defaults_report.py runs/defaults [SEQ ...]

Per sequence: PnP and each method under each configuration, medians over the pairs PnP
solved (every run on the same pairs and cached matches), the change of the medians against
PnP, how many pairs end worse than PnP, median iterations, and the run's CPU seconds
(user + sys of the whole eval, ``/usr/bin/time``).
"""
import json
import sys
from pathlib import Path

import numpy as np


def load(path):
    d = json.loads(Path(path).read_text())
    return {(p["ref"], p["query"]): p for p in d["pairs"]}, d.get("complete", False)


def cpu(path):
    t = Path(str(path) + ".time")
    if not t.exists():
        return None
    try:
        u, s = t.read_text().split()[-2:]
        return float(u) + float(s)
    except ValueError:
        return None


def main():
    root = Path(sys.argv[1])
    seqs = sys.argv[2:] or [p.name for p in sorted(root.iterdir()) if (p / "pnp-none" / "results.json").exists()]
    for seq in seqs:
        pnp, _ = load(root / seq / "pnp-none" / "results.json")
        solved = [k for k, p in pnp.items() if p["status"] == "ok"]
        r0 = np.median([pnp[k]["r_err_deg"] for k in solved])
        t0 = np.median([pnp[k]["t_err_m"] for k in solved]) * 100
        print(f"\n#### {seq}: {len(solved)} of {len(pnp)} pairs solved by PnP\n")
        print("| method | configuration | pairs | median R (°) | median t (cm) | change vs PnP R / t | "
              "worse R / t than PnP | median iterations | CPU s (run) |")
        print("|---|---|---|---|---|---|---|---|---|")
        print(f"| pnp | – | {len(solved)} | {r0:.4f} | {t0:.3f} | – | – | – | {cpu(root / seq / 'pnp-none') or 0:.0f} |")
        runs = sorted(p for p in (root / seq).iterdir() if p.is_dir() and p.name != "pnp-none"
                      and (p / "results.json").exists())
        for run in runs:
            recs, complete = load(run / "results.json")
            method, _, config = run.name.rpartition("-")
            keys = [k for k in solved if k in recs and recs[k]["status"] == "ok"]
            if not keys:
                continue
            r = np.median([recs[k]["r_err_deg"] for k in keys])
            t = np.median([recs[k]["t_err_m"] for k in keys]) * 100
            r0k = np.median([pnp[k]["r_err_deg"] for k in keys])  # PnP on the same pairs
            t0k = np.median([pnp[k]["t_err_m"] for k in keys]) * 100
            wr = sum(recs[k]["r_err_deg"] > pnp[k]["r_err_deg"] for k in keys)
            wt = sum(recs[k]["t_err_m"] > pnp[k]["t_err_m"] for k in keys)
            its = np.median([recs[k]["extras"].get("iterations", 0) for k in keys])
            c = cpu(run)
            note = "" if complete and len(keys) == len(solved) else \
                f" (the first {len(keys)} of the {len(solved)}; PnP on them {r0k:.4f}° / {t0k:.3f} cm)"
            print(f"| {method} | {config}{note} | {len(keys)} | {r:.4f} | {t:.3f} | {100 * (r / r0k - 1):+.1f}% / "
                  f"{100 * (t / t0k - 1):+.1f}% | {wr} / {wt} | {its:.0f} | {'–' if c is None or not complete else f'{c:.0f}'} |")


if __name__ == "__main__":
    main()
