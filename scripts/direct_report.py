#!/usr/bin/env python
"""Tables and the coverage figure of docs/results.md §3.11 (issue 22) from the runs of
scripts/results_direct.sh.

Reads ``OUT/<experiment>/<run>/results.json`` (experiments ``holo40``, ``weak``,
``kitchen``; runs ``pnp``, ``dense``, ``direct-<set>``), and writes ``OUT/report.md``: per
experiment one table over the pairs PnP solved (every run covers them): median rotation
and translation error, their change from PnP's, the pairs worse than PnP, the median
samples and the median seconds of the refinement stage; the share of ``dense``'s margin
each run recovers; and, per regime, the number of samples at which the curve first
reaches half of the default ``direct`` run's (``direct-g2000``) gain over PnP (log-linear
interpolation between the curve's points).  Draws ``--figures/direct_coverage.png``:
median R and t against the median number of samples (log-log), one row per regime, with PnP and
``dense`` as horizontal lines.

Usage: python scripts/direct_report.py [--out runs/direct] [--figures docs/figures]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

SETS = ("p6", "p12", "p48", "g50", "g100", "g200", "g500", "g2000", "g8000", "all")
LABELS = {"p6": "6 patches", "p12": "12 patches", "p48": "48 patches", "g50": "~50 px", "g100": "~100 px",
          "g200": "~200 px", "g500": "~500 px", "g2000": "~2000 px",
          "g8000": "~8000 px", "all": "all px"}
EXPERIMENTS = {"holo40": "HoloLens, the 40 pairs (SIFT)", "weak": "HoloLens, weak keypoints (§3.7)",
               "kitchen": "redkitchen, 60 pairs (SIFT)"}
DEFAULT = "direct-g2000"


def load(path: Path) -> dict | None:
    p = path / "results.json"
    return json.loads(p.read_text()) if p.is_file() else None


def by_pair(res: dict) -> dict:
    return {(p["ref"], p["query"]): p for p in res["pairs"]}


def err(p: dict | None) -> tuple[float, float]:
    if p is None or p["status"] != "ok":
        return math.inf, math.inf
    return p["t_err_m"], p["r_err_deg"]


def run_rows(exp: Path) -> tuple[list[str], dict, int, int]:
    """(run names in order, {run: stats}, PnP-solved pairs, pairs in the file)."""
    pnp = load(exp / "pnp")
    if pnp is None:
        return [], {}, 0, 0
    keys = [k for k, p in by_pair(pnp).items() if p["status"] == "ok"]
    names = ["pnp", "dense"] + [f"direct-{s}" for s in SETS] + sorted(
        d.name for d in exp.iterdir() if d.name.startswith("direct-") and d.name[7:] not in SETS)
    stats = {}
    base = by_pair(pnp)
    for name in names:
        res = load(exp / name)
        if res is None:
            continue
        pairs = by_pair(res)
        if not all(k in pairs for k in keys):
            continue  # incomplete run: left out of the table
        e = np.array([err(pairs[k]) for k in keys])  # [n, 2] t, R
        e0 = np.array([err(base[k]) for k in keys])
        secs = [pairs[k]["seconds"].get("direct", pairs[k]["seconds"].get("dense", math.nan)) for k in keys
                if pairs[k]["status"] == "ok"]
        samples = [pairs[k]["extras"].get("n_samples", math.nan) for k in keys if pairs[k]["status"] == "ok"]
        fallback = sum(1 for k in keys if pairs[k]["status"] == "ok"
                       and pairs[k]["extras"].get("direct", {}).get("status") == "fallback")
        stats[name] = {
            "t": float(np.median(e[:, 0])), "R": float(np.median(e[:, 1])),
            "worse_t": int((e[:, 0] > e0[:, 0]).sum()), "worse_R": int((e[:, 1] > e0[:, 1]).sum()),
            "dR": float(np.median(e[:, 1] - e0[:, 1])), "dt": float(np.median(e[:, 0] - e0[:, 0])),
            "failed": int(sum(pairs[k]["status"] != "ok" for k in keys)), "fallback": fallback,
            "seconds": float(np.median(secs)) if secs else math.nan,
            "samples": float(np.median(samples)) if samples else math.nan,
            "samples_range": (float(np.min(samples)), float(np.max(samples))) if samples else (math.nan, math.nan),
        }
    return [n for n in names if n in stats], stats, len(keys), len(base)


def pct(x: float, x0: float) -> str:
    return f"{100 * (x - x0) / x0:+.1f}%"


def share(x: float, x0: float, xd: float) -> str:
    """Share of dense's margin (x0 - xd) that x recovers (x0 - x)."""
    return "–" if not x0 > xd else f"{100 * (x0 - x) / (x0 - xd):.0f}%"


FAMILIES = {"patches": ("p6", "p12", "p48"), "gradient": ("g50", "g100", "g200", "g500", "g2000", "g8000", "all")}


