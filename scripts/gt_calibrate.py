"""Calibrate the camera against the ground truth (issue 20 item 5, docs/results.md §3.38):
global camera parameters fitted with the truth's poses fixed on one set of pairs, judged on
held-out pairs (nerfels.eval.gt_calibrate).

    python scripts/gt_calibrate.py ablation CALIB.npz HELDOUT.npz [--variants none,f,c,k,xr,X,all]
        [--exclude pairs|frames|none] [--reverse] [--inliers pnp|all] [--json OUT.json]

    python scripts/gt_calibrate.py frames DATA.npz [--folds 5 --max-folds N] [--no-rotation-only] [--prior-r-deg 1 --prior-t-m 0.02] [--fx F --fy F]
        a pose correction per frame (nerfels.eval.gt_calibrate.fit_frame_corrections), rotation
        only and rotation + translation, cross-validated over the pairs: the truth of each
        fold's pairs corrected by the other folds' fit, against the matches
        --focal-per-frame [--prior-s 0.02] [--no-pose-baseline] [--no-focal-pose]: a focal scale per frame instead or
        beside (nerfels.eval.gt_calibrate.fit_frame_focal; autofocus), and the scales fitted on the
        even- and odd-numbered pairs compared per frame (Pearson)
        --frame-focal scale[,xy] [--prior-focal 0.01] [--no-pose-baseline]: the rigid correction and beside it
        the same solve with each frame's focal length freed (fit_frame_corrections(focal=...):
        one scale on fx and fy, or fx and fy apart; the shared Gauss-Newton solve); every fold's
        corrections and scales, and the scales of the even / odd halves of the pairs, in --json

CALIB / HELDOUT: ``scripts/gt_floor.py collect`` files.  ``--exclude`` drops from the
calibration set the pairs of HELDOUT (``pairs``) or every pair sharing a frame with HELDOUT
(``frames``, the default); ``--reverse`` swaps the roles (calibrate on HELDOUT, judge on
what is left of CALIB).  A variant is ``none`` (the file's camera) or groups joined by
``+`` (``f`` fx, fy; ``c`` cx, cy; ``k`` k1, k2; ``xr`` / ``xt`` the hand-eye extrinsic's
rotation / translation; ``X`` = ``xr+xt``; ``all`` = every group).  Per variant: the
fitted parameters with their formal and pair-clustered sigmas and the condition number,
and on the held-out pairs the median |Sampson| at the corrected truth, at the matches'
epipolar optimum refit under the same camera, the corrected truth's rotation from it,
its chi2 (5 dof) and the pairs over the 95% point.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ALIASES = {"X": ("xr", "xt"), "all": ("f", "c", "k", "xr", "xt")}


def load_pairs(path: str, inliers: str = "pnp"):
    """The pairs of a ``gt_floor.py collect`` file as CalibPair, and the file's K."""
    from nerfels.eval.gt_calibrate import CalibPair

    if not Path(path).is_file():
        raise SystemExit(f"{path}: file not found (a scripts/gt_floor.py collect output expected)")
    try:
        z = np.load(path, allow_pickle=False)
        n = int(z["n"])
    except (OSError, ValueError, KeyError) as e:
        raise SystemExit(f"{path}: not a scripts/gt_floor.py collect file ({e})") from None
    out, K = [], None
    for k in range(n):
        pre = f"p{k}_"
        if pre + "T_gt" not in z:
            continue
        ref, query = (str(x) for x in z[pre + "names"])
        if inliers == "pnp":
            xr, xq = z[pre + "xy_ref"], z[pre + "xy_query"]
        elif inliers == "all":
            xr, xq = z[pre + "all_xy_ref"], z[pre + "all_xy_query"]
        else:
            raise SystemExit(f"--inliers must be pnp or all, got {inliers!r}")
        Kp = np.asarray(z[pre + "K_ref"], np.float64)
        if not np.allclose(Kp, z[pre + "K_query"]):
            raise SystemExit(f"{path}: pair {ref}->{query}: K_ref != K_query (one camera expected)")
        if K is None:
            K = Kp
        elif not np.allclose(K, Kp):
            raise SystemExit(f"{path}: pair {ref}->{query}: K differs from the first pair's")
        out.append(CalibPair(np.asarray(xr, np.float64), np.asarray(xq, np.float64),
                             np.asarray(z[pre + "T_gt"], np.float64), ref, query))
    if K is None:
        raise SystemExit(f"{path}: no pair with a ground truth")
    return out, K


