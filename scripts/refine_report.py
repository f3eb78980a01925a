#!/usr/bin/env python
"""Tables and figures of docs/results.md §3 from the runs of scripts/results_refine.sh.

Reads the ``results.json`` files under ``--out`` (and the PnP runs under
``--res/pnp``), writes ``OUT/report.md`` (every table of §3, Markdown) and
``OUT/runtime.json``, and draws into ``--figures``:

- ``refine-synth-noise.png``: median translation and rotation error against keypoint
  noise for pnp, nerfels and simulated (20 synthetic pairs; bars: 25-75th percentiles);
- ``refine-<seq>.png``: the cumulative error curves of ``nerfels compare`` for the sift
  runs of each real sequence (copied from ``OUT/<seq>-sift-compare/curves.png``).

Rows of one table are always over the same pairs (those common to all its runs), so a
refining run on a subset is compared with PnP on that subset.

Usage: python scripts/refine_report.py [--res runs/results] [--out runs/results/refine]
       [--figures docs/figures]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

NOISES = (0, 1, 2, 4, 8)
SEQS = ("hololens-000", "7scenes-redkitchen")
STAGES = ("features", "pnp", "select", "invert", "bake", "refine", "total")


def load(path: Path) -> dict | None:
    p = path / "results.json"
    return json.loads(p.read_text()) if p.is_file() else None


def keys_of(res: dict) -> set[tuple[str, str]]:
    return {(p["ref"], p["query"]) for p in res["pairs"]}


def errors(res: dict, keys: set | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(t [N], R [N]) with failures as inf, in the run's pair order."""
    recs = [p for p in res["pairs"] if keys is None or (p["ref"], p["query"]) in keys]
    t = np.array([p["t_err_m"] if p["status"] == "ok" else math.inf for p in recs], float)
    r = np.array([p["r_err_deg"] if p["status"] == "ok" else math.inf for p in recs], float)
    return t, r


def summary(res: dict, keys: set | None = None) -> dict:
    from nerfels.eval.metrics import summarize

    return summarize(*errors(res, keys))


def improved(res: dict, keys: set | None = None) -> tuple[int, int, int] | None:
    """(pairs with lower R than PnP, lower t than PnP, ok pairs with an initial pose)."""
    recs = [p for p in res["pairs"] if (keys is None or (p["ref"], p["query"]) in keys)
            and p["status"] == "ok" and p.get("r_err_init_deg") is not None]
    if not recs:
        return None
    return (sum(p["r_err_deg"] < p["r_err_init_deg"] for p in recs),
            sum(p["t_err_m"] < p["t_err_init_m"] for p in recs), len(recs))


def f(x, d):
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{d}f}"


def paper_table(rows: list[tuple[str, dict]]) -> str:
    """The paper's Table 1 layout plus our standard metrics, over the pairs all rows share."""
    common = set.intersection(*(keys_of(r) for _, r in rows))
    head = ("| method | pairs | failed | t @0.25 m | R @0.25 m | n @0.25 m | t @0.5 m | R @0.5 m | n @0.5 m | "
            "t @1 m | R @1 m | n @1 m | median t (m) | median R (°) | recall 5 cm 5° | AUC R @5/10/20° (%) | "
            "better than PnP: R / t |")
    lines = [head, "|" + "---|" * 17]
    for label, res in rows:
        s = summary(res, common)
        cells = []
        for c in ("0.25", "0.5", "1.0"):
            cut = s["cutoffs"][c]
            cells += [f(cut["mean_t_err_m"], 3), f(cut["mean_r_err_deg"], 2), str(cut["n"])]
        auc = " / ".join(f(100 * (s["auc_r_deg"][a] or 0), 1) for a in ("5", "10", "20"))
        imp = improved(res, common)
        imp_s = f"{imp[0]} / {imp[1]} of {imp[2]}" if imp else ""
        rec = s["recall"]["5cm_5deg"]
        lines.append(f"| {label} | {s['n_pairs']} | {s['n_failed']} | " + " | ".join(cells)
                     + f" | {f(s['median_t_err_m'], 4)} | {f(s['median_r_err_deg'], 3)} | "
                       f"{f(100 * rec, 1)}% | {auc} | {imp_s} |")
    return "\n".join(lines) + "\n"


