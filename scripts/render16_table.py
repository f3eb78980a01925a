"""One row per run from ``nerfels compare`` outputs (docs/results.md §3.71's tables).

Each ``--against NAME=CMPDIR`` is a ``nerfels compare RUN... --baseline B --out CMPDIR``
folder; a run is found in each by its folder name (the ``[name]`` of the compare label).
Per run and axis (R deg, t cm): the run's median over the baseline's pairs, then for each
comparison the ratio of medians with its 90% interval and the pairs nearer than the
baseline (exact sign p); ``--cpu`` adds the CPU seconds of ``RUN.time`` (``scripts/runs.sh``).

    python scripts/render16_table.py --run runs/r16/gdepth-areference --run ... \\
      --against PnP=runs/r16/cmp-pnp --against N=runs/r16/cmp-n --cpu
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bstK_table import _cpu as cpu_seconds  # noqa: E402  (user + system seconds of RUN.time)


def find_row(compare: dict, name: str, plain: str | None = None) -> dict | None:
    """The ``paired`` entry of ``compare`` (a compare.json) whose label ends ``[name]``, else
    the one labelled ``plain`` (``"method / features"``: compare adds no ``[name]`` to a run
    that is the only one of its method)."""
    rows = compare["paired"]["runs"]
    for r in rows:
        m = re.search(r"\[([^\]]+)\]$", r["label"])
        if m and m.group(1) == name:
            return r
    return next((r for r in rows if plain is not None and r["label"] == plain), None)


def plain_label(run: Path) -> str | None:
    """``"method / features"`` of a run's results.json (None when it cannot be read)."""
    try:
        d = json.loads((run / "results.json").read_text())
        return f"{d['method']} / {d['features']}"
    except (OSError, ValueError, KeyError):
        return None


def cell(axis: dict, scale: float) -> str:
    """``ratio (lo - hi); nearer of n (sign p)`` of one axis of a paired entry."""
    lo, hi = axis["ratio_ci"]
    n = axis["nearer"] + axis["farther"] + axis["ties"]
    return f"{axis['ratio']:.2f} ({lo:.2f}–{hi:.2f}); {axis['nearer']} of {n} ({axis['sign_p']:.2g})"


def table(runs: list[str], against: list[tuple[str, str]], cpu: bool) -> str:
    docs = [(name, json.loads((Path(d) / "compare.json").read_text())) for name, d in against]
    head = ["run", "R (deg) / t (cm)"] + [f"against {n}: ratio R (90%); nearer | t" for n, _ in docs]
    if cpu:
        head.append("CPU s")
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for run in runs:
        name = Path(run).name
        rows = [(n, find_row(c, name, plain_label(Path(run)))) for n, c in docs]
        first = next((r for _, r in rows if r is not None), None)
        med = "–" if first is None else f"{first['r']['median_other']:.3f} / {100 * first['t']['median_other']:.2f}"
        cells = [name, med]
        for _, r in rows:
            cells.append("–" if r is None else f"{cell(r['r'], 1)} \\| {cell(r['t'], 100)}")
        if cpu:
            c = cpu_seconds(Path(run))
            cells.append("–" if c is None else f"{c:.0f}")
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", action="append", required=True)
    p.add_argument("--against", action="append", default=[], help="NAME=CMPDIR")
    p.add_argument("--cpu", action="store_true")
    a = p.parse_args(argv)
    print(table(a.run, [tuple(s.split("=", 1)) for s in a.against], a.cpu))
    return 0


if __name__ == "__main__":
    sys.exit(main())
