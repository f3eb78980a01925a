"""The error the patches share, and whether the ground truth is part of it (issue 20 items
5-6, docs/results.md §3.32).  Four steps over one pairs file:

    python scripts/gt_floor.py collect DATASET PAIRS.csv OUT.npz --match-cache DIR [--features F --keypoint-noise PX]
        the PnP stage of every pair (its inlier matches, the reference points lifted with
        the reference depth, PnP's pose, the ground truth, K) and the whole trajectory
        (floor / offset / focal --focal F: the colour fx = fy the epipolar geometry reads
        the pixels with; the matches and PnP stay those of the file's K)
    python scripts/gt_floor.py floor OUT.npz [--run NAME=results.json ...] [--json F]
        per pair the Sampson (depth-free) and reprojection residuals of the matches at the
        ground truth, at PnP's pose and at each run's final pose, against the poses the
        matches prefer (nerfels.eval.gt_check.epipolar_floor / reprojection_floor), medians
    python scripts/gt_floor.py offset OUT.npz [--deltas -1:1:0.05] [--run NAME=results.json ...]
        the ground truth re-read delta frames later (SE(3) interpolation, frame numbers as
        times): the median over pairs of the median |Sampson| at the re-read truth, of the
        epipolar optimum's rotation distance from it, and each run's median error against it
    python scripts/gt_floor.py directions OUT.npz --run NAME=results.json ... [--reference NAME]
        per pair the error vectors (rotation vector, translation difference) of each run
        and PnP against the truth: cosines, and each method's share along the others'
        mean direction (nerfels.eval.gt_check.leave_one_out_share; 1/3 for independent
        directions)
    python scripts/gt_floor.py focal OUT.npz [--focals 505:605:20]
        the colour focal length the matches prefer at the ground truth (depth-free)
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

import numpy as np


def _frame_number(name: str) -> float:
    m = re.findall(r"\d+", name)
    if not m:
        raise SystemExit(f"frame {name!r}: no frame number to use as its time")
    return float(m[-1])


def collect(a: argparse.Namespace) -> int:
    from nerfels.data.pairs import read_pairs_csv
    from nerfels.data.readers import open_sequence
    from nerfels.eval.truth import pnp_stage, solve_with_truth
    from nerfels.geometry.numpy_ops import nearest_rigid
    from nerfels.numerics import set_threads

    set_threads(1, "--threads")
    seq = open_sequence(a.dataset)
    # the PnP stage every PnP-based method shares (same matches, seed, pose), as nerfels truth reads it
    stage = pnp_stage(features=a.features, keypoint_noise_px=a.keypoint_noise, match_cache=a.match_cache)
    rows = {}
    pairs = read_pairs_csv(a.pairs)[: a.max_pairs]
    for k, p in enumerate(pairs):
        ref, query = seq[p.ref], seq[p.query]
        st, T_gt, _ = solve_with_truth(stage, ref, query)
        if not st.pnp.ok:
            print(f"{p.ref}->{p.query}: PnP failed ({st.pnp.reason})", flush=True)
            continue
        inl = np.asarray(st.inliers, bool)
        m = st.matches
        pre = f"p{k}_"
        rows.update({pre + "xy_ref": m.xy_ref[inl], pre + "xy_query": m.xy_query[inl],
                     pre + "points": st.lifted.points[inl], pre + "K_ref": ref.K, pre + "K_query": query.K,
                     # every match, for an inlier set not chosen by PnP (floor --inliers gt)
                     pre + "all_xy_ref": m.xy_ref, pre + "all_xy_query": m.xy_query,
                     pre + "all_points": st.lifted.points, pre + "all_valid": st.lifted.valid,
                     pre + "T_pnp": np.asarray(st.pnp.T_query_ref, np.float64), pre + "T_gt": T_gt,
                     pre + "names": np.array([p.ref, p.query])})
        print(f"{p.ref}->{p.query}: {int(inl.sum())} inliers", flush=True)
    poses = np.stack([nearest_rigid(T) for T in seq.poses])
    np.savez(a.out, n=len(pairs), dataset=str(a.dataset), names=np.array(seq.names),
             times=np.array([_frame_number(n) for n in seq.names]), poses=poses, **rows)
    return 0


def _pairs(path: str, focal: float | None = None, inliers: str = "pnp") -> list[dict]:
    """The pairs of ``collect``'s file; ``inliers``: ``pnp`` (PnP's inliers) or ``gt:PX``
    (the matches whose |Sampson| at the ground truth is under PX pixels and whose depth is
    valid: a set PnP did not choose, biased towards the truth if anything)."""
    from nerfels.eval.gt_check import sampson_residuals

    z = np.load(path)
    out = []
    for k in range(int(z["n"])):
        pre = f"p{k}_"
        if pre + "T_gt" not in z:
            continue
        d = {key[len(pre):]: z[key] for key in z.files if key.startswith(pre)}
        d["ref"], d["query"] = (str(x) for x in d.pop("names"))
        if focal is not None:
            for key in ("K_ref", "K_query"):
                d[key] = d[key].astype(np.float64).copy()
                d[key][0, 0] = d[key][1, 1] = focal
        if inliers.startswith("gt:"):
            s = sampson_residuals(d["all_xy_ref"], d["all_xy_query"], d["K_ref"], d["K_query"], d["T_gt"])
            keep = (np.abs(s) < float(inliers[3:])) & d["all_valid"].astype(bool)
            d["xy_ref"], d["xy_query"], d["points"] = (d["all_" + k][keep] for k in ("xy_ref", "xy_query", "points"))
        elif inliers == "all":  # every match with a valid depth, no selection (fit with a redescending loss)
            keep = d["all_valid"].astype(bool)
            d["xy_ref"], d["xy_query"], d["points"] = (d["all_" + k][keep] for k in ("xy_ref", "xy_query", "points"))
        elif inliers != "pnp":
            raise SystemExit(f"--inliers must be pnp, all or gt:PX, got {inliers!r}")
        out.append(d)
    return out


def _runs(specs: list[str]) -> dict[str, dict[tuple[str, str], np.ndarray]]:
    runs = {}
    for s in specs:
        name, _, path = s.partition("=")
        recs = json.loads(Path(path).read_text())["pairs"]
        runs[name] = {(r["ref"], r["query"]): np.asarray(r["T_query_ref"], np.float64)
                      for r in recs if r["status"] == "ok" and r.get("T_query_ref") is not None}
    return runs


def floor(a: argparse.Namespace) -> int:
    from nerfels.eval.gt_check import epipolar_floor, reprojection_floor
    from nerfels.geometry.numpy_ops import pose_errors_np

    pairs = _pairs(a.data, a.focal, a.inliers)
    runs = _runs(a.run)
    out = []
    for d in pairs:
        key = (d["ref"], d["query"])
        if len(d["xy_ref"]) < 8:
            print(f"{key[0]}->{key[1]}: {len(d['xy_ref'])} matches under --inliers {a.inliers}; left out", flush=True)
            continue
        poses = {"gt": d["T_gt"], "pnp": d["T_pnp"]}
        poses.update({name: r[key] for name, r in runs.items() if key in r})
        loss = "cauchy" if a.inliers == "all" else "soft_l1"
        fit_e, fe = epipolar_floor(d["xy_ref"], d["xy_query"], d["K_ref"], d["K_query"], d["T_gt"], poses, loss=loss)
        fit_r, fr = reprojection_floor(d["points"], d["xy_query"], d["K_query"], d["T_gt"], poses, loss=loss)
        rec = {"ref": d["ref"], "query": d["query"], "n": len(d["xy_ref"]),
               "epipolar": {k: v.to_dict() for k, v in fe.items()},
               "reprojection": {k: v.to_dict() for k, v in fr.items()},
               "scale_px": {"epipolar": fit_e.scale_px, "reprojection": fit_r.scale_px},
               # the two optima against each other and against the truth
               "epi_vs_rep_r_deg": float(pose_errors_np(fit_e.T, fit_r.T)[1]),
               "epi_opt_err_r_deg": float(pose_errors_np(fit_e.T, d["T_gt"])[1]),
               "rep_opt_err": [float(x) for x in pose_errors_np(fit_r.T, d["T_gt"])],
               "pnp_err": [float(x) for x in pose_errors_np(d["T_pnp"], d["T_gt"])],
               "T_gt": d["T_gt"].tolist(), "T_epi": fit_e.T.tolist(), "T_rep": fit_r.T.tolist(),
               "T_pnp": d["T_pnp"].tolist()}
        out.append(rec)
        g = rec["epipolar"]["gt"]
        print(f"{key[0]}->{key[1]} n={rec['n']}: Sampson at gt {g['median_px']:.3f} px vs best "
              f"{g['median_px_best']:.3f}; gt {g['r_deg']:.3f} deg from the epipolar optimum (sigma "
              f"{g['sigma_r_deg']:.3f}, chi2 {g['chi2']:.1f}); PnP {rec['epipolar']['pnp']['r_deg']:.3f} deg "
              f"from it; PnP err {rec['pnp_err'][1]:.3f}", flush=True)
    names = ["gt", "pnp"] + list(runs)
    med = lambda xs: float(np.median(xs)) if len(xs) else math.nan  # noqa: E731
    print(f"\n{len(out)} pairs (" + (f"focal {a.focal}" if a.focal else "the file's K") + f", inliers {a.inliers}, "
          f"median {med([r['n'] for r in out]):.0f} a pair)\n")
    print("| pose | pairs | median \\|Sampson\\| (px) | at the epipolar optimum | rotation from the epipolar optimum "
          "(deg) | its sigma (deg) | excess (deg) | translation direction from it (deg) | chi2 (5 dof) | "
          "median reprojection (px) | at the reprojection optimum | rotation from the reprojection optimum (deg) "
          "| translation from it (cm) | chi2 (6 dof) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for nm in names:
        rs = [r for r in out if nm in r["epipolar"]]
        E = [r["epipolar"][nm] for r in rs]
        R = [r["reprojection"][nm] for r in rs]
        print(f"| {nm} | {len(rs)} | {med([e['median_px'] for e in E]):.3f} | {med([e['median_px_best'] for e in E]):.3f} "
              f"| {med([e['r_deg'] for e in E]):.3f} | {med([e['sigma_r_deg'] for e in E]):.3f} "
              f"| {med([e['excess_r_deg'] for e in E]):.3f} | {med([e['t_dir_deg'] for e in E]):.2f} "
              f"| {med([e['chi2'] for e in E]):.1f} | {med([x['median_px'] for x in R]):.3f} "
              f"| {med([x['median_px_best'] for x in R]):.3f} | {med([x['r_deg'] for x in R]):.3f} "
              f"| {100 * med([x['t_m'] for x in R]):.2f} | {med([x['chi2'] for x in R]):.1f} |")
    print(f"\nmedians: PnP error {med([r['pnp_err'][1] for r in out]):.3f} deg / {100 * med([r['pnp_err'][0] for r in out]):.2f} cm; "
          f"epipolar optimum's error {med([r['epi_opt_err_r_deg'] for r in out]):.3f} deg; reprojection optimum's "
          f"{med([r['rep_opt_err'][1] for r in out]):.3f} deg / {100 * med([r['rep_opt_err'][0] for r in out]):.2f} cm; "
          f"epipolar vs reprojection optimum {med([r['epi_vs_rep_r_deg'] for r in out]):.3f} deg; "
          f"gt's chi2 > 11.07 (the 5-dof 95% point) on {sum(r['epipolar']['gt']['chi2'] > 11.07 for r in out)} of {len(out)}")
    # the three estimates against each other: the truth, PnP (the reprojection optimum) and the
    # depth-free epipolar optimum; per pair sigma_gt^2 ~ (d(gt,pnp)^2 + d(gt,epi)^2 - d(pnp,epi)^2) / 2
    # (a three-cornered hat: exact for independent errors; PnP's and the epipolar optimum's share
    # the matches, whose positive correlation inflates it by their covariance)
    hat = []
    for r in out:
        gp = r["pnp_err"][1]
        ge = r["epi_opt_err_r_deg"]
        pe = r["epipolar"]["pnp"]["r_deg"]
        hat.append((gp ** 2 + ge ** 2 - pe ** 2) / 2)
    print(f"rotation distances (medians): gt-pnp {med([r['pnp_err'][1] for r in out]):.3f}, gt-epipolar optimum "
          f"{med([r['epi_opt_err_r_deg'] for r in out]):.3f}, pnp-epipolar optimum "
          f"{med([r['epipolar']['pnp']['r_deg'] for r in out]):.3f} deg; three-cornered hat: the truth's own "
          f"rotation error sqrt(median) {math.sqrt(max(0.0, med(hat))):.3f} deg, PnP's "
          f"{math.sqrt(max(0.0, med([(r['pnp_err'][1] ** 2 + r['epipolar']['pnp']['r_deg'] ** 2 - r['epi_opt_err_r_deg'] ** 2) / 2 for r in out]))):.3f} deg")
    from scipy.stats import spearmanr

    gap = [abs(_frame_number(r["query"]) - _frame_number(r["ref"])) for r in out]
    rho, pval = spearmanr(gap, [r["epipolar"]["gt"]["r_deg"] for r in out])
    short = [r["epipolar"]["gt"]["r_deg"] for r, g in zip(out, gap) if g <= np.median(gap)]
    print(f"the truth's rotation from the epipolar optimum against the pair's frame gap ({min(gap):.0f}-{max(gap):.0f}): "
          f"Spearman {rho:+.2f} (p = {pval:.3f}); median over the pairs up to the median gap {med(short):.3f} deg")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


def offset(a: argparse.Namespace) -> int:
    from nerfels.eval.gt_check import fit_epipolar, sampson_residuals, scan_minimum, shifted_trajectory
    from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose

    z = np.load(a.data)
    names = [str(x) for x in z["names"]]
    index = {n: i for i, n in enumerate(names)}
    times, poses = z["times"], z["poses"]
    pairs = _pairs(a.data, a.focal)
    runs = _runs(a.run)
    # the epipolar optimum of each pair once (from the truth): its distance from the re-read truth
    opt = [fit_epipolar(d["xy_ref"], d["xy_query"], d["K_ref"], d["K_query"], d["T_gt"]).T for d in pairs]
    lo, hi, step = (float(x) for x in a.deltas.split(":"))
    deltas = np.round(np.arange(lo, hi + step / 2, step), 6)
    table = []
    for delta in deltas:
        Ts = shifted_trajectory(times, poses, delta)
        row = {"delta": float(delta), "sampson": [], "opt_r": [], **{n: [] for n in ["pnp"] + list(runs)}}
        for d, T_opt in zip(pairs, opt):
            T = relative_pose(Ts[index[d["ref"]]], Ts[index[d["query"]]])
            row["sampson"].append(float(np.nanmedian(np.abs(sampson_residuals(d["xy_ref"], d["xy_query"],
                                                                              d["K_ref"], d["K_query"], T)))))
            row["opt_r"].append(float(pose_errors_np(T_opt, T)[1]))
            row["pnp"].append(pose_errors_np(d["T_pnp"], T))
            for n, r in runs.items():
                key = (d["ref"], d["query"])
                if key in r:
                    row[n].append(pose_errors_np(r[key], T))
        table.append(row)
    best, _ = scan_minimum(deltas, lambda x: float(np.median(table[int(np.argmin(np.abs(deltas - x)))]["sampson"])))
    best_opt, _ = scan_minimum(deltas, lambda x: float(np.median(table[int(np.argmin(np.abs(deltas - x)))]["opt_r"])))
    print(f"{len(pairs)} pairs; delta in frames (of the frame numbers); minimum of the median |Sampson| at "
          f"delta = {best:+.3f}, of the epipolar optimum's median rotation distance at {best_opt:+.3f}\n")
    cols = ["pnp"] + list(runs)
    print("| delta (frames) | median \\|Sampson\\| at the re-read truth (px) | epipolar optimum from it R (deg) | "
          + " | ".join(f"{c} error R (deg) / t (cm)" for c in cols) + " |")
    print("|---|---|---|" + "---|" * len(cols))
    for row in table:
        cells = [f"{np.median([e[1] for e in row[c]]):.3f} / {100 * np.median([e[0] for e in row[c]]):.2f}"
                 if row[c] else "–" for c in cols]
        print(f"| {row['delta']:+.2f} | {np.median(row['sampson']):.4f} | {np.median(row['opt_r']):.4f} | "
              + " | ".join(cells) + " |")
    # per pair: the delta minimising each pair's own Sampson median (spread of the estimate)
    per = []
    for j in range(len(pairs)):
        c = np.array([row["sampson"][j] for row in table])
        per.append(float(deltas[int(np.argmin(c))]))
    q = np.percentile(per, [25, 50, 75])
    print(f"\nper pair, the delta of its own minimum: quartiles {q[0]:+.2f} / {q[1]:+.2f} / {q[2]:+.2f} frames; "
          f"{sum(x > 0 for x in per)} above 0, {sum(x < 0 for x in per)} below, {sum(x == 0 for x in per)} at 0")
    return 0


def focal(a: argparse.Namespace) -> int:
    """The colour focal length the matches prefer at the ground truth, depth-free: the
    median over pairs of the median |Sampson| at the truth for each fx = fy, and at each
    pair's epipolar optimum (which absorbs a focal error into the pose)."""
    from nerfels.eval.gt_check import fit_epipolar, sampson_residuals

    lo, hi, step = (float(x) for x in a.focals.split(":"))
    print("| focal (px) | median \\|Sampson\\| at the truth (px) | at the epipolar optimum (px) | optimum's rotation from the truth (deg) |")
    print("|---|---|---|---|")
    from nerfels.geometry.numpy_ops import pose_errors_np

    for f in np.arange(lo, hi + step / 2, step):
        pairs = _pairs(a.data, float(f))
        at_gt, at_opt, dist = [], [], []
        for d in pairs:
            at_gt.append(float(np.nanmedian(np.abs(sampson_residuals(d["xy_ref"], d["xy_query"], d["K_ref"],
                                                                     d["K_query"], d["T_gt"])))))
            fit = fit_epipolar(d["xy_ref"], d["xy_query"], d["K_ref"], d["K_query"], d["T_gt"])
            at_opt.append(float(np.nanmedian(np.abs(sampson_residuals(d["xy_ref"], d["xy_query"], d["K_ref"],
                                                                      d["K_query"], fit.T)))))
            dist.append(float(pose_errors_np(fit.T, d["T_gt"])[1]))
        print(f"| {f:.1f} | {np.median(at_gt):.3f} | {np.median(at_opt):.3f} | {np.median(dist):.3f} |", flush=True)
    return 0


