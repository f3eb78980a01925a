"""Tables of docs/results.md §3.30 (the shared exposure model, session 9).

Drift from the truth (runs started at the truth, photometric term only): for each
``LABEL=RUN`` folder, medians over the pairs the PnP run solved of the drift in R (deg)
and t (cm), the ratio to PnP's own median over the same pairs, the pairs whose drift
exceeds PnP's own error on that pair, and the median fitted shared gain/bias where the
run has one (``extras.refine.frame_brightness``).  With ``--from-pnp``: the change of
PnP's median R / t and the pairs worse than PnP (both R and t counted separately).

    python scripts/brightness_report.py PNP_RUN LABEL=RUN [LABEL=RUN ...] [--from-pnp] [--vs RUN]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def load(folder: str) -> dict | None:
    path = Path(folder) / "results.json"
    if not path.exists():
        return None
    d = json.loads(path.read_text())
    if not d.get("complete"):
        print(f"warning: {path} is incomplete", file=sys.stderr)
    return {(p["ref"], p["query"]): p for p in d["pairs"]}


def errs(run: dict, keys: list) -> tuple[np.ndarray, np.ndarray]:
    r = np.array([run[k]["r_err_deg"] if run[k]["status"] == "ok" else np.inf for k in keys])
    t = np.array([run[k]["t_err_m"] * 100 if run[k]["status"] == "ok" else np.inf for k in keys])
    return r, t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pnp")
    ap.add_argument("runs", nargs="+", help="LABEL=FOLDER")
    ap.add_argument("--from-pnp", action="store_true")
    ap.add_argument("--vs", help="a run folder: also count the pairs each run ends nearer the truth than it (R / t)")
    args = ap.parse_args()
    pnp = load(args.pnp)
    vs = load(args.vs) if args.vs else None
    keys = [k for k, p in pnp.items() if p["status"] == "ok"]
    if args.from_pnp:
        print("| run | pairs | median R (deg) | median t (cm) | change R / t vs PnP | worse than PnP R / t |"
              + (" nearer than --vs R / t |" if vs else ""))
        print("|---|---|---|---|---|---|" + ("---|" if vs else ""))
    else:
        print("| started at the truth | pairs | median drift R (deg) | t (cm) | ratio R / t to PnP | > PnP (R) / (t) "
              "| shared gain; bias (median) |" + (" nearer than --vs R / t |" if vs else ""))
        print("|---|---|---|---|---|---|---|" + ("---|" if vs else ""))
    for spec in args.runs:
        label, folder = spec.split("=", 1)
        run = load(folder)
        if run is None:
            print(f"| {label} | (not run) |")
            continue
        done = [k for k in keys if k in run]
        pr, pt = errs(pnp, done)
        r, t = errs(run, done)
        part = "" if len(done) == len(keys) else f" (of {len(keys)}; partial)"
        near = ""
        if vs is not None:
            both = [i for i, k in enumerate(done) if k in vs]
            vr, vt = errs(vs, [done[i] for i in both])
            near = f" {int((r[both] < vr).sum())} / {int((t[both] < vt).sum())} of {len(both)} |"
        if args.from_pnp:
            print(f"| {label} | {len(done)}{part} | {np.median(r):.3f} | {np.median(t):.2f} | "
                  f"{100 * (np.median(r) / np.median(pr) - 1):+.1f}% / {100 * (np.median(t) / np.median(pt) - 1):+.1f}% | "
                  f"{int((r > pr).sum())} / {int((t > pt).sum())} of {len(done)} |{near}")
            continue
        fb = [run[k].get("extras", {}).get("refine", {}).get("frame_brightness") for k in done]
        fb = [np.asarray(b) for b in fb if b is not None]
        gb = "–"
        if fb:
            g, b = np.median(np.stack([x[:, 0] for x in fb]), 0), np.median(np.stack([x[:, 1] for x in fb]), 0)
            gb = ", ".join(f"{a:.3f}" for a in g) + "; " + ", ".join(f"{a:+.3f}" for a in b)
        print(f"| {label} | {len(done)}{part} | {np.median(r):.3f} | {np.median(t):.2f} | "
              f"{np.median(r) / np.median(pr):.2f} / {np.median(t) / np.median(pt):.2f} | "
              f"{int((r > pr).sum())} / {int((t > pt).sum())} of {len(done)} | {gb} |{near}")
    print(f"\nPnP ({args.pnp}) solved {len(keys)} of {len(pnp)} pairs; medians over those "
          f"(PnP's own: R {np.median(errs(pnp, keys)[0]):.3f} deg, t {np.median(errs(pnp, keys)[1]):.2f} cm).")


if __name__ == "__main__":
    main()
