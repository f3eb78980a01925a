"""docs/results.md §3.21: two `nerfels eval` runs of the nerfels method on the same pairs
(the inversion presets `depth` and `depth-fast`), per-pair differences and the median
stage seconds (wall, under the run's load).

    python scripts/fast_inversion_report.py RUN_BASE RUN_FAST
"""
import json
import sys
from pathlib import Path

import numpy as np


def load(run):
    d = json.loads((Path(run) / "results.json").read_text())
    return {(p["ref"], p["query"]): p for p in d["pairs"] if p["status"] == "ok"}


a, b = (load(r) for r in sys.argv[1:3])
common = sorted(set(a) & set(b))
names = [Path(r).name for r in sys.argv[1:3]]
print(f"pairs solved by both: {len(common)}")
for key, unit, scale in (("r_err_deg", "deg", 1.0), ("t_err_m", "cm", 100.0)):
    x = np.array([a[k][key] for k in common]) * scale
    y = np.array([b[k][key] for k in common]) * scale
    d = y - x
    print(f"{key}: median {names[0]} {np.median(x):.4f} {unit}, {names[1]} {np.median(y):.4f} {unit}; per pair "
          f"{names[1]} - {names[0]}: median {np.median(d):+.4f}, mean {d.mean():+.4f}, worse on {(d > 0).sum()} "
          f"better on {(d < 0).sum()} of {len(d)}; max |d| {np.abs(d).max():.4f}")
for name, run in zip(names, (a, b)):
    st = {s: np.median([run[k]["seconds"].get(s, 0.0) for k in common]) for s in ("invert", "bake", "refine", "total")}
    print(f"{name}: median stage seconds (wall) " + ", ".join(f"{s} {v:.2f}" for s, v in st.items()))
