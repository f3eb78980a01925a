"""One row a run for docs/results.md §3.64 (the bst* grid), from `nerfels compare` output.

For each run folder: the median drift R / t (from the truth for ``-gt`` runs, the error otherwise)
over the pairs PnP solved, the ratio to PnP's median with its interval and where the goal's line
falls (from the compare against PnP), the pairs nearer than PnP, the pairs nearer than the ``b0``
run of the same renderer / n / start with the exact sign p (from the compare against it), how the
LM stopped (pairs at the iteration cap of the pairs solved) and CPU s a pair (``RUN.time``).

    python scripts/bstK_table.py --line 0.75 --pnp CMP_PNP/compare.json [--b0 CMP_B0/compare.json ...] RUN ...
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path


def _by_folder(path: str) -> dict[str, dict]:
    """compare.json's paired rows keyed by the run's folder name (the label's ``[...]``)."""
    doc = json.loads(Path(path).read_text())
    dirs = {r["label"]: Path(r["dir"]).name for r in doc["runs"]}
    return {dirs.get(r["label"]) or re.search(r"\[([^\]]+)\]$", r["label"]).group(1): r
            for r in doc["paired"]["runs"]}


def _cpu(run: Path) -> float | None:
    """User + system CPU seconds of ``RUN.time`` (`/usr/bin/time -v`), None without one."""
    t = Path(f"{run.resolve()}.time")
    if not t.exists():
        return None
    s = 0.0
    for line in t.read_text().splitlines():
        if "User time" in line or "System time" in line:
            s += float(line.split(": ")[1])
    return s


def _verdict(ci: list[float], line: float) -> str:
    return "below" if ci[1] < line else "above" if ci[0] > line else "inside"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--pnp", required=True, help="compare.json of the runs against PnP")
    ap.add_argument("--b0", action="append", default=[], help="compare.json of runs against their b0 twin")
    ap.add_argument("--line", type=float, default=0.75)
    a = ap.parse_args()
    pnp = _by_folder(a.pnp)
    b0: dict[str, dict] = {}
    for p in a.b0:
        b0.update(_by_folder(p))
    print("| run | pairs | drift R / t | ratio to PnP R / t (90%) | ratio against the " f"{a.line:g} line R / t "
          "| nearer than PnP R / t | nearer than b0 R / t (sign p) | at the 50 cap | CPU s a pair |")
    print("|---|---|---|---|---|---|---|---|---|")
    for run in map(Path, a.runs):
        name = run.name
        p = pnp.get(name)
        if p is None:
            continue
        r, t = p["r"], p["t"]
        row = [name, str(p["n_pairs"]), f"{r['median_other']:.3f} / {100 * t['median_other']:.2f}",
               f"{r['ratio']:.2f} ({r['ratio_ci'][0]:.2f}–{r['ratio_ci'][1]:.2f}) / "
               f"{t['ratio']:.2f} ({t['ratio_ci'][0]:.2f}–{t['ratio_ci'][1]:.2f})",
               f"{_verdict(r['ratio_ci'], a.line)} / {_verdict(t['ratio_ci'], a.line)}",
               f"{r['nearer']} / {t['nearer']} of {p['n_pairs']}"]
        q = b0.get(name)
        if q is None:
            row.append("–")
        else:
            n = q["r"]["nearer"] + q["r"]["farther"]
            row.append(f"{q['r']['nearer']} of {n} ({q['r']['sign_p']:.2g}) / "
                       f"{q['t']['nearer']} of {q['t']['nearer'] + q['t']['farther']} ({q['t']['sign_p']:.2g})")
        pairs = [x for x in json.loads((run / "results.json").read_text())["pairs"] if x["status"] == "ok"]
        cap = sum(1 for x in pairs if not (x.get("extras") or {}).get("refine", {}).get("converged"))
        row.append(f"{cap} of {len(pairs)}")
        cpu = _cpu(run)
        row.append("–" if cpu is None else f"{cpu / len(json.loads((run / 'results.json').read_text())['pairs']):.1f}")
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
