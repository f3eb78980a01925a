"""Per run: the pairs nearer the truth than PnP, split by PnP's own error (docs/results.md §3.59).

§3.48 / §3.53's cause of the Nerfels' loss in the weak regime: they pull each pose towards their own
photometric minimum, ~0.806 deg / 3.98 cm from the truth (§3.33 part 3). So a start farther than
that gains and a nearer one loses. This prints, for each run against PnP, the pairs nearer than PnP
on each side of that cut (the exact two-sided sign test of ``nerfels.eval.paired.sign_test``, ties
dropped) and the median per-pair change, and how many Nerfels (or patches) each pair really got
(``extras.n_selected``: the weak regime keeps at most 64 keypoints, so a request may be capped).

    python scripts/nselweak_split.py PNP_RUN RUN [RUN ...] [--cut-r 0.806] [--cut-t 0.0398] [--pairs CSV]
                                     [--cut-run RUN]

``--cut-run RUN`` cuts each pair at that run's own error on it instead of one number (§3.72: the
photometric term's drift from the truth, so "PnP errs more" is a start farther from the truth than
the pair's own photometric minimum).

``--pairs CSV`` (a pairs file: ``ref,query,...`` with a header) restricts every run to its pairs, so
runs over all the pairs are read on a subset that another run holds.

Each line also gives, for a run whose refinement recorded ``chi2``'s calibration at the start
(``extras.refine.photo_calibration[0]``), the medians over its pairs of the photometric samples, the
inflation ``k`` and ``chi2_terms`` (the photometric shift at the start against the keypoints' within
their covariances, chi-square on 6 degrees of freedom: how far the two terms disagree, §3.53 part 2).

A run is a directory holding ``results.json``; pairs are joined on ``(ref, query)`` over PnP's
solved pairs that the run holds (a run on a subset of the pairs is split over that subset); a pair
the run failed counts as farther.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from nerfels.eval.paired import sign_test

KEYS = (("r_err_deg", "deg", 1.0), ("t_err_m", "cm", 100.0))


def load(run: str) -> dict[tuple[str, str], dict]:
    """``(ref, query) -> pair record`` of a run's ``results.json``."""
    res = json.loads((Path(run) / "results.json").read_text())
    return {(p["ref"], p["query"]): p for p in res["pairs"]}


def split(pnp: dict, run: dict, key: str, cut: float | dict, scale: float = 1.0) -> dict[str, dict]:
    """For PnP's solved pairs that ``run`` holds with error above / at most ``cut`` (in ``key``'s own unit): the run's
    nearer count, the pair count, the sign p and the median change (times ``scale``; failed pairs,
    which count as farther, left out of the median).

    ``cut`` is one number for every pair, or a run (``load``'s ``(ref, query) -> record``) whose own error
    on each pair is that pair's cut (``--cut-run``: e.g. the drift from the truth of the photometric
    term alone, the pair's own minimum); a pair that run failed or lacks is on neither side."""
    def cut_of(k):
        if not isinstance(cut, dict):
            return cut
        c = cut.get(k)
        return c[key] if c is not None and c["status"] == "ok" else None
    out = {}
    for side, sel in (("above", lambda e, c: e > c), ("below", lambda e, c: e <= c)):
        ks = [k for k, p in pnp.items() if k in run and p["status"] == "ok" and cut_of(k) is not None
              and sel(p[key], cut_of(k))]
        changes = [run[k][key] - pnp[k][key] if run[k]["status"] == "ok" else float("inf") for k in ks]
        st = sign_test(changes)
        finite = [c * scale for c in changes if np.isfinite(c)]
        out[side] = {"nearer": st.nearer, "n": len(ks), "p": st.p,
                     "median_change": float(np.median(finite)) if finite else float("nan")}
    return out


