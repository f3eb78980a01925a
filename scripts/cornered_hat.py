"""How large is the truth's own error?  The N-cornered hat over a pairs file (issue 20,
docs/results.md §3.73; the fit is nerfels.eval.cornered_hat).

    python scripts/cornered_hat.py DATASET PAIRS.csv --run P=PNP/results.json [--run NAME=results.json ...] \\
        [--depth-free NAME=COLLECT.npz ...] [--pnp-of NAME=COLLECT.npz ...] \\
        [--base T,P,E_aliked,...] [--shared X~Y ...] [--extra NAME,...] [--combine P,E_aliked,...] \\
        [--metric T,P,P_aliked] [--draws 1000] --out OUT.json [--png OUT.png]

Estimators of each pair's relative pose ``T_query_ref``:
- ``T``: the file's truth (``nearest_rigid`` of the two frames' poses, as `nerfels eval`);
- ``--run NAME=results.json``: a run's final poses (pairs whose status is ok);
- ``--depth-free NAME=COLLECT.npz`` (a `scripts/gt_floor.py collect` file: every match of
  the pair, no depth used) -> ``E_NAME``: poselib's 5-point relative pose in LO-RANSAC
  (1 px epipolar threshold) with its refinement, then `gt_check.fit_epipolar` (soft_l1 at
  1 px) on its inliers; the rotation and the translation direction only;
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
its weights fitted without the pair it is applied to (leave one pair out), and its median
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


def _summary(coords: dict, shared: list, draws: int, seed: int, robust: bool, floor_of: str | None) -> dict:
    from nerfels.eval import cornered_hat as ch

    fit = ch.fit_hat(coords, shared, robust)
    boots = ch.bootstrap(coords, shared, robust, draws, seed)
    out = fit.to_dict()
    out["ci_total"] = {k: ch.interval([b.total(k) for b in boots]) for k in fit.names}
    out["ci_sd"] = {k: [ch.interval([b.sd(k)[i] for b in boots]) for i in range(len(fit.sd(k)))] for k in fit.names}
    out["ci_cross_total"] = {"~".join(s): ch.interval([b.cross_total(s) for b in boots]) for s in fit.shared}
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
        ratios = []
        for b in boots[: min(draws, 1000)]:
            idx = rng.integers(0, n, n)  # an independent resample for the denominator
            ratios.append(ch.median_norm(b.covariances["T"], samples=20_000) /
                          float(np.median(np.linalg.norm(d[idx], axis=1))))
        fr["ci_ratio"] = ch.interval(ratios)
        fr["pnp_own_median"] = out["median_own"][floor_of]
        fr["pnp_own_over_vs_truth"] = fr["pnp_own_median"] / fr["median_pnp_vs_truth"]
        out["floor"] = fr
    return out


def _combined(coords: dict, shared: list, use: list[str], against: str, seed: int, draws: int) -> dict:
    """The leave-one-pair-out minimum-variance combination of ``use`` and its distance to T."""
    from nerfels.eval import cornered_hat as ch

    n = len(coords["T"])
    x = np.empty_like(coords[use[0]])
    for i in range(n):
        keep = np.arange(n) != i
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
    _, w = ch.combine(coords, ch.fit_hat(coords, shared), use)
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
    for j, (label, key) in enumerate((("plain", "plain"), ("robust (1.4826 MAD)", "robust"))):
        s = rot[key]
        names = s["names"]
        x = np.arange(len(names)) + (j - 0.5) * 0.35
        v = [s["total"][k] for k in names]
        lo = [v[i] - s["ci_total"][k][0] for i, k in enumerate(names)]
        hi = [s["ci_total"][k][1] - v[i] for i, k in enumerate(names)]
        ax[0].bar(x, v, 0.35, yerr=[lo, hi], capsize=3, label=label)
    ax[0].set_xticks(np.arange(len(names)), names, rotation=30)
    ax[0].axhline(0, color="k", lw=0.5)
    ax[0].set_ylabel("own rotation error sqrt(trace S), deg (95% CI)")
    ax[0].legend()
    ax[0].set_title(f"{res['label']}: each estimator's own error ({rot['plain']['n_pairs']} pairs)")
    fl = [(k, rot[k]["floor"]) for k in ("plain", "robust") if "floor" in rot[k]]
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


def main(argv: list[str]) -> int:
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
        est, inf = {}, {}
        for k, d in _collect_pairs(path).items():
            if k not in set(pairs_all):
                continue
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

    res: dict = {"label": a.label or Path(a.out).stem, "dataset": a.dataset, "pairs_file": a.pairs,
                 "n_pairs": len(pairs), "missing": dropped, "base": base, "extra": extras,
                 "shared": ["~".join(s) for s in shared], "draws": a.draws,
                 "depth_free_info": {k: {f"{r}->{q}": v for (r, q), v in inf.items()} for k, inf in info.items()}}
    for kind in ("rotation", "direction"):
        block = {}
        sh_base = [s for s in shared if all(x in base for x in s)]
        c = _coords(poses, base, pairs, kind)
        block["base"] = {rb: _summary(c, sh_base, a.draws, a.seed, rb == "robust", a.pnp if kind == "rotation" else None)
                         for rb in ("plain", "robust")}
        for x in extras:
            sh = sh_base + [s for s in shared if x in s and all(y in base + [x] for y in s)]
            cx = _coords(poses, base + [x], pairs, kind)
            block["with_" + x] = {rb: _summary(cx, sh, a.draws, a.seed, rb == "robust", None) for rb in ("plain", "robust")}
        use = [u for u in a.combine.split(",") if u]
        if use:
            block["combined"] = _combined(c, sh_base, use, a.pnp, a.seed, a.draws)
        res[kind] = block
    metric = [m for m in a.metric.split(",") if m]
    if metric:
        c = _coords(poses, metric, pairs, "metric")
        res["metric"] = {rb: _summary(c, [], a.draws, a.seed, rb == "robust", None) for rb in ("plain", "robust")}
        res["metric"]["note"] = ("no cross terms: where two of these share the depth the truth's figure is "
                                 "S_T + S_shared, an upper bound on S_T only if the shared term is positive")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1))
    if a.png:
        _png(a.png, res)
    r = res["rotation"]["base"]
    for rb in ("plain", "robust"):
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
