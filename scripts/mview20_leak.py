"""Leakage of the training Nerfels into a `nerfels-known` run (docs/results.md §3.83, step 1).

    python scripts/mview20_leak.py MINED.npz RUN [RUN...] [--pnp PNP_RUN] [--min-selected N]

For every pair of each run: how many of the Nerfels it selected (`extras.nerfel_index`) had a
crop in the query frame in the mined set (training or held out): those codes and canonical
frames were fitted, among others, to the query's own pixels at the query's file pose.  Prints
per run the median rotation / translation error over all pairs, over the pairs with no
selected Nerfel trained on the query ("clean") and over the others, with PnP's medians on the
same pairs when `--pnp` is given.
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def leaks(mined: str, run: str) -> list[dict]:
    """Per pair of ``run``: ref, query, errors, selected, and how many saw the query (train / held out)."""
    m = np.load(mined, allow_pickle=True)
    names = list(m["frame_names"])
    fi, ni, val = m["frame_index"], m["nerfel_index"], m["is_val"]
    out = []
    for p in json.load(open(run))["pairs"]:
        sel = [int(i) for i in p["extras"].get("nerfel_index", [])]
        q = names.index(p["query"]) if p["query"] in names else -1
        at_q = fi == q
        tr = sum(bool((at_q & (ni == i) & ~val).any()) for i in sel)
        va = sum(bool((at_q & (ni == i) & val).any()) and not bool((at_q & (ni == i) & ~val).any()) for i in sel)
        out.append(dict(ref=p["ref"], query=p["query"], ok=p["status"] == "ok", r=p.get("r_err_deg"),
                        t=p.get("t_err_m"), n=len(sel), train=tr, val=va, query_mined=q >= 0))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mined")
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--pnp", default=None, help="a PnP run's results.json, for its medians on the same pairs")
    ap.add_argument("--min-selected", type=int, default=12, help="also split the pairs by this many selected Nerfels")
    a = ap.parse_args()
    pnp = {}
    if a.pnp:
        pnp = {(p["ref"], p["query"]): p for p in json.load(open(a.pnp))["pairs"] if p["status"] == "ok"}
    for run in a.runs:
        rows = leaks(a.mined, run)
        print(f"## {run}")
        print("| ref | query | selected | trained on the query (train / held-out only) | R (deg) | t (cm) |")
        print("|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['ref']} | {r['query']} | {r['n']} | {r['train']} / {r['val']} | {r['r']:.3f} "
                  f"| {100 * r['t']:.2f} |")
        groups = {"all": rows,
                  "clean (no selected Nerfel has a crop in the query)": [r for r in rows if r["train"] + r["val"] == 0],
                  "affected": [r for r in rows if r["train"] + r["val"] > 0],
                  f"at least {a.min_selected} selected": [r for r in rows if r["n"] >= a.min_selected],
                  f"fewer than {a.min_selected} selected": [r for r in rows if r["n"] < a.min_selected]}
        print(f"\nquery frames in the mined set: {sum(r['query_mined'] for r in rows)} of {len(rows)}")
        for g, rs in groups.items():
            ok = [r for r in rs if r["ok"]]
            if not ok:
                print(f"- {g}: 0 pairs")
                continue
            line = (f"- {g}: {len(ok)} pairs, median R {np.median([r['r'] for r in ok]):.3f} deg, "
                    f"t {100 * np.median([r['t'] for r in ok]):.2f} cm")
            both = [r for r in ok if (r["ref"], r["query"]) in pnp]
            if pnp and both:
                pr = np.median([pnp[(r["ref"], r["query"])]["r_err_deg"] for r in both])
                pt = np.median([pnp[(r["ref"], r["query"])]["t_err_m"] for r in both])
                mr, mt = np.median([r["r"] for r in both]), np.median([r["t"] for r in both])
                line += f"; PnP on them {pr:.3f} deg / {100 * pt:.2f} cm ({mr / pr:.2f}x / {mt / pt:.2f}x)"
            print(line)
        print()


if __name__ == "__main__":
    main()