def n_selected(run: dict) -> tuple[int, float, int]:
    """``(min, median, max)`` of ``extras.n_selected`` over the run's solved pairs (``-1`` if none holds it)."""
    v = [int(p["extras"]["n_selected"]) for p in run.values() if p["status"] == "ok" and "n_selected" in (p.get("extras") or {})]
    return (min(v), float(np.median(v)), max(v)) if v else (-1, float("nan"), -1)


def medians(pnp: dict, run: dict) -> tuple[int, float, float, float, float]:
    """Over PnP's solved pairs that ``run`` holds: ``(n, PnP R deg, PnP t cm, run R deg, run t cm)``
    medians, a failed pair of the run counting as infinite error (as ``nerfels eval``'s tables)."""
    ks = [k for k, p in pnp.items() if k in run and p["status"] == "ok"]
    def med(src, key, scale):
        return float(np.median([src[k][key] * scale if src[k]["status"] == "ok" else np.inf for k in ks]))
    return len(ks), med(pnp, "r_err_deg", 1), med(pnp, "t_err_m", 100), med(run, "r_err_deg", 1), med(run, "t_err_m", 100)


def pairs_of(path: str) -> set[tuple[str, str]]:
    """The ``(ref, query)`` keys of a pairs file (``nerfels pairs``' CSV, header first)."""
    with open(path, newline="") as f:
        return {(r["ref"], r["query"]) for r in csv.DictReader(f)}


CALIB = ("n_samples", "inflation", "chi2_terms")


def calibration(run: dict) -> dict[str, float]:
    """Medians over the run's solved pairs of ``CALIB`` from the start's ``chi2`` calibration (empty
    when no pair recorded one)."""
    rows = []
    for p in run.values():
        cal = ((p.get("extras") or {}).get("refine") or {}).get("photo_calibration") or []
        if p["status"] == "ok" and cal and cal[0].get("at") == "start":
            rows.append(cal[0])
    return {k: float(np.median([r[k] for r in rows if k in r])) for k in CALIB if any(k in r for r in rows)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pnp")
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--cut-r", type=float, default=0.806, help="deg (§3.33 part 3)")
    ap.add_argument("--cut-t", type=float, default=0.0398, help="m (§3.33 part 3)")
    ap.add_argument("--pairs", help="only the pairs of this pairs file (ref,query header)")
    ap.add_argument("--cut-run", help="a run whose own error on each pair is that pair's cut (replaces "
                    "--cut-r / --cut-t; its failed or missing pairs are on neither side)")
    a = ap.parse_args(argv)
    pnp = {k: p for k, p in load(a.pnp).items() if p["status"] == "ok"}
    if a.pairs:
        keep = pairs_of(a.pairs)
        pnp = {k: p for k, p in pnp.items() if k in keep}
    cuts = {"r_err_deg": a.cut_r, "t_err_m": a.cut_t}
    if a.cut_run:
        per_pair = load(a.cut_run)
        cuts = {"r_err_deg": per_pair, "t_err_m": per_pair}
    for r in a.runs:
        run = load(r)
        if a.pairs:  # the patches and the calibration too, not only the split, over the file's pairs
            run = {k: p for k, p in run.items() if k in keep}
        lo, med, hi = n_selected(run)
        n, pr, pt, rr, rt = medians(pnp, run)
        cells = [Path(r).name, f"n_selected {lo}/{med:g}/{hi} (min/median/max)",
                 f"{n} pairs: PnP {pr:.3f} deg / {pt:.2f} cm, run {rr:.3f} / {rt:.2f} ({rr / pr - 1:+.1%} / {rt / pt - 1:+.1%})"]
        cal = calibration(run)
        if cal:
            cells.append("at the start (medians): " + ", ".join(f"{k} {v:.4g}" for k, v in cal.items()))
        for key, unit, scale in KEYS:
            s = split(pnp, run, key, cuts[key], scale)
            for side in ("above", "below"):
                c = s[side]
                cells.append(f"{unit} PnP {side}: nearer {c['nearer']} of {c['n']} (sign p {c['p']:.2g}), "
                             f"median change {c['median_change']:+.3f}")
        print(" | ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
