"""How large is the truth's own error?  The N-cornered hat over a pairs file (issue 20,
docs/results.md §3.73; the fit is nerfels.eval.cornered_hat).

    python scripts/cornered_hat.py DATASET PAIRS.csv --run P=PNP/results.json [--run NAME=results.json ...] \\
        [--depth-free NAME=COLLECT.npz ...] [--pnp-of NAME=COLLECT.npz ...] \\
        [--base T,P,E_aliked,...] [--shared X~Y ...] [--extra NAME,...] [--combine P,E_aliked,...] \\
        [--metric T,P,P_aliked] [--draws 1000] --out OUT.json [--png OUT.png]
    python scripts/cornered_hat.py --table OUT.json ...     # the markdown tables of §3.73

Estimators of each pair's relative pose ``T_query_ref``:
- ``T``: the file's truth (``nearest_rigid`` of the two frames' poses, as `nerfels eval`);
- ``--run NAME=results.json``: a run's final poses (pairs whose status is ok);
- ``--depth-free NAME=COLLECT.npz`` (a `scripts/gt_floor.py collect` file: every match of
  the pair, no depth used) -> ``E_NAME``: poselib's 5-point relative pose in LO-RANSAC
  (1 px epipolar threshold) with its refinement, then `gt_check.fit_epipolar` (soft_l1 at
  1 px) on its inliers; the rotation and the translation direction only;
  (``NAME=COLLECT.npz@F``: both cameras read with fx = fy = F, for a camera error common to
  every image-based estimator, which the hat would give to the truth);
- ``--pnp-of NAME=COLLECT.npz`` -> ``P_NAME``: that file's PnP pose (its matches and the
  reference depth).

The fit: ``--base`` the estimators that identify the hat (with ``--shared`` cross terms
where two share an input), each ``--extra`` added to the base alone with the shared pairs
that name it (so a photometric end sharing the start and the depth is checked without
entering the base).  Quantities: the rotation (``log(R_X R_T^T)``, 3-d, degrees) and the
translation direction (the sphere's log map at the truth's direction, 2-d, degrees), plain
and robust, with bootstrap CIs over the pairs and leave-one-estimator-out; ``--metric``
the metric translation (cm) of the estimators named, **without** cross terms: where two of
them share the depth (P, P_NAME) this is not identified, and the truth's figure there is an
upper bound only if that shared term is positive (said in the output).

The floor: ``median |e_T|`` from the fitted ``S_T`` (Gaussian, zero mean) over PnP's median
rotation error against the truth (``--pnp``, default P), with its bootstrap CI; and the
attained route, ``--combine``: the minimum-variance combination of the named estimators,
its weights from the trimmed fit without the pair it is applied to (leave one pair out), and its median
distance to the truth.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

GOALS = {"goal 1 (0.75)": 0.75, "goal 2 (0.85)": 0.85}


def _truth(dataset: str, pairs: list[tuple[str, str]]) -> dict:
    from nerfels.data.readers import open_sequence
    from nerfels.geometry.numpy_ops import nearest_rigid, relative_pose

    seq = open_sequence(dataset)
    return {p: relative_pose(nearest_rigid(seq[p[0]].T_world_cam), nearest_rigid(seq[p[1]].T_world_cam)) for p in pairs}


def _run(path: str) -> dict:
    recs = json.loads(Path(path).read_text())["pairs"]
    return {(r["ref"], r["query"]): np.asarray(r["T_query_ref"], np.float64)
            for r in recs if r["status"] == "ok" and r.get("T_query_ref") is not None}


def _collect_pairs(path: str) -> dict:
    z = np.load(path)
    out = {}
    for k in range(int(z["n"])):
        pre = f"p{k}_"
        if pre + "T_gt" not in z.files:
            continue
        d = {key[len(pre):]: z[key] for key in z.files if key.startswith(pre)}
        out[tuple(str(x) for x in d["names"])] = d
    return out


def _camera(K: np.ndarray) -> dict:
    return {"model": "PINHOLE", "width": int(round(2 * K[0, 2] + 1)), "height": int(round(2 * K[1, 2] + 1)),
            "params": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])]}


def depth_free(d: dict, threshold_px: float = 1.0) -> tuple[np.ndarray | None, dict]:
    """The relative pose of one collect pair's matches, depth-free (module docstring)."""
    import poselib

    from nerfels.eval.gt_check import fit_epipolar, sampson_residuals

    xr, xq = d["all_xy_ref"].astype(np.float64), d["all_xy_query"].astype(np.float64)
    if len(xr) < 8:
        return None, {"reason": f"{len(xr)} matches"}
    pose, info = poselib.estimate_relative_pose(xr, xq, _camera(d["K_ref"]), _camera(d["K_query"]),
                                                {"max_epipolar_error": threshold_px, "seed": 0}, {})
    T0 = np.eye(4)
    T0[:3, :3], T0[:3, 3] = pose.R, pose.t
    inl = np.asarray(info["inliers"], bool)
    if inl.sum() < 8:
        return None, {"reason": f"{int(inl.sum())} inliers"}
    fit = fit_epipolar(xr[inl], xq[inl], d["K_ref"], d["K_query"], T0)
    s = sampson_residuals(xr[inl], xq[inl], d["K_ref"], d["K_query"], fit.T)
    return fit.T, {"n_matches": int(len(xr)), "n_inliers": int(inl.sum()), "sigma_r_deg": fit.sigma_r_deg,
                   "median_abs_sampson_px": float(np.median(np.abs(s)))}


