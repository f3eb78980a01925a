"""CPU seconds of `nerfels bench pair`'s re-run (the same pair re-solved with
``lambda_photo`` halved, the inversion and bake from the memo) on a sequence's pairs,
one torch thread, with an optional cProfile of one re-run (docs/results.md §3.26).

    python scripts/rerun_profile.py DATASET MODEL [--pairs N] [--repeats R] [--profile OUT.prof]
        [--option KEY=VALUE ...] [--poses OUT.json]

The pairs are bench pair's (``nerfels.bench._pair_candidates``), the first N that PnP
solves; each pair is solved once with memos, then re-solved R times with the changed
option; the median CPU seconds of a re-run and of its refine stage are printed, and
with ``--poses`` the final poses (for a bit-identity check between two code versions).
"""
import argparse, json, time
from pathlib import Path

import numpy as np

from nerfels.numerics import set_threads

set_threads(1)
from nerfels.bench import BenchContext, _pair_candidates  # noqa: E402
from nerfels.methods import MethodContext, get_method  # noqa: E402
from nerfels.methods.memo import InversionMemo, PnPMemo  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("dataset"); ap.add_argument("model")
ap.add_argument("--pairs", type=int, default=3); ap.add_argument("--repeats", type=int, default=3)
ap.add_argument("--profile"); ap.add_argument("--poses"); ap.add_argument("--option", action="append", default=[])
a = ap.parse_args()
opts = dict(o.split("=", 1) for o in a.option)
ctx = BenchContext(dataset=Path(a.dataset), repeats=1, workdir=Path("/tmp"), model=Path(a.model), pairs=a.pairs)
seq, names, model, features, noise = _pair_candidates(ctx)


def solve(ref, query, options, memo, pnp_memo):
    m = get_method("nerfels", MethodContext(features=features, keypoint_noise_px=noise, model_path=model,
                                            options=options, inversion_memo=memo, pnp_memo=pnp_memo))
    c = time.process_time()
    r = m.estimate(ref, query)
    return time.process_time() - c, r, m


out, cpu, refine = [], [], []
for rn, qn in names:
    if len(out) >= a.pairs:
        break
    ref, query = seq.find_frame(rn), seq.find_frame(qn)
    memo, pnp = InversionMemo(), PnPMemo()
    _, r0, m0 = solve(ref, query, dict(opts), memo, pnp)
    if r0.status != "ok":
        continue
    changed = {**opts, "lambda_photo": 0.5 * float(m0.joint.lambda_photo)}
    runs = []
    for k in range(a.repeats):
        c, r, _ = solve(ref, query, changed, memo, pnp)
        runs.append(c); refine.append(r.seconds.get("refine", 0.0))
    cpu.append(float(np.median(runs)))
    out.append({"pair": [rn, qn], "first": np.asarray(r0.T_query_ref).tolist(), "rerun": np.asarray(r.T_query_ref).tolist(),
                "rerun_cpu": runs, "iterations": int(r.extras["iterations"])})
    print(rn, qn, "rerun cpu", [round(x, 3) for x in runs], "iters", r.extras["iterations"],
          "stages", {k: round(v, 3) for k, v in r.seconds.items()}, flush=True)
print(f"median rerun CPU s {np.median(cpu):.3f} over {len(cpu)} pairs; median refine wall s {np.median(refine):.3f}")
if a.poses:
    Path(a.poses).write_text(json.dumps(out))
if a.profile:
    import cProfile, pstats
    ref, query = seq.find_frame(out[0]["pair"][0]), seq.find_frame(out[0]["pair"][1])
    memo, pnp = InversionMemo(), PnPMemo()
    _, r0, m0 = solve(ref, query, dict(opts), memo, pnp)
    changed = {**opts, "lambda_photo": 0.5 * float(m0.joint.lambda_photo)}
    solve(ref, query, changed, memo, pnp)
    pr = cProfile.Profile(time.process_time)
    pr.runcall(solve, ref, query, changed, memo, pnp)
    pr.dump_stats(a.profile)
    pstats.Stats(a.profile).sort_stats("cumulative").print_stats(60)
    pstats.Stats(a.profile).sort_stats("tottime").print_stats(30)
