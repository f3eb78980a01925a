#!/usr/bin/env python
"""Tables of docs/results.md §3.6 (issue 11) from the runs of scripts/results_solver.sh.

Reads ``OUT/<experiment>/<run>/results.json`` and writes ``OUT/report.md``:

- per real experiment (``holo40``, ``holo150``, ``kitchen``): PnP, the dense baseline
  and every refining run, over the pairs PnP solved (and every run of the table has):
  the paper's Table 1 cut-offs, median errors, how many pairs end with a larger
  rotation / translation error than PnP's on the same pair, and the median per-pair
  change of each;
- ``basin``: the share of pairs that end within 5 cm and 1 deg of the ground truth when
  the refinement starts from the PnP pose moved by ``init_perturb_m/deg``;
- ``synth``: simulated Nerfels under the noise model on the synthetic room (§3.1's
  pairs), against PnP, per keypoint-noise level;
- ``weak``: the real-experiment table for the weak-PnP regime (downscaled SIFT);
- ``patches``: the gain against the number of patches (``<method>-<config>-n<N>``)
  on holo40's pairs, beside holo40's PnP, dense and 6-patch (8x6 grid) runs.

Usage: python scripts/solver_report.py [--out runs/issue11]
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

import numpy as np
from refine_report import f, keys_of, load  # scripts/refine_report.py (same folder)

REAL = ("holo40", "holo150", "kitchen", "weak")
CONFIG_ORDER = ("adam-paper", "lm-noise")
METHOD_ORDER = ("pnp", "dense", "planar", "simulated", "colour", "nerfels")


def by_pair(res: dict) -> dict[tuple[str, str], dict]:
    return {(p["ref"], p["query"]): p for p in res["pairs"]}


def err(p: dict) -> tuple[float, float]:
    """(t m, R deg) of one pair record, inf when it failed."""
    return (p["t_err_m"], p["r_err_deg"]) if p["status"] == "ok" else (math.inf, math.inf)


def run_order(name: str) -> tuple:
    m, _, c = name.partition("-")
    return (METHOD_ORDER.index(m) if m in METHOD_ORDER else 99,
            CONFIG_ORDER.index(c) if c in CONFIG_ORDER else len(CONFIG_ORDER), c)


def real_table(exp_dir: Path) -> list[str]:
    """One table over the pairs PnP solved that every run in ``exp_dir`` covers."""
    from nerfels.eval.metrics import summarize

    pnp = load(exp_dir / "pnp")
    if pnp is None:
        return []
    runs = sorted((d.name for d in exp_dir.iterdir() if d.name != "pnp" and (d / "results.json").is_file()),
                  key=run_order)
    res = {name: load(exp_dir / name) for name in runs}
    base = by_pair(pnp)
    keys = {k for k, p in base.items() if p["status"] == "ok"}
    for r in res.values():
        keys &= keys_of(r)
    keys = sorted(keys)
    lines = [f"{len(keys)} pairs PnP solved (of {len(base)} in the pairs file); every run over the same pairs.", "",
             "| run | failed | t @0.25 m | R @0.25 m | n @0.25 m | t @0.5 m | R @0.5 m | n @0.5 m | t @1 m | R @1 m | "
             "n @1 m | median R (°) | median t (cm) | worse R / t than PnP | median per-pair change of R (°) / t (cm) | "
             "median s: refine (dense) / whole pair |",
             "|" + "---|" * 16]
    t0 = np.array([err(base[k])[0] for k in keys])
    r0 = np.array([err(base[k])[1] for k in keys])
    for name in ["pnp", *runs]:
        recs = base if name == "pnp" else by_pair(res[name])
        t = np.array([err(recs[k])[0] for k in keys])
        r = np.array([err(recs[k])[1] for k in keys])
        s = summarize(t, r)
        cells = []
        for c in ("0.25", "0.5", "1.0"):
            cut = s["cutoffs"][c]
            cells += [f(cut["mean_t_err_m"], 4), f(cut["mean_r_err_deg"], 3), str(cut["n"])]
        worse = change = "–"
        if name != "pnp":
            ok = np.isfinite(t) & np.isfinite(r)
            worse = f"{int((r[ok] > r0[ok]).sum())} / {int((t[ok] > t0[ok]).sum())} of {int(ok.sum())}"
            change = f"{np.median(r[ok] - r0[ok]):+.3f} / {100 * np.median(t[ok] - t0[ok]):+.2f}"
        stage = "dense" if name == "dense" else "refine"
        secs = [(recs[k]["seconds"].get(stage), recs[k]["seconds"]["total"]) for k in keys if recs[k]["status"] == "ok"]
        timing = "–" if name == "pnp" else (f"{np.median([a for a, _ in secs if a is not None]):.2f} / "
                                            f"{np.median([b for _, b in secs]):.1f}")
        lines.append(f"| {name} | {s['n_failed']} | " + " | ".join(cells)
                     + f" | {f(s['median_r_err_deg'], 3)} | {f(100 * s['median_t_err_m'], 2)} | {worse} | {change} | "
                       f"{timing} |")
    return lines + [""]


def basin_table(basin: Path) -> list[str]:
    """Share within 5 cm / 1 deg per perturbation, objective and configuration."""
    cells: dict[tuple[str, str, str], dict] = {}
    for d in basin.iterdir() if basin.is_dir() else ():
        m = re.fullmatch(r"(reproj|planar)-(adam-paper|lm-noise)-([\d.]+)m-([\d.]+)deg", d.name)
        r = load(d)
        if m and r is not None:
            cells[(m[3] + " m, " + m[4] + "°", m[1], m[2])] = r
    if not cells:
        return []
    perts = sorted({k[0] for k in cells}, key=lambda s: tuple(float(x) for x in re.findall(r"[\d.]+", s)))
    from nerfels.geometry.numpy_ops import pose_errors_np

    lines = ["| start: PnP moved by | objective | solver + weighting | pairs | within 5 cm and 1° | "
             "median t (cm) | median R (°) | back at the PnP pose (< 1 mm, 0.01°) |", "|" + "---|" * 8]
    pnp = load(basin.parent / "holo40" / "pnp")
    if pnp is not None:  # the unperturbed PnP poses of the same pairs
        keys = set.intersection(*(keys_of(r) for r in cells.values() if r.get("complete")))
        ok = [p for k, p in by_pair(pnp).items() if k in keys and p["status"] == "ok"]
        inside = sum(p["t_err_m"] < 0.05 and p["r_err_deg"] < 1.0 for p in ok)
        lines.append(f"| – (PnP itself) | – | – | {len(ok)} | {inside} of {len(ok)} | "
                     f"{f(100 * float(np.median([p['t_err_m'] for p in ok])), 2)} | "
                     f"{f(float(np.median([p['r_err_deg'] for p in ok])), 3)} | |")
    for pert in perts:
        for obj, label in (("reproj", "reprojection only (lambda_photo=0)"), ("planar", "joint, planar patches")):
            for c in CONFIG_ORDER:
                r = cells.get((pert, obj, c))
                if r is None:
                    continue
                ok = [p for p in r["pairs"] if p["status"] == "ok"]
                t = np.array([p["t_err_m"] for p in ok])
                R = np.array([p["r_err_deg"] for p in ok])
                inside = int(((t < 0.05) & (R < 1.0)).sum())
                back = 0
                for p in ok:
                    dt, dr = pose_errors_np(np.array(p["T_query_ref"]),
                                            np.array(p["extras"]["init_perturbation"]["T_query_ref_pnp"]))
                    back += int(dt < 1e-3 and dr < 0.01)
                lines.append(f"| {pert} | {label} | {c} | {len(ok)} | {inside} of {len(ok)} | "
                             f"{f(100 * float(np.median(t)), 2)} | {f(float(np.median(R)), 3)} | {back} of {len(ok)} |")
    return lines + [""]


def synth_table(synth: Path) -> list[str]:
    """Per noise level and configuration: simulated Nerfels against PnP on the same pairs."""
    lines = []
    for d in sorted(synth.glob("pnp-noise*"), key=lambda p: int(p.name[len("pnp-noise"):])):
        n = d.name[len("pnp-noise"):]
        pnp = load(d)
        sims = sorted(synth.glob(f"simulated-*-noise{n}"), key=lambda p: run_order("simulated-" + config_of(p, n)))
        for sd in sims:
            sim = load(sd)
            if pnp is None or sim is None:
                continue
            if not lines:
                lines = ["| noise (px) | configuration | pairs | PnP median t (m) / R (°) | simulated: median t (m) / R (°) "
                         "| change of the median R | median per-pair change of t / R (%) | better R / t than PnP |",
                         "|" + "---|" * 8]
            base, recs = by_pair(pnp), by_pair(sim)
            keys = [k for k, p in base.items() if p["status"] == "ok" and k in recs and recs[k]["status"] == "ok"]
            t0, r0 = (np.array([err(base[k])[i] for k in keys]) for i in (0, 1))
            t, r = (np.array([err(recs[k])[i] for k in keys]) for i in (0, 1))
            pos = (t0 > 0) & (r0 > 0)
            ch = (f"{100 * np.median(t[pos] / t0[pos] - 1):+.1f} / {100 * np.median(r[pos] / r0[pos] - 1):+.1f}"
                  if pos.any() and n != "0" else "–")
            mr0, mr = float(np.median(r0)), float(np.median(r))
            gain = f"{100 * (mr / mr0 - 1):+.1f}%" if mr0 > 1e-6 else "–"
            lines.append(f"| {n} | {config_of(sd, n)} | {len(keys)} | {np.median(t0):.4f} / {mr0:.3f} | "
                         f"{np.median(t):.4f} / {mr:.3f} | {gain} | {ch} | "
                         f"{int((r < r0).sum())} / {int((t < t0).sum())} of {len(keys)} |")
    return lines + [""] if lines else []


def patches_table(patches: Path, holo40: Path) -> list[str]:
    """Per method, configuration and patch count: median errors and their change against
    PnP, beside the dense baseline's, over the PnP-solved pairs every run covers."""
    runs = {}
    for d in patches.iterdir() if patches.is_dir() else ():
        m = re.fullmatch(r"(\w+)-(.+)-n(\d+)", d.name)
        r = load(d)
        if m and r is not None:
            runs[(m[1], m[2], int(m[3]), str(r["config"]["options"].get("grid", "8x6")))] = r
    pnp, dense = load(holo40 / "pnp"), load(holo40 / "dense")
    if not runs or pnp is None or dense is None:
        return []
    for m, c in {(k[0], k[1]) for k in runs}:  # the 6-patch default (8x6 grid) of holo40
        r = load(holo40 / f"{m}-{c}")
        if r is not None:
            runs[(m, c, 6, "8x6")] = r
    base = by_pair(pnp)
    keys = {k for k, p in base.items() if p["status"] == "ok"} & keys_of(dense)
    for r in runs.values():
        keys &= keys_of(r)
    keys = sorted(keys)
    t0 = np.array([err(base[k])[0] for k in keys])
    r0 = np.array([err(base[k])[1] for k in keys])
    mt0, mr0 = float(np.median(t0)), float(np.median(r0))
    lines = [f"{len(keys)} pairs PnP solved (of {len(base)}); PnP's median {mr0:.3f}° / {100 * mt0:.2f} cm.", "",
             "| run | patches asked (grid) | patches used, median (min–max) | median R (°) | median t (cm) | "
             "change of the median R / t | median per-pair change of R (°) / t (cm) | worse R / t than PnP | "
             "median refine s |", "|" + "---|" * 9]

    def row(name: str, asked: str, res: dict) -> str:
        recs = by_pair(res)
        t = np.array([err(recs[k])[0] for k in keys])
        r = np.array([err(recs[k])[1] for k in keys])
        used = [recs[k]["extras"].get("n_selected") for k in keys if recs[k]["status"] == "ok"]
        used = [u for u in used if u is not None]
        used_s = f"{np.median(used):g} ({min(used)}–{max(used)})" if used else "–"
        stage = "dense" if name == "dense" else "refine"
        secs = [recs[k]["seconds"].get(stage) for k in keys if recs[k]["status"] == "ok"]
        secs = [x for x in secs if x is not None]
        secs_s = f"{np.median(secs):.2f}" if secs else "–"
        mt, mr = float(np.median(t)), float(np.median(r))
        return (f"| {name} | {asked} | {used_s} | {mr:.3f} | {100 * mt:.2f} | "
                f"{100 * (mr / mr0 - 1):+.1f}% / {100 * (mt / mt0 - 1):+.1f}% | "
                f"{np.median(r - r0):+.3f} / {100 * np.median(t - t0):+.2f} | "
                f"{int((r > r0).sum())} / {int((t > t0).sum())} of {len(keys)} | {secs_s} |")

    lines.append(row("dense", "–", dense))
    for (m, c, n, g) in sorted(runs, key=lambda k: (run_order(f"{k[0]}-{k[1]}"), k[2], k[3] != "8x6")):
        lines.append(row(f"{m}-{c}", f"{n} ({g})", runs[(m, c, n, g)]))
    return lines + [""]


def config_of(run: Path, noise: str) -> str:
    """``simulated-<config>-noise<n>`` -> ``<config>``."""
    return run.name[len("simulated-"):-len(f"-noise{noise}")]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/issue11")
    a = p.parse_args(argv)
    out = Path(a.out)
    lines = []
    for exp in REAL:
        if (out / exp).is_dir():
            lines += [f"### {exp}", ""] + real_table(out / exp)
    lines += ["### basin", ""] + basin_table(out / "basin")
    lines += ["### synth", ""] + synth_table(out / "synth")
    lines += ["### patches", ""] + patches_table(out / "patches", out / "holo40")
    (out / "report.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
