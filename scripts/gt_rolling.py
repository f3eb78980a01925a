"""Is the ground truth's disagreement with the matches rolling shutter?  (issue 20 item 5,
docs/results.md §3.37; the model: nerfels.eval.rolling_shutter.)  Over the files of
``scripts/gt_floor.py collect``:

    python scripts/gt_rolling.py split CALIB.npz HELD.npz [--json F] [--bootstrap 50]
        one global readout time tau (frames of the frame numbers) fitted with the truth fixed
        on CALIB's pairs (those sharing no frame with a HELD pair; --drop-from held: HELD's
        pairs sharing a frame with a CALIB pair are left out instead), for the reference row at
        the image centre, at the first row, and free (tau and a common offset); then on
        HELD's pairs, at tau = 0 and at each fitted tau: the median |Sampson| at the truth and
        at the matches' own optimum under the model, the truth's chi2 against it (5 dof), the
        pairs over the 95% point and the rotation distance
    python scripts/gt_rolling.py profile DATA.npz [--taus -0.1:0.25:0.05]
        the truth's evidence removed: for each tau, every pair's relative pose refitted under
        the model (rs_floor), the robust cost per match and the median |Sampson| at those
        optima (a rolling shutter in the images lowers them at its tau whatever the truth's
        error), and the truth's chi2 and rotation distance against them
    python scripts/gt_rolling.py pnp DATA.npz --tau T
        what a readout of tau does to PnP's pose (its reprojection optimum from PnP, 6 dof,
        gt_check.fit_reprojection; the lifted points read as the reference camera at the
        rows' times), per pair against the truth: global shutter; the reference lifted with
        its per-row pose (the trajectory's, known on the map side); and both frames' rows
        modelled, the query's motion taken from the trajectory (what no method has at test
        time: the bound) or estimated with the pose (6-dof velocity, 12 parameters) with
        its formal sigma against the trajectory's velocity
    python scripts/gt_rolling.py jitter CALIB.npz HELD.npz [--prior 0.1]
        a timing error per frame instead (the truth of each frame re-read at its own t_f +
        delta_f, fit_frame_offsets) fitted on CALIB's pairs (those not also in HELD) and tested
        on HELD's pairs whose two frames CALIB's pairs saw: a per-frame lag, unlike a global
        one or a rolling shutter, is a free error of each frame's pose along its own motion
    python scripts/gt_rolling.py scan DATA.npz [DATA2.npz ...] [--taus -0.5:0.5:0.02] [--png F]
        the median over the pairs of the median |Sampson| at the truth, and the robust cost
        per match, for each tau (centre row; --axis cols: a column readout)

The image size is read from the file's dataset (its first frame) unless ``--size W,H``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

CHI2_95_5DOF = 11.0705


def _size(z, override: str | None) -> tuple[int, int]:
    if override:
        w, h = (int(x) for x in override.split(","))
        return w, h
    from nerfels.data.readers import open_sequence

    f = open_sequence(str(z["dataset"]))[0]
    return int(f.rgb.shape[1]), int(f.rgb.shape[0])


def load_pairs(path: str, size: str | None = None, exclude_frames: set[str] | None = None,
               focal: float | None = None) -> list:
    """``collect``'s pairs (PnP's inliers) as ``RSPair``s; pairs with a frame in
    ``exclude_frames`` left out; ``focal``: the colour fx = fy the pixels are read with
    (``gt_floor.py --focal``; default the file's K)."""
    from nerfels.eval.rolling_shutter import make_pair

    z = np.load(path)
    wh = _size(z, size)
    names = [str(x) for x in z["names"]]
    out = []
    for k in range(int(z["n"])):
        pre = f"p{k}_"
        if pre + "T_gt" not in z:
            continue
        ref, query = (str(x) for x in z[pre + "names"])
        if exclude_frames and ({ref, query} & exclude_frames):
            continue
        Ks = [z[pre + "K_ref"].astype(np.float64).copy(), z[pre + "K_query"].astype(np.float64).copy()]
        if focal is not None:
            for K in Ks:
                K[0, 0] = K[1, 1] = focal
        p = make_pair(z[pre + "xy_ref"], z[pre + "xy_query"], Ks[0], Ks[1], z["times"],
                      z["poses"], names, ref, query, wh)
        if not np.allclose(p.T_gt, z[pre + "T_gt"], atol=1e-8):
            raise SystemExit(f"{path}: pair {ref}->{query}: the trajectory's relative pose is not the file's T_gt")
        out.append(p)
    return out


def _frames(path: str) -> set[str]:
    z = np.load(path)
    return {str(x) for k in z.files if k.endswith("_names") and k[:-6] + "_T_gt" in z for x in z[k]}


def _robust_cost(r: np.ndarray) -> float:  # soft_l1 at 1 px, per residual
    r = r[np.isfinite(r)]
    return float(np.mean(2 * (np.sqrt(1 + r ** 2) - 1)))


def evaluate(pairs, tau: float, mode: str, offset: float = 0.0, axis: str = "rows",
             frame_offsets: dict[str, float] | None = None) -> dict:
    """The truth under the model at ``tau`` against each pair's optimum under it
    (``frame_offsets``: a time offset per frame instead of the common ``offset``)."""
    from nerfels.eval.rolling_shutter import _v0_for, rs_floor, rs_sampson_residuals

    recs, r_best, r_gt = [], [], []
    for p in pairs:
        v0 = _v0_for(mode, p.size, axis)
        o_r, o_q = (frame_offsets[p.ref], frame_offsets[p.query]) if frame_offsets else (offset, offset)
        fit, fl = rs_floor(p, tau, v0, o_r, axis, offset_query=o_q)
        r_best.append(rs_sampson_residuals(p, tau, v0, o_r, fit.T, axis, o_q))
        r_gt.append(rs_sampson_residuals(p, tau, v0, o_r, None, axis, o_q))
        recs.append({"ref": p.ref, "query": p.query, "n": len(p.xy_ref), **fl.to_dict()})
    med = lambda k: float(np.median([r[k] for r in recs]))  # noqa: E731
    return {"tau": tau, "mode": mode, "offset": offset, "axis": axis, "pairs": len(recs),
            "median_px": med("median_px"), "median_px_best": med("median_px_best"), "chi2": med("chi2"),
            "over_95": int(sum(r["chi2"] > CHI2_95_5DOF for r in recs)), "r_deg": med("r_deg"),
            "sigma_r_deg": med("sigma_r_deg"), "excess_r_deg": med("excess_r_deg"),
            "delta_cost": med("delta_cost"),
            "robust_cost": _robust_cost(np.concatenate(r_gt)),
            "robust_cost_best": _robust_cost(np.concatenate(r_best)), "per_pair": recs}


def split(a: argparse.Namespace) -> int:
    from nerfels.eval.rolling_shutter import fit_tau

    if a.drop_from == "calib":  # the calibration pairs sharing a frame with a held-out pair are left out
        held = load_pairs(a.held, a.size, focal=a.focal)
        calib = load_pairs(a.calib, a.size, exclude_frames=_frames(a.held), focal=a.focal)
    elif a.drop_from == "held":  # the held-out pairs sharing a frame with a calibration pair are left out
        calib = load_pairs(a.calib, a.size, focal=a.focal)
        held = load_pairs(a.held, a.size, exclude_frames=_frames(a.calib), focal=a.focal)
    else:
        calib, held = load_pairs(a.calib, a.size, focal=a.focal), load_pairs(a.held, a.size, focal=a.focal)
    print(f"calibration: {len(calib)} pairs of {a.calib}; held out: {len(held)} pairs of {a.held} (pairs sharing a "
          f"frame with the other set dropped from: {a.drop_from}); image {calib[0].size[0]}x{calib[0].size[1]}\n",
          flush=True)
    rng = np.random.default_rng(0)
    fits = {}
    print("| fit on the calibration pairs | tau (frames) | formal sigma | bootstrap sigma (pairs) | offset (frames) "
          "| v0 (row) | residual scale (px) |")
    print("|---|---|---|---|---|---|---|")
    for mode, axis in (("centre", "rows"), ("first", "rows"), ("free", "rows"), ("centre", "cols")):
        f = fit_tau(calib, mode, axis=axis)
        boot = []
        for _ in range(a.bootstrap):
            idx = rng.integers(0, len(calib), len(calib))
            boot.append(fit_tau([calib[i] for i in idx], mode, axis=axis, tau0=f.tau).tau)
        sb = float(np.std(boot, ddof=1)) if len(boot) > 1 else math.nan
        fits[(mode, axis)] = (f, sb)
        print(f"| {mode}{'' if axis == 'rows' else ' (columns)'} | {f.tau:+.4f} | {f.sigma_tau:.4f} | {sb:.4f} | "
              f"{f.offset:+.4f} ± {f.sigma_offset:.4f} | {f.v0:.0f} | {f.scale_px:.3f} |", flush=True)
    # the held-out pairs' own fit (what they would say alone)
    own = fit_tau(held, "centre")
    # one pair at a time (centre row, the truth fixed): a readout common to the camera reads alike on every pair
    per = [fit_tau([p], "centre") for p in held]
    f_c = fits[("centre", "rows")][0]
    q = np.percentile([f.tau for f in per], [25, 50, 75])
    near = sum(abs(f.tau - f_c.tau) <= 2 * f.sigma_tau for f in per)
    print(f"\n(the held-out pairs' own fit, centre row: tau = {own.tau:+.4f} ± {own.sigma_tau:.4f}; one pair at a time: "
          f"quartiles {q[0]:+.3f} / {q[1]:+.3f} / {q[2]:+.3f} frames, {near} of {len(per)} within 2 formal sigma "
          f"(median {np.median([f.sigma_tau for f in per]):.3f}) of the calibration's {f_c.tau:+.4f})\n")
    rows = [("global shutter (tau = 0)", evaluate(held, 0.0, "centre"))]
    for (mode, axis), (f, _) in fits.items():
        rows.append((f"{mode}{'' if axis == 'rows' else ' (columns)'}, tau = {f.tau:+.4f}",
                     evaluate(held, f.tau, mode, f.offset, axis)))
    print("| held-out pairs, the truth under | median \\|Sampson\\| at the truth (px) | at the matches' optimum (px) "
          "| robust cost per match: at the truth / at the optima | rotation from the optimum (deg) | its sigma (deg) | excess (deg) | chi2 (5 dof) "
          "| pairs over the 95% point |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, e in rows:
        print(f"| {name} | {e['median_px']:.3f} | {e['median_px_best']:.3f} | {e['robust_cost']:.4f} / {e['robust_cost_best']:.4f} | "
              f"{e['r_deg']:.3f} | {e['sigma_r_deg']:.3f} | {e['excess_r_deg']:.3f} | {e['chi2']:.1f} | "
              f"{e['over_95']} of {e['pairs']} |", flush=True)
    if a.json:
        from nerfels.atomic import atomic_write

        with atomic_write(a.json) as fh:
            json.dump({"calib": a.calib, "held": a.held, "n_calib": len(calib),
                       "fits": [{**f.to_dict(), "axis": ax, "bootstrap_sigma": sb}
                                for (m, ax), (f, sb) in fits.items()],
                       "held_own_fit": own.to_dict(), "held_per_pair": [f.to_dict() for f in per], "held_out": [{"name": n, **e} for n, e in rows]}, fh, indent=1)
    return 0


def scan(a: argparse.Namespace) -> int:
    from nerfels.eval.gt_check import scan_minimum
    from nerfels.eval.rolling_shutter import median_abs_at_truth, stacked_residuals

    lo, hi, step = (float(x) for x in a.taus.split(":"))
    taus = np.round(np.arange(lo, hi + step / 2, step), 6)
    curves = {}
    for path in a.data:
        pairs = load_pairs(path, a.size, focal=a.focal)
        med = [median_abs_at_truth(pairs, t, a.mode, 0.0, a.axis) for t in taus]
        cost = [_robust_cost(stacked_residuals(pairs, t, a.mode, 0.0, a.axis)) for t in taus]
        b_med, _ = scan_minimum(taus, lambda x: med[int(np.argmin(np.abs(taus - x)))])
        b_cost, _ = scan_minimum(taus, lambda x: cost[int(np.argmin(np.abs(taus - x)))])
        curves[path] = (med, cost)
        print(f"{path}: {len(pairs)} pairs; reference row {a.mode}, readout along {a.axis}; minimum of the median "
              f"|Sampson| at tau = {b_med:+.3f} frames, of the robust cost at {b_cost:+.3f}")
    print("\n| tau (frames) | " + " | ".join(f"{Path(p).stem}: median \\|Sampson\\| (px) / robust cost" for p in a.data)
          + " |")
    print("|---|" + "---|" * len(a.data))
    for i, t in enumerate(taus):
        print(f"| {t:+.3f} | " + " | ".join(f"{curves[p][0][i]:.4f} / {curves[p][1][i]:.4f}" for p in a.data) + " |")
    if a.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        for p in a.data:
            ax[0].plot(taus, curves[p][0], label=Path(p).stem)
            ax[1].plot(taus, curves[p][1], label=Path(p).stem)
        ax[0].set_ylabel("median |Sampson| at the truth (px)")
        ax[1].set_ylabel("soft_l1 (1 px) cost per match")
        for x in ax:
            x.set_xlabel(f"readout time tau (frames; reference row: {a.mode}, along {a.axis})")
            x.axvline(0, color="grey", lw=0.5)
            x.legend()
        fig.tight_layout()
        fig.savefig(a.png, dpi=100)
        print(f"\nwrote {a.png}")
    return 0


def profile(a: argparse.Namespace) -> int:
    from nerfels.eval.rolling_shutter import _v0_for, rs_floor, rs_sampson_residuals

    lo, hi, step = (float(x) for x in a.taus.split(":"))
    taus = np.round(np.arange(lo, hi + step / 2, step), 6)
    pairs = load_pairs(a.data, a.size, focal=a.focal)
    print(f"{a.data}: {len(pairs)} pairs; reference row {a.mode}, along {a.axis}; each pair's pose refitted at each tau\n")
    print("| tau (frames) | robust cost per match at the optima | median \\|Sampson\\| at the optima (px) | "
          "the truth: median \\|Sampson\\| (px) | rotation from the optimum (deg) | chi2 (5 dof) | pairs over the 95% point |")
    print("|---|---|---|---|---|---|---|")
    out = []
    for t in taus:
        r_opt, med_opt, med_gt, rd, chi = [], [], [], [], []
        for p in pairs:
            v0 = _v0_for(a.mode, p.size, a.axis)
            fit, fl = rs_floor(p, float(t), v0, 0.0, a.axis)
            r_opt.append(rs_sampson_residuals(p, float(t), v0, 0.0, fit.T, a.axis))
            med_opt.append(fl.median_px_best)
            med_gt.append(fl.median_px)
            rd.append(fl.r_deg)
            chi.append(fl.chi2)
        row = {"tau": float(t), "cost_opt": _robust_cost(np.concatenate(r_opt)), "median_px_best": float(np.median(med_opt)),
               "median_px_gt": float(np.median(med_gt)), "r_deg": float(np.median(rd)), "chi2": float(np.median(chi)),
               "over_95": int(sum(c > CHI2_95_5DOF for c in chi))}
        out.append(row)
        print(f"| {t:+.3f} | {row['cost_opt']:.4f} | {row['median_px_best']:.4f} | {row['median_px_gt']:.3f} | "
              f"{row['r_deg']:.3f} | {row['chi2']:.1f} | {row['over_95']} of {len(pairs)} |", flush=True)
    from nerfels.eval.gt_check import scan_minimum

    best, _ = scan_minimum(taus, lambda x: out[int(np.argmin(np.abs(taus - x)))]["cost_opt"])
    print(f"\nminimum of the robust cost at the optima: tau = {best:+.3f} frames")
    if a.json:
        from nerfels.atomic import atomic_write

        with atomic_write(a.json) as fh:
            json.dump(out, fh, indent=1)
    return 0


def pnp(a: argparse.Namespace) -> int:
    from scipy.optimize import least_squares

    from nerfels.eval.gt_check import _fit, reprojection_residuals, robust_scale
    from nerfels.eval.rolling_shutter import _v0_for, row_times, se3_exp_batch
    from nerfels.geometry.numpy_ops import pose_errors_np

    z = np.load(a.data)
    pairs = load_pairs(a.data, a.size, focal=a.focal)
    pts = {}
    for k in range(int(z["n"])):
        pre = f"p{k}_"
        if pre + "T_gt" in z:
            pts[tuple(str(x) for x in z[pre + "names"])] = (z[pre + "points"], z[pre + "T_pnp"])
    tau = a.tau
    rows = []
    for p in pairs:
        P, T_pnp = pts[(p.ref, p.query)]
        v0 = _v0_for(a.mode, p.size, "rows")
        dr = row_times(p.xy_ref, tau, v0, p.size)
        dq = row_times(p.xy_query, tau, v0, p.size)
        E_r = se3_exp_batch(p.motion_ref.twist(dr))
        P_rs = np.einsum("nij,nj->ni", E_r[:, :3, :3], P) + E_r[:, :3, 3]  # in the reference camera at row v0
        gs = _fit(lambda T: reprojection_residuals(P, p.xy_query, p.K_query, T).ravel(), T_pnp, "reprojection", 1.0, 6)
        ra = _fit(lambda T: reprojection_residuals(P_rs, p.xy_query, p.K_query, T).ravel(), T_pnp, "reprojection", 1.0, 6)

        def query_rows(T, A):  # the query camera at each match's row, its velocity A (twist per frame)
            Eq_inv = se3_exp_batch(-dq[:, None] * A[None])
            Q = np.einsum("ij,nj->ni", T[:3, :3], P_rs) + T[:3, 3]
            Q = np.einsum("nij,nj->ni", Eq_inv[:, :3, :3], Q) + Eq_inv[:, :3, 3]
            with np.errstate(invalid="ignore", divide="ignore"):
                uv = Q[:, :2] / Q[:, 2:3]
            K = p.K_query
            r = np.stack([K[0, 0] * uv[:, 0] + K[0, 2], K[1, 1] * uv[:, 1] + K[1, 2]], 1) - p.xy_query
            return np.where(np.isfinite(r), r, 0.0).ravel()

        A_true = p.motion_query.A
        rb = _fit(lambda T: query_rows(T, A_true), T_pnp, "reprojection", 1.0, 6)
        # the velocity estimated with the pose: 12 parameters from the start (PnP, zero velocity)
        from nerfels.eval.gt_check import _params_to_pose

        def fun(x):
            return query_rows(_params_to_pose(x[:6], T_pnp, "reprojection", None), x[6:])

        res = least_squares(fun, np.zeros(12), loss="soft_l1", f_scale=1.0, x_scale=np.r_[[1e-3] * 6, [0.05] * 6],
                            xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=400)
        x = res.x
        r = fun(x)
        sc = robust_scale(r)
        J = np.stack([(fun(x + 1e-7 * e) - fun(x - 1e-7 * e)) / 2e-7 for e in np.eye(12)], 1)
        cov = sc ** 2 * np.linalg.pinv(J.T @ J)
        T_c = _params_to_pose(x[:6], T_pnp, "reprojection", None)
        sig_w = math.degrees(math.sqrt(max(np.trace(cov[6:9, 6:9]), 0.0)))
        rows.append({"ref": p.ref, "query": p.query, "n": len(P),
                     "gs": pose_errors_np(gs.T, p.T_gt), "ref_rows": pose_errors_np(ra.T, p.T_gt),
                     "both_known": pose_errors_np(rb.T, p.T_gt), "both_estimated": pose_errors_np(T_c, p.T_gt),
                     "pnp": pose_errors_np(T_pnp, p.T_gt),
                     "speed_deg": math.degrees(float(np.linalg.norm(A_true[:3]))),
                     "vel_est_deg": math.degrees(float(np.linalg.norm(x[6:9]))), "vel_sigma_deg": sig_w,
                     "vel_err_deg": math.degrees(float(np.linalg.norm(x[6:9] - A_true[:3])))})
    med = lambda k, i: float(np.median([r[k][i] for r in rows]))  # noqa: E731
    print(f"{a.data}: {len(rows)} pairs (median {np.median([r['n'] for r in rows]):.0f} PnP inliers), tau = {tau:+.4f} "
          f"frames, reference row {a.mode}; errors against the truth (its pose at row v0), medians\n")
    print("| pose | rotation error (deg) | translation error (cm) | pairs nearer the truth than global shutter R / t |")
    print("|---|---|---|---|")
    for k, name in (("pnp", "PnP (RANSAC + its refinement, from the file)"), ("gs", "reprojection optimum, global shutter"),
                    ("ref_rows", "the reference lifted with its per-row pose"),
                    ("both_known", "and the query's rows with the trajectory's velocity (bound)"),
                    ("both_estimated", "and the query's velocity estimated with the pose (12 dof)")):
        nr = sum(r[k][1] < r["gs"][1] for r in rows)
        nt = sum(r[k][0] < r["gs"][0] for r in rows)
        print(f"| {name} | {med(k, 1):.3f} | {100 * med(k, 0):.2f} | {nr} / {nt} of {len(rows)} |")
    print(f"\nthe query's rotation speed (trajectory) median {np.median([r['speed_deg'] for r in rows]):.2f} deg/frame; "
          f"estimated with the pose: median {np.median([r['vel_est_deg'] for r in rows]):.2f} deg/frame, its error "
          f"{np.median([r['vel_err_deg'] for r in rows]):.2f}, formal sigma {np.median([r['vel_sigma_deg'] for r in rows]):.2f} "
          f"deg/frame (median over the pairs)")
    if a.json:
        from nerfels.atomic import atomic_write

        with atomic_write(a.json) as fh:
            json.dump(rows, fh, indent=1)
    return 0


def jitter(a: argparse.Namespace) -> int:
    from nerfels.eval.rolling_shutter import fit_frame_offsets

    held_all = load_pairs(a.held, a.size, focal=a.focal)
    keys = {(p.ref, p.query) for p in held_all}
    calib = [p for p in load_pairs(a.calib, a.size, focal=a.focal) if (p.ref, p.query) not in keys]
    offs = fit_frame_offsets(calib, prior_frames=a.prior)
    held = [p for p in held_all if p.ref in offs and p.query in offs]
    d = np.array(list(offs.values()))
    seen = {}
    for p in calib:
        for f in (p.ref, p.query):
            seen[f] = seen.get(f, 0) + 1
    multi = np.array([offs[f] for f, n in seen.items() if n >= 3])
    q = np.percentile(d, [25, 50, 75])
    print(f"calibration: {len(calib)} pairs of {a.calib} (those not in {a.held}), {len(offs)} frames; prior sigma "
          f"{a.prior} frames; the offsets' quartiles {q[0]:+.4f} / {q[1]:+.4f} / {q[2]:+.4f} frames, median |delta| "
          f"{np.median(np.abs(d)):.4f}; over the {len(multi)} frames seen by 3+ pairs: median |delta| "
          f"{np.median(np.abs(multi)) if len(multi) else math.nan:.4f}\nheld out: {len(held)} of {len(held_all)} pairs "
          f"of {a.held} (both frames seen by the calibration)\n", flush=True)
    from nerfels.eval.rolling_shutter import rs_sampson_residuals

    def cost(ps, o):
        return _robust_cost(np.concatenate([rs_sampson_residuals(p, 0.0, p.size[1] / 2, o.get(p.ref, 0.0), None, "rows",
                                                                 o.get(p.query, 0.0)) for p in ps]))

    print(f"(in sample, the calibration pairs' robust cost at the truth: {cost(calib, {}):.4f} at the file's times, "
          f"{cost(calib, offs):.4f} at the fitted offsets)\n")
    # the same frame's offset read by different pairs, one pair at a time: a timing error of the frame reads alike
    est: dict[str, list[float]] = {}
    for p in calib:
        o = fit_frame_offsets([p], prior_frames=a.prior)
        for f in (p.ref, p.query):
            est.setdefault(f, []).append(o[f])
    a_, b_ = [], []
    for f, v in est.items():
        for i in range(0, len(v) - 1, 2):
            a_.append(v[i])
            b_.append(v[i + 1])
    if len(a_) > 2:
        from scipy.stats import pearsonr, spearmanr

        pr, pp = pearsonr(a_, b_)
        sr, _ = spearmanr(a_, b_)
        print(f"one pair at a time: {len(a_)} couples of estimates of the same frame by two pairs; Pearson {pr:+.2f} "
              f"(p = {pp:.3f}), Spearman {sr:+.2f}; median |delta| {np.median(np.abs(a_ + b_)):.4f} frames\n")
    rows = [("the file's times", evaluate(held, 0.0, "centre")),
            ("each frame re-read at its fitted offset", evaluate(held, 0.0, "centre", frame_offsets=offs))]
    print("| held-out pairs, the truth at | median \\|Sampson\\| at the truth / at the optima (px) | robust cost at the truth "
          "/ at the optima | rotation from the optimum (deg) | excess (deg) | chi2 (5 dof) | pairs over the 95% point |")
    print("|---|---|---|---|---|---|---|")
    for name, e in rows:
        print(f"| {name} | {e['median_px']:.3f} / {e['median_px_best']:.3f} | {e['robust_cost']:.4f} / "
              f"{e['robust_cost_best']:.4f} | {e['r_deg']:.3f} | {e['excess_r_deg']:.3f} | {e['chi2']:.1f} | "
              f"{e['over_95']} of {e['pairs']} |", flush=True)
    g0, g1 = rows[0][1], rows[1][1]
    gap = g0["robust_cost"] - g0["robust_cost_best"]
    print(f"\ngap closed: {(g0['robust_cost'] - g1['robust_cost']) / gap:.0%} of the robust cost's")
    if a.json:
        from nerfels.atomic import atomic_write

        with atomic_write(a.json) as fh:
            json.dump({"offsets": offs, "n_calib": len(calib), "held_out": [{"name": n, **e} for n, e in rows]}, fh,
                      indent=1)
    return 0


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("split")
    s.add_argument("calib")
    s.add_argument("held")
    s.add_argument("--drop-from", default="calib", choices=["calib", "held", "none"],
                   help="which set loses its pairs that share a frame with the other (default: calib)")
    s.add_argument("--bootstrap", type=int, default=50)
    s.add_argument("--json", default=None)
    c = sub.add_parser("scan")
    c.add_argument("data", nargs="+")
    c.add_argument("--taus", default="-0.5:0.5:0.02")
    c.add_argument("--mode", default="centre", choices=["centre", "first"])
    c.add_argument("--axis", default="rows", choices=["rows", "cols"])
    c.add_argument("--png", default=None)
    r = sub.add_parser("profile")
    r.add_argument("data")
    r.add_argument("--taus", default="-0.1:0.25:0.05")
    r.add_argument("--mode", default="centre", choices=["centre", "first"])
    r.add_argument("--axis", default="rows", choices=["rows", "cols"])
    r.add_argument("--json", default=None)
    q = sub.add_parser("pnp")
    q.add_argument("data")
    q.add_argument("--tau", type=float, required=True)
    q.add_argument("--mode", default="centre", choices=["centre", "first"])
    q.add_argument("--json", default=None)
    j = sub.add_parser("jitter")
    j.add_argument("calib")
    j.add_argument("held")
    j.add_argument("--prior", type=float, default=0.1, help="the offsets' prior sigma (frames)")
    j.add_argument("--json", default=None)
    for x in (s, c, r, q, j):
        x.add_argument("--size", default=None, help="W,H of the images (default: the dataset's first frame)")
        x.add_argument("--focal", type=float, default=None, help="the colour fx = fy (default: the file's K)")
    a = p.parse_args(argv)
    return {"split": split, "scan": scan, "profile": profile, "pnp": pnp, "jitter": jitter}[a.cmd](a)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
