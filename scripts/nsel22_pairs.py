"""Per pair: how many Nerfels each run really got, and its drift, beside PnP's error (docs/results.md §3.57).

For a PnP run and any number of refining runs (each a directory holding ``results.json``), over the
pairs PnP solved and every run solved:
1. one line per run: the ``n_select`` (and ``grid``) it asked for and the ``extras.n_selected`` that
   the pairs really got (min / median / max, and how many pairs got fewer than asked), and how well
   the inversions fit: the median of each pair's median inversion photometric error over its first
   6 Nerfels and over the rest;
2. one row per pair: PnP's error, its inliers, each run's error R (deg) / t (cm) and ``n_selected``;
   a pair whose error rises from the first run to the second is marked ``*`` (R) / ``+`` (t);
3. the pairs split by whether the second run is nearer the truth than the first (in R): how many, and
   their median PnP error, inliers and ``n_selected`` in the second run; and Spearman's rho (with its
   p) of the change log(second / first) of the R and t errors against the second run's ``n_selected``,
   PnP's inliers, PnP's R error and the first run's own R error.

    python scripts/nsel22_pairs.py PNP RUN [RUN ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr


def load(run: str) -> tuple[dict, dict]:
    """The run's config and its pairs keyed by (ref, query)."""
    d = json.loads((Path(run) / "results.json").read_text())
    return d.get("config", {}), {(p["ref"], p["query"]): p for p in d["pairs"]}


def asked(config: dict) -> tuple[int, str]:
    """The ``n_select`` and ``grid`` a run asked for, from its recorded options (defaults 6, 8x6)."""
    opts = config.get("options") or {}
    return int(opts.get("n_select", 6)), str(opts.get("grid", "8x6"))


def common_keys(pnp: dict, runs: list[dict]) -> list[tuple[str, str]]:
    """The pairs PnP solved and every run solved, in PnP's order."""
    return [k for k, p in pnp.items() if p["status"] == "ok"
            and all(k in r and r[k]["status"] == "ok" for r in runs)]


def selected_counts(pairs: dict, keys: list, want: int) -> dict:
    """min / median / max of ``extras.n_selected`` over ``keys`` and how many pairs got fewer than ``want``."""
    n = np.array([int(pairs[k]["extras"].get("n_selected", 0)) for k in keys])
    return {"min": int(n.min()), "median": float(np.median(n)), "max": int(n.max()), "fewer": int(np.sum(n < want))}


def inversion_fit(pairs: dict, keys: list, first: int = 6) -> tuple[float, float]:
    """The median over pairs of each pair's median ``photometric_error`` of its inversions
    (``extras.inversion``, in selection order): over its first ``first`` Nerfels, and over the rest
    (NaN where no pair has more than ``first``)."""
    head, rest = [], []
    for k in keys:
        e = [float(x["photometric_error"]) for x in pairs[k]["extras"].get("inversion", [])]
        if e[:first]:
            head.append(np.median(e[:first]))
        if e[first:]:
            rest.append(np.median(e[first:]))
    return (float(np.median(head)) if head else float("nan"), float(np.median(rest)) if rest else float("nan"))


def split(pnp: dict, first: dict, second: dict, keys: list) -> dict:
    """The pairs where ``second`` ends nearer the truth in R than ``first`` ("nearer"), the others
    ("not": farther or tied), each with the median PnP error R / t, inliers and second's n_selected."""
    out = {}
    for name, pick in (("nearer", lambda k: second[k]["r_err_deg"] < first[k]["r_err_deg"]),
                       ("not", lambda k: not second[k]["r_err_deg"] < first[k]["r_err_deg"])):
        ks = [k for k in keys if pick(k)]
        med = (lambda xs: float(np.median(xs)) if len(xs) else float("nan"))
        out[name] = {"pairs": ks, "pnp_r_deg": med([pnp[k]["r_err_deg"] for k in ks]),
                     "pnp_t_cm": med([100 * pnp[k]["t_err_m"] for k in ks]),
                     "inliers": med([pnp[k]["n_inliers"] for k in ks]),
                     "n_selected": med([second[k]["extras"].get("n_selected", 0) for k in ks])}
    return out


