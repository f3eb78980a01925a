"""What the per-frame focal fits of docs/results.md §3.66 say: the fitted scales against what a
frame's focus could follow, and the held-out residual that a per-frame correction leaves.

    python scripts/pframe_analysis.py scales DATA.npz FRAMES.json DATASET [--json OUT.json]
        per focal model of FRAMES.json (``scripts/gt_calibrate.py frames --frame-focal ... --json``):
        each frame's scale (the mean over the folds' fits; their spread across folds), the even /
        odd halves' agreement, and Spearman's rho of the scale against the frame's median scene
        depth (its depth map), its time (frame number) and the rigid fit's correction along the
        view (the mode a focal scale and a pose share)
    python scripts/pframe_analysis.py residuals DATA.npz FRAMES.json [--model NAME ...] [--bins 4] [--json OUT.json]
        every held-out pair read with its fold's fit (``none``: the file's truth): its chi2 against
        the frame gap, the baseline and the rotation; and every match pooled: the median |Sampson|
        at the corrected truth and at the pair's own epipolar optimum in bins of the query row
        (a rolling shutter), the radius from the principal point (distortion, focal) and the
        reference depth (the lifted point's z)

    python scripts/pframe_analysis.py compare FRAMES.json [--baseline rotation+translation]
        each model's held-out chi2 against the baseline's pair by pair: lower on how many, the sign
        test, the median ratio; the rotation from the optimum and the optimum's own residual alike

DATA.npz: ``scripts/gt_floor.py collect``'s file (the one FRAMES.json was fitted on: its pairs in
the same order, pair i in fold i mod FOLDS).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _load(data: str, frames_json: str):
    import json

    from gt_calibrate import load_pairs  # scripts/gt_calibrate.py: the pairs as frames' fits read them

    pairs, K = load_pairs(data)
    js = json.loads(Path(frames_json).read_text())
    if "fold_fits" not in js:
        raise SystemExit(f"{frames_json}: no fold_fits (run scripts/gt_calibrate.py frames --frame-focal ... --json)")
    z = np.load(data, allow_pickle=False)
    pts = {}
    for k in range(int(z["n"])):
        pre = f"p{k}_"
        if pre + "T_gt" in z:
            pts[tuple(str(x) for x in z[pre + "names"])] = np.asarray(z[pre + "points"], np.float64)
    return pairs, K, js, pts


def _spearman(x, y) -> tuple[float, float]:
    from scipy.stats import spearmanr

    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) < 3 or np.std(x) == 0 or np.std(y) == 0:
        return math.nan, math.nan
    r = spearmanr(x, y)
    return float(r.statistic), float(r.pvalue)


def scales(a: argparse.Namespace) -> int:
    from nerfels.data.readers import open_sequence

    pairs, K, js, _ = _load(a.data, a.frames)
    fits = js["fold_fits"]
    frames = sorted({x for p in pairs for x in (p.ref, p.query)})
    seq = open_sequence(a.dataset)
    depth = {}
    for n in frames:
        d = np.asarray(seq[n].depth, np.float64)
        depth[n] = float(np.median(d[d > 0]))
    time = {n: float(re.findall(r"\d+", n)[-1]) if re.findall(r"\d+", n) else math.nan for n in frames}
    rigid = fits.get("rotation+translation")
    tz = ({n: float(np.mean([f[n]["xi"][5] for f in rigid if n in f])) for n in frames} if rigid else None)
    out = {"frames": frames, "depth_m": [depth[n] for n in frames], "time": [time[n] for n in frames]}
    print(f"{len(frames)} frames; median scene depth {np.median(list(depth.values())):.2f} m "
          f"({min(depth.values()):.2f}..{max(depth.values()):.2f})\n")
    print("| model | axis | mean | sd over frames | range | sd across folds (median) | even vs odd halves: Pearson (p) "
          "| rho with depth (p) | rho with time (p) | rho with the rigid fit's t_z (p) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, folds in fits.items():
        if not folds or folds[0][next(iter(folds[0]))]["focal"] is None:
            continue
        halves = js.get("focal_halves_joint", {}).get(name, {})
        rows = {}
        for k, axis in enumerate(("fx", "fy")):
            per = {n: [f[n]["focal"][k] for f in folds if n in f] for n in frames}
            mean = np.array([np.mean(per[n]) for n in frames])
            sd_f = np.median([np.std(per[n]) for n in frames])
            rd, pd = _spearman(mean, [depth[n] for n in frames])
            rt, pt = _spearman(mean, [time[n] for n in frames])
            rz, pz = _spearman(mean, [tz[n] for n in frames]) if tz else (math.nan, math.nan)
            hp, hpp = halves.get(f"pearson_{axis}", math.nan), halves.get(f"p_{axis}", math.nan)
            print(f"| {name} | {axis} | {100 * mean.mean():+.2f}% | {100 * mean.std():.2f}% | {100 * mean.min():+.2f} … "
                  f"{100 * mean.max():+.2f}% | {100 * sd_f:.2f}% | {hp:+.2f} ({hpp:.2g}) | {rd:+.2f} ({pd:.2g}) | "
                  f"{rt:+.2f} ({pt:.2g}) | {rz:+.2f} ({pz:.2g}) |")
            rows[axis] = {"scale": mean.tolist(), "sd_folds": float(sd_f), "rho_depth": [rd, pd], "rho_time": [rt, pt],
                          "rho_rigid_tz": [rz, pz], "halves_pearson": [hp, hpp]}
            if name.endswith("scale"):
                break  # one scale on fx and fy: the fy row is the fx row
        out[name] = rows
    if a.json:
        from nerfels.jsonio import write_json

        write_json(Path(a.json), out)
    return 0


def _held_out(pairs, js, name: str, cam):
    """``(pair, corrected pair)`` for every held-out pair under ``name``'s fold fits (``none``:
    the file's truth), the frames script's folds (pair i in fold i mod folds); a focal fit's pair
    is read through ``cam`` (its keypoints rescaled to the camera's ``K``)."""
    from nerfels.eval.gt_calibrate import FrameFit

    folds = int(js.get("config", {}).get("folds", 5))
    fits = js["fold_fits"]
    ref = fits[next(iter(fits))]  # any model's folds: the frames each fold's fit saw
    for k in range(len(ref)):
        for i, p in enumerate(pairs):
            if i % folds != k or p.ref not in ref[k] or p.query not in ref[k]:
                continue
            if name == "none":
                yield p, p
                continue
            f = fits[name][k]
            focal = None if f[p.ref]["focal"] is None else {n: np.array(v["focal"]) for n, v in f.items()}
            ff = FrameFit({n: np.array(v["xi"]) for n, v in f.items()}, 0.0, 0, 0, "", focal,
                          cam if focal is not None else None)
            yield p, ff.corrected(p)


def residuals(a: argparse.Namespace) -> int:
    from nerfels.eval.gt_calibrate import CameraModel
    from nerfels.eval.gt_check import fit_epipolar, pose_floor, sampson_residuals
    from nerfels.geometry.numpy_ops import pose_errors_np

    pairs, K, js, pts = _load(a.data, a.frames)
    cam = CameraModel.from_K(K)
    frames = sorted({x for p in pairs for x in (p.ref, p.query)})
    pos = {n: i for i, n in enumerate(frames)}
    models = a.model or ["none", "rotation+translation"] + [m for m in js["fold_fits"] if "focal" in m]
    out = {}
    for name in models:
        per_pair, match = [], []
        for p, c in _held_out(pairs, js, name, cam):
            T = c.T_traj
            fit = fit_epipolar(c.xy_ref, c.xy_query, K, K, T)
            fl = pose_floor(fit, T, lambda TT: sampson_residuals(c.xy_ref, c.xy_query, K, K, TT))
            r_t = np.abs(sampson_residuals(c.xy_ref, c.xy_query, K, K, T))
            r_o = np.abs(sampson_residuals(c.xy_ref, c.xy_query, K, K, fit.T))
            t_m, r_deg = pose_errors_np(T, np.eye(4))
            per_pair.append({"ref": p.ref, "query": p.query, "gap": pos[p.query] - pos[p.ref], "chi2": fl.chi2,
                             "baseline_m": float(t_m), "rotation_deg": float(r_deg), "n": len(r_t)})
            xq = p.xy_query  # the observed pixels (rows, radii of the image as taken)
            radius = np.hypot(xq[:, 0] - K[0, 2], xq[:, 1] - K[1, 2])
            match.append(np.column_stack([xq[:, 1], radius, pts[(p.ref, p.query)][:, 2], r_t, r_o]))
        m = np.concatenate(match)
        chi = np.array([q["chi2"] for q in per_pair])
        print(f"\n{name}: {len(per_pair)} held-out pairs, {len(m)} matches; median chi2 {np.median(chi):.1f}")
        print("| frame gap (samples) | pairs | median chi2 | over the 95% point |")
        print("|---|---|---|---|")
        for g in sorted({q["gap"] for q in per_pair}):
            c = np.array([q["chi2"] for q in per_pair if q["gap"] == g])
            print(f"| {g} | {len(c)} | {np.median(c):.1f} | {int(np.sum(c > 11.0705))} |")
        corr = {k: _spearman(chi, [q[k] for q in per_pair]) for k in ("gap", "baseline_m", "rotation_deg", "n")}
        print("Spearman rho of a pair's chi2 with: " + "; ".join(f"{k} {r:+.2f} (p {pv:.2g})" for k, (r, pv) in corr.items()))
        bins = {}
        for col, label in ((0, "query row (px)"), (1, "radius from the principal point (px)"), (2, "reference depth (m)")):
            edges = np.quantile(m[:, col], np.linspace(0, 1, a.bins + 1))
            print(f"| {label} | matches | median \\|Sampson\\| at the truth (px) | at the optimum (px) | ratio |")
            print("|---|---|---|---|---|")
            rows = []
            for b in range(a.bins):
                sel = (m[:, col] >= edges[b]) & ((m[:, col] < edges[b + 1]) if b < a.bins - 1 else True)
                mt, mo = float(np.median(m[sel, 3])), float(np.median(m[sel, 4]))
                print(f"| {edges[b]:.2f} … {edges[b + 1]:.2f} | {int(sel.sum())} | {mt:.3f} | {mo:.3f} | {mt / mo:.2f} |")
                rows.append([float(edges[b]), float(edges[b + 1]), int(sel.sum()), mt, mo])
            bins[label] = rows
        out[name] = {"pairs": per_pair, "chi2_rho": corr, "bins": bins}
    if a.json:
        from nerfels.jsonio import write_json

        write_json(Path(a.json), out)
    return 0


def compare(a: argparse.Namespace) -> int:
    """Each model's held-out chi2 against the baseline model's, pair by pair (FRAMES.json's
    per-pair figures): on how many pairs lower, the two-sided sign test, the median ratio."""
    import json

    from scipy.stats import binomtest

    js = json.loads(Path(a.frames).read_text())
    base = {(f["ref"], f["query"]): f for f in js[a.baseline]}
    print(f"| model, against {a.baseline} | pairs | chi2 lower on | sign p | median chi2 ratio | rotation from the optimum "
          f"lower on | optimum's \\|Sampson\\| lower on (median ratio) |")
    print("|---|---|---|---|---|---|---|")
    for name, figs in js.items():
        if name == a.baseline or not isinstance(figs, list) or not figs or "chi2" not in figs[0]:
            continue
        both = [(f, base[(f["ref"], f["query"])]) for f in figs if (f["ref"], f["query"]) in base]
        lo = sum(f["chi2"] < b["chi2"] for f, b in both)
        ties = sum(f["chi2"] == b["chi2"] for f, b in both)
        n = len(both) - ties
        pv = binomtest(lo, n).pvalue if n else math.nan
        ratio = np.median([f["chi2"] / b["chi2"] for f, b in both])
        rl = sum(f["r_deg"] < b["r_deg"] for f, b in both)
        ol = sum(f["median_px_best"] < b["median_px_best"] for f, b in both)
        orat = np.median([f["median_px_best"] / b["median_px_best"] for f, b in both])
        print(f"| {name} | {len(both)} | {lo} | {pv:.2g} | {ratio:.2f} | {rl} | {ol} ({orat:.3f}) |")
    return 0


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("scales")
    s.add_argument("data")
    s.add_argument("frames")
    s.add_argument("dataset")
    s.add_argument("--json", default=None)
    r = sub.add_parser("residuals")
    r.add_argument("data")
    r.add_argument("frames")
    r.add_argument("--model", action="append", default=[], help="a model of FRAMES.json, or none (default: all)")
    r.add_argument("--bins", type=int, default=4)
    r.add_argument("--json", default=None)
    c = sub.add_parser("compare")
    c.add_argument("frames")
    c.add_argument("--baseline", default="rotation+translation")
    a = p.parse_args(argv)
    if a.cmd == "residuals" and not 2 <= a.bins <= 20:
        raise SystemExit(f"--bins must be 2..20, got {a.bins}")
    return {"scales": scales, "residuals": residuals, "compare": compare}[a.cmd](a)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
