"""Tables of docs/results.md §3.13 from the runs of scripts/results_drift.sh.

For each sequence folder under --out (holo40, kitchen): PnP's own error and each drift
run's error (started at the truth: the drift from it), medians over the pairs PnP solved,
the ratio to PnP's median, and the pairs whose drift exceeds PnP's own error on that pair.

    python scripts/drift_report.py --out runs/drift [--per-pair]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from nerfels.geometry.numpy_ops import pose_errors_np

RUNS = {
    "direct-g2000": "`direct`, 2000 gradient-selected px (default)",
    "direct-g500": "`direct`, `direct_pixels=500`",
    "direct-p6": "`direct`, `direct_patches=6` (the six keypoint patches' pixels)",
    "direct-p12": "`direct`, `direct_patches=12` (`grid=16x12`)",
    "direct-p48": "`direct`, `direct_patches=48` (`grid=16x12`)",
    "planar-noise": "`planar`, `preset=noise` (six 32x32 patches, LM)",
}


def load(path: Path) -> dict:
    d = json.loads(path.read_text())
    if not d.get("complete"):
        print(f"warning: {path} is incomplete", file=sys.stderr)
    return {(p["ref"], p["query"]): p for p in d["pairs"]}


def boot_ratio(drift: np.ndarray, own: np.ndarray, n: int = 2000) -> tuple[float, float]:
    """5th and 95th percentiles of median(drift) / median(own) over pairs resampled together
    (seeded): how far the ratio of two medians over this many pairs moves."""
    idx = np.random.default_rng(0).integers(0, len(drift), size=(n, len(drift)))
    ratio = np.nanmedian(drift[idx], axis=1) / np.median(own[idx], axis=1)
    return float(np.percentile(ratio, 5)), float(np.percentile(ratio, 95))


def table(folder: Path, per_pair: bool) -> str:
    pnp = load(folder / "pnp" / "results.json")
    keys = [k for k, p in pnp.items() if p["status"] == "ok"]
    pr = np.array([pnp[k]["r_err_deg"] for k in keys])
    pt = np.array([pnp[k]["t_err_m"] for k in keys]) * 100
    mr, mt = np.median(pr), np.median(pt)
    lines = [f"{folder.name}: PnP solves {len(keys)} of {len(pnp)} pairs; medians over those {len(keys)}", "",
             "| start at the truth, photometric term only | median drift R (deg) | median drift t (cm) "
             "| drift / PnP's error (R / t) | 90% bootstrap interval of the ratio (R / t) | drift > PnP's error on the pair (R) | (t) | not `ok` | max start error (deg / cm) |",
             "|---|---|---|---|---|---|---|---|---|",
             f"| PnP's own error on the same {len(keys)} pairs (for scale) | {mr:.3f} | {mt:.2f} | 1 | – | – | – | – | – |"]
    per = {}
    for run, label in RUNS.items():
        f = folder / run / "results.json"
        if not f.exists():
            continue
        res = load(f)
        got = [k for k in keys if k in res]
        if len(got) < len(keys):
            label += f" ({len(got)} of {len(keys)} pairs done)"
        r = np.array([res[k]["r_err_deg"] if res[k]["r_err_deg"] is not None else np.nan for k in got])
        t = np.array([res[k]["t_err_m"] if res[k]["t_err_m"] is not None else np.nan for k in got]) * 100
        pr_, pt_ = pr[[keys.index(k) for k in got]], pt[[keys.index(k) for k in got]]
        notok = sum(res[k]["status"] != "ok" or res[k].get("extras", {}).get("direct", {}).get("status", "ok") != "ok"
                    for k in got)
        r0 = max((res[k].get("r_err_init_deg") or 0.0) for k in got)
        t0 = max((res[k].get("t_err_init_m") or 0.0) for k in got) * 100
        dr, dt = np.nanmedian(r), np.nanmedian(t)
        (rlo, rhi), (tlo, thi) = boot_ratio(r, pr_), boot_ratio(t, pt_)
        lines.append(f"| {label} | {dr:.3f} | {dt:.2f} | {dr / mr:.2f} / {dt / mt:.2f} "
                     f"| {rlo:.2f}–{rhi:.2f} / {tlo:.2f}–{thi:.2f} | {int((r > pr_).sum())} of {len(got)} "
                     f"| {int((t > pt_).sum())} of {len(got)} | {notok} | {r0:.1e} / {t0:.1e} |")
        per[run] = dict(zip(got, zip(r, t)))
    lines += paired(per, keys)
    lines += agreement(folder, pnp, keys)
    if per_pair:
        runs = list(per)
        lines += ["", "| pair | PnP error (deg / cm) | " + " | ".join(runs) + " |", "|---|---|" + "---|" * len(runs)]
        for i, k in enumerate(keys):
            cells = [f"{per[r][k][0]:.3f} / {per[r][k][1]:.2f}" if k in per[r] else "–" for r in runs]
            lines.append(f"| {k[0]} -> {k[1]} | {pr[i]:.3f} / {pt[i]:.2f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paired(per: dict, keys: list) -> list[str]:
    """Per-pair comparisons of the drifts: on how many pairs one run ends nearer the truth."""
    out = []
    for a, b in (("direct-g2000", "direct-p6"), ("direct-p6", "planar-noise"), ("direct-g2000", "planar-noise")):
        if a in per and b in per:
            ks = [k for k in keys if k in per[a] and k in per[b]]
            nr = sum(per[a][k][0] < per[b][k][0] for k in ks)  # NaN (a failed run) compares False
            nt = sum(per[a][k][1] < per[b][k][1] for k in ks)
            out.append(f"- {a} ends nearer the truth than {b} on {nr} (R) / {nt} (t) of {len(ks)} pairs")
    return [""] + out if out else []


def agreement(folder: Path, pnp: dict, keys: list) -> list[str]:
    """Where each photometric optimum lies against PnP's pose: the distance of the final pose
    started at the truth from PnP's pose (beside PnP's own distance from the truth), and, for
    the runs also started at PnP (``from-pnp/``), the distance between the two final poses."""
    rows = []
    for run, label in RUNS.items():
        f = folder / run / "results.json"
        if not f.exists():
            continue
        res = load(f)
        got = [k for k in keys if k in res and res[k]["status"] == "ok"]
        T = {k: np.array(res[k]["T_query_ref"]) for k in got}
        Tp = {k: np.array(pnp[k]["T_query_ref"]) for k in got}
        to_pnp = np.array([pose_errors_np(T[k], Tp[k]) for k in got])  # [N, (t m, r deg)]
        cell = "–"
        g = folder / "from-pnp" / run / "results.json"
        if g.exists():
            other = load(g)
            both = [k for k in got if k in other and other[k]["status"] == "ok"]
            d = np.array([pose_errors_np(T[k], np.array(other[k]["T_query_ref"])) for k in both])
            dr = np.array([other[k]["r_err_deg"] for k in both])
            dt = np.array([other[k]["t_err_m"] for k in both]) * 100
            same = int((d[:, 1] < 0.01).sum())
            cell = (f"{np.median(d[:, 1]):.3f} / {np.median(d[:, 0]) * 100:.2f} (within 0.01° on {same} of {len(both)} pairs; from PnP it ends "
                    f"{np.median(dr):.3f} / {np.median(dt):.2f} from the truth)")
        rows.append(f"| {label} | {np.median(to_pnp[:, 1]):.3f} / {np.median(to_pnp[:, 0]) * 100:.2f} "
                    f"| {cell} |")
    if not rows:
        return []
    pr = np.median([pnp[k]["r_err_deg"] for k in keys])
    pt = np.median([pnp[k]["t_err_m"] for k in keys]) * 100
    return ["", f"Where the optimum lies (medians, deg / cm; PnP's pose is {pr:.3f} / {pt:.2f} from the truth):", "",
            "| started at the truth, photometric only | final pose from PnP's pose "
            "| final pose from the truth start against the final pose from the PnP start |",
            "|---|---|---|", *rows]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/drift"))
    ap.add_argument("--per-pair", action="store_true")
    a = ap.parse_args()
    parts = [table(a.out / s, a.per_pair) for s in ("holo40", "kitchen", "synth") if (a.out / s / "pnp" / "results.json").exists()]
    text = "\n\n".join(parts) + "\n"
    (a.out / "report.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
