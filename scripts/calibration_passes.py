"""docs/results.md §3.28: the calibration at the start against at the first solve's end.

    python scripts/calibration_passes.py RUN [RUN ...]

Per run (a ``photo_weight`` eval's folder), medians over its pairs of the start's and the
second estimate's colour scale, inflation and photometric weight ``1 / (sigma^2 k)``, the
median and the largest ratio of the two weights, and how many pairs went on solving.
"""
import json
import sys
from pathlib import Path

import numpy as np

print("| run | pairs | sigma_photo start / end | inflation start / end | weight end / start: median (min – max) | second pass used |")
print("|---|---|---|---|---|---|")
for run in sys.argv[1:]:
    d = json.loads((Path(run) / "results.json").read_text())
    rows = [p["extras"]["refine"]["photo_calibration"] for p in d["pairs"]
            if p["status"] == "ok" and "photo_calibration" in p.get("extras", {}).get("refine", {})]
    rows = [r for r in rows if len(r) > 1]
    s0, s1 = np.array([r[0]["sigma_photo"] for r in rows]), np.array([r[1]["sigma_photo"] for r in rows])
    k0, k1 = np.array([r[0]["inflation"] for r in rows]), np.array([r[1]["inflation"] for r in rows])
    w = (s0**2 * k0) / (s1**2 * k1)
    used = sum(r[1]["used"] for r in rows)
    print(f"| {Path(run).name} | {len(rows)} | {np.median(s0):.4f} / {np.median(s1):.4f} | {np.median(k0):.2f} / "
          f"{np.median(k1):.2f} | {np.median(w):.2f} ({w.min():.2f} – {w.max():.2f}) | {used} of {len(rows)} |")