def change_rho(pnp: dict, first: dict, second: dict, keys: list) -> dict:
    """Spearman's (rho, p) of log(second / first) of the R and of the t error, pair by pair, against
    second's ``n_selected``, PnP's inliers, PnP's R error and first's own R error (a change that is
    noise falls where first erred most): {"R": {"n_selected": (rho, p), ...}, "t": ...}."""
    eps = 1e-9  # a pair that ends at the truth exactly would give log(0)
    against = {"n_selected": [second[k]["extras"].get("n_selected", 0) for k in keys],
               "inliers": [pnp[k]["n_inliers"] for k in keys],
               "pnp_r_deg": [pnp[k]["r_err_deg"] for k in keys],
               "first_r_deg": [first[k]["r_err_deg"] for k in keys]}
    out = {}
    for axis, f in (("R", "r_err_deg"), ("t", "t_err_m")):
        d = [np.log((second[k][f] + eps) / (first[k][f] + eps)) for k in keys]
        out[axis] = {name: tuple(float(x) for x in spearmanr(d, v)) for name, v in against.items()}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pnp")
    ap.add_argument("runs", nargs="+")
    a = ap.parse_args()
    _, pnp = load(a.pnp)
    runs = [(Path(r).name, *load(r)) for r in a.runs]
    keys = common_keys(pnp, [p for _, _, p in runs])
    print("| run | asked (grid) | pairs | n_selected min / median / max | pairs with fewer than asked "
          "| inversions' photometric error: first 6 / the rest |")
    print("|---|---|---|---|---|---|")
    for name, cfg, pairs in runs:
        want, grid = asked(cfg)
        c = selected_counts(pairs, keys, want)
        f6, fr = inversion_fit(pairs, keys)
        print(f"| {name} | {want} ({grid}) | {len(keys)} | {c['min']} / {c['median']:g} / {c['max']} | {c['fewer']} "
              f"| {f6:.4f} / {fr:.4f} |")
    print()
    print("| pair | PnP R / t | inliers | " + " | ".join(f"{name} R / t (n)" for name, _, _ in runs) + " |")
    print("|" + "---|" * (3 + len(runs)))
    for k in keys:
        p = pnp[k]
        cells = [f"{r[k]['r_err_deg']:.3f} / {100 * r[k]['t_err_m']:.2f} ({r[k]['extras'].get('n_selected', '?')})"
                 for _, _, r in runs]
        mark = ""
        if len(runs) >= 2:
            a0, a1 = runs[0][2][k], runs[1][2][k]
            mark = ("*" if a1["r_err_deg"] > a0["r_err_deg"] else "") + ("+" if a1["t_err_m"] > a0["t_err_m"] else "")
        print(f"| {k[0]}-{k[1]}{mark} | {p['r_err_deg']:.3f} / {100 * p['t_err_m']:.2f} | {p['n_inliers']} | "
              + " | ".join(cells) + " |")
    if len(runs) >= 2:
        print(f"\n{runs[1][0]} against {runs[0][0]} (R):")
        for name, s in split(pnp, runs[0][2], runs[1][2], keys).items():
            print(f"- {name}: {len(s['pairs'])} pairs; median PnP error {s['pnp_r_deg']:.3f} deg / {s['pnp_t_cm']:.2f} cm, "
                  f"inliers {s['inliers']:g}, n_selected {s['n_selected']:g}: "
                  + ", ".join(f"{r}-{q}" for r, q in s["pairs"]))
        for axis, rows in change_rho(pnp, runs[0][2], runs[1][2], keys).items():
            print(f"- Spearman rho of log({runs[1][0]} / {runs[0][0]}) in {axis} against "
                  + ", ".join(f"{name} {r:+.2f} (p {p:.2g})" for name, (r, p) in rows.items()))


if __name__ == "__main__":
    main()