def groups_of(variant: str) -> list[str]:
    if variant == "none":
        return []
    gs: list[str] = []
    for g in variant.split("+"):
        for x in ALIASES.get(g, (g,)):
            if x not in gs:
                gs.append(x)
    return gs


def _fmt_params(fit, base) -> str:
    v, s, sc = fit.camera.values(), fit.sigmas(), fit.sigmas(True)
    b = base.values()
    parts = []
    for n in fit.names:
        if n.startswith("xr"):
            parts.append(f"{n} {math.degrees(v[n]):+.3f}° ± {math.degrees(s[n]):.3f} ({math.degrees(sc[n]):.3f})")
        elif n.startswith("xt"):
            parts.append(f"{n} {100 * v[n]:+.2f} cm ± {100 * s[n]:.2f} ({100 * sc[n]:.2f})")
        elif n.startswith("k"):
            parts.append(f"{n} {v[n]:+.4f} ± {s[n]:.4f} ({sc[n]:.4f})")
        else:
            parts.append(f"{n} {v[n]:.2f} ({v[n] - b[n]:+.2f}) ± {s[n]:.2f} ({sc[n]:.2f})")
    return "; ".join(parts) if parts else "–"


def ablation(a: argparse.Namespace) -> int:
    from nerfels.eval.gt_calibrate import CameraModel, evaluate_camera, fit_camera

    calib, K = load_pairs(a.calib, a.inliers)
    held, K2 = load_pairs(a.heldout, a.inliers)
    if not np.allclose(K, K2):
        raise SystemExit(f"{a.calib} and {a.heldout}: different K")
    if a.exclude == "frames":
        frames = {x for p in held for x in (p.ref, p.query)}
        calib = [p for p in calib if p.ref not in frames and p.query not in frames]
    elif a.exclude == "pairs":
        keys = {(p.ref, p.query) for p in held}
        calib = [p for p in calib if (p.ref, p.query) not in keys]
    elif a.exclude != "none":
        raise SystemExit(f"--exclude must be pairs, frames or none, got {a.exclude!r}")
    if not calib:
        raise SystemExit("no calibration pair left after --exclude")
    if a.reverse:  # the split reversed: calibrate on HELDOUT, judge on what --exclude left of CALIB
        calib, held = held, calib
        a.calib, a.heldout = a.heldout, f"{a.calib} (less the pairs --exclude {a.exclude} drops)"
    base = CameraModel.from_K(K)
    print(f"calibration: {len(calib)} pairs of {a.calib} (--exclude {a.exclude}, {sum(len(p.xy_ref) for p in calib)} "
          f"matches); held out: {len(held)} pairs of {a.heldout}; inliers {a.inliers}; the file's K "
          f"fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2]:.2f} cy {K[1, 2]:.2f}\n", flush=True)
    rows, out = [], []
    for variant in a.variants.split(","):
        gs = groups_of(variant)
        try:
            fit = fit_camera(calib, base, gs)
        except ValueError as e:
            raise SystemExit(f"--variants {variant!r}: {e}") from None
        _, s_cal = evaluate_camera(calib, fit.camera) if a.calib_figures else (None, None)
        figs, s = evaluate_camera(held, fit.camera)
        rows.append((variant, fit, s, s_cal))
        out.append({"variant": variant, "groups": gs, "fit": fit.to_dict(), "heldout": s,
                    "heldout_pairs": [f.__dict__ for f in figs], "calibration": s_cal})
        print(f"{variant}: {_fmt_params(fit, base)}; cond {fit.condition:.3g}; calib scale {fit.scale_px:.3f} px | "
              f"held out: |Sampson| {s['median_px']:.3f} (opt {s['median_px_best']:.3f}), R {s['r_deg']:.3f}°, "
              f"chi2 {s['chi2']:.1f}, {s['over_95']}/{s['pairs']} over 95%", flush=True)
    print("\n| variant | held-out median \\|Sampson\\| at the corrected truth (px) | at the optimum, same camera (px) | "
          "rotation from the optimum (deg) | chi2 (5 dof) | pairs over the 95% point | fitted (± formal (pair-clustered)) "
          "| condition |")
    print("|---|---|---|---|---|---|---|---|")
    for variant, fit, s, _ in rows:
        print(f"| {variant} | {s['median_px']:.3f} | {s['median_px_best']:.3f} | {s['r_deg']:.3f} | {s['chi2']:.1f} | "
              f"{s['over_95']} of {s['pairs']} | {_fmt_params(fit, base)} | {fit.condition:.3g} |")
    if a.calib_figures:
        print("\ncalibration set's own figures (in-sample):")
        for variant, fit, _, sc in rows:
            print(f"  {variant}: |Sampson| {sc['median_px']:.3f} (opt {sc['median_px_best']:.3f}), R {sc['r_deg']:.3f}°, "
                  f"chi2 {sc['chi2']:.1f}, {sc['over_95']}/{sc['pairs']} over 95%")
    if a.json:
        from nerfels.jsonio import write_json

        write_json(Path(a.json), {"calib": a.calib, "heldout": a.heldout, "exclude": a.exclude,
                                  "inliers": a.inliers, "n_calib": len(calib), "variants": out})
    return 0


