"""Several `nerfels compare --baseline` results as one family of tests (docs/results.md §3.43).

    python scripts/paired_family.py NAME=DIR/compare.json [NAME=...] [--raised]

One Markdown row per run and quantity of every file: the change of the baseline's median,
the ratio with its interval, nearer of n with the sign test's p, the Wilcoxon p, and both
p's Holm-adjusted over every row of every file given (``nerfels.eval.paired.holm``).  With
``--raised`` only the rows whose median rose are printed (the adjustment still counts all).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    from nerfels.eval.paired import holm

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="+", metavar="NAME=compare.json")
    ap.add_argument("--raised", action="store_true", help="print only the rows whose median rose")
    a = ap.parse_args(argv)
    rows = []
    for spec in a.files:
        name, _, path = spec.rpartition("=")
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
        if "paired" not in doc:
            print(f"{path}: no 'paired' section (run nerfels compare with --baseline)", file=sys.stderr)
            return 1
        for run in doc["paired"]["runs"]:
            for q, unit in (("r", "R"), ("t", "t")):
                rows.append((name or path, run["label"].split(" / ")[0], unit, run[q]))
    sign = holm([r[3]["sign_p"] for r in rows])
    wil = holm([r[3]["wilcoxon_p"] for r in rows])
    print(f"{len(rows)} tests; Holm over all of them\n")
    print("| sequence, method, error | change of the median | ratio (interval) | nearer of n (sign p) | Wilcoxon p | Holm: sign / Wilcoxon |")
    print("|---|---|---|---|---|---|")
    for (name, method, unit, s), hs, hw in zip(rows, sign, wil):
        change = s["median_change"] / s["median_baseline"]
        if a.raised and not change > 0:
            continue
        lo, hi = s["ratio_ci"]
        n = s["nearer"] + s["farther"]
        print(f"| {name} `{method}` {unit} | {100 * change:+.1f}% | {s['ratio']:.2f} ({lo:.3f} – {hi:.2f}) | "
              f"{s['nearer']} of {n} ({s['sign_p']:.3f}) | {s['wilcoxon_p']:.3f} | {hs:.2f} / {hw:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
