"""Each field's cost along the line from the truth to a run's end (docs/results.md §3.51).

Per pair: the pose ``exp(s xi) T_gt``, ``xi = log(T_end T_gt^-1)`` (the left twist from the
truth to the run's end pose, ``--to RUN/results.json``), for ``s`` in ``--s`` (default -1 to 2
in steps of 0.05): 0 is the truth, 1 the run's end.  At each pose the photometric-only
objective of each field (``--field NAME=OPTION,OPTION``: the ``nerfels`` method's options,
e.g. ``bc=renderer=baked-colour``; ``@mask=A`` sets the patches' mask to ``alpha > A``; each built once from the truth, its noise scale measured
there, as in ``scripts/secant_costs.py``) over its cost at the truth.  A field whose minimum
lies at the run's end has its lowest value near ``s = 1``; a dip only at ``s = 1`` that the
other fields do not share is the field's own local structure.  ``--report`` prints, per
field, the median over the pairs of the cost at ``s = 1`` and of the ``s`` of the profile's
minimum, and the ripple: the RMS of the profile about a quadratic fit.

    python scripts/bake_profile.py /work/runs9/demo-room /work/runs9/pairs/synth-20.csv OUT.jsonl \
      --to /work/runs11-saved/roomdensity/rd/bake-gt/results.json --max-pairs 6 \
      --field bake= --field bc=renderer=baked-colour --field b64=bake_resolution=64 \
      --match-cache /work/cache/demo-room-sift --inversion-cache runs/bu/inv
    python scripts/bake_profile.py --report OUT.jsonl
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _pair(a, ref, query, end) -> dict:
    import copy

    import numpy as np
    import torch

    from nerfels.geometry.numpy_ops import nearest_rigid
    from nerfels.geometry.se3 import se3_exp, se3_log
    from nerfels.pipeline import open_pair
    from render_fidelity import captured_nerfels

    Tg = torch.from_numpy(nearest_rigid(end[0]))
    out = {"ref": ref, "query": query, "s": a.s, "end_err": list(end[1:]), "profiles": {}, "counts": {},
           "mean": {}}
    pair = open_pair(a.dataset, ref, query)
    Tgt = torch.from_numpy(nearest_rigid(pair.T_query_ref_gt))
    xi = se3_log(Tg @ torch.linalg.inv(Tgt))
    for name, opts in a.field.items():
        b = copy.copy(a)
        b.option = list(a.option) + [o for o in opts if not o.startswith("@mask=")]
        result, capture, _ = captured_nerfels(b, pair)
        if capture.patch_model is None:
            return {"ref": ref, "query": query, "error": f"no patches ({result.status}: {result.reason})"}
        for o in opts:  # @mask=A: the patches' mask is alpha > A (RenderConfig.mask_alpha_threshold)
            if o.startswith("@mask="):
                pm = capture.patch_model
                pm.render = pm.render.replace(mask_alpha_threshold=float(o[6:]))
        problem, _ = capture.problem()
        cost, count, mean = [], [], []
        with torch.no_grad():
            for s in a.s:
                terms = problem.evaluate(se3_exp(s * xi) @ Tgt)
                cost.append(float(terms.total))
                count.append(int(terms.patch_counts.sum()))
                mean.append(float(terms.total) / max(count[-1], 1))
        i0 = min(range(len(a.s)), key=lambda i: abs(a.s[i]))
        out["profiles"][name] = [c / cost[i0] for c in cost]  # the objective (a weighted sum over the masks)
        out["counts"][name] = count  # masked samples
        out["mean"][name] = [m / mean[i0] for m in mean]  # the objective per masked sample
    return out


def report(paths) -> None:
    import numpy as np

    rows = [json.loads(line) for p in paths for line in Path(p).read_text().splitlines() if line.strip()]
    rows = [r for r in rows if "profiles" in r]
    names = list(rows[0]["profiles"])
    print(f"{len(rows)} pairs; each field's cost on the line exp(s xi) T_gt (s = 0 the truth, 1 the run's end; "
          f"ends a median {statistics.median(r['end_err'][0] for r in rows):.3f} deg / "
          f"{statistics.median(r['end_err'][1] for r in rows):.2f} cm from the truth) over its cost at the truth")
    print("| field | cost at s = 1 (pairs below 1) | s of the profile's minimum (median; pairs in 0.5-1.5) | "
          "quadratic fit's minimum s | ripple about the quadratic (RMS, x 1e-3) |")
    print("|---|---|---|---|---|")
    for n in [x + k for x in names for k in ("", " per sample")]:
        at1, smin, qmin, rip = [], [], [], []
        for r in rows:
            key, field = ("mean", n[:-len(" per sample")]) if n.endswith(" per sample") else ("profiles", n)
            s, p = np.asarray(r["s"]), np.asarray(r[key][field])
            at1.append(float(np.interp(1.0, s, p)))
            smin.append(float(s[int(np.argmin(p))]))
            c = np.polyfit(s, p, 2)
            qmin.append(float(-c[1] / (2 * c[0])) if c[0] > 0 else float("nan"))
            rip.append(float(np.sqrt(np.mean((p - np.polyval(c, s)) ** 2))))
        q = [x for x in qmin if x == x]
        print(f"| {n} | {statistics.median(at1):.4f} ({sum(x < 1 for x in at1)} of {len(at1)}) | "
              f"{statistics.median(smin):.2f} ({sum(0.5 <= x <= 1.5 for x in smin)} of {len(smin)}) | "
              f"{statistics.median(q) if q else float('nan'):.2f} | {1e3 * statistics.median(rip):.2f} |")
    print("masked samples at s = 1 over the truth's (median; pairs with fewer):",
          {n: (statistics.median(np.interp(1.0, r["s"], r["counts"][n]) / np.interp(0.0, r["s"], r["counts"][n])
                                 for r in rows),
               sum(np.interp(1.0, r["s"], r["counts"][n]) < np.interp(0.0, r["s"], r["counts"][n]) for r in rows))
           for n in names})


def main() -> None:
    from render_fidelity import captured_parser, read_pairs

    ap = captured_parser(__doc__)
    ap.add_argument("--to", help="RUN/results.json: the run whose end poses the lines lead to")
    ap.add_argument("--field", action="append", default=[], help="NAME=OPTION,OPTION (method options)")
    ap.add_argument("--s", type=lambda v: [float(x) for x in v.split(",")],
                    default=[round(-1 + 0.05 * i, 4) for i in range(61)])
    ap.add_argument("--max-pairs", type=int, default=0)
    a = ap.parse_args()
    if a.report:
        return report(a.report)
    if not (a.dataset and a.pairs and a.out and a.to and a.field):
        ap.error("give DATASET PAIRS OUT --to RUN --field ..., or --report")
    a.field = {f.split("=", 1)[0]: [o for o in f.split("=", 1)[1].split(",") if o] for f in a.field}
    from secant_costs import _poses

    ends = _poses(a.to)
    pairs = read_pairs(a.pairs)
    pairs = [p for p in pairs if p in ends][: a.max_pairs or None]
    with open(a.out, "w") as out:
        for ref, query in pairs:
            row = _pair(a, ref, query, ends[(ref, query)])
            out.write(json.dumps(row) + "\n")
            out.flush()
            print(ref, query, {n: round(min(p), 4) for n, p in row.get("profiles", {}).items()}, file=sys.stderr)
    report([a.out])


if __name__ == "__main__":
    main()