def half_gain(stats: dict, key: str, family: str) -> str:
    """Samples at which one curve (``FAMILIES``) first reaches half of the default run's
    gain over PnP."""
    if DEFAULT not in stats or "pnp" not in stats:
        return "–"
    x0 = stats["pnp"][key]
    target = x0 - 0.5 * (x0 - stats[DEFAULT][key])
    if not stats[DEFAULT][key] < x0:
        return "no gain"
    pts = sorted((stats[f"direct-{s}"]["samples"], stats[f"direct-{s}"][key]) for s in FAMILIES[family]
                 if f"direct-{s}" in stats)
    prev = None
    for n, x in pts:
        if x <= target:
            if prev is None:
                return f"<= {n:.0f} samples (the first point)"
            (n1, x1) = prev
            w = (x1 - target) / (x1 - x) if x1 != x else 1.0
            return f"~{math.exp(math.log(n1) + w * (math.log(n) - math.log(n1))):.0f} samples"
        prev = (n, x)
    return "not reached"


def table(exp: Path) -> tuple[list[str], dict]:
    names, stats, n_ok, n_all = run_rows(exp)
    if not names:
        return [], {}
    p, d = stats["pnp"], stats.get("dense")
    lines = [f"{n_ok} pairs PnP solved (of {n_all} in the pairs file); every run over the same pairs.", "",
             "| run | samples, median (min–max) | median R (°) | median t (cm) | change of the median R / t "
             "| share of dense's margin R / t | median per-pair change of R (°) / t (cm) | worse R / t than PnP "
             "| failed / fallback | median s (refine) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name in names:
        s = stats[name]
        label = name if not name.startswith("direct-") else f"direct {LABELS.get(name[7:], name[7:])}"
        smp = "–" if math.isnan(s["samples"]) else f"{s['samples']:.0f} ({s['samples_range'][0]:.0f}–{s['samples_range'][1]:.0f})"
        change = "–" if name == "pnp" else f"{pct(s['R'], p['R'])} / {pct(s['t'], p['t'])}"
        marg = "–" if name in ("pnp", "dense") or d is None else f"{share(s['R'], p['R'], d['R'])} / {share(s['t'], p['t'], d['t'])}"
        worse = "–" if name == "pnp" else f"{s['worse_R']} / {s['worse_t']} of {n_ok}"
        per = "–" if name == "pnp" else f"{s['dR']:+.3f} / {100 * s['dt']:+.2f}"
        secs = "–" if math.isnan(s["seconds"]) else f"{s['seconds']:.2f}"
        lines.append(f"| {label} | {smp} | {s['R']:.3f} | {100 * s['t']:.2f} | {change} | {marg} | {per} | {worse} | "
                     f"{s['failed']} / {s['fallback']} | {secs} |")
    lines += ["", "Half of the default direct run's gain over PnP (direct-g2000, in the medians) is reached, "
                  "log-linearly interpolated between the curve's points:"]
    fams = [fam for fam, sets in FAMILIES.items() if sum(f"direct-{s}" in stats for s in sets) >= 2]
    for fam in fams:
        lines.append(f"- {fam}: rotation {half_gain(stats, 'R', fam)}, translation {half_gain(stats, 't', fam)}")
    if not fams:
        lines.pop()  # no curve in this experiment
    lines.append("")
    return lines, stats


def figure(all_stats: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    exps = [e for e in ("holo40", "weak") if e in all_stats]
    fig, axes = plt.subplots(len(exps), 2, figsize=(10, 3.6 * len(exps)), squeeze=False)
    for row, exp in enumerate(exps):
        st = all_stats[exp]
        for col, (key, unit, scale) in enumerate((("R", "median R (°)", 1.0), ("t", "median t (cm)", 100.0))):
            ax = axes[row, col]
            for kind, marker, colour in (("p", "s", "tab:orange"), ("g", "o", "tab:blue")):
                pts = [(st[f"direct-{s}"]["samples"], scale * st[f"direct-{s}"][key], LABELS[s]) for s in SETS
                       if s[0] == kind or (kind == "g" and s == "all") if f"direct-{s}" in st]
                if pts:
                    ax.plot([q[0] for q in pts], [q[1] for q in pts], marker=marker, color=colour,
                            label="direct: patches' pixels" if kind == "p" else "direct: gradient-selected pixels")
                    labels: dict = {}  # points that coincide (12 and 48 patches with ~11 inliers) share a label
                    for x, y, lab in pts:
                        labels.setdefault((x, y), []).append(lab)
                    for (x, y), labs in labels.items():
                        ax.annotate(" = ".join(labs), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
            ax.axhline(scale * st["pnp"][key], color="k", ls="--", lw=1, label="pnp")
            if "dense" in st:
                ax.axhline(scale * st["dense"][key], color="tab:green", ls=":", lw=1.5,
                           label="dense (uses the query's depth)")
            ax.set_xscale("log")
            ax.set_yscale("log")  # the few-sample end is several times PnP's error
            ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%.2g"))
            ax.yaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%.2g"))
            ax.tick_params(axis="y", which="minor", labelsize=7)
            ax.set_xlabel("photometric samples (median per pair)")
            ax.set_ylabel(unit + ", log")
            ax.set_title(f"{EXPERIMENTS[exp]}", fontsize=9)
            ax.grid(alpha=0.3)
            if row == 0 and col == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/direct"))
    ap.add_argument("--figures", type=Path, default=Path("docs/figures"))
    args = ap.parse_args(argv)
    lines, all_stats = ["# direct (issue 22)", ""], {}
    for exp, title in EXPERIMENTS.items():
        t, st = table(args.out / exp)
        if t:
            lines += [f"## {title}", "", *t]
            all_stats[exp] = st
    (args.out / "report.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    if all_stats:
        figure(all_stats, args.figures / "direct_coverage.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
