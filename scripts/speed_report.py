"""docs/results.md §3.19 item 3: two `nerfels eval` runs of the nerfels method on the same
pairs (e.g. runs/speed/holo40-lm-noise and runs/speed/holo40-adam-paper), medians over
the pairs both solved, against PnP (each record's start pose).

    python scripts/speed_report.py RUN_A RUN_B [...]
"""
import json
import sys
from pathlib import Path

import numpy as np


def load(run):
    d = json.loads((Path(run) / "results.json").read_text())
    return {(p["ref"], p["query"]): p for p in d["pairs"] if p["status"] == "ok"}, len(d["pairs"])


runs = {Path(r).name: load(r) for r in sys.argv[1:]}
common = sorted(set.intersection(*[set(v[0]) for v in runs.values()]))
print(f"pairs evaluated: {', '.join(f'{n} {v[1]}' for n, v in runs.items())}; solved by all: {len(common)}")
print("| run | median R (°) | median t (cm) | change of the medians vs PnP | worse R / t than PnP | "
      "median per-pair change of R (°) / t (cm) | median iterations | median refine s (wall, loaded) |")
print("|---|---|---|---|---|---|---|---|")
first = True
for name, (ok, _) in runs.items():
    r = np.array([ok[k]["r_err_deg"] for k in common]); t = np.array([ok[k]["t_err_m"] * 100 for k in common])
    r0 = np.array([ok[k]["r_err_init_deg"] for k in common]); t0 = np.array([ok[k]["t_err_init_m"] * 100 for k in common])
    if first:
        print(f"| pnp | {np.median(r0):.4f} | {np.median(t0):.3f} | – | – | – | – | – |")
        first = False
    it = [ok[k]["extras"]["iterations"] for k in common]
    ref = [ok[k]["seconds"].get("refine", 0.0) for k in common]
    print(f"| {name} | {np.median(r):.4f} | {np.median(t):.3f} | {100 * (np.median(r) / np.median(r0) - 1):+.1f}% / "
          f"{100 * (np.median(t) / np.median(t0) - 1):+.1f}% | {int((r > r0).sum())} / {int((t > t0).sum())} of "
          f"{len(common)} | {np.median(r - r0):+.4f} / {np.median(t - t0):+.3f} | {np.median(it):.0f} | {np.median(ref):.1f} |")