def directions(a: argparse.Namespace) -> int:
    from nerfels.eval.gt_check import direction_agreement, error_vectors, leave_one_out_share

    pairs = _pairs(a.data)
    runs = _runs(a.run)
    if a.floor:  # the depth-free epipolar optimum as one more "method": its offset is the truth's error as the matches see it
        runs["epi-opt"] = {(r["ref"], r["query"]): np.asarray(r["T_epi"], np.float64)
                           for r in json.loads(Path(a.floor).read_text())}
    names = ["pnp"] + list(runs)
    cos = {}
    share = {n: {"r": [], "t": []} for n in names}
    n_used = 0
    for d in pairs:
        key = (d["ref"], d["query"])
        Ts = {"pnp": d["T_pnp"], **{n: r[key] for n, r in runs.items() if key in r}}
        if len(Ts) < len(names):
            continue
        n_used += 1
        vec = {n: error_vectors(T, d["T_gt"]) for n, T in Ts.items()}
        for i, x in enumerate(names):
            for y in names[i + 1:]:
                c = cos.setdefault((x, y), {"r": [], "t": []})
                c["r"].append(direction_agreement(vec[x][0], vec[y][0]))
                c["t"].append(direction_agreement(vec[x][1], vec[y][1]))
        for part, j in (("r", 0), ("t", 1)):
            for n, s in leave_one_out_share({n: v[j] for n, v in vec.items()}).items():
                share[n][part].append(s)
    print(f"{n_used} pairs every run solved; error vectors against the truth (rotation vector of R_est R_gt^T, "
          f"t_est - t_gt), query frame\n")
    print("| methods | median cosine R | mean cosine R | pairs cos R > 0.5 | median cosine t | mean cosine t | pairs cos t > 0.5 |")
    print("|---|---|---|---|---|---|---|")
    for (x, y), c in cos.items():
        r, t = np.array(c["r"]), np.array(c["t"])
        print(f"| {x} vs {y} | {np.nanmedian(r):+.2f} | {np.nanmean(r):+.2f} | {int(np.sum(r > 0.5))} of {len(r)} | "
              f"{np.nanmedian(t):+.2f} | {np.nanmean(t):+.2f} | {int(np.sum(t > 0.5))} of {len(t)} |")
    print("\n| method | share of its squared error along the other methods' mean direction R: median / mean | t: median / mean |")
    print("|---|---|---|")
    for n in names:
        r, t = np.array(share[n]["r"]), np.array(share[n]["t"])
        print(f"| {n} | {np.nanmedian(r):.2f} / {np.nanmean(r):.2f} | {np.nanmedian(t):.2f} / {np.nanmean(t):.2f} |")
    print(f"\n(independent directions in 3D: share 1/3 on average, cosines about 0 with mean |cos| 1/2)")
    return 0


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect")
    c.add_argument("dataset")
    c.add_argument("pairs")
    c.add_argument("out")
    c.add_argument("--match-cache", default=None)
    c.add_argument("--features", default="sift")
    c.add_argument("--max-pairs", type=int, default=None)
    c.add_argument("--keypoint-noise", type=float, default=0.0, help="the gt features' query keypoint noise (px)")
    for name in ("floor", "offset", "directions", "focal"):
        s = sub.add_parser(name)
        s.add_argument("data")
        s.add_argument("--run", action="append", default=[])
        s.add_argument("--focal", type=float, default=None)
        if name == "floor":
            s.add_argument("--json", default=None)
            s.add_argument("--inliers", default="pnp")
        if name == "offset":
            s.add_argument("--deltas", default="-1:1:0.1")
        if name == "directions":
            s.add_argument("--floor", default=None, help="floor --json output: add the epipolar optimum as a method")
        if name == "focal":
            s.add_argument("--focals", default="505:605:20")
    a = p.parse_args(argv)
    return {"collect": collect, "floor": floor, "offset": offset, "directions": directions, "focal": focal}[a.cmd](a)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
