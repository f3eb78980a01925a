"""docs/results.md §3.28: PnP against refinements, with the photometric weight's calibration.

    python scripts/calibration_report.py RUNS PREFIX [METHOD ...]

``RUNS/PREFIX-pnp`` is the PnP run; ``RUNS/PREFIX-METHOD-CONFIG`` the refinements (any
``CONFIG``: ``mean``, ``chi2``, ...), every run over the same pairs and cached matches.
Medians over the pairs PnP solved; the change of the medians against PnP; the pairs that
end worse than PnP; the CPU seconds of the whole eval (``RUNS/time.log``, ``/usr/bin/time``:
user + sys); for a calibrated run the medians over the pairs of the inflation at the start,
of the calibrated per-sample weight over the mean's (``weight_vs_mean``) and how many pairs
solved on after the second estimate.
"""
import json
import re
import sys
from pathlib import Path

import numpy as np


def load(path: Path) -> dict:
    d = json.loads((path / "results.json").read_text())
    return {(p["ref"], p["query"]): p for p in d["pairs"]}


def cpu(root: Path, run: Path):
    log = root / "time.log"
    if not log.exists():
        return None
    out = None
    for line in log.read_text().splitlines():
        m = re.match(rf"{re.escape(str(run.resolve()))} ([\d.]+) user ([\d.]+) sys", line)
        if m:
            out = float(m.group(1)) + float(m.group(2))
    return out


def main() -> None:
    root, prefix = Path(sys.argv[1]), sys.argv[2]
    pnp = load(root / f"{prefix}-pnp")
    solved = [k for k, p in pnp.items() if p["status"] == "ok"]
    r0 = np.median([pnp[k]["r_err_deg"] for k in solved])
    t0 = np.median([pnp[k]["t_err_m"] for k in solved]) * 100
    print(f"{prefix}: PnP solved {len(solved)} of {len(pnp)} pairs; medians over those\n")
    print("| method | photo_weight | pairs | median R (°) | median t (cm) | change vs PnP R / t | worse R / t than PnP "
          "| median inflation at the start | median weight vs `mean` | second pass used | CPU s (run) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    c = cpu(root, root / f"{prefix}-pnp")
    print(f"| pnp | – | {len(solved)} | {r0:.4f} | {t0:.3f} | – | – | – | – | – | {c:.0f} |" if c else
          f"| pnp | – | {len(solved)} | {r0:.4f} | {t0:.3f} | – | – | – | – | – | – |")
    methods = sys.argv[3:] or sorted({p.name[len(prefix) + 1:].rsplit("-", 1)[0] for p in root.glob(f"{prefix}-*-*")
                                      if (p / "results.json").exists()})
    for m in methods:
        for run in sorted(root.glob(f"{prefix}-{m}-*")):
            if not (run / "results.json").exists() or run.name.endswith(".log"):
                continue
            config = run.name[len(f"{prefix}-{m}-"):]
            res = load(run)
            keys = [k for k in solved if k in res]
            if not keys:
                continue
            r = np.median([res[k]["r_err_deg"] for k in keys])
            t = np.median([res[k]["t_err_m"] for k in keys]) * 100
            worse_r = sum(res[k]["r_err_deg"] > pnp[k]["r_err_deg"] for k in keys)
            worse_t = sum(res[k]["t_err_m"] > pnp[k]["t_err_m"] for k in keys)
            cals = [res[k].get("extras", {}).get("refine", {}).get("photo_calibration") for k in keys]
            cals = [x for x in cals if x]
            if cals:
                infl = f"{np.median([x[0]['inflation'] for x in cals]):.2f}"
                wvm = f"{np.median([x[0]['weight_vs_mean'] for x in cals]):.2f}"
                used = f"{sum(len(x) > 1 and x[-1]['used'] for x in cals)} of {len(cals)}"
            else:
                infl = wvm = used = "–"
            c = cpu(root, run)
            n = f"{len(keys)}" if len(keys) == len(solved) else f"{len(keys)} (of {len(solved)})"
            print(f"| {m} | {config} | {n} | {r:.4f} | {t:.3f} | {100 * (r / r0 - 1):+.1f}% / {100 * (t / t0 - 1):+.1f}% "
                  f"| {worse_r} / {worse_t} | {infl} | {wvm} | {used} | {'–' if c is None else f'{c:.0f}'} |")


if __name__ == "__main__":
    main()
