"""The ambiguity criterion of PnP's confidence test on real pairs (docs/results.md §7.5).

Two steps, so criterion variants can be compared without reading frames again:

    # 1. the usable 2D-3D matches of every pair, from the shared match caches (no feature
    #    extraction: the first N pairs of each file, as docs/results.md §7.1 matched them)
    python scripts/ambiguity_report.py dump ../shared/data/hololens-000 PAIRS.csv aliked+lightglue \
        /work/cache/hololens-000-aliked+lightglue OUT/holo-aliked --max-pairs 38
    # 2. per pose: its errors against the ground truth, the criteria of this checkout's
    #    test and (with --old FILE, e.g. main's nerfels/pose/confidence.py) of another's,
    #    and the verdicts with no test, the old test and this one
    python scripts/ambiguity_report.py measure OUT/holo-aliked [--old FILE] --json OUT/holo-aliked.json
    # 3. the table of docs/results.md §7.5 over the sets; CPU per estimate_pnp; the
    #    160 x 120 synthetic pairs
    python scripts/ambiguity_report.py summary OUT/*.json
    python scripts/ambiguity_report.py timing OUT/holo-aliked
    python scripts/ambiguity_report.py synthetic OUT/synth --old FILE

``dump`` writes one ``.npz`` per pair (points, pixels, K, image size, the pair's PnP seed
and settings, the ground-truth pose).  ``measure`` re-runs ``estimate_pnp`` on them with
the test off (the pose any test accepts or rejects: it never moves a pose), then measures
each criterion with its CPU time.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import sys
import time
from pathlib import Path

import numpy as np


def dump(args: argparse.Namespace) -> None:
    from nerfels.data import open_sequence
    from nerfels.data.pairs import read_pairs_csv
    from nerfels.geometry.numpy_ops import relative_pose
    from nerfels.methods import get_method
    from nerfels.methods.base import MethodContext
    from nerfels.methods.memo import PnPMemo

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seq = open_sequence(args.dataset)
    memo = PnPMemo(size=0, root=args.cache)
    method = get_method("pnp", MethodContext(features=args.features, pnp_memo=memo,
                                             options={"accept_enabled": False, "accept_ambiguity_trials": 0}))
    pairs = read_pairs_csv(args.pairs)[: args.max_pairs]
    for k, p in enumerate(pairs):
        ref, query = seq[p.ref], seq[p.query]
        memo.last_hit = None
        st = method.solve(ref, query)
        if memo.last_hit is False:
            print(f"warning: {p.ref}/{p.query} was not in the cache (matched now)", file=sys.stderr)
        valid = st.lifted.valid
        cfg = dataclasses.replace(method.pnp_config, seed=st.seed)
        np.savez(out / f"{k:03d}_{p.ref}_{p.query}.npz", X=st.lifted.points[valid], xy=st.matches.xy_query[valid],
                 K=query.K, width=query.width, height=query.height, seed=st.seed, ransac_px=cfg.ransac_px,
                 solver=cfg.effective_solver, T_gt=relative_pose(ref.T_world_cam, query.T_world_cam),
                 ref=p.ref, query=p.query, n_matches=len(st.matches))
        print(f"{k + 1}/{len(pairs)} {p.ref}/{p.query} {st.pnp.status} {len(st.matches)} matches", flush=True)


def _load_module(path: str):
    spec = importlib.util.spec_from_file_location("old_confidence", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def measure(args: argparse.Namespace) -> None:
    from nerfels.geometry.numpy_ops import pose_errors_np
    from nerfels.pose import confidence as new
    from nerfels.pose.pnp import PnPConfig, estimate_pnp

    old = _load_module(args.old) if args.old else None
    rows = []
    for f in sorted(Path(args.folder).glob("*.npz")):
        d = np.load(f)
        X, xy, K = d["X"], d["xy"], d["K"]
        W, H = int(d["width"]), int(d["height"])
        base = PnPConfig(ransac_px=float(d["ransac_px"]), solver=str(d["solver"]), seed=int(d["seed"]))
        off = dataclasses.replace(base, accept=new.ConfidenceConfig(enabled=False, ambiguity_trials=0))
        res = estimate_pnp(X, xy, K, W, H, off)
        row = {"pair": f"{d['ref']}/{d['query']}", "n_matches": int(d["n_matches"]), "status_off": res.status,
               "reason_off": res.reason}
        if res.ok:
            t_err, r_err = pose_errors_np(res.T_query_ref, d["T_gt"])
            usable = np.isfinite(X).all(-1) & np.isfinite(xy).all(-1)
            Xu, xyu = X[usable], xy[usable]
            c = res.confidence
            row.update(r_err_deg=float(r_err), t_err_m=float(t_err), n_inliers=c.n_inliers, n_usable=c.n_usable,
                       cells=c.cells, hull=c.hull_fraction, margin=c.margin)
            # main's other criteria (every threshold but the ambiguity's)
            row["fails_other"] = new.ConfidenceConfig(ambiguity_trials=0).check(c) != ""
            t0 = time.process_time()
            amb_new, T_far = new.far_pose_support(res.T_query_ref, Xu, xyu, K, base.ransac_px,
                                                  new.ConfidenceConfig().ambiguity_deg,
                                                  new.ConfidenceConfig().ambiguity_trials, base.seed, base.solver)
            row["cpu_new"] = time.process_time() - t0
            row["ambiguity_new"] = float(amb_new)
            row["far_deg_new"] = (None if T_far is None else
                                  float(new.rotation_angle_deg(T_far[:3, :3], res.T_query_ref[:3, :3])))
            if old is not None:
                t0 = time.process_time()
                amb_old, T_old = old.far_pose_support(res.T_query_ref, Xu, xyu, K, base.ransac_px, 10.0, 2000,
                                                      base.seed, base.solver)
                row["cpu_old"] = time.process_time() - t0
                row["ambiguity_old"] = float(amb_old)
                row["max_ambiguity_old"] = float(old.ConfidenceConfig().max_ambiguity)
            row["max_ambiguity_new"] = float(new.ConfidenceConfig().max_ambiguity)
            if hasattr(new, "rotation_std_deg"):
                row["rot_std_deg"] = new.rotation_std_deg(res.T_query_ref, Xu, xyu, K, base.ransac_px)
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


def summary(args: argparse.Namespace) -> None:
    """The table of docs/results.md §7.5 from ``measure``'s JSON files: per set the ok
    poses with no test, main's test (the other criteria and the old ambiguity at its
    threshold) and this one (at ``--threshold``, default this checkout's), split at 10
    degrees; then the accurate and gross ambiguities and a threshold sweep."""
    sets = [(Path(f).stem, json.loads(Path(f).read_text())) for f in args.files]
    gross = lambda r: r["r_err_deg"] > 10.0  # noqa: E731
    print("| set | pairs | ok, no test | > 10° | ok, main's test | > 10° | ok, this test | > 10° | "
          "≤ 10° lost vs no test | vs main's |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    acc, grs = [], []
    for name, rows in sets:
        posed = [r for r in rows if "r_err_deg" in r]
        thr = args.threshold if args.threshold is not None else (posed[0]["max_ambiguity_new"] if posed else 1.0)
        main_ok = [r for r in posed if not r["fails_other"] and r["ambiguity_old"] <= r["max_ambiguity_old"]]
        new_ok = [r for r in posed if not r["fails_other"] and r["ambiguity_new"] <= thr]
        n_acc = sum(not gross(r) for r in posed)
        m_acc = sum(not gross(r) for r in main_ok)
        k_acc = sum(not gross(r) for r in new_ok)
        print(f"| {name} | {len(rows)} | {len(posed)} | {sum(map(gross, posed))} | {len(main_ok)} | "
              f"{sum(map(gross, main_ok))} | {len(new_ok)} | {sum(map(gross, new_ok))} | "
              f"{n_acc - k_acc} of {n_acc} ({(n_acc - k_acc) / max(n_acc, 1):.1%}) | "
              f"{m_acc - k_acc} of {m_acc} ({(m_acc - k_acc) / max(m_acc, 1):.1%}) |")
        for r in posed:
            if not r["fails_other"]:
                (grs if gross(r) else acc).append((r["ambiguity_new"], name, r))
    a = np.array([v for v, *_ in acc])
    print(f"\naccurate poses passing the other criteria: {len(a)}, ambiguity median {np.median(a):.3f}, "
          f"95th {np.percentile(a, 95):.3f}, max {a.max():.3f}")
    print("gross poses passing the other criteria:",
          ", ".join(f"{n} {r['pair']} {r['r_err_deg']:.1f} deg: {v:.3f}" for v, n, r in sorted(grs, key=lambda x: x[0])))
    for thr in (0.80, 0.85, 0.86, 0.87, 0.9):
        print(f"threshold {thr:.2f}: gross kept {sum(v <= thr for v, *_ in grs)}, accurate lost {int((a > thr).sum())}")
    from nerfels.pose.confidence import ConfidenceConfig

    thr = args.threshold if args.threshold is not None else ConfidenceConfig().max_ambiguity
    lost = sorted((v, n, r["pair"], r["r_err_deg"]) for v, n, r in acc if v > thr)
    print(f"accurate lost at {thr:g}:", "; ".join(f"{n} {p} {e:.2f} deg ({v:.3f})" for v, n, p, e in lost))
    cpu_new = [r["cpu_new"] for _, rows in sets for r in rows if "cpu_new" in r]
    cpu_old = [r["cpu_old"] for _, rows in sets for r in rows if "cpu_old" in r]
    if cpu_new:
        print(f"CPU s per PnP's ambiguity: this {np.median(cpu_new):.3f} median, {np.mean(cpu_new):.3f} mean; "
              f"main's {np.median(cpu_old) if cpu_old else float('nan'):.3f} median, "
              f"{np.mean(cpu_old) if cpu_old else float('nan'):.3f} mean ({len(cpu_new)} poses)")


def timing(args: argparse.Namespace) -> None:
    """CPU seconds of ``estimate_pnp`` per pair with the default test and with
    ``ambiguity_trials=0``, on the dumped pairs, ``--repeat`` times each (the median of
    the repeats; the whole-pair median and mean over the pairs printed)."""
    import nerfels
    from nerfels.pose.confidence import ConfidenceConfig
    from nerfels.pose.pnp import PnPConfig, estimate_pnp

    per = {"default": [], "trials=0": []}
    for f in sorted(Path(args.folder).glob("*.npz")):
        d = np.load(f)
        base = PnPConfig(ransac_px=float(d["ransac_px"]), solver=str(d["solver"]), seed=int(d["seed"]))
        for name, cfg in (("default", base),
                          ("trials=0", dataclasses.replace(base, accept=ConfidenceConfig(ambiguity_trials=0)))):
            times = []
            for _ in range(args.repeat):
                t0 = time.process_time()
                estimate_pnp(d["X"], d["xy"], d["K"], int(d["width"]), int(d["height"]), cfg)
                times.append(time.process_time() - t0)
            per[name].append(float(np.median(times)))
    print(f"{nerfels.__file__}: {len(per['default'])} pairs; CPU s per estimate_pnp: " + "; ".join(
        f"{k} median {np.median(v):.4f} mean {np.mean(v):.4f}" for k, v in per.items()))


def synthetic(args: argparse.Namespace) -> None:
    """The 160 x 120 synthetic pairs (``write_synthetic_sequence``, 4 frames, ``gt``
    features with 1, 1.5 and 2 px of keypoint noise, seed 3): this checkout's ambiguity,
    the old rule's (``--old``), the far pose's angle by each and the predicted rotation
    std."""
    from nerfels.data import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence
    from nerfels.methods import get_method
    from nerfels.methods.base import MethodContext
    from nerfels.pose import confidence as new

    old = _load_module(args.old) if args.old else None
    seq = open_sequence(write_synthetic_sequence(Path(args.out), SynthConfig(frames=4, width=160, height=120),
                                                 overwrite=True, progress=False))
    for noise in (1.0, 1.5, 2.0):
        for a, b in ((0, 1), (0, 2), (1, 2), (2, 3)):
            m = get_method("pnp", MethodContext(features="gt", keypoint_noise_px=noise, seed=3,
                                                options={"accept_enabled": False}))
            st = m.solve(seq[a], seq[b])
            T = st.pnp.T_query_ref
            X, xy, K = st.lifted.points[st.lifted.valid], st.matches.xy_query[st.lifted.valid], seq[b].K
            line = f"noise {noise} px, frames {a}/{b}: {len(X)} matches, {st.pnp.n_inliers} inliers"
            for name, mod in (("this", new), ("old", old)):
                if mod is None:
                    continue
                amb, T_far = mod.far_pose_support(T, X, xy, K, 4.0, 10.0, 2000, st.seed)
                far = "-" if T_far is None else f"{float(new.rotation_angle_deg(T_far[:3, :3], T[:3, :3])):.1f} deg"
                line += f"; {name} {amb:.3f} (far pose {far})"
            print(line + f"; rotation std {new.rotation_std_deg(T, X, xy, K, 4.0):.2f} deg", flush=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump")
    d.add_argument("dataset")
    d.add_argument("pairs")
    d.add_argument("features")
    d.add_argument("cache")
    d.add_argument("out")
    d.add_argument("--max-pairs", type=int, default=None)
    m = sub.add_parser("measure")
    m.add_argument("folder")
    m.add_argument("--old", default=None, help="another checkout's nerfels/pose/confidence.py (main's test)")
    m.add_argument("--json", default=None)
    t = sub.add_parser("timing")
    t.add_argument("folder")
    t.add_argument("--repeat", type=int, default=3)
    y = sub.add_parser("synthetic")
    y.add_argument("out", help="folder for the synthetic sequence")
    y.add_argument("--old", default=None)
    s = sub.add_parser("summary")
    s.add_argument("files", nargs="+")
    s.add_argument("--threshold", type=float, default=None)
    args = ap.parse_args(argv)
    {"dump": dump, "measure": measure, "summary": summary, "timing": timing,
     "synthetic": synthetic}[args.cmd](args)


if __name__ == "__main__":
    main()