def _coords(poses: dict, names: list[str], pairs: list, kind: str) -> dict:
    from nerfels.eval import cornered_hat as ch

    T = np.stack([poses["T"][p] for p in pairs])
    out = {}
    for n in names:
        X = np.stack([poses[n][p] for p in pairs])
        if kind == "rotation":
            out[n] = ch.rotation_coordinates(X[:, :3, :3], T[:, :3, :3])
        elif kind == "direction":
            out[n] = ch.direction_coordinates(X[:, :3, 3], T[:, :3, 3])
        else:  # metric translation, cm
            out[n] = 100.0 * (X[:, :3, 3] - T[:, :3, 3])
    return out


def _summary(coords: dict, shared: list, draws: int, seed: int, robust: bool, floor_of: str | None,
             ratio_to: str | None = None) -> dict:
    from nerfels.eval import cornered_hat as ch

    fit = ch.fit_hat(coords, shared, robust)
    boots = ch.bootstrap(coords, shared, robust, draws, seed)
    out = fit.to_dict()
    out["ci_total"] = {k: ch.interval([b.total(k) for b in boots]) for k in fit.names}
    out["ci_sd"] = {k: [ch.interval([b.sd(k)[i] for b in boots]) for i in range(len(fit.sd(k)))] for k in fit.names}
    out["ci_cross_total"] = {"~".join(s): ch.interval([b.cross_total(s) for b in boots]) for s in fit.shared}
    if ratio_to is not None:  # each estimator's own error over PnP's in the same fit, with its CI
        out["own_over"] = {k: fit.total(k) / fit.total(ratio_to) for k in fit.names}
        out["ci_own_over"] = {k: ch.interval([b.total(k) / b.total(ratio_to) for b in boots]) for k in fit.names}
    loo = ch.leave_one_out(coords, shared, robust)
    out["leave_one_out_total"] = {drop: ({k: f.total(k) for k in f.names} if f is not None else None) for drop, f in loo.items()}
    # each estimator's median error: against the file truth (observed), and its own (Gaussian from S_X)
    out["median_vs_truth"] = {k: float(np.median(np.linalg.norm(coords[k] - coords["T"], axis=1))) for k in fit.names if k != "T"}
    out["median_own"] = {k: ch.median_norm(fit.covariances[k]) for k in fit.names}
    if floor_of is not None and floor_of in coords:
        d = coords[floor_of] - coords["T"]
        fr = ch.floor_ratio(fit.covariances["T"], d)
        rng = np.random.default_rng(seed)
        n = len(d)
        ratios, model = [], []
        key = tuple(sorted(("T", floor_of), key=list(fit.names).index))
        for b in boots[: min(draws, 1000)]:
            idx = rng.integers(0, n, n)  # an independent resample for the denominator
            m_T = ch.median_norm(b.covariances["T"], samples=20_000)
            ratios.append(m_T / float(np.median(np.linalg.norm(d[idx], axis=1))))
            model.append(m_T / ch.median_norm(b.observed[key], samples=20_000))
        fr["ci_ratio"] = ch.interval(ratios)
        # the same ratio with both medians Gaussian, the denominator from the observed Cov(d_PT): tails
        # that inflate a covariance then inflate both sides alike
        fr["ratio_gaussian"] = fr["median_truth_error"] / ch.median_norm(fit.observed[key])
        fr["ci_ratio_gaussian"] = ch.interval(model)
        # the factor on PnP's own error an estimator needs to reach each goal against this truth
        fr["required_scale"], fr["ci_required_scale"] = {}, {}
        for name, g in GOALS.items():
            fr["required_scale"][name] = ch.required_scale(fit.covariances["T"], fit.covariances[floor_of], g)
            fr["ci_required_scale"][name] = ch.interval([
                ch.required_scale(b.covariances["T"], b.covariances[floor_of], g, samples=10_000) for b in boots[:200]])
        fr["pnp_own_median"] = out["median_own"][floor_of]
        fr["pnp_own_over_vs_truth"] = fr["pnp_own_median"] / fr["median_pnp_vs_truth"]
        out["floor"] = fr
    return out


