"""Where is the minimum of the Nerfels' photometric cost once its fine structure is smoothed
away?  (docs/results.md §3.46.)

A secant LM smooths only the Jacobian: it still accepts or rejects each step on the cost
itself, so on a cost rough at the step's scale it stops at a local dip like the exact LM does.
Here the smoothed cost itself is minimised, derivative-free: ``f_H(T)``, the mean of the
photometric-only cost over the secant's stencil ``exp(+-H e_j) T`` (12 poses, the objective of
``scripts/secant_costs.py --smooth H``: one objective a pair, built from the truth, its noise
scale measured there), by Powell's method over the twist, for each ``H`` of ``--steps`` in
order (coarse to fine, each warm-started where the last ended), from the truth and from PnP's
pose.  If the Nerfels' drift is the roughness of the cost, both starts end at one pose near the
truth; if it is a bias of the minimum, they end together away from it (or apart, if the
smoothed cost is still not one basin).

    python scripts/smoothed_minimum.py /work/runs9/demo-room /work/runs9/pairs/synth-20.csv OUT.jsonl \
      --model assets/demo/model.pt --features sift --match-cache /work/cache/demo-room-sift \
      --inversion-cache runs/sec/inv --pnp /work/runs10/room-clean-sift-pnp/results.json \
      --steps 0.004,0.001 [--max-pairs 8] [--option renderer=baked-colour]
    python scripts/smoothed_minimum.py --report OUT.jsonl
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from secant_costs import _poses, objective  # noqa: E402


def _dist(A, B) -> tuple[float, float]:
    import numpy as np

    A, B = np.asarray(A, np.float64), np.asarray(B, np.float64)
    c = np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2, -1.0, 1.0)
    return float(np.degrees(np.arccos(c))), 100 * float(np.linalg.norm(A[:3, 3] - B[:3, 3]))


def _pair(a, ref: str, query: str, pnp: dict) -> dict:
    import numpy as np
    import torch
    from scipy.optimize import minimize

    from nerfels.geometry.se3 import se3_exp

    got = objective(a, ref, query)
    if isinstance(got, dict):
        return got
    cost, gt = got
    eye = torch.eye(6, dtype=torch.float64)

    def smoothed(T: np.ndarray, h: float) -> float:
        Tt = torch.from_numpy(T)
        vals = [cost((se3_exp(s * h * eye[j]) @ Tt).numpy()) for j in range(6) for s in (1.0, -1.0)]
        v = sum(vals) / len(vals)
        return v if np.isfinite(v) else 1e30

    starts = {"gt": gt}
    if (ref, query) in pnp:
        starts["pnp"] = pnp[(ref, query)][0]
    out = {"ref": ref, "query": query, "steps": a.steps, "options": a.option, "runs": {}}
    scale = a.scale
    for name, T0 in starts.items():
        T, log, t0 = np.array(T0, np.float64), [], time.process_time()
        for h in a.steps:
            base = T.copy()

            def f(x, base=base, h=h):
                return smoothed((se3_exp(torch.from_numpy(x * scale)) @ torch.from_numpy(base)).numpy(), h)

            r = minimize(f, np.zeros(6), method="Powell", bounds=[(-a.bound, a.bound)] * 6,
                         options={"xtol": a.xtol, "ftol": 1e-9, "maxfev": a.maxfev})
            T = (se3_exp(torch.from_numpy(r.x * scale)) @ torch.from_numpy(base)).numpy()
            log.append({"step": h, "nfev": int(r.nfev), "message": str(r.message), "f_start": f(np.zeros(6)),
                        "f_end": float(r.fun), "moved": _dist(T, base)})
        out["runs"][name] = {"T_query_ref": T.tolist(), "error": _dist(T, gt), "stages": log,
                             "cost_end": cost(T), "cost_gt": cost(gt),
                             "smooth_end": {f"{h:g}": smoothed(T, h) for h in a.steps},
                             "smooth_gt": {f"{h:g}": smoothed(gt, h) for h in a.steps},
                             "moved": _dist(T, T0), "cpu_s": time.process_time() - t0}
    if "pnp" in starts:
        out["apart"] = _dist(out["runs"]["gt"]["T_query_ref"], out["runs"]["pnp"]["T_query_ref"])
        out["pnp_error"] = _dist(starts["pnp"], gt)
    return out


def report(paths: list[str]) -> None:
    rows = [json.loads(line) for p in paths for line in Path(p).read_text().splitlines() if line.strip()]
    rows = [r for r in rows if "runs" in r and "pnp" in r["runs"]]
    if not rows:
        print("no pair with both starts")
        return
    med = statistics.median
    h = f"{rows[0]['steps'][-1]:g}"
    print(f"{len(rows)} pairs; smoothed cost f_H minimised by Powell, H = {rows[0]['steps']} in turn; "
          f"PnP's error {med(r['pnp_error'][0] for r in rows):.3f} deg / {med(r['pnp_error'][1] for r in rows):.2f} cm")
    print("| start | end's distance from the truth R / t (median) | moved from the start R / t | "
          f"f_{h} at the end below the truth's (pairs) | nearer the truth than PnP R / t | CPU s a pair |")
    print("|---|---|---|---|---|---|")
    for s in ("gt", "pnp"):
        runs = [r["runs"][s] for r in rows]
        below = sum(x["smooth_end"][h] < x["smooth_gt"][h] for x in runs)
        nr = sum(x["error"][0] < r["pnp_error"][0] for x, r in zip(runs, rows))
        nt = sum(x["error"][1] < r["pnp_error"][1] for x, r in zip(runs, rows))
        print(f"| {s} | {med(x['error'][0] for x in runs):.3f} / {med(x['error'][1] for x in runs):.2f} | "
              f"{med(x['moved'][0] for x in runs):.3f} / {med(x['moved'][1] for x in runs):.2f} | "
              f"{below} of {len(runs)} | {nr} / {nt} of {len(runs)} | {med(x['cpu_s'] for x in runs):.1f} |")
    print(f"the two ends apart: {med(r['apart'][0] for r in rows):.3f} deg / {med(r['apart'][1] for r in rows):.2f} cm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("pairs", nargs="?")
    ap.add_argument("out", nargs="?")
    ap.add_argument("--report", nargs="+")
    ap.add_argument("--model", default="assets/demo/model.pt")
    ap.add_argument("--features", default="sift")
    ap.add_argument("--match-cache")
    ap.add_argument("--inversion-cache")
    ap.add_argument("--pnp", required=False, help="PnP's results.json: the second start")
    ap.add_argument("--steps", type=lambda v: [float(x) for x in v.split(",")], default=[0.004, 0.001])
    ap.add_argument("--scale", type=float, default=0.004, help="the twist's unit for Powell (rad / m)")
    ap.add_argument("--bound", type=float, default=10.0, help="|twist| <= bound * scale per axis")
    ap.add_argument("--xtol", type=float, default=0.01, help="Powell's xtol, in units of --scale")
    ap.add_argument("--maxfev", type=int, default=400)
    ap.add_argument("--max-pairs", type=int, default=0)
    ap.add_argument("--option", action="append", default=[])
    a = ap.parse_args()
    if a.report:
        return report(a.report)
    if not (a.dataset and a.pairs and a.out and a.pnp):
        ap.error("give DATASET PAIRS OUT --pnp PNP/results.json, or --report")
    pnp = _poses(a.pnp)
    with open(a.pairs) as f:
        pairs = [(r["ref"], r["query"]) for r in csv.DictReader(f)]
    if a.max_pairs:
        pairs = pairs[:a.max_pairs]
    with open(a.out, "w") as out:
        for ref, query in pairs:
            row = _pair(a, ref, query, pnp)
            out.write(json.dumps(row) + "\n")
            out.flush()
            if "runs" in row:
                print(ref, query, " ".join(f"{s}: {x['error'][0]:.3f} deg {x['error'][1]:.2f} cm" for s, x in
                                            row["runs"].items()), file=sys.stderr)
    report([a.out])


if __name__ == "__main__":
    main()
