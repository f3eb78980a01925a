"""The residual at the truth against the drift, point-sampled room against antialiased (§3.61).

Reads ``scripts/oraclegap.py residuals`` files (one row per ``simulated`` patch at the truth)
and eval results.json folders, and prints, for each run label given as ``LABEL=RES.json:RUN``:
the median per-patch RMS residual, the median drift, and, against the first label (the
baseline), the per-patch residual ratio on patches present in both (same pair and patch
index, same number of masked pixels: the same patch) and the per-pair drift ratio, with
Spearman's rho between a pair's residual change and its drift change.

    python scripts/antialias_report.py pt=runs/aa/res-pt.json:runs/aa/pt-simulated-6 \\
        ptm=runs/aa/res-ptm.json:runs/aa/ptm-simulated-6 aa=runs/aa/res-aa.json:runs/aa/aa-simulated-6

``diag LABEL=DIR ...``: ``nerfels diagnose`` folders (``DIR/<ref>_<query>/diagnosis.json``), the
photometric term at the truth: the noise model's sigma (the residual's scale), the implied
standard deviations (information), the first-order shift ``-H^-1 g`` (the bias the term's
gradient at the truth predicts) and the final drift; medians and per-pair ratios to the first.

    python scripts/antialias_report.py diag pt=runs/aa/diag-pt ptm=runs/aa/diag-ptm

``pairs BASE RUN ...``: eval runs on the two rooms judged pair by pair against BASE (``nerfels
compare`` refuses runs of different datasets; the rooms' poses are the same, checked by
``scripts/antialias_swap.py``, so their errors are against one truth): medians, the median
per-pair ratio, nearer on k of n with the exact two-sided sign p, and the Wilcoxon p.

    python scripts/antialias_report.py pairs runs/aa/pt-simulated-6 runs/aa/ptm-simulated-6
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np


def load(spec: str):
    label, rest = spec.split("=", 1)
    res, run = rest.split(":", 1)
    rows = json.loads(Path(res).read_text())
    pairs = {(p["ref"], p["query"]): p for p in json.loads((Path(run) / "results.json").read_text())["pairs"]}
    return label, rows, pairs


def pair_rms(rows):  # {(ref, query): RMS over the pair's patches' masked pixels}
    out: dict = {}
    for r in rows:
        if r["n_mask"] and not math.isnan(r["rms"]):
            s = out.setdefault((r["ref"], r["query"]), [0.0, 0])
            s[0] += r["n_mask"] * r["rms"] ** 2
            s[1] += r["n_mask"]
    return {k: math.sqrt(a / n) for k, (a, n) in out.items()}


def diag(argv) -> int:
    from scipy.stats import wilcoxon

    runs = []
    for spec in argv:
        label, folder = spec.split("=", 1)
        rows = {}
        for f in sorted(Path(folder).glob("*/diagnosis.json")):
            d = json.loads(f.read_text())
            if d.get("status") != "ok":
                continue
            t = d["at"]["gt"]["terms"]["photometric"]
            rows[(d["ref"], d["query"])] = {
                "sigma": t["sigma"] * 255.0,  # grey levels
                "sd_r": float(np.linalg.norm(t["sigma_r_deg"])), "sd_t": float(np.linalg.norm(t["sigma_t_m"])) * 100,
                "shift_r": t["shift_r_deg"], "shift_t": t["shift_t_m"] * 100,
                "drift_r": d["errors"]["final"]["r_err_deg"], "drift_t": d["errors"]["final"]["t_err_m"] * 100,
            }
        runs.append((label, rows))
    keys = ("sigma", "sd_r", "sd_t", "shift_r", "shift_t", "drift_r", "drift_t")
    print("label | pairs | " + " | ".join(keys) + "   (medians; sigma grey levels, sd = |implied std| deg / cm, "
          "shift = first-order -H^-1 g at the truth, drift = the solve's end)")
    base_label, base = runs[0]
    for label, rows in runs:
        print(f"{label} | {len(rows)} | " + " | ".join(f"{np.median([r[k] for r in rows.values()]):.3f}" for k in keys))
        if label != base_label:
            common = [k for k in rows if k in base]
            parts = []
            for k in keys:
                ratio = [rows[p][k] / base[p][k] for p in common]
                diff = [rows[p][k] - base[p][k] for p in common]
                w = wilcoxon(diff).pvalue if any(x != 0 for x in diff) else 1.0
                parts.append(f"{k} {np.median(ratio):.2f} (lower on {sum(x < 0 for x in diff)}, p {w:.2g})")
            print(f"  over {base_label}, per pair ({len(common)}): " + "; ".join(parts))
    return 0


def paired(argv) -> int:
    from scipy.stats import binomtest, wilcoxon

    def read(run):
        d = json.loads((Path(run) / "results.json").read_text())
        return {(p["ref"], p["query"]): p for p in d["pairs"]}

    base = read(argv[0])
    for run in argv[1:]:
        other = read(run)
        common = [k for k in base if k in other and base[k]["status"] == "ok"]
        parts = []
        for what, key, scale in (("R", "r_err_deg", 1.0), ("t", "t_err_m", 100.0)):
            def err(p):
                return p[key] * scale if p["status"] == "ok" else math.inf
            a, b = np.array([err(base[k]) for k in common]), np.array([err(other[k]) for k in common])
            d = b - a
            nearer, farther = int((d < 0).sum()), int((d > 0).sum())
            sign = binomtest(nearer, nearer + farther).pvalue if nearer + farther else 1.0
            fin = np.isfinite(d)
            w = wilcoxon(d[fin]).pvalue if np.any(d[fin] != 0) else 1.0
            parts.append(f"{what} {np.median(a):.3f} -> {np.median(b):.3f}, ratio {np.median(b[fin] / a[fin]):.2f}, "
                         f"nearer on {nearer} of {len(common)} (sign p {sign:.2g}, Wilcoxon {w:.2g})")
        print(f"{run} against {argv[0]} ({len(common)} pairs): " + "; ".join(parts))
    return 0


def main(argv=None) -> int:
    from scipy.stats import spearmanr, wilcoxon

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "diag":
        return diag(argv[1:])
    if argv and argv[0] == "pairs":
        return paired(argv[1:])
    specs = [load(s) for s in argv]
    base_label, base_rows, base_pairs = specs[0]
    base_patch = {(r["ref"], r["query"], r["patch"]): r for r in base_rows}
    base_pr = pair_rms(base_rows)
    for label, rows, pairs in specs:
        rms = [r["rms"] for r in rows if not math.isnan(r["rms"])]
        dr = [p["r_err_deg"] for p in pairs.values() if p["status"] == "ok"]
        dt = [p["t_err_m"] * 100 for p in pairs.values() if p["status"] == "ok"]
        line = (f"{label}: {len(rms)} patches over {len({(r['ref'], r['query']) for r in rows})} pairs, median RMS "
                f"{np.median(rms):.2f} grey levels; drift {np.median(dr):.3f} deg / {np.median(dt):.2f} cm ({len(dr)} pairs)")
        if label != base_label:
            same = [(base_patch[k]["rms"], r["rms"]) for r in rows
                    if (k := (r["ref"], r["query"], r["patch"])) in base_patch
                    and base_patch[k]["n_mask"] == r["n_mask"] and not math.isnan(r["rms"])]
            if same:
                ratio = np.array([b / a for a, b in same])
                line += (f"\n  same patches as {base_label}: {len(same)} of {len(rows)}, RMS ratio median {np.median(ratio):.3f} "
                         f"(quartiles {np.quantile(ratio, 0.25):.3f}-{np.quantile(ratio, 0.75):.3f}), lower on "
                         f"{int((ratio < 1).sum())}")
            pr = pair_rms(rows)
            keys = [k for k in pr if k in base_pr and k in pairs and k in base_pairs]
            res_ratio = np.array([pr[k] / base_pr[k] for k in keys])
            for what, f in (("R", lambda p: p["r_err_deg"]), ("t", lambda p: p["t_err_m"])):
                d = np.array([f(pairs[k]) / f(base_pairs[k]) for k in keys])
                diff = np.array([f(pairs[k]) - f(base_pairs[k]) for k in keys])
                rho, p = spearmanr(res_ratio, d)
                w = wilcoxon(diff).pvalue if np.any(diff != 0) else 1.0
                line += (f"\n  drift {what} over {base_label}'s, per pair: median ratio {np.median(d):.2f}, "
                         f"nearer on {int((diff < 0).sum())} of {len(keys)} (Wilcoxon p {w:.2g}); "
                         f"Spearman rho(pair RMS ratio, drift ratio) {rho:+.2f} (p {p:.2g})")
            line += f"\n  pair RMS ratio median {np.median(res_ratio):.3f}"
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