def _variants(coords: dict, shared: list, draws: int, seed: int, floor_of: str | None, pairs: list,
              ratio_to: str | None = None) -> dict:
    """The plain, robust (MAD) and trimmed (plain on the pairs no difference flags) fits."""
    from nerfels.eval import cornered_hat as ch

    bad = ch.outlier_pairs(coords)
    out = {"plain": _summary(coords, shared, draws, seed, False, floor_of, ratio_to),
           "robust": _summary(coords, shared, draws, seed, True, floor_of, ratio_to),
           "trimmed": _summary({k: v[~bad] for k, v in coords.items()}, shared, draws, seed, False, floor_of, ratio_to)}
    out["trimmed"]["dropped"] = ["->".join(p) for p, b in zip(pairs, bad) if b]
    return out


def _combined(coords: dict, shared: list, use: list[str], against: str, seed: int, draws: int) -> dict:
    """The leave-one-pair-out minimum-variance combination of ``use`` (weights from the trimmed
    fit without the pair) and its distance to T."""
    from nerfels.eval import cornered_hat as ch

    n = len(coords["T"])
    x = np.empty_like(coords[use[0]])
    good = ~ch.outlier_pairs(coords)  # the weights from the trimmed fit
    for i in range(n):
        keep = good & (np.arange(n) != i)
        fit = ch.fit_hat({k: v[keep] for k, v in coords.items()}, shared)
        xi, _ = ch.combine({k: v[i:i + 1] for k, v in coords.items()}, fit, use)
        x[i] = xi[0]
    dist = np.linalg.norm(x - coords["T"], axis=1)
    den = np.linalg.norm(coords[against] - coords["T"], axis=1)
    rng = np.random.default_rng(seed)
    r = []
    for _ in range(draws):
        idx = rng.integers(0, n, n)
        r.append(float(np.median(dist[idx]) / np.median(den[idx])))
    _, w = ch.combine(coords, ch.fit_hat({k: v[good] for k, v in coords.items()}, shared), use)
    return {"use": use, "median_vs_truth": float(np.median(dist)), "median_pnp_vs_truth": float(np.median(den)),
            "ratio": float(np.median(dist) / np.median(den)), "ci_ratio": ch.interval(r),
            "nearer_than_pnp": int(np.sum(dist < den)), "n": int(n),
            "weights_trace_over_d": {u: float(np.trace(w[i]) / w.shape[1]) for i, u in enumerate(use)}}


