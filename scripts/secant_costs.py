"""Is the truth the photometric term's minimum?  (docs/results.md §3.46.)

Per pair of a pairs file: the ``nerfels`` method's photometric-only objective is built once
from the truth (``--start gt``, ``preset=noise``, ``reprojection=false``, one LM step: only
the objective is wanted; its noise scale estimated at the truth, the images as given), and
evaluated, with that one noise scale, at the truth and at each run's final pose (and at PnP's
pose when ``--pnp`` is given).  A run that ends at a lower cost than the truth's found a pose
the term prefers to the truth: the term's own minimum is off the truth there (a bias of the
minimum, which no solver removes).  A run that ends above the truth's cost stopped short of a
pose the term prefers (roughness, a basin, an early stop).  ``--smooth H`` scores the same
poses on the cost averaged over the secant's stencil ``exp(+-H e_j) T`` (12 poses): the cost
with its structure finer than ``H`` smoothed away, which a secant LM of step ``H`` would
descend if it were the roughness that stopped it.

    python scripts/secant_costs.py /work/runs9/demo-room /work/runs9/pairs/synth-20.csv OUT.jsonl \
      --model assets/demo/model.pt --features sift --match-cache /work/cache/demo-room-sift \
      --inversion-cache runs/sec/inv --pnp /work/runs10/room-clean-sift-pnp/results.json \
      --run bake-gt=RUN/results.json [--run NAME=RUN/results.json ...] [--option renderer=baked-colour] \
      [--smooth 0.001,0.004]
    python scripts/secant_costs.py --report OUT.jsonl
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path


def _poses(path: str) -> dict:
    import numpy as np

    return {(p["ref"], p["query"]): (np.asarray(p["T_query_ref"], np.float64), p["r_err_deg"], 100 * p["t_err_m"])
            for p in json.loads(Path(path).read_text())["pairs"] if p["status"] == "ok" and p.get("T_query_ref")}


def objective(a, ref: str, query: str):
    """``(cost, T_gt)``: the pair's photometric-only objective built from the truth (``cost(T
    [4, 4] numpy) -> float``, its noise scale measured at the truth), or a dict with ``error``."""
    import torch

    from nerfels.geometry.numpy_ops import nearest_rigid
    from nerfels.pipeline import open_pair
    from render_fidelity import captured_nerfels

    pair = open_pair(a.dataset, ref, query)
    result, capture, _ = captured_nerfels(a, pair)
    if capture.patch_model is None:
        return {"ref": ref, "query": query, "error": f"no patches ({result.status}: {result.reason})"}
    problem, _ = capture.problem()

    def cost(T) -> float:
        with torch.no_grad():
            return float(problem.evaluate(torch.from_numpy(nearest_rigid(T))).total)

    return cost, nearest_rigid(pair.T_query_ref_gt)


def _pair(a, ref: str, query: str, poses: dict) -> dict:
    import torch

    from nerfels.geometry.numpy_ops import nearest_rigid

    got = objective(a, ref, query)
    if isinstance(got, dict):
        return got
    cost, gt = got

    def smoothed(T, h: float) -> float:
        """The mean cost over the 12 poses ``exp(+-h e_j) T``: the secant's own stencil."""
        from nerfels.geometry.se3 import se3_exp

        T = torch.from_numpy(nearest_rigid(T))
        vals = []
        with torch.no_grad():
            for j in range(6):
                for sign in (1.0, -1.0):
                    e = torch.zeros(6, dtype=torch.float64)
                    e[j] = sign * h
                    vals.append(cost((se3_exp(e) @ T).numpy()))
        return sum(vals) / len(vals)

    named = {"gt": gt, **{name: table[(ref, query)][0] for name, table in poses.items() if (ref, query) in table}}
    out = {"ref": ref, "query": query, "options": a.option, "cost": {n: cost(T) for n, T in named.items()},
           "errors": {name: table[(ref, query)][1:] for name, table in poses.items() if (ref, query) in table}}
    for h in a.smooth:
        out[f"smooth_{h:g}"] = {n: smoothed(T, h) for n, T in named.items()}
        if a.stencil_spread:  # the same average at the truth over rotated stencils: its own noise
            import numpy as np

            from nerfels.geometry.se3 import se3_exp

            rng, Tg, vals = np.random.default_rng(0), torch.from_numpy(gt), []
            for _ in range(a.stencil_spread):
                Q = np.linalg.qr(rng.standard_normal((6, 6)))[0]  # an orthonormal basis of the twist
                vals.append(sum(cost((se3_exp(torch.from_numpy(s * h * Q[:, j])) @ Tg).numpy())
                                for j in range(6) for s in (1.0, -1.0)) / 12)
            out[f"spread_{h:g}"] = vals
    return out