def frames(a: argparse.Namespace) -> int:
    """Per-frame pose corrections of the truth, cross-validated over the pairs: each fold's
    pairs are judged with the corrections fitted on the other folds' pairs (a held-out pair
    counts only where both its frames appear in the fitting pairs)."""
    from nerfels.eval.gt_calibrate import CameraModel, evaluate_pair, fit_frame_corrections, fit_frame_focal, summarise
    from nerfels.geometry.numpy_ops import pose_errors_np

    pairs, K = load_pairs(a.data, a.inliers)
    cam = CameraModel.from_K(K)
    if a.fx is not None:
        cam = cam.with_values(fx=a.fx, fy=a.fy if a.fy is not None else a.fx)
    print(f"{len(pairs)} pairs of {a.data} over {len({x for p in pairs for x in (p.ref, p.query)})} frames; "
          f"{a.folds} folds (pair i in fold i mod {a.folds}); camera fx {cam.fx:.2f} fy {cam.fy:.2f}; prior "
          f"{a.prior_r_deg} deg / {a.prior_t_m} m\n", flush=True)
    pose_fit = lambda tr: (lambda ps: fit_frame_corrections(ps, cam, a.prior_r_deg, a.prior_t_m, translation=tr))  # noqa: E731
    if a.focal_per_frame:  # a focal scale per frame (autofocus), alone, with a global fx/fy, with the 6-dof correction
        focal_fit = lambda g, po: (lambda ps: fit_frame_focal(ps, cam, a.prior_s, global_focal=g, pose=po,  # noqa: E731
                                                              prior_r_deg=a.prior_r_deg, prior_t_m=a.prior_t_m))
        models = (("focal", focal_fit(False, False)), ("focal+global f", focal_fit(True, False)),
                  ("rotation+translation", pose_fit(True)), ("focal+rotation+translation", focal_fit(False, True)))
        if a.no_pose_baseline:
            models = tuple(m for m in models if m[0] != "rotation+translation")
        if a.no_focal_pose:
            models = tuple(m for m in models if m[0] != "focal+rotation+translation")
    elif a.frame_focal:  # the rigid correction and, beside it, the same solve with each frame's focal length
        focal_models = [m.strip() for m in a.frame_focal.split(",")]
        bad = [m for m in focal_models if m not in ("scale", "xy")]
        if bad:
            raise SystemExit(f"--frame-focal: each model must be scale or xy, got {bad[0]!r}")
        pf = lambda m: (lambda ps: fit_frame_corrections(ps, cam, a.prior_r_deg, a.prior_t_m, focal=m,  # noqa: E731
                                                         prior_focal=a.prior_focal))
        models = (() if a.no_pose_baseline else (("rotation+translation", pose_fit(True)),)) + tuple(
            (f"rotation+translation+focal {m}", pf(m)) for m in focal_models)
    else:
        models = (("rotation+translation", pose_fit(True)),) if a.no_rotation_only else (
            ("rotation", pose_fit(False)), ("rotation+translation", pose_fit(True)))
    fold_scales: dict[str, list] = {name: [] for name, _ in models}
    rows = {"none": [], **{name: [] for name, _ in models}}
    in_sample = {name: [] for name, _ in models}
    # PnP's pose of each pair (the collect file's), against the file's truth and the corrected one
    z = np.load(a.data, allow_pickle=False)
    T_pnp = {tuple(str(x) for x in z[k.replace("T_pnp", "names")]): np.asarray(z[k], np.float64)
             for k in z.files if k.endswith("_T_pnp")}
    pnp_err = {"none": [], **{name: [] for name, _ in models}}
    for k in range(min(a.folds, a.max_folds or a.folds)):
        fit_set = [p for i, p in enumerate(pairs) if i % a.folds != k]
        seen = {x for p in fit_set for x in (p.ref, p.query)}
        held = [p for i, p in enumerate(pairs) if i % a.folds == k and p.ref in seen and p.query in seen]
        rows["none"] += [evaluate_pair(p, cam) for p in held]
        pnp_err["none"] += [pose_errors_np(T_pnp[(p.ref, p.query)], p.T_traj) for p in held]
        for name, fitter in models:
            ff = fitter(fit_set)
            read = getattr(ff, "camera", None) or cam  # a focal fit reads its pairs through its own (global) camera
            if a.frame_focal:  # every fold's fit, for the analyses of §3.66 (scripts/pframe_analysis.py)
                fold_scales[name].append({n: {"xi": ff.xi[n].tolist(),
                                              "focal": None if ff.focal is None else ff.focal[n].tolist()}
                                          for n in ff.xi})
            rows[name] += [evaluate_pair(ff.corrected(p), read) for p in held]
            pnp_err[name] += [pose_errors_np(T_pnp[(p.ref, p.query)], ff.corrected(p).T_traj) for p in held]
            if k == 0:
                in_sample[name] = [evaluate_pair(ff.corrected(p), read) for p in fit_set]
                mag = np.median([np.degrees(np.linalg.norm(v[:3])) for v in ff.xi.values()])
                tmag = np.median([np.linalg.norm(v[3:]) for v in ff.xi.values()])
                print(f"fold 0, {name}: median correction {mag:.3f} deg / {100 * tmag:.2f} cm over {len(ff.xi)} frames",
                      flush=True)
                if hasattr(ff, "scale"):
                    print(f"fold 0, {name}: {_fmt_scales(ff, cam.fx)}", flush=True)
                if getattr(ff, "focal", None) is not None:
                    print(f"fold 0, {name}: {_fmt_focal(ff.focal)}; {ff.status}", flush=True)
        print(f"fold {k}: {len(fit_set)} fitting pairs, {len(held)} held out", flush=True)
    print("\n| truth | held-out pairs | median \\|Sampson\\| at the truth (px) | at the optimum (px) | rotation from the "
          "optimum (deg) | chi2 (5 dof) | pairs over the 95% point |")
    print("|---|---|---|---|---|---|---|")
    for name, figs in rows.items():
        s = summarise(figs)
        print(f"| {name} | {s['pairs']} | {s['median_px']:.3f} | {s['median_px_best']:.3f} | {s['r_deg']:.3f} | "
              f"{s['chi2']:.1f} | {s['over_95']} of {s['pairs']} |")
    print()
    for name, errs in pnp_err.items():
        e = np.array(errs)
        print(f"PnP's error against the {'file' if name == 'none' else name + '-corrected'} truth (held out): median "
              f"{np.median(e[:, 1]):.3f} deg / {100 * np.median(e[:, 0]):.2f} cm over {len(e)} pairs")
    for name, figs in in_sample.items():
        s = summarise(figs)
        print(f"(fold 0 in-sample, {name}: {s['pairs']} pairs, |Sampson| {s['median_px']:.3f}, rotation {s['r_deg']:.3f}, "
              f"chi2 {s['chi2']:.1f}, {s['over_95']} over)")
    halves = None
    if a.focal_per_frame:
        halves = _focal_halves(pairs, cam, a.prior_s)
    joint_halves = {}
    if a.frame_focal and not a.no_halves:
        for name, fitter in models:
            if "focal" in name:
                joint_halves[name] = _joint_focal_halves(name, fitter, pairs)
    if a.json:
        from nerfels.jsonio import write_json

        out = {name: [f.__dict__ for f in figs] for name, figs in rows.items()}
        if halves is not None:
            out["focal_halves"] = halves
        if a.frame_focal:
            out["fold_fits"] = fold_scales  # name -> per fold: frame -> {"xi": [6], "focal": [2] or None}
            out["focal_halves_joint"] = joint_halves
            out["config"] = {"frame_focal": a.frame_focal, "prior_focal": a.prior_focal, "prior_r_deg": a.prior_r_deg,
                             "prior_t_m": a.prior_t_m, "fx": cam.fx, "fy": cam.fy, "folds": a.folds}
        write_json(Path(a.json), out)
    return 0