def _png(path: str, res: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rot = res["rotation"]["base"]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for j, (label, key) in enumerate((("plain", "plain"), ("robust (1.4826 MAD)", "robust"), ("trimmed", "trimmed"))):
        s = rot[key]
        names = s["names"]
        x = np.arange(len(names)) + (j - 1) * 0.27
        v = [s["total"][k] for k in names]
        lo = [v[i] - s["ci_total"][k][0] for i, k in enumerate(names)]
        hi = [s["ci_total"][k][1] - v[i] for i, k in enumerate(names)]
        ax[0].bar(x, v, 0.27, yerr=[lo, hi], capsize=3, label=label)
    ax[0].set_xticks(np.arange(len(names)), names, rotation=30)
    ax[0].axhline(0, color="k", lw=0.5)
    ax[0].set_ylabel("own rotation error sqrt(trace S), deg (95% CI)")
    ax[0].legend()
    ax[0].set_title(f"{res['label']}: each estimator's own error ({rot['plain']['n_pairs']} pairs)")
    fl = [(k, rot[k]["floor"]) for k in ("plain", "robust", "trimmed") if "floor" in rot[k]]
    ys = [f["ratio"] for _, f in fl]
    err = [[f["ratio"] - f["ci_ratio"][0] for _, f in fl], [f["ci_ratio"][1] - f["ratio"] for _, f in fl]]
    ax[1].errorbar(range(len(fl)), ys, yerr=err, fmt="o", capsize=4, label="floor: median|e_T| / median|PnP - T|")
    if "combined" in res["rotation"]:
        c = res["rotation"]["combined"]
        ax[1].errorbar([len(fl)], [c["ratio"]], yerr=[[c["ratio"] - c["ci_ratio"][0]], [c["ci_ratio"][1] - c["ratio"]]],
                       fmt="s", capsize=4, label="attained: combination of " + "+".join(c["use"]))
    for name, v in GOALS.items():
        ax[1].axhline(v, ls="--", lw=1, color="r" if v < 0.8 else "m", label=name)
    ax[1].set_xticks(range(len(fl) + 1), [k for k, _ in fl] + ["combined"])
    ax[1].set_ylabel("ratio to PnP's median rotation error vs the truth")
    ax[1].set_ylim(0, 1.2)
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _ci(s: dict, k: str, key: str = "ci_total") -> str:
    lo, hi = s[key][k]
    return f"({lo:+.3f} to {hi:+.3f})"


def table(path: str) -> str:
    """The markdown tables of one output (docs/results.md §3.73)."""
    r = json.loads(Path(path).read_text())
    L = [f"**{r['label']}** ({r['n_pairs']} pairs with every estimator; {r['draws']} bootstrap draws)", ""]
    for kind, unit in (("rotation", "deg"), ("direction", "deg")):
        b = r[kind]["base"]
        pl, rb, tr = b["plain"], b["robust"], b["trimmed"]
        L += [f"{kind}: each estimator's own error, sqrt(trace S) ({unit}; 95% CI), the base fit "
              f"(dof {pl['dof']} a matrix entry; misfit rms {pl['residual_rms']:.3f} plain, {rb['residual_rms']:.3f} robust, "
              f"{tr['residual_rms']:.3f} trimmed; trimmed drops {len(tr['dropped'])} pairs: {', '.join(tr['dropped'])})", "",
              "| estimator | plain | robust (MAD) | trimmed | per-axis sd, trimmed | median vs the file truth | median own error (Gaussian, trimmed) | T without it (robust; trimmed) |",
              "|---|---|---|---|---|---|---|---|"]
        for k in pl["names"]:
            lr, lt = rb["leave_one_out_total"].get(k), tr["leave_one_out_total"].get(k)
            L.append(f"| {k} | {pl['total'][k]:+.3f} {_ci(pl, k)} | {rb['total'][k]:+.3f} {_ci(rb, k)} | "
                     f"{tr['total'][k]:+.3f} {_ci(tr, k)} | "
                     + " / ".join(f"{v:+.3f}" for v in tr["sd"][k]) + " | "
                     + (f"{pl['median_vs_truth'][k]:.3f}" if k in pl["median_vs_truth"] else "–") + " | "
                     + f"{tr['median_own'][k]:.3f} | " + (f"{lr['T']:+.3f}; {lt['T']:+.3f}" if lr and lt and "T" in lr else "–") + " |")
        L.append("")
        L.append("shared terms, signed sqrt(trace S_XY): " + "; ".join(
            f"{k} {v:+.3f} {_ci(tr, k, 'ci_cross_total')} trimmed (robust {rb['cross_total'][k]:+.3f}, plain {pl['cross_total'][k]:+.3f})"
            for k, v in tr["cross_total"].items()))
        L.append("")
        if "floor" in pl:
            L += [f"| the floor ({kind}) | median \\|e_T\\| (deg, Gaussian) | PnP's median vs the truth (deg) | ratio (95% CI) | both Gaussian (95% CI) | PnP's own median (deg, Gaussian) | own error needed for goal 1, x PnP's own | for goal 2 |",
                  "|---|---|---|---|---|---|---|---|"]
            for name, s in (("plain", pl), ("robust", rb), ("trimmed", tr)):
                f = s["floor"]
                L.append(f"| {name} | {f['median_truth_error']:.3f} | {f['median_pnp_vs_truth']:.3f} | **{f['ratio']:.2f}x** "
                         f"({f['ci_ratio'][0]:.2f}–{f['ci_ratio'][1]:.2f}) | {f['ratio_gaussian']:.2f}x "
                         f"({f['ci_ratio_gaussian'][0]:.2f}–{f['ci_ratio_gaussian'][1]:.2f}) | {f['pnp_own_median']:.3f} | "
                         + " | ".join(f"{f['required_scale'][g]:.2f} ({f['ci_required_scale'][g][0]:.2f}–{f['ci_required_scale'][g][1]:.2f})"
                                      for g in GOALS) + " |")
            L.append("")
        if "combined" in r[kind]:
            c = r[kind]["combined"]
            L += [f"attained ({kind}): the combination {'+'.join(c['use'])} (weights fitted without the pair; mean weight "
                  + ", ".join(f"{u} {w:.2f}" for u, w in c["weights_trace_over_d"].items())
                  + f"): median {c['median_vs_truth']:.3f} {unit} from the truth against PnP's {c['median_pnp_vs_truth']:.3f}, "
                  f"**{c['ratio']:.2f}x** ({c['ci_ratio'][0]:.2f}–{c['ci_ratio'][1]:.2f}), nearer on {c['nearer_than_pnp']} of {c['n']}", ""]
        ends = [k for k in r[kind] if k.startswith("with_")]
        if ends:
            L += [f"{kind}: each photometric end added to the base alone, with its shared terms (trimmed (95% CI); robust)", "",
                  "| end | its own error | PnP's own error in that fit | own / PnP's own (95% CI; robust) | T in that fit | its median vs the file truth | shared terms (trimmed) | misfit rms (trimmed) |",
                  "|---|---|---|---|---|---|---|---|"]
            for e in ends:
                tr2, rb2 = r[kind][e]["trimmed"], r[kind][e]["robust"]
                x = e[len("with_"):]
                P = r.get("pnp_name", "P")
                L.append(f"| {x} | {tr2['total'][x]:+.3f} {_ci(tr2, x)}; {rb2['total'][x]:+.3f} | "
                         f"{tr2['total'][P]:+.3f} {_ci(tr2, P)}; {rb2['total'][P]:+.3f} | "
                         f"**{tr2['own_over'][x]:.2f}x** ({tr2['ci_own_over'][x][0]:.2f}–{tr2['ci_own_over'][x][1]:.2f}); {rb2['own_over'][x]:.2f}x | "
                         f"{tr2['total']['T']:+.3f}; {rb2['total']['T']:+.3f} | "
                         f"{r[kind][e]['plain']['median_vs_truth'][x]:.3f} | "
                         + ", ".join(f"{k} {v:+.3f}" for k, v in tr2["cross_total"].items() if x in k.split("~")) +
                         f" | {tr2['residual_rms']:.3f} (drops {len(tr2['dropped'])}) |")
            L.append("")
    if "metric" in r:
        pl, rb, tr = r["metric"]["plain"], r["metric"]["robust"], r["metric"]["trimmed"]
        L += ["metric translation (cm), no cross terms (" + r["metric"]["note"] + f"; trimmed drops {len(tr['dropped'])})", "",
              "| estimator | plain | robust | trimmed | median vs the file truth |", "|---|---|---|---|---|"]
        for k in pl["names"]:
            L.append(f"| {k} | {pl['total'][k]:+.3f} {_ci(pl, k)} | {rb['total'][k]:+.3f} {_ci(rb, k)} | {tr['total'][k]:+.3f} {_ci(tr, k)} | "
                     + (f"{pl['median_vs_truth'][k]:.3f}" if k in pl["median_vs_truth"] else "–") + " |")
        L.append("")
    return "\n".join(L)


def main(argv: list[str]) -> int:
    if argv[:1] == ["--table"]:
        for path in argv[1:]:
            print(table(path))
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("dataset")
    p.add_argument("pairs")
    p.add_argument("--run", action="append", default=[], help="NAME=results.json")
    p.add_argument("--depth-free", action="append", default=[], help="NAME=COLLECT.npz: the estimator E_NAME")
    p.add_argument("--pnp-of", action="append", default=[], help="NAME=COLLECT.npz: the estimator P_NAME")
    p.add_argument("--base", default=None, help="comma-separated estimators of the identifying fit (default: all but --extra)")
    p.add_argument("--shared", action="append", default=[], help="X~Y: a declared shared input (a cross term)")
    p.add_argument("--extra", default="", help="comma-separated estimators each added to the base alone")
    p.add_argument("--combine", default="", help="comma-separated estimators of the attained combination")
    p.add_argument("--metric", default="", help="comma-separated estimators of the metric-translation hat (no cross terms)")
    p.add_argument("--pnp", default="P", help="the estimator the floor's ratio is against")
    p.add_argument("--draws", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--label", default=None)
    p.add_argument("--out", required=True)
    p.add_argument("--png", default=None)
    a = p.parse_args(argv)
    if Path(a.out).exists():
        raise SystemExit(f"{a.out} exists; remove it first")
    if a.draws < 100:
        raise SystemExit(f"--draws must be at least 100, got {a.draws}")

    with open(a.pairs) as f:
        pairs_all = [(r["ref"], r["query"]) for r in csv.DictReader(f)]
    poses: dict[str, dict] = {"T": _truth(a.dataset, pairs_all)}
    info: dict[str, dict] = {}
    for spec in a.run:
        name, _, path = spec.partition("=")
        poses[name] = _run(path)
    for spec in a.pnp_of:
        name, _, path = spec.partition("=")
        poses["P_" + name] = {k: np.asarray(d["T_pnp"], np.float64) for k, d in _collect_pairs(path).items()}
    for spec in a.depth_free:
        name, _, path = spec.partition("=")
        path, _, focal = path.partition("@")  # NAME=COLLECT.npz@F: both cameras read with fx = fy = F
        est, inf = {}, {}
        for k, d in _collect_pairs(path).items():
            if k not in set(pairs_all):
                continue
            if focal:
                d = dict(d)
                for key in ("K_ref", "K_query"):
                    d[key] = d[key].astype(np.float64).copy()
                    d[key][0, 0] = d[key][1, 1] = float(focal)
            T, inf[k] = depth_free(d)
            if T is not None:
                est[k] = T
        poses["E_" + name], info["E_" + name] = est, inf
    extras = [x for x in a.extra.split(",") if x]
    base = a.base.split(",") if a.base else [k for k in poses if k not in extras]
    unknown = [k for k in base + extras if k not in poses]
    if unknown:
        raise SystemExit(f"unknown estimator(s) {unknown}; have {sorted(poses)}")
    shared = [tuple(s.split("~")) for s in a.shared]
    for s in shared:
        if len(s) != 2 or any(x not in poses for x in s):
            raise SystemExit(f"--shared {'~'.join(s)}: expected X~Y with X, Y among {sorted(poses)}")
    names = base + extras
    pairs = [q for q in pairs_all if all(q in poses[n] and np.all(np.isfinite(poses[n][q])) for n in names)]
    dropped = {n: sum(q not in poses[n] for q in pairs_all) for n in names}
    print(f"{len(pairs)} of {len(pairs_all)} pairs have every estimator; missing per estimator: {dropped}", flush=True)

    res: dict = {"label": a.label or Path(a.out).stem, "pnp_name": a.pnp, "dataset": a.dataset, "pairs_file": a.pairs,
                 "n_pairs": len(pairs), "missing": dropped, "base": base, "extra": extras,
                 "shared": ["~".join(s) for s in shared], "draws": a.draws,
                 "depth_free_info": {k: {f"{r}->{q}": v for (r, q), v in inf.items()} for k, inf in info.items()}}
    for kind in ("rotation", "direction"):
        block = {}
        sh_base = [s for s in shared if all(x in base for x in s)]
        c = _coords(poses, base, pairs, kind)
        block["base"] = _variants(c, sh_base, a.draws, a.seed, a.pnp, pairs)
        for x in extras:
            sh = sh_base + [s for s in shared if x in s and all(y in base + [x] for y in s)]
            cx = _coords(poses, base + [x], pairs, kind)
            block["with_" + x] = _variants(cx, sh, a.draws, a.seed, None, pairs, a.pnp)
        use = [u for u in a.combine.split(",") if u]
        if use:
            block["combined"] = _combined(c, sh_base, use, a.pnp, a.seed, a.draws)
        res[kind] = block
    metric = [m for m in a.metric.split(",") if m]
    if metric:
        c = _coords(poses, metric, pairs, "metric")
        res["metric"] = _variants(c, [], a.draws, a.seed, None, pairs)
        res["metric"]["note"] = ("no cross terms: where two of these share the depth the truth's figure is "
                                 "S_T + S_shared, an upper bound on S_T only if the shared term is positive")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1))
    if a.png:
        _png(a.png, res)
    r = res["rotation"]["base"]
    for rb in ("plain", "robust", "trimmed"):
        s = r[rb]
        print(f"rotation {rb}: " + ", ".join(f"{k} {s['total'][k]:.3f} ({s['ci_total'][k][0]:.3f}-{s['ci_total'][k][1]:.3f})"
                                              for k in s["names"]) + f"; residual {s['residual_rms']:.3f} deg")
        if "floor" in s:
            f = s["floor"]
            print(f"  floor {f['median_truth_error']:.3f} / {f['median_pnp_vs_truth']:.3f} = {f['ratio']:.2f}x "
                  f"({f['ci_ratio'][0]:.2f}-{f['ci_ratio'][1]:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
