"""Tables of docs/results.md §3.18 from the runs of scripts/results_drift_table.sh.

Per sequence folder under --out (holo40, kitchen, synth): PnP's own error, and each run's
final error started at the truth (its drift), medians over the pairs PnP solved (a run's
failed pair counts as infinite), the ratio to PnP's median, and the pairs whose drift
exceeds PnP's own error on that pair; then the information ratio at the truth from the
`nerfels diagnose` folders under --out/diag (photometric against reprojection: the
Fisher traces' ratio over the rotation and translation blocks, and the per-axis sigma ratio,
geometric mean over the three axes; medians over the diagnosed pairs).

    python scripts/drift_table_report.py --out runs/drift-table      (writes OUT/report.md too)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

SEQS = {"holo40": "HoloLens, the 40 pairs (SIFT)", "kitchen": "redkitchen, the 60 pairs (SIFT)",
        "synth": "the demo room (320 x 240), 20 pairs, `gt` matches with 8 px noise"}
METHODS = {
    "colour": "`colour` (3 x 3 footprints)",
    "planar": "`planar` (six 32x32 patches)",
    "simulated": "`simulated` (the reference RGB-D splatted)",
    "nerfels": "`nerfels`, the shipped textured model",
    "nerfels-mlp": "`nerfels`, the `cpu-mlp` model",
    "dense": "`dense` (Open3D; photo = `term=colour`, joint = its hybrid colour + depth term)",
    "direct": "`direct`, 2000 gradient-selected px",
}
MODES = {"photo": "photometric only", "joint": "joint (photometric + reprojection)"}


def load(path: Path) -> dict | None:
    if not path.exists():
        return None
    d = json.loads(path.read_text())
    return {"complete": bool(d.get("complete")), "pairs": {(p["ref"], p["query"]): p for p in d["pairs"]}}


def errors(run: dict, keys: list) -> tuple[np.ndarray, np.ndarray, int]:
    r, t, missing = [], [], 0
    for k in keys:
        p = run["pairs"].get(k)
        if p is None:
            missing += 1
            continue
        ok = p["status"] == "ok"
        r.append(p["r_err_deg"] if ok else np.inf)
        t.append(p["t_err_m"] * 100 if ok else np.inf)
    return np.array(r), np.array(t), missing


def fell_back(p: dict) -> bool:
    """The refining stage returned its start (``extras.<stage>.status == "fallback"``)."""
    ex = p.get("extras") or {}
    return any(isinstance(ex.get(st), dict) and ex[st].get("status") == "fallback" for st in ("refine", "direct", "dense"))


def drift_table(folder: Path) -> list[str]:
    pnp = load(folder / "pnp" / "results.json")
    if pnp is None:
        return [f"({folder.name}: no PnP run yet)"]
    keys = [k for k, p in pnp["pairs"].items() if p["status"] == "ok"]
    pr, pt, _ = errors(pnp, keys)
    mr, mt = np.median(pr), np.median(pt)
    own = {k: (a, b) for k, a, b in zip(keys, pr, pt)}
    lines = [f"{SEQS.get(folder.name, folder.name)}: PnP solves {len(keys)} of {len(pnp['pairs'])} pairs; "
             f"medians over those {len(keys)}", "",
             "| started at the truth | term | pairs | median drift R (deg) | t (cm) | ratio R / t | > PnP (R) | (t) "
             "| fallback (returned the start) |",
             "|---|---|---|---|---|---|---|---|---|",
             f"| PnP's own error (for scale) | – | {len(keys)} | {mr:.3f} | {mt:.2f} | 1 / 1 | – | – | – |"]
    for m, label in METHODS.items():
        for mode, mlabel in MODES.items():
            run = load(folder / f"{m}-{mode}" / "results.json")
            if run is None:
                continue
            r, t, missing = errors(run, keys)
            if not len(r):
                continue
            done = [k for k in keys if k in run["pairs"]]
            worse_r = sum(run["pairs"][k]["status"] != "ok" or run["pairs"][k]["r_err_deg"] > own[k][0] for k in done)
            worse_t = sum(run["pairs"][k]["status"] != "ok" or run["pairs"][k]["t_err_m"] * 100 > own[k][1] for k in done)
            n = f"{len(r)}" + (f" (of {len(keys)}; partial)" if missing else "")
            # the ratio against PnP's median over the same pairs when a run is partial
            sub = [i for i, k in enumerate(keys) if k in run["pairs"]]
            sr, st = np.median(pr[sub]), np.median(pt[sub])
            fallback = sum(fell_back(run["pairs"][k]) for k in done)
            lines.append(f"| {label} | {mlabel} | {n} | {np.median(r):.3f} | {np.median(t):.2f} | "
                         f"{np.median(r) / sr:.2f} / {np.median(t) / st:.2f} | {worse_r} of {len(done)} | "
                         f"{worse_t} of {len(done)} | {fallback} |")
    return lines


def info_table(diag: Path) -> list[str]:
    """Medians over the diagnosed pairs of each sequence and method."""
    lines = ["| sequence | method | pairs | trace ratio R | trace ratio t | sigma ratio R | sigma ratio t | "
             "photometric shift R (deg) / t (cm) | reprojection shift R / t |",
             "|---|---|---|---|---|---|---|---|---|"]
    for seq in SEQS:
        for m in METHODS:
            rows = []
            for f in sorted((diag / seq / m).glob("*/diagnosis.json")):
                d = json.loads(f.read_text())
                at, ratio = d["at"]["gt"], d["ratio"]["gt"]
                try:
                    # nerfels.solve.information's ratio (photometric over reprojection): the Fisher
                    # traces of the rotation and translation blocks, and the per-axis sigma ratios
                    rows.append((float(ratio["trace_r"]), float(ratio["trace_t"]),
                                 float(np.exp(np.mean(np.log(ratio["sigma_r"])))),
                                 float(np.exp(np.mean(np.log(ratio["sigma_t"])))),
                                 float(at["terms"]["photometric"]["shift_r_deg"]),
                                 100 * float(at["terms"]["photometric"]["shift_t_m"]),
                                 float(at["terms"]["reprojection"]["shift_r_deg"]),
                                 100 * float(at["terms"]["reprojection"]["shift_t_m"])))
                except (KeyError, ValueError, TypeError) as exc:
                    print(f"warning: {f}: {exc}", file=sys.stderr)
            if rows:
                a = np.median(np.array(rows), axis=0)
                lines.append(f"| {seq} | {METHODS[m]} | {len(rows)} | {a[0]:.3g} | {a[1]:.3g} | {a[2]:.3g} | {a[3]:.3g} | "
                             f"{a[4]:.3f} / {a[5]:.2f} | {a[6]:.3f} / {a[7]:.2f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="runs/drift-table")
    args = ap.parse_args()
    out = Path(args.out)
    text = []
    for seq in SEQS:
        if (out / seq).is_dir():
            text += [f"### {seq}", ""] + drift_table(out / seq) + [""]
    if (out / "diag").is_dir():
        text += ["### information at the truth (photometric against reprojection)", ""] + info_table(out / "diag") + [""]
    report = "\n".join(text)
    print(report)
    (out / "report.md").write_text(report + "\n")


if __name__ == "__main__":
    main()
