"""How many views each Nerfel of a multi-view run was fitted to (docs/results.md §3.83).

    python scripts/mview20_views.py RUN [RUN...]

Reads `extras.inversion_views` (per kept Nerfel, the frames it was fitted to, the reference
first) of each pair of each run's results.json and prints the count of Nerfels fitted to 1, 2,
... views, the mean, the pairs whose Nerfels all had the reference alone, and that no Nerfel
used the query frame (a check of the run, not only of the code).
"""

from __future__ import annotations

import json
import sys

import numpy as np


def main() -> None:
    for run in sys.argv[1:]:
        pairs = json.load(open(run))["pairs"]
        counts, alone, query_used = [], 0, 0
        for p in pairs:
            views = p.get("extras", {}).get("inversion_views") or []
            counts += [len(v) for v in views]
            alone += bool(views) and all(len(v) == 1 for v in views)
            query_used += sum(p["query"] in v for v in views)
        c = np.bincount(counts) if counts else np.zeros(1, int)
        hist = ", ".join(f"{k}: {int(n)}" for k, n in enumerate(c) if k and n)
        print(f"{run}: {len(counts)} Nerfels over {len(pairs)} pairs; by views {hist}; mean {np.mean(counts):.2f}; "
              f"pairs with the reference alone for every Nerfel: {alone}; Nerfels fitted to the query: {query_used}")


if __name__ == "__main__":
    main()