def _fmt_scales(ff, base_fx: float) -> str:
    """A focal fit's per-frame focal lengths as scales of the file's fx (``s_f`` times the global fx
    when one was fitted): their spread in %."""
    s = np.array(list(ff.scale.values())) * ff.camera.fx / base_fx
    dev = 100 * (s - 1.0)
    return (f"focal scales over {len(s)} frames: mean {np.mean(dev):+.3f}%, sd {np.std(dev):.3f}%, median |s - 1| "
            f"{np.median(np.abs(dev)):.3f}%, range {dev.min():+.3f}..{dev.max():+.3f}%; global fx {ff.camera.fx:.2f} "
            f"fy {ff.camera.fy:.2f}")


def _fmt_focal(focal: dict) -> str:
    """A joint fit's per-frame focal scales ``[a_x, a_y]``: their spread in %."""
    a = 100 * np.array(list(focal.values()))
    parts = []
    for k, axis in enumerate(("fx", "fy")):
        parts.append(f"{axis} mean {np.mean(a[:, k]):+.3f}%, sd {np.std(a[:, k]):.3f}%, range "
                     f"{a[:, k].min():+.3f}..{a[:, k].max():+.3f}%")
    return f"focal scales over {len(a)} frames: " + "; ".join(parts)


def _joint_focal_halves(name: str, fitter, pairs) -> dict:
    """The joint (pose + focal) fit's per-frame scales on the even- and on the odd-numbered pairs:
    does a frame's focal scale reproduce from disjoint pairs when the poses are free too?"""
    from scipy.stats import pearsonr

    fa, fb = fitter(pairs[0::2]), fitter(pairs[1::2])
    common = sorted(set(fa.focal) & set(fb.focal))
    out = {"frames": common, "even": [fa.focal[n].tolist() for n in common],
           "odd": [fb.focal[n].tolist() for n in common]}
    for k, axis in enumerate(("fx", "fy")):
        x = np.array([fa.focal[n][k] for n in common])
        y = np.array([fb.focal[n][k] for n in common])
        r, pv = pearsonr(x, y) if len(common) > 2 and np.std(x) > 0 and np.std(y) > 0 else (math.nan, math.nan)
        out[f"pearson_{axis}"], out[f"p_{axis}"] = float(r), float(pv)
        print(f"{name}, even pairs against odd pairs ({len(common)} frames), {axis}: Pearson {r:+.2f} (p = {pv:.2g}); "
              f"sd {100 * np.std(x):.3f}% / {100 * np.std(y):.3f}%, sd of the difference {100 * np.std(x - y):.3f}%",
              flush=True)
    return out