def report(paths: list[str]) -> None:
    rows = [json.loads(line) for p in paths for line in Path(p).read_text().splitlines() if line.strip()]
    rows = [r for r in rows if "cost" in r]
    names = [n for n in rows[0]["cost"] if n != "gt"] if rows else []
    kinds = ["cost"] + sorted({k for r in rows for k in r if k.startswith("smooth_")})
    print(f"{len(rows)} pairs; the cost at each run's end over the cost at the truth (one objective a pair, "
          "its noise scale measured at the truth); smooth_H: the mean cost over the 12 poses exp(+-H e_j) T")
    print("| run | pairs | " + " | ".join(f"{k}: median / truth's, pairs below the truth's" for k in kinds) + " |")
    print("|---|---|" + "---|" * len(kinds))
    for n in names:
        cells, count = [], 0
        for k in kinds:
            ratio = [r[k][n] / r[k]["gt"] for r in rows if n in r.get(k, {}) and r[k]["gt"] > 0]
            count = max(count, len(ratio))
            cells.append(f"{statistics.median(ratio):.4f}, {sum(x < 1.0 for x in ratio)} of {len(ratio)}"
                         if ratio else "–")
        print(f"| {n} | {count} | " + " | ".join(cells) + " |")
    for k in sorted({k for r in rows for k in r if k.startswith("spread_")}):
        sd = [statistics.pstdev(r[k]) / r["smooth_" + k[7:]]["gt"] for r in rows if k in r]
        print(f"{k}: the truth's smoothed cost over {len(rows[0][k])} rotated stencils varies by a median "
              f"{100 * statistics.median(sd):.3f}% (sd over the stencils / the cost)")
    # the lowest cost known a pair (over every run's end), and how far from the truth it lies
    for k in kinds:
        best = []
        for r in rows:
            if r.get("errors"):
                n = min((x for x in r[k] if x != "gt" and x in r["errors"]), key=lambda x: r[k][x], default=None)
                if n is not None:
                    best.append((r[k][n] < r[k]["gt"], *r["errors"][n]))
        if best:
            below = [b for b in best if b[0]]
            print(f"{k}: the lowest end a pair lies below the truth's on {len(below)} of {len(best)} pairs; "
                  f"its median distance from the truth {statistics.median(b[1] for b in best):.3f} deg / "
                  f"{statistics.median(b[2] for b in best):.2f} cm")


def main() -> None:
    from render_fidelity import captured_parser, read_pairs

    ap = captured_parser(__doc__)
    ap.add_argument("--pnp", help="PnP's results.json: its pose is scored too, as `pnp`")
    ap.add_argument("--run", action="append", default=[], help="NAME=RUN/results.json")
    ap.add_argument("--stencil-spread", type=int, default=0,
                    help="N: also the smoothed cost at the truth over N randomly rotated stencils (its noise)")
    ap.add_argument("--smooth", type=lambda v: [float(x) for x in v.split(",")], default=[],
                    help="H1,H2: also the mean cost over the secant's 12-pose stencil at each step H (rad / m)")
    a = ap.parse_args()
    if a.report:
        return report(a.report)
    if not (a.dataset and a.pairs and a.out):
        ap.error("give DATASET PAIRS OUT, or --report")
    poses = {}
    if a.pnp:
        poses["pnp"] = _poses(a.pnp)
    for spec in a.run:
        name, _, path = spec.partition("=")
        if not path:
            ap.error(f"--run wants NAME=PATH, got {spec!r}")
        poses[name] = _poses(path)
    pairs = read_pairs(a.pairs)
    with open(a.out, "w") as out:
        for ref, query in pairs:
            row = _pair(a, ref, query, poses)
            out.write(json.dumps(row) + "\n")
            out.flush()
            c = row.get("cost", {})
            print(ref, query, " ".join(f"{k}={v:.4g}" for k, v in c.items()) if c else row.get("error"),
                  file=sys.stderr)
    report([a.out])


if __name__ == "__main__":
    main()
