"""A reference pose the matches cannot reject (issue 20, docs/results.md §3.39;
nerfels.eval.pseudo_gt).  Steps:

    python scripts/pseudo_gt.py graph DATA.npz EVALUATED.csv EDGES.csv [--ring 1 --hops 2]
        the frame graph around the evaluated pairs, without them (neighbour_graph); DATA.npz
        is a gt_floor.py collect file (its names and trajectory)
    python scripts/gt_floor.py collect DATASET EDGES.csv EDGES.npz --features aliked+lightglue --match-cache DIR
        the edges' matches (an independent detector)
    python scripts/pseudo_gt.py solve EDGES.npz OUT.npz [--also EDGES2.npz ...--sigma-r-deg 1 --sigma-t-m 0.05 --inlier-px 3 --max-matches 300
                                                         --rounds 2 --matches pnp|all --loss soft_l1
                                                         --focal none|scale|xy --sigma-focal 0.01]
        per-frame corrections (right, camera frame) and the corrected trajectory; --focal also
        frees each frame's focal length (one scale, or fx and fy apart; docs/results.md §3.66)
    python scripts/pseudo_gt.py certify DATA.npz OUT.npz [--json F]
        the depth-free test of §3.32 on DATA.npz's pairs (their own matches, which the
        reference never saw) for the file's truth, PnP and the corrected reference (and, for a
        reference solved with --focal, the reference with each frame's keypoints read through
        its focal scales: a row of its own, against the optimum of the rescaled matches)
    python scripts/pseudo_gt.py poses DATA.npz OUT.npz POSES.json
        the reference's relative pose per pair of DATA.npz, shaped like an eval run's
        results.json (for gt_floor.py --run and reference_drift.py)
    python scripts/pseudo_gt.py refine DATASET POSES.json OUT.json --method M [--option k=v ...] --match-cache DIR
        each pair refined by M started at the reference's pose (MethodContext.initial_pose).
        The same as `nerfels eval DATASET --pairs PAIRS.csv --start POSES.json --method M ...`
        (POSES.json is results.json-shaped), which came later and is the way to run it: it
        resumes, runs on workers, records the start file's sha256 and writes a run's
        results.json / table.md (docs/results.md §3.39 measures the two agreeing)
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np


def graph(a: argparse.Namespace) -> int:
    from nerfels.data.pairs import read_pairs_csv
    from nerfels.eval.pseudo_gt import neighbour_graph
    from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose

    z = np.load(a.data)
    names = [str(x) for x in z["names"]]
    poses = z["poses"]
    index = {n: i for i, n in enumerate(names)}
    ev = [(p.ref, p.query) for p in read_pairs_csv(a.evaluated)]
    edges = neighbour_graph(names, ev, ring=a.ring, seq_hops=a.hops)
    lines = ["ref,query,overlap,rot_deg,trans_m"]
    for r, q in edges:
        t, rd = pose_errors_np(relative_pose(poses[index[r]], poses[index[q]]), np.eye(4))
        lines.append(f"{r},{q},0.0000,{min(rd, 180.0):.4f},{t:.4f}")
    from nerfels.atomic import atomic_write

    with atomic_write(a.out) as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"{len(edges)} edges over {len({f for e in edges for f in e})} frames, none of the {len(ev)} evaluated pairs")
    return 0


def _edges(path: str, matches: str = "pnp"):
    """The edges of a collect file: each edge's PnP (RANSAC) inliers (``pnp``: gross outliers
    out, the depth only choosing them) or every match (``all``)."""
    from nerfels.eval.pseudo_gt import Edge

    z = np.load(path)
    names = [str(x) for x in z["names"]]
    index = {n: i for i, n in enumerate(names)}
    poses = z["poses"].astype(np.float64)
    edges = []
    for k in range(int(z["n"])):
        pre = f"p{k}_"
        if pre + "names" not in z:
            continue
        r, q = (str(x) for x in z[pre + "names"])
        key = "" if matches == "pnp" else "all_"
        edges.append(Edge(index[r], index[q], z[pre + key + "xy_ref"].astype(np.float64),
                          z[pre + key + "xy_query"].astype(np.float64),
                          z[pre + "K_ref"].astype(np.float64), z[pre + "K_query"].astype(np.float64)))
    return names, poses, edges


def solve(a: argparse.Namespace) -> int:
    import time

    from nerfels.atomic import atomic_write
    from nerfels.eval.pseudo_gt import solve_reselecting
    import io

    names, poses, raw = _edges(a.edges, a.matches)
    for more in a.also:  # further collect files of the same sequence (the graph collected in parts)
        names2, _, raw2 = _edges(more, a.matches)
        if names2 != names:
            raise SystemExit(f"{more}: another sequence's frames than {a.edges}'s")
        raw += raw2
    t0 = time.process_time()
    sol, edges = solve_reselecting(poses, raw, inlier_px=a.inlier_px, max_matches=a.max_matches, rounds=a.rounds,
                                   sigma_r_deg=a.sigma_r_deg, sigma_t_m=a.sigma_t_m, loss=a.loss,
                                   max_iter=a.max_iter, **({} if a.focal == "none" else
                                                           {"focal": a.focal, "sigma_focal": a.sigma_focal}))
    cpu = time.process_time() - t0
    c = sol.constrained
    rot = np.degrees(np.linalg.norm(sol.xi[c, :3], axis=1))
    tr = 100 * np.linalg.norm(sol.xi[c, 3:], axis=1)
    print(f"{sol.n_edges} of {len(raw)} edges, {sol.n_matches} matches ({a.matches}, |Sampson| < {a.inlier_px} px, "
          f"at most {a.max_matches} an edge), {int(c.sum())} frames; sigma {a.sigma_r_deg} deg / "
          f"{a.sigma_t_m} m; {sol.status}; {cpu:.0f} CPU s")
    print(f"median |Sampson| over the edges {sol.median_px_start:.3f} -> {sol.median_px_end:.3f} px; cost "
          f"{sol.cost_start:.1f} -> {sol.cost_end:.1f}")
    if a.edge_floor:  # each edge's own epipolar optimum: the level a per-frame model could reach at best
        from nerfels.eval.frame_corrections import focal_K
        from nerfels.eval.gt_check import fit_epipolar, sampson_residuals
        from nerfels.geometry.numpy_ops import invert_pose

        own, joint, file_ = [], [], []
        for e in edges:
            T = invert_pose(poses[e.i_query]) @ poses[e.i_ref]
            fit = fit_epipolar(e.xy_ref, e.xy_query, e.K_ref, e.K_query, T)
            own.append(np.median(np.abs(sampson_residuals(e.xy_ref, e.xy_query, e.K_ref, e.K_query, fit.T))))
            Tc = invert_pose(sol.T_world_cam[e.i_query]) @ sol.T_world_cam[e.i_ref]
            Kr, Kq = e.K_ref, e.K_query
            if sol.focal is not None:  # the corrected trajectory with its frames' own focal lengths
                Kr, Kq = focal_K(e.K_ref, sol.focal[e.i_ref]), focal_K(e.K_query, sol.focal[e.i_query])
            joint.append(np.median(np.abs(sampson_residuals(e.xy_ref, e.xy_query, Kr, Kq, Tc))))
            file_.append(np.median(np.abs(sampson_residuals(e.xy_ref, e.xy_query, e.K_ref, e.K_query, T))))
        print(f"per edge, median |Sampson| (median over the edges): the file's trajectory {np.median(file_):.3f}, "
              f"the corrected {np.median(joint):.3f}, each edge's own epipolar optimum {np.median(own):.3f} px")
    print(f"corrections: rotation median {np.median(rot):.3f} deg (max {rot.max():.3f}), translation median "
          f"{np.median(tr):.2f} cm (max {tr.max():.2f})")
    extra = {}
    if sol.focal is not None:
        fa = 100 * sol.focal[c]
        print(f"focal scales ({a.focal}, prior {a.sigma_focal}): fx mean {fa[:, 0].mean():+.3f}% sd {fa[:, 0].std():.3f}%, "
              f"fy mean {fa[:, 1].mean():+.3f}% sd {fa[:, 1].std():.3f}%")
        extra = {"focal": sol.focal, "focal_model": a.focal, "sigma_focal": a.sigma_focal}
    buf = io.BytesIO()
    np.savez(buf, names=np.array(names), poses=sol.T_world_cam, median_px_start=sol.median_px_start,
             median_px_end=sol.median_px_end, poses_file=poses, xi=sol.xi, constrained=c,
             sigma_r_deg=a.sigma_r_deg, sigma_t_m=a.sigma_t_m, edges=np.array([[names[e.i_ref], names[e.i_query]] for e in edges]),
             **extra)
    with atomic_write(a.out, "wb") as fh:
        fh.write(buf.getvalue())
    return 0


def _reference_relative(ref_npz: str, d: dict) -> np.ndarray | None:
    from nerfels.geometry.numpy_ops import relative_pose

    z = np.load(ref_npz)
    names = [str(x) for x in z["names"]]
    index = {n: i for i, n in enumerate(names)}
    i, j = index[d["ref"]], index[d["query"]]
    if not (z["constrained"][i] and z["constrained"][j]):
        return None
    return relative_pose(z["poses"][i], z["poses"][j])


def certify(a: argparse.Namespace) -> int:
    sys.path.insert(0, str(Path(__file__).parent))
    from gt_floor import _pairs

    from nerfels.eval.gt_check import epipolar_floor
    from nerfels.geometry.numpy_ops import pose_errors_np

    zr = np.load(a.ref)
    focal = None
    if "focal" in zr.files:  # a reference solved with --focal: each frame's [a_x, a_y]
        focal = {str(n): zr["focal"][i] for i, n in enumerate(zr["names"])}
    out = []
    for d in _pairs(a.data, None, a.inliers):
        T_ref = _reference_relative(a.ref, d)
        if T_ref is None:
            print(f"{d['ref']}->{d['query']}: a frame the reference did not constrain; left out")
            continue
        poses = {"gt": d["T_gt"], "pnp": d["T_pnp"], "ref": T_ref}
        loss = "cauchy" if a.inliers == "all" else "soft_l1"
        fit, fl = epipolar_floor(d["xy_ref"], d["xy_query"], d["K_ref"], d["K_query"], d["T_gt"], poses, loss=loss)
        rec = {"ref": d["ref"], "query": d["query"], "n": len(d["xy_ref"]), "floor": {k: v.to_dict() for k, v in fl.items()},
               "ref_vs_gt": [float(x) for x in pose_errors_np(T_ref, d["T_gt"])],
               "pnp_vs_gt": [float(x) for x in pose_errors_np(d["T_pnp"], d["T_gt"])],
               "pnp_vs_ref": [float(x) for x in pose_errors_np(d["T_pnp"], T_ref)],
               "opt_vs_gt_r": float(pose_errors_np(fit.T, d["T_gt"])[1]),
               "opt_vs_ref_r": float(pose_errors_np(fit.T, T_ref)[1])}
        if focal is not None:  # the reference's own reading of the pixels: each frame's focal scales
            K = d["K_ref"]
            c = K[:2, 2]
            xr = c + (d["xy_ref"] - c) / (1.0 + focal[d["ref"]])
            xq = c + (d["xy_query"] - c) / (1.0 + focal[d["query"]])
            _, flf = epipolar_floor(xr, xq, K, d["K_query"], d["T_gt"], {"ref_f": T_ref}, loss=loss)
            rec["floor"]["ref_f"] = flf["ref_f"].to_dict()
        out.append(rec)
        f = rec["floor"]
        print(f"{d['ref']}->{d['query']} n={rec['n']}: chi2 gt {f['gt']['chi2']:.1f} pnp {f['pnp']['chi2']:.1f} "
              f"ref {f['ref']['chi2']:.1f}; ref-gt {rec['ref_vs_gt'][1]:.3f} deg / {100 * rec['ref_vs_gt'][0]:.2f} cm", flush=True)
    med = lambda xs: float(np.median(xs)) if len(xs) else math.nan  # noqa: E731
    print(f"\n{len(out)} pairs, inliers {a.inliers} (median {med([r['n'] for r in out]):.0f} a pair)\n")
    print("| pose | median \\|Sampson\\| (px) | at the epipolar optimum | rotation from the epipolar optimum (deg) | "
          "its sigma (deg) | excess (deg) | translation direction from it (deg) | chi2 (5 dof), median | pairs chi2 > 11.07 |")
    print("|---|---|---|---|---|---|---|---|---|")
    rows = (("gt", "the file's truth"), ("pnp", "PnP"), ("ref", "the corrected reference"))
    if focal is not None:
        rows += (("ref_f", "the corrected reference, read through its focal scales"),)
    for nm, label in rows:
        E = [r["floor"][nm] for r in out]
        print(f"| {label} | {med([e['median_px'] for e in E]):.3f} | {med([e['median_px_best'] for e in E]):.3f} | "
              f"{med([e['r_deg'] for e in E]):.3f} | {med([e['sigma_r_deg'] for e in E]):.3f} | "
              f"{med([e['excess_r_deg'] for e in E]):.3f} | {med([e['t_dir_deg'] for e in E]):.2f} | "
              f"{med([e['chi2'] for e in E]):.1f} | {sum(e['chi2'] > 11.07 for e in E)} of {len(E)} |")
    print(f"\ndistances (medians, R deg / t cm): reference-truth {med([r['ref_vs_gt'][1] for r in out]):.3f} / "
          f"{100 * med([r['ref_vs_gt'][0] for r in out]):.2f}; PnP-truth {med([r['pnp_vs_gt'][1] for r in out]):.3f} / "
          f"{100 * med([r['pnp_vs_gt'][0] for r in out]):.2f}; PnP-reference {med([r['pnp_vs_ref'][1] for r in out]):.3f} / "
          f"{100 * med([r['pnp_vs_ref'][0] for r in out]):.2f}; epipolar optimum-truth {med([r['opt_vs_gt_r'] for r in out]):.3f}, "
          f"-reference {med([r['opt_vs_ref_r'] for r in out]):.3f} deg; reference nearer PnP than the truth is (R) on "
          f"{sum(r['pnp_vs_ref'][1] < r['pnp_vs_gt'][1] for r in out)} of {len(out)}")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


def poses(a: argparse.Namespace) -> int:
    sys.path.insert(0, str(Path(__file__).parent))
    from gt_floor import _pairs

    recs = []
    for d in _pairs(a.data):
        T = _reference_relative(a.ref, d)
        recs.append({"ref": d["ref"], "query": d["query"], "status": "ok" if T is not None else "failed",
                     "T_query_ref": None if T is None else T.tolist(), "T_gt": d["T_gt"].tolist()})
    from nerfels.atomic import atomic_write

    with atomic_write(a.out) as fh:
        fh.write(json.dumps({"pairs": recs}, indent=1))
    print(f"{sum(r['status'] == 'ok' for r in recs)} of {len(recs)} pairs")
    return 0


def refine(a: argparse.Namespace) -> int:
    """Each pair of ``POSES.json`` (``poses``' output) refined by a method started at the
    reference's pose (``MethodContext.initial_pose``, projected onto SE(3) by the method as a
    ``--start gt`` start is), through the harness's per-pair seeding; a results-shaped JSON.
    ``nerfels eval --start POSES.json`` does the same (module docstring) and is to be
    preferred; this stays so that §3.39's first runs can be repeated as they were made."""
    import time

    from nerfels.data.pairs import pair_seed
    from nerfels.data.readers import open_sequence
    from nerfels.geometry.numpy_ops import nearest_rigid
    from nerfels.methods import MethodContext, get_method
    from nerfels.methods.memo import PnPMemo
    from nerfels.numerics import seed_global_rngs, set_threads

    print("pseudo_gt.py refine: `nerfels eval DATASET --pairs PAIRS.csv --start POSES.json --method M ...` "
          "does the same, and resumes and runs on workers", file=sys.stderr, flush=True)
    set_threads(1, "--threads")
    opts = dict(o.split("=", 1) for o in a.option)
    seq = open_sequence(a.dataset)
    extra = {}
    if a.model:
        extra["model_path"] = Path(a.model)
    if a.inversion_cache:
        from nerfels.eval.inversion_cache import InversionCache
        from nerfels.methods.memo import InversionMemo

        extra["inversion_memo"] = InversionMemo(store=InversionCache(a.inversion_cache))
    recs = json.loads(Path(a.poses).read_text())["pairs"][: a.max_pairs]
    out = []
    for r in recs:
        if r["status"] != "ok":
            continue
        ctx = MethodContext(features=a.features, options=opts, pnp_memo=PnPMemo(size=0, root=a.match_cache), **extra,
                            initial_pose=nearest_rigid(np.asarray(r["T_query_ref"], np.float64)))
        seed_global_rngs(pair_seed(ctx.seed, r["ref"], r["query"]))
        t0 = time.process_time()
        res = get_method(a.method, ctx).estimate(seq[r["ref"]], seq[r["query"]])
        T = getattr(res, "T_query_ref", None)
        ok = T is not None and bool(np.all(np.isfinite(T)))
        out.append({"ref": r["ref"], "query": r["query"], "status": "ok" if ok else "failed",
                    "T_query_ref": np.asarray(T, np.float64).tolist() if ok else None,
                    "cpu_s": time.process_time() - t0})
        print(f"{r['ref']}->{r['query']}: {out[-1]['status']} ({out[-1]['cpu_s']:.1f} CPU s)", flush=True)
    from nerfels.atomic import atomic_write

    with atomic_write(a.out) as fh:
        fh.write(json.dumps({"config": {"method": a.method, "options": opts, "start": a.poses}, "pairs": out}, indent=1))
    return 0


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("graph")
    g.add_argument("data")
    g.add_argument("evaluated")
    g.add_argument("out")
    g.add_argument("--ring", type=int, default=1)
    g.add_argument("--hops", type=int, default=2)
    s = sub.add_parser("solve")
    s.add_argument("edges")
    s.add_argument("out")
    s.add_argument("--sigma-r-deg", type=float, default=1.0)
    s.add_argument("--sigma-t-m", type=float, default=0.05)
    s.add_argument("--inlier-px", type=float, default=3.0)
    s.add_argument("--max-matches", type=int, default=300)
    s.add_argument("--also", action="append", default=[], metavar="EDGES.npz",
                   help="more edges (collect files of the same sequence), repeatable")
    s.add_argument("--edge-floor", action="store_true", help="also each edge's own epipolar optimum (the floor)")
    s.add_argument("--max-iter", type=int, default=100)
    s.add_argument("--rounds", type=int, default=2, help="inlier re-selections at the corrected trajectory")
    s.add_argument("--matches", choices=["pnp", "all"], default="pnp")
    s.add_argument("--loss", choices=["soft_l1", "cauchy", "linear"], default="soft_l1")
    s.add_argument("--focal", choices=["none", "scale", "xy"], default="none",
                   help="also each frame's focal length: one scale on fx and fy, or fx and fy apart (§3.66)")
    s.add_argument("--sigma-focal", type=float, default=0.01, help="the focal scales' prior sigma (--focal)")
    c = sub.add_parser("certify")
    c.add_argument("data")
    c.add_argument("ref")
    c.add_argument("--json", default=None)
    c.add_argument("--inliers", default="pnp")
    q = sub.add_parser("poses")
    q.add_argument("data")
    q.add_argument("ref")
    q.add_argument("out")
    f = sub.add_parser("refine")
    f.add_argument("dataset")
    f.add_argument("poses")
    f.add_argument("out")
    f.add_argument("--method", required=True)
    f.add_argument("--option", action="append", default=[])
    f.add_argument("--features", default="sift")
    f.add_argument("--match-cache", default=None)
    f.add_argument("--model", default=None)
    f.add_argument("--inversion-cache", default=None)
    f.add_argument("--max-pairs", type=int, default=None)
    a = p.parse_args(argv)
    return {"graph": graph, "solve": solve, "certify": certify, "poses": poses, "refine": refine}[a.cmd](a)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
