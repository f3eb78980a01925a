"""docs/results.md §3.41: photometric-only drift from the exact truth on the planted rooms, and
the same runs re-scored against a truth jittered per frame by HoloLens' measured error.

    python scripts/planted_report.py runs/planted/ev [--jitter-seeds 10] [--jitter-r-deg 0.40 --jitter-t-cm 1.0]

Runs are ``EV/<variant>-<method>/results.json`` (``runs/planted/run_evals.sh``).  Every table
is over the pairs every run in it solved.  "ratio": median drift over the clean room's PnP
median on the same pairs (PnP is the scale; the variant's own PnP median is in its own row).
"nearer than clean": pairs whose drift (R / t) is below the same method's on the clean room.
"fallbacks": pairs whose refinement returned its start (drift below 1e-9 deg).

Jitter: each frame's truth ``T_world_cam`` becomes ``T_world_cam Exp(xi)``, ``xi`` isotropic
Gaussian with per-axis sigmas ``r / 1.538`` and ``t / 1.538`` (so the median per-frame
correction is ``r`` and ``t``: §3.38's 0.40 deg and 1.0 cm), a new draw per seed; every run's
``T_query_ref`` and PnP's are scored against the jittered relative pose (post hoc, the same
estimates).  The exact truth is first checked to reproduce each results.json's errors.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from nerfels.eval.paired import sign_test

VARIANTS = ["clean", "depth-noise", "depth-noise-kinect", "depth-edges", "registration", "registration-holo", "exposure",
            "blur", "blur-long", "rolling-shutter", "rs-half", "rs-blur", "all"]
METHODS = ["pnp", "direct", "direct-p6", "planar", "simulated", "nerfels", "direct-pnp", "nerfels-pnp"]
LABEL = {"pnp": "PnP (sift)", "direct": "`direct` (2000 px)", "direct-p6": "`direct`, `direct_patches=6`",
         "planar": "`planar`", "simulated": "`simulated`", "nerfels": "`nerfels` (demo model)",
         "direct-pnp": "`direct` defaults, from PnP", "nerfels-pnp": "`nerfels` defaults, from PnP"}


def _exp(xi):
    from scipy.spatial.transform import Rotation

    w, v = xi[:3], xi[3:]
    th = np.linalg.norm(w)
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    V = np.eye(3) + ((1 - math.cos(th)) / th**2 * W + (th - math.sin(th)) / th**3 * W @ W if th > 1e-12 else 0.5 * W)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rotation.from_rotvec(w).as_matrix(), V @ v
    return T


def errors(T_est, T_gt):
    from nerfels.geometry.numpy_ops import pose_errors_np

    t, r = pose_errors_np(np.asarray(T_est), np.asarray(T_gt))
    return r, 100 * t


def load(ev: Path):
    runs = {}
    for v in VARIANTS:
        for m in METHODS:
            f = ev / f"{v}-{m}" / "results.json"
            if f.exists():
                d = json.loads(f.read_text())
                if not d.get("complete"):
                    print(f"(skipped, incomplete: {f})")
                    continue
                runs[v, m] = {(p["ref"], p["query"]): p for p in d["pairs"]}
    return runs


def truth(dataset: Path, frames):
    return {f: np.loadtxt(dataset / f"{f}.pose.txt") for f in frames}


def main() -> None:
    from nerfels.geometry.numpy_ops import relative_pose

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("ev", type=Path)
    ap.add_argument("--dataset", type=Path, default=Path("/work/runs9/demo-room"), help="the clean room (poses)")
    ap.add_argument("--jitter-seeds", type=int, default=10)
    ap.add_argument("--jitter", action="append", default=None, metavar="R_DEG,T_CM",
                    help="median per-frame correction (repeatable; default 0.40,1.0: §3.38's, and 0.21,0.53: "
                         "§3.40's 0.30 deg a pair)")
    ap.add_argument("--jitter-variants", default="clean,all")
    ap.add_argument("--variants", default=None, help="comma-separated (default: every one found); the pairs "
                                                       "are those every run of these variants solved")
    args = ap.parse_args()
    runs = load(args.ev)
    if args.variants:
        keep = set(args.variants.split(",")) | {"clean"}
        runs = {k: r for k, r in runs.items() if k[0] in keep}
    if ("clean", "pnp") not in runs:
        raise SystemExit("no clean-pnp run")
    keys = [k for k in runs["clean", "pnp"] if all(r.get(k, {}).get("status") == "ok" for r in runs.values())]
    frames = sorted({f for k in keys for f in k})
    gt = truth(args.dataset, frames)
    T_gt = {k: relative_pose(gt[k[0]], gt[k[1]]) for k in keys}
    est = {}
    for (v, m), r in runs.items():
        E = np.stack([np.asarray(r[k]["T_query_ref"], float) for k in keys])
        er, et = errors(E, np.stack([T_gt[k] for k in keys]))
        assert np.allclose(er, [r[k]["r_err_deg"] for k in keys], atol=1e-6), (v, m)
        assert np.allclose(et, [100 * r[k]["t_err_m"] for k in keys], atol=1e-6), (v, m)
        est[v, m] = (E, er, et)
    pr, pt = est["clean", "pnp"][1:]
    PR, PT = np.median(pr), np.median(pt)
    print(f"{len(keys)} pairs every run solved (of {len(runs['clean', 'pnp'])}); clean PnP median {PR:.3f} deg / {PT:.2f} cm\n")
    print("| variant | method | median drift R (deg) | t (cm) | ratio to clean PnP R / t | nearer than clean R / t "
          "| sign-test p R / t | fallbacks |")
    print("|---|---|---|---|---|---|---|---|")
    for v in VARIANTS:
        for m in METHODS:
            if (v, m) not in est:
                continue
            _, er, et = est[v, m]
            near = p = "–"
            if v != "clean" and ("clean", m) in est:
                cr, ct = est["clean", m][1:]
                near = f"{int((er < cr).sum())} / {int((et < ct).sum())}"
                p = f"{sign_test(er - cr).p:.2f} / {sign_test(et - ct).p:.2f}"
            fb = int((er < 1e-9).sum()) if m != "pnp" else "–"
            print(f"| {v} | {LABEL[m]} | {np.median(er):.3f} | {np.median(et):.2f} | "
                  f"{np.median(er) / PR:.2f} / {np.median(et) / PT:.2f} | {near} | {p} | {fb} |")
    wide_table(est, PR, PT)
    for level in args.jitter or ["0.40,1.0", "0.21,0.53"]:
        jitter_table(args, level, keys, gt, est, pr, pt)


def wide_table(est, PR, PT):
    """One row a variant, one column a method: drift R / t, its ratio to the clean PnP in R, and
    a mark where the sign test over the pairs says the variant moved it (p < 0.05): + farther
    from the truth than on the clean room, - nearer."""
    methods = [m for m in METHODS if any((v, m) in est for v in VARIANTS)]
    print("\n| variant | " + " | ".join(LABEL[m] for m in methods) + " |")
    print("|---|" + "---|" * len(methods))
    for v in VARIANTS:
        if not any((v, m) in est for m in methods):
            continue
        cells = []
        for m in methods:
            if (v, m) not in est:
                cells.append("–")
                continue
            _, er, et = est[v, m]
            mark = ""
            if v != "clean" and ("clean", m) in est:
                cr, ct = est["clean", m][1:]
                for e, c, axis in ((er, cr, "R"), (et, ct, "t")):
                    st = sign_test(e - c)
                    if st.nearer + st.farther and st.p < 0.05:
                        mark += f" {'-' if st.nearer > st.farther else '+'}{axis}"
            cells.append(f"{np.median(er):.3f} / {np.median(et):.2f} ({np.median(er) / PR:.2f}x){mark}")
        print(f"| {v} | " + " | ".join(cells) + " |")


def jitter_table(args, level, keys, gt, est, pr, pt):
    from nerfels.geometry.numpy_ops import relative_pose

    r_deg, t_cm = (float(x) for x in level.split(","))
    sr, st = math.radians(r_deg) / 1.538, t_cm / 100 / 1.538
    print(f"\nTruth jittered per frame (median correction {r_deg} deg / {t_cm} cm; "
          f"{args.jitter_seeds} seeds): medians over the {len(keys)} pairs, mean over seeds [min-max]\n")
    print("| variant | method | exact: R / t | ratio | jittered: R (deg) | t (cm) | ratio R | ratio t | > PnP R / t (mean) |")
    print("|---|---|---|---|---|---|---|---|---|")
    all_frames = sorted({f for k in keys for f in k})
    jit = []
    for s in range(args.jitter_seeds):
        rng = np.random.default_rng([20, s])
        J = {f: gt[f] @ _exp(np.concatenate([sr * rng.standard_normal(3), st * rng.standard_normal(3)])) for f in all_frames}
        jit.append(np.stack([relative_pose(J[k[0]], J[k[1]]) for k in keys]))
    jv = args.jitter_variants.split(",")
    for v in VARIANTS:
        if v not in jv:
            continue
        for m in METHODS:
            if (v, m) not in est:
                continue
            E, er, et = est[v, m]
            rows = []
            for Tj in jit:
                jr, jt = errors(E, Tj)
                qr, qt = errors(est[v, "pnp"][0] if (v, "pnp") in est else est["clean", "pnp"][0], Tj)
                rows.append((np.median(jr), np.median(jt), np.median(jr) / np.median(qr), np.median(jt) / np.median(qt),
                             (jr > qr).sum(), (jt > qt).sum()))
            a = np.array(rows)

            def f(i, p=3):
                return f"{a[:, i].mean():.{p}f} [{a[:, i].min():.{p}f}-{a[:, i].max():.{p}f}]"
            own = est[v, "pnp"][1:] if (v, "pnp") in est else (pr, pt)
            print(f"| {v} | {LABEL[m]} | {np.median(er):.3f} / {np.median(et):.2f} | "
                  f"{np.median(er) / np.median(own[0]):.2f} / {np.median(et) / np.median(own[1]):.2f} | "
                  f"{f(0)} | {f(1, 2)} | {f(2, 2)} | {f(3, 2)} | {a[:, 4].mean():.1f} / {a[:, 5].mean():.1f} |")


if __name__ == "__main__":
    main()