def _focal_halves(pairs, cam, prior_s: float) -> dict:
    """The per-frame focal scales fitted on the even-numbered pairs and on the odd-numbered ones
    (disjoint pairs): does a frame's scale from one set of pairs agree with the other's?"""
    from scipy.stats import pearsonr

    from nerfels.eval.gt_calibrate import fit_frame_focal

    fa = fit_frame_focal(pairs[0::2], cam, prior_s)
    fb = fit_frame_focal(pairs[1::2], cam, prior_s)
    common = sorted(set(fa.scale) & set(fb.scale))
    a_ = np.array([fa.scale[n] for n in common]) - 1.0
    b_ = np.array([fb.scale[n] for n in common]) - 1.0
    r, pv = pearsonr(a_, b_) if len(common) > 2 else (math.nan, math.nan)
    print(f"\nfocal scales, even pairs against odd pairs ({len(pairs[0::2])} / {len(pairs[1::2])} pairs, {len(common)} "
          f"frames in both): Pearson {r:+.2f} (p = {pv:.2g}); sd {100 * np.std(a_):.3f}% / {100 * np.std(b_):.3f}%, "
          f"sd of the difference {100 * np.std(a_ - b_):.3f}% (noise of one half's scale ~ that / sqrt 2)", flush=True)
    return {"frames": common, "even": a_.tolist(), "odd": b_.tolist(), "pearson": float(r), "p": float(pv)}


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("ablation")
    s.add_argument("calib")
    s.add_argument("heldout")
    s.add_argument("--variants", default="none,f,c,k,xr,X,all")
    s.add_argument("--exclude", default="frames")
    s.add_argument("--inliers", default="pnp")
    s.add_argument("--reverse", action="store_true",
                   help="calibrate on HELDOUT and judge on CALIB less the pairs --exclude drops")
    s.add_argument("--calib-figures", action="store_true", help="also the calibration set's own (in-sample) figures")
    s.add_argument("--json", default=None)
    f = sub.add_parser("frames")
    f.add_argument("data")
    f.add_argument("--folds", type=int, default=5)
    f.add_argument("--prior-r-deg", type=float, default=1.0)
    f.add_argument("--prior-t-m", type=float, default=0.02)
    f.add_argument("--fx", type=float, default=None, help="the camera's fx (default: the file's)")
    f.add_argument("--fy", type=float, default=None, help="the camera's fy (default: --fx)")
    f.add_argument("--max-folds", type=int, default=None, help="judge only the first N folds (a cheaper estimate)")
    f.add_argument("--no-rotation-only", action="store_true", help="fit rotation + translation corrections only")
    f.add_argument("--inliers", default="pnp")
    f.add_argument("--focal-per-frame", action="store_true",
                   help="a focal scale per frame (autofocus): alone, with a global fx/fy, with the 6-dof correction; "
                        "and the scales of disjoint halves of the pairs compared")
    f.add_argument("--prior-s", type=float, default=0.02, help="the focal scales' prior sigma (--focal-per-frame)")
    f.add_argument("--no-pose-baseline", action="store_true", help="with --focal-per-frame, skip the pose-only fit")
    f.add_argument("--no-focal-pose", action="store_true", help="with --focal-per-frame, skip the focal + pose fit")
    f.add_argument("--frame-focal", default=None,
                   help="scale and/or xy (comma-separated): the rigid correction with each frame's focal length freed "
                        "(one scale on fx and fy, or fx and fy apart), beside the rigid one")
    f.add_argument("--prior-focal", type=float, default=0.01, help="the per-frame focal scales' prior sigma (--frame-focal)")
    f.add_argument("--no-halves", action="store_true", help="with --frame-focal, skip the even / odd halves' fits")
    f.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if a.frame_focal and a.focal_per_frame:
        raise SystemExit("--frame-focal and --focal-per-frame are two different fits: give one")
    if not (math.isfinite(a.prior_focal) and a.prior_focal > 0):
        raise SystemExit(f"--prior-focal must be a positive number, got {a.prior_focal}")
    return {"ablation": ablation, "frames": frames}[a.cmd](a)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