def stage_seconds(res: dict) -> dict:
    """Median seconds per stage over ok pairs, and the joint optimiser's iterations/s.

    The ``features`` stage only over pairs whose matches were computed (not read from the
    matches cache)."""
    ok = [p for p in res["pairs"] if p["status"] == "ok"]
    out: dict = {"n": len(ok)}
    for st in STAGES:
        vals = [p["seconds"][st] for p in ok if st in p["seconds"]
                and not (st == "features" and p.get("match_cache") == "hit")]
        out[st] = float(np.median(vals)) if vals else None
    its = [p["extras"]["iterations"] / p["extras"]["refine"]["seconds"] for p in ok
           if isinstance(p.get("extras", {}).get("refine"), dict) and p["extras"]["refine"].get("seconds")]
    out["joint_it_per_s"] = float(np.median(its)) if its else None
    inv = [np.median([n["seconds"] for n in p["extras"]["inversion"]]) for p in ok if p["extras"].get("inversion")]
    out["invert_per_nerfel"] = float(np.median(inv)) if inv else None
    return out


def synth_section(out: Path, figures: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = {(m, n): load(out / "synth" / f"{m}-noise{n}") for m in ("pnp", "nerfels", "simulated", "reproj")
            for n in NOISES}
    runs.update({("sim1e5", n): load(out / "synth" / f"simulated-noise{n}-lambda1e5") for n in NOISES})
    lines = ["### Synthetic scene: error against keypoint noise", "",
             "| noise (px) | method | pairs | median t (m) | median R (°) | mean R (°) | per-pair change of t / R "
             "vs PnP, median (%) | better than PnP: R / t |",
             "|" + "---|" * 8]
    stats = {}
    labels = {"pnp": "PnP", "reproj": "λ = 0 (reprojection only)", "nerfels": "Nerfels", "simulated": "simulated Nerfels",
              "sim1e5": "simulated Nerfels, λ = 1e5"}
    for n in NOISES:
        avail = [runs[(m, n)] for m in ("pnp", "nerfels", "simulated", "reproj") if runs[(m, n)] is not None]
        if not avail:
            continue
        keys = set.intersection(*(keys_of(r) for r in avail))
        for m in ("pnp", "reproj", "nerfels", "simulated", "sim1e5"):
            r = runs[(m, n)]
            if r is None:
                continue
            t, R = errors(r, keys)
            stats[(m, n)] = (np.percentile(t, [25, 50, 75]), np.percentile(R, [25, 50, 75]))
            ch, imp_s = "", ""
            if m != "pnp":
                recs = [q for q in r["pairs"] if (q["ref"], q["query"]) in keys and q["status"] == "ok"
                        and q.get("r_err_init_deg")]
                if recs and n > 0:
                    ct = np.median([100 * (q["t_err_m"] / q["t_err_init_m"] - 1) for q in recs])
                    cr = np.median([100 * (q["r_err_deg"] / q["r_err_init_deg"] - 1) for q in recs])
                    ch = f"{ct:+.1f} / {cr:+.1f}"
                imp = improved(r, keys)
                imp_s = f"{imp[0]} / {imp[1]} of {imp[2]}" if imp else ""
            lines.append(f"| {n} | {labels[m]} | {len(keys)} | {f(float(np.median(t)), 4)} | "
                         f"{f(float(np.median(R)), 3)} | {f(float(np.mean(R)), 3)} | {ch} | {imp_s} |")
    lines.append("")

    fig, axes = plt.subplots(2, 2, figsize=(11, 7.6))
    colours = {"pnp": "tab:grey", "nerfels": "tab:blue", "simulated": "tab:orange", "reproj": "tab:green",
               "sim1e5": "tab:red"}
    names = {"pnp": "PnP", "nerfels": "PnP + Nerfels (trained decoder)", "simulated": "PnP + simulated Nerfels",
             "reproj": "reprojection term only (lambda 0)", "sim1e5": "PnP + simulated Nerfels, lambda 1e5"}
    offs = {"pnp": -0.06, "nerfels": 0.0, "simulated": 0.06, "reproj": 0.12, "sim1e5": 0.18}
    floors = (1e-5, 1e-4)  # PnP at 0 px is exact to ~1e-9: drawn at the floor
    for col, unit in ((0, "translation error (m)"), (1, "rotation error (°)")):
        ax, axr = axes[0, col], axes[1, col]
        for m in ("pnp", "nerfels", "simulated", "reproj", "sim1e5"):
            ns = [n for n in NOISES if (m, n) in stats]
            if not ns:
                continue
            q = np.maximum(np.array([stats[(m, n)][col] for n in ns]), floors[col])  # [len, 3]
            x = np.array([max(n, 0.5) for n in ns]) * (1 + offs[m])
            ax.errorbar(x, q[:, 1], yerr=[q[:, 1] - q[:, 0], q[:, 2] - q[:, 1]], marker="o", capsize=3,
                        color=colours[m], label=names[m])
            if m == "pnp":
                continue
            # Per-pair relative change against PnP on the same pair, in %: median and IQR.
            rel_n, rel_q = [], []
            for n in ns:
                if n == 0:
                    continue
                key = "t_err" if col == 0 else "r_err"
                unit_key = "_m" if col == 0 else "_deg"
                recs = [p for p in runs[(m, n)]["pairs"] if p["status"] == "ok" and p.get(f"{key}_init{unit_key}")]
                ch = [100 * (p[f"{key}{unit_key}"] / p[f"{key}_init{unit_key}"] - 1) for p in recs]
                if ch:
                    rel_n.append(n)
                    rel_q.append(np.percentile(ch, [25, 50, 75]))
            if rel_n:
                rq = np.array(rel_q)
                xr = np.array(rel_n, float) * (1 + offs[m])
                axr.errorbar(xr, rq[:, 1], yerr=[rq[:, 1] - rq[:, 0], rq[:, 2] - rq[:, 1]], marker="o", capsize=3,
                             color=colours[m], label=names[m])
        ax.set_yscale("log")
        ax.set_ylim(bottom=floors[col] * 0.7)
        ax.set_ylabel(f"median {unit}")
        axr.axhline(0, color="tab:grey", lw=1)
        axr.set_ylabel(f"change of the {unit.split(' (')[0]} vs PnP (%)")
        for a_ in (ax, axr):
            a_.set_xscale("log", base=2)
            a_.set_xticks([0.5, 1, 2, 4, 8], ["0", "1", "2", "4", "8"])
            a_.set_xlim(0.4, 10)
            a_.set_xlabel("keypoint noise (px, std)")
            a_.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[0, 0].text(0.5, floors[0] * 1.15, "PnP exact", fontsize=7, color="tab:grey")
    fig.suptitle("Synthetic room (640x480), gt matches, 20 pairs: median, bars 25-75th percentiles;\n"
                 "bottom: per-pair change of the error against PnP (negative = better)")
    fig.tight_layout()
    figures.mkdir(parents=True, exist_ok=True)
    fig.savefig(figures / "refine-synth-noise.png", dpi=100)
    plt.close(fig)

    # lambda sweep at 4 px
    rows = []
    r = load(out / "synth" / "reproj-noise4")
    if r is not None:
        rows.append(("reprojection only", "0", r))
    for m in ("nerfels", "simulated"):
        for lam, d in (("1e3", f"{m}-noise4-lambda1e3"), ("1e4", f"{m}-noise4"), ("1e5", f"{m}-noise4-lambda1e5"),
                       ("1e6", f"{m}-noise4-lambda1e6")):
            r = load(out / "synth" / d)
            if r is not None:
                rows.append((m, lam, r))
    if rows:
        lines += ["### lambda_photo sweep at 4 px", "",
                  "| method | lambda | pairs | median t (m) | median R (°) | mean R (°) | better R / t | "
                  "median reprojection / lambda x photometric at the PnP pose |", "|" + "---|" * 8]
        for n in (4,):
            base = runs[("pnp", n)]
            if base is None:
                continue
            t, R = errors(base)
            lines.append(f"| pnp ({n} px) | – | {len(t)} | {f(float(np.median(t)), 4)} | {f(float(np.median(R)), 3)} | "
                         f"{f(float(np.mean(R)), 3)} | | |")
        for m, lam, r in rows:
            t, R = errors(r)
            imp = improved(r)
            ratio = [p["extras"]["loss_initial"]["reprojection"]
                     / (p["extras"]["joint_config"]["lambda_photo"] * p["extras"]["loss_initial"]["photometric"])
                     for p in r["pairs"] if p["status"] == "ok" and p["extras"].get("loss_initial")
                     and p["extras"]["joint_config"]["lambda_photo"] > 0]
            lines.append(f"| {m} | {lam} | {len(t)} | {f(float(np.median(t)), 4)} | {f(float(np.median(R)), 3)} | "
                         f"{f(float(np.mean(R)), 3)} | {imp[0]} / {imp[1]} of {imp[2]} | "
                         f"{f(float(np.median(ratio)), 2) if ratio else '–'} |")
        lines.append("")
    return lines


def real_section(res_dir: Path, out: Path, figures: Path) -> list[str]:
    lines = []
    for seq in SEQS:
        for feat in ("sift", "disk", "aliked+lightglue"):
            pnp = load(res_dir / "pnp" / f"{seq}-sift") if feat == "sift" else load(out / f"{seq}-{feat}-pnp")
            rows = [("pnp", pnp)] + [(m, load(out / f"{seq}-{feat}-{m}")) for m in ("nerfels", "colour", "planar")]
            rows = [(m, r) for m, r in rows if r is not None]
            if len(rows) < 2:
                continue
            # One table per pair count: the runs covering the most pairs over those pairs
            # (pnp restricted to them), then every run over the pairs they all share.
            sizes = sorted({len(keys_of(r)) for m, r in rows if m != "pnp"}, reverse=True)
            for size in sizes:
                sel = [(m, r) for m, r in rows if m != "pnp" and len(keys_of(r)) >= size]
                keys = set.intersection(*(keys_of(r) for _, r in sel))
                sub = [("pnp", {**pnp, "pairs": [q for q in pnp["pairs"] if (q["ref"], q["query"]) in keys]})] + sel
                lines += [f"### {seq}, {feat}, {len(keys)} pairs", "", paper_table(sub)]
        # Cumulative curves of the sift runs over the pairs all four share (the nerfels
        # run covers fewer pairs than the others).
        runs = [(m, load(res_dir / "pnp" / f"{seq}-sift") if m == "pnp" else load(out / f"{seq}-sift-{m}"))
                for m in ("pnp", "nerfels", "colour", "planar")]
        runs = [(m, r) for m, r in runs if r is not None]
        if len(runs) > 1:
            from nerfels.eval.report import plot_curves

            keys = set.intersection(*(keys_of(r) for _, r in runs))
            curves = []
            for m, r in runs:
                t, R = errors(r, keys)
                curves.append((f"{m} / sift", t.tolist(), R.tolist()))
            plot_curves(curves, figures / f"refine-{seq}.png", t_max_m=0.3, r_max_deg=5.0)
    return lines


def runtime_section(res_dir: Path, out: Path) -> tuple[list[str], dict]:
    runs = []
    for seq in SEQS:
        for feat in ("sift", "disk", "aliked+lightglue"):
            for m in ("pnp", "nerfels", "colour", "planar"):
                runs.append((f"{seq}, {feat}, {m}", out / f"{seq}-{feat}-{m}"))
    for n in NOISES:
        runs.append((f"synthetic {n} px, nerfels", out / "synth" / f"nerfels-noise{n}"))
        runs.append((f"synthetic {n} px, simulated", out / "synth" / f"simulated-noise{n}"))
    data, lines = {}, ["| run | ok pairs | features | pnp | select | invert (6 Nerfels) | bake | refine | total | "
                       "joint it/s |", "|" + "---|" * 10]
    for label, d in runs:
        r = load(d)
        if r is None:
            continue
        s = stage_seconds(r)
        data[label] = s
        lines.append(f"| {label} | {s['n']} | " + " | ".join(
            f(s[k], 3 if k in ("pnp", "select") else 2) for k in ("features", "pnp", "select", "invert", "bake",
                                                                    "refine", "total"))
                     + f" | {f(s['joint_it_per_s'], 1)} |")
    return lines + [""], data


def mlp_section(out: Path) -> list[str]:
    lines = []
    for seq in SEQS:
        for kind in ("psnr", "pose"):
            p = out / "mlp" / f"{seq}-{kind}.json"
            if not p.is_file():
                continue
            d = json.loads(p.read_text())
            if not lines:
                lines = ["| sequence | pair | iterations | PSNR baked vs MLP at the PnP pose (dB, both masks) | "
                         "max code diff | baked: PnP -> final t (m) / R (°) | MLP: PnP -> final t (m) / R (°) | "
                         "final pose baked vs MLP: t (m) / R (°) | refine s baked / MLP |", "|" + "---|" * 9]
            its = "0" if kind == "psnr" else "200"
            for r in d["pairs"]:
                b, m = r["baked"], r["mlp"]
                lines.append(
                    f"| {seq} | {r['ref']} {r['query']} | {its} | {f(r['psnr_init_db'], 2)} | "
                    f"{r['codes_max_abs_diff']:.1e} | {b['t_err_init_m']:.4f} / {b['r_err_init_deg']:.3f} -> "
                    f"{b['t_err_m']:.4f} / {b['r_err_deg']:.3f} | {m['t_err_m']:.4f} / {m['r_err_deg']:.3f} | "
                    f"{r['dt_m']:.5f} / {r['dR_deg']:.4f} | {b['seconds']['refine']:.1f} / {m['seconds']['refine']:.1f} |")
    return lines + [""] if lines else []


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--res", default="runs/results")
    p.add_argument("--out", default="runs/results/refine")
    p.add_argument("--figures", default="docs/figures")
    a = p.parse_args(argv)
    res_dir, out, figures = Path(a.res), Path(a.out), Path(a.figures)
    figures.mkdir(parents=True, exist_ok=True)
    lines = synth_section(out, figures)
    lines += real_section(res_dir, out, figures)
    rt_lines, rt = runtime_section(res_dir, out)
    lines += ["### Runtime (median seconds per stage over successful pairs)", ""] + rt_lines
    lines += ["### Baked vs MLP renderer", ""] + mlp_section(out)
    (out / "report.md").write_text("\n".join(lines) + "\n")
    (out / "runtime.json").write_text(json.dumps(rt, indent=1))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
