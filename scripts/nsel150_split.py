"""Per pair: where does a run move the pose, split by PnP's own error (docs/results.md §3.58).

§3.53 found that the Nerfels' photometric term helps only where PnP errs by more than the term's own
minimum's distance from the truth.  This script splits the pairs a PnP run solved by whether PnP's
error exceeds a cut, and for each row (a run against a baseline run on the same pairs) prints, for
the rotation and the translation error separately and on each side of the cut: the pairs nearer the
truth than the baseline, the exact two-sided sign test (``nerfels.eval.paired.sign_test``; ties left
out), and the median per-pair change (run - baseline; negative: nearer).

    python scripts/nsel150_split.py PNP_DIR --row def24=RUN_DIR [--row d24-d6=RUN_DIR@BASE_DIR ...] \
        (--cut R_DEG,T_CM | --cut-run DRIFT_DIR | --by-selected 0,12,20)

``--cut R_DEG,T_CM`` is one distance for every pair; ``--cut-run DIR`` takes each pair's own cut from
that run's errors (a photometric-only run from the truth: its drift is where that pair's term has its
own minimum); pairs that run failed are left out and counted.  A row's baseline is PnP unless ``@BASE``
names another run.  ``--by-selected EDGES`` instead bins each row's pairs (both runs solved) by how
many Nerfels the row's run selected (``extras.n_selected``; fewer than ``n_select`` where fewer grid cells
hold a usable keypoint).  A pair the row's run (or baseline) failed counts as farther (nearer) and is left
out of the median change.  Medians and counts are over PnP's solved pairs only.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from nerfels.eval.paired import sign_test

AXES = (("R", "r_err_deg", 1.0, "deg"), ("t", "t_err_m", 100.0, "cm"))


def load(run: str) -> dict[tuple[str, str], float | dict]:
    """``(ref, query) -> record`` of a run folder's (or file's) results.json."""
    path = Path(run)
    if path.is_dir():
        path = path / "results.json"
    return {(p["ref"], p["query"]): p for p in json.loads(path.read_text())["pairs"]}


def error(rec: dict | None, field: str) -> float:
    """A record's error in its file's units, ``inf`` where it failed or is missing."""
    if rec is None or rec.get("status") != "ok" or rec.get(field) is None:
        return math.inf
    return float(rec[field])


def split_row(pnp: dict, run: dict, base: dict, cuts: dict[tuple[str, str], tuple[float, float]]) -> list[dict]:
    """For each axis and side of the cut: ``{"axis", "side", "n", "nearer", "farther", "ties", "p",
    "median_change"}`` (the change in display units: deg, cm; None when no pair on that side has a
    finite change).  ``cuts`` maps each pair to its (R deg, t m) cut; only pairs in ``cuts`` and solved
    by ``pnp`` count."""
    out = []
    keys = [k for k in pnp if pnp[k].get("status") == "ok" and k in cuts]
    for i, (axis, field, scale, _unit) in enumerate(AXES):
        for side in ("above", "below"):
            ks = [k for k in keys if (error(pnp[k], field) > cuts[k][i]) == (side == "above")]
            # a run's failure against a solved baseline: +inf (farther); the reverse: -inf (nearer);
            # both failed: a tie
            d = np.array([error(run.get(k), field) - error(base.get(k), field)
                          if math.isfinite(error(base.get(k), field)) or math.isfinite(error(run.get(k), field))
                          else 0.0 for k in ks], dtype=np.float64)
            st = sign_test(d) if len(ks) else None
            finite = d[np.isfinite(d)]
            out.append({"axis": axis, "side": side, "n": len(ks),
                        "nearer": st.nearer if st else 0, "farther": st.farther if st else 0,
                        "ties": st.ties if st else 0, "p": st.p if st else 1.0,
                        "median_change": float(np.median(finite)) * scale if finite.size else None})
    return out


def by_selected(run: dict, base: dict, edges: list[int]) -> list[dict]:
    """The pairs both runs solved, binned by how many Nerfels ``run`` selected (``extras.n_selected``;
    bin ``i`` holds ``edges[i] <= n < edges[i + 1]``, the last bin open above): per bin and axis the
    pairs, nearer than ``base`` (sign p) and the median of ``run``'s and ``base``'s errors
    (deg, cm)."""
    keys = [k for k in run if k in base and run[k].get("status") == "ok" and base[k].get("status") == "ok"]
    out = []
    bounds = list(edges) + [math.inf]
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        ks = [k for k in keys if lo <= int(run[k].get("extras", {}).get("n_selected", -1)) < hi]
        row = {"lo": lo, "hi": hi, "n": len(ks)}
        for axis, field, scale, _unit in AXES:
            d = [error(run[k], field) - error(base[k], field) for k in ks]
            st = sign_test(d)
            row[axis] = {"nearer": st.nearer, "farther": st.farther, "p": st.p,
                         "median_run": float(np.median([error(run[k], field) for k in ks])) * scale if ks else None,
                         "median_base": float(np.median([error(base[k], field) for k in ks])) * scale if ks else None}
        out.append(row)
    return out


def cuts_from(args, pnp: dict) -> tuple[dict, str, int]:
    """Each PnP-solved pair's (R deg, t m) cut, a description, and the solved pairs left out."""
    solved = [k for k, p in pnp.items() if p.get("status") == "ok"]
    if args.cut is not None:
        r_deg, t_cm = (float(v) for v in args.cut.split(","))
        return {k: (r_deg, t_cm / 100.0) for k in solved}, f"a fixed cut {r_deg:g} deg / {t_cm:g} cm", 0
    drift = load(args.cut_run)
    cuts = {k: (error(drift.get(k), "r_err_deg"), error(drift.get(k), "t_err_m")) for k in solved}
    dropped = sorted(k for k, c in cuts.items() if not all(math.isfinite(v) for v in c))
    for k in dropped:
        del cuts[k]
    return cuts, f"each pair's own error in {args.cut_run}", len(dropped)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pnp", help="the PnP run (its solved pairs are the pairs counted)")
    ap.add_argument("--row", action="append", required=True, metavar="NAME=RUN[@BASE]")
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--cut", metavar="R_DEG,T_CM")
    g.add_argument("--cut-run", metavar="DIR")
    g.add_argument("--by-selected", metavar="EDGES", help="e.g. 0,12,20: each row binned by its Nerfels selected")
    args = ap.parse_args(argv)
    if args.by_selected is not None:
        edges = [int(v) for v in args.by_selected.split(",")]
        print("| row | Nerfels selected | pairs | R: median base -> run, nearer (sign p) | t: median base -> run, nearer (sign p) |")
        print("|---|---|---|---|---|")
        for spec in args.row:
            name, _, rest = spec.partition("=")
            run_dir, _, base_dir = rest.partition("@")
            for b in by_selected(load(run_dir), load(base_dir or args.pnp), edges):
                rng = f"{b['lo']}-{b['hi'] - 1}" if math.isfinite(b["hi"]) else f">= {b['lo']}"
                cells = [f"{b[a]['median_base']:.3f} -> {b[a]['median_run']:.3f}, {b[a]['nearer']} of "
                         f"{b[a]['nearer'] + b[a]['farther']} ({b[a]['p']:.2g})" if b["n"] else "-" for a in ("R", "t")]
                print(f"| {name} | {rng} | {b['n']} | " + " | ".join(cells) + " |")
        return 0
    pnp = load(args.pnp)
    cuts, what, dropped = cuts_from(args, pnp)
    print(f"Split by whether PnP's error exceeds {what}: {len(cuts)} PnP-solved pairs"
          + (f" ({dropped} left out: no finite cut)" if dropped else "") + ".")
    print("Each cell: nearer than the baseline of the pairs on that side (sign p), median per-pair change.\n")
    print("| row | R: PnP above | R: PnP below | t: PnP above | t: PnP below |")
    print("|---|---|---|---|---|")
    for spec in args.row:
        name, _, rest = spec.partition("=")
        run_dir, _, base_dir = rest.partition("@")
        cells = split_row(pnp, load(run_dir), load(base_dir) if base_dir else pnp, cuts)
        txt = []
        for c, unit in zip(cells, ("deg", "deg", "cm", "cm")):
            ch = "-" if c["median_change"] is None else f"{c['median_change']:+.3f} {unit}"
            tie = f", {c['ties']} tied" if c["ties"] else ""
            txt.append(f"{c['nearer']} of {c['nearer'] + c['farther']}{tie} ({c['p']:.2g}), {ch}")
        print(f"| {name} | " + " | ".join(txt) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
