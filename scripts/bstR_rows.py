"""One table row per eval run for docs/results.md §3.65 (the bst* grid on the room): its median drift
R / t, its ratio to PnP's median with the 90% interval and the pairs nearer the truth than PnP (from a
``nerfels compare ... --baseline PNP`` folder), the pairs nearer than its ``b0`` twin with the exact
sign p (from a ``nerfels compare ... --baseline B0`` folder), how many pairs ran all 50 LM iterations
(``extras.refine.converged`` empty: no stopping rule fired, the cap; a solve that stops there
proves nothing) and
the CPU s of the whole run (``RUN.time``, user + system, as ``scripts/runs.sh``'s ``cpu``).

    python scripts/bstR_rows.py --pnp runs/bstR/cmp-nrf-g1 [--pnp ...] --b0 runs/bstR/cmp-nrf24-gt-b0 \\
        [--b0 ...] runs/bstR/R-nrf24-bp-gt [RUN ...]

A run is found in a compare folder by the ``[NAME]`` its label ends with (the run folder's name).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path


def _by_name(cmp_dirs: list[str]) -> dict[str, dict]:
    """Run folder name -> that run's ``paired`` entry, over the compare folders given (first wins)."""
    out: dict[str, dict] = {}
    for d in cmp_dirs:
        paired = json.loads((Path(d) / "compare.json").read_text())["paired"]
        for entry in paired["runs"]:
            m = re.search(r"\[([^\]]+)\]$", entry["label"])
            if m:
                out.setdefault(m.group(1), entry)
    return out


def cpu_seconds(time_file: Path) -> float | None:
    """User + system seconds of a ``/usr/bin/time -v`` file (None when absent)."""
    if not time_file.exists():
        return None
    total = 0.0
    for line in time_file.read_text().splitlines():
        key, _, val = line.strip().partition(": ")
        if key in ("User time (seconds)", "System time (seconds)"):
            total += float(val)
    return total


def at_cap(results: dict) -> tuple[int, int]:
    """``(pairs that ran every iteration, pairs solved)`` of a results.json."""
    ok = [p for p in results["pairs"] if p["status"] == "ok"]
    refine = [((p.get("extras") or {}).get("refine") or {}) for p in ok]
    cap = sum(1 for r in refine if "converged" in r and not r["converged"])  # as scripts/refine_stops.py
    return cap, len(ok)


def _ratio(x: dict) -> str:
    lo, hi = x["ratio_ci"]
    return f"{x['ratio']:.2f} ({lo:.2f}–{hi:.2f})"


def _nearer(x: dict, with_p: bool) -> str:
    n = x["nearer"] + x["farther"]
    return f"{x['nearer']} of {n}" + (f" ({x['sign_p']:.2g})" if with_p else "")


def row(run: str, pnp: dict[str, dict], b0: dict[str, dict]) -> str:
    """The markdown row of one run folder."""
    name = Path(run).name
    res = json.loads((Path(run) / "results.json").read_text())
    cap, n_ok = at_cap(res)
    p = pnp.get(name)
    if p is not None:
        drift = f"{p['r']['median_other']:.3f} / {100 * p['t']['median_other']:.2f}"
        ratio = f"{_ratio(p['r'])} / {_ratio(p['t'])}"
        near_pnp = f"{_nearer(p['r'], False)} / {_nearer(p['t'], False)}"
    else:
        s = res["summary"]
        drift = f"{s['median_r_err_deg']:.3f} / {100 * s['median_t_err_m']:.2f}"
        ratio = near_pnp = "–"
    b = b0.get(name)
    near_b0 = f"{_nearer(b['r'], True)} / {_nearer(b['t'], True)}" if b is not None else "–"
    cpu = cpu_seconds(Path(f"{run}.time"))
    cpu_s = "–" if cpu is None else f"{cpu:.0f}"
    return f"| `{name}` | {drift} | {ratio} | {near_pnp} | {near_b0} | {cap} of {n_ok} | {cpu_s} |"


HEADER = ("| run | drift R / t (deg / cm) | ratio to PnP R / t (90% interval) | nearer than PnP R / t "
          "| nearer than `b0` R / t (sign p) | at the 50-iteration cap | CPU s |\n|---|---|---|---|---|---|---|")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--pnp", action="append", default=[], help="a compare folder with PnP as --baseline")
    ap.add_argument("--b0", action="append", default=[], help="a compare folder with a b0 run as --baseline")
    a = ap.parse_args(argv)
    pnp, b0 = _by_name(a.pnp), _by_name(a.b0)
    print(HEADER)
    for r in a.runs:
        print(row(r, pnp, b0))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
