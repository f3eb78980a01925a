"""CPU and wall seconds of single `nerfels basin` starts on the demo pair with an
InversionMemo (docs/results.md §3.14): the first start inverts, the others reuse.

    python scripts/basin_start_profile.py DEMO_SCENE [lm|adam] [--profile]
"""
import sys, time, dataclasses
import numpy as np, torch
from pathlib import Path
from nerfels.numerics import set_threads
set_threads(1)
from nerfels.methods import MethodContext
from nerfels.methods.memo import InversionMemo
from nerfels.methods.memo import PnPMemo
from nerfels.pipeline import open_pair, MethodSpec, build_method, start_pose
from nerfels.solve.joint import perturb_pose
pair = open_pair(sys.argv[1], "frame-000010", "frame-000018")
solver = sys.argv[2] if len(sys.argv) > 2 else "lm"
memo = InversionMemo()
spec = MethodSpec("nerfels", MethodContext(features="sift-v1", model_path=Path("assets/demo/model.pt"),
                  options={"inversion_crop_size": 32, "solver": solver}, inversion_memo=memo))
once = PnPMemo()
T = start_pose(pair, spec, memo=once)
def run(k):
    T0 = perturb_pose(T, 0.1, 5.0, (0, k))
    c0, w0 = time.process_time(), time.perf_counter()
    m = build_method(dataclasses.replace(spec, T_query_ref_init=T0), memo=once)
    c1, w1 = time.process_time(), time.perf_counter()
    r = m.estimate(pair.ref, pair.query)
    c2, w2 = time.process_time(), time.perf_counter()
    print(f"start {k}: build cpu {c1-c0:.2f} wall {w1-w0:.2f}; estimate cpu {c2-c1:.2f} wall {w2-w1:.2f}; stages",
          {a: round(b, 2) for a, b in r.seconds.items()}, "reused", r.extras.get("inversion_reused"), "iters", r.extras["iterations"])
for k in range(3):
    run(k)
if "--profile" in sys.argv:
    import cProfile, pstats
    import time as _t
    pr = cProfile.Profile(_t.process_time); pr.runcall(run, 9); pr.dump_stats("basin-start.prof")
    pstats.Stats("basin-start.prof").sort_stats("cumulative").print_stats(35)
