"""Issue 21 item 1: LM on the demo pair with the reverse-mode-per-ray Jacobian against the
central-difference one, side by side in one process (one torch thread): CPU and wall
seconds of reused basin starts, the LM iterations, and how far the final poses are apart.

    python scripts/jacobian_timing.py DEMO_SCENE [--starts N]
"""
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from nerfels.numerics import set_threads

set_threads(1)
from nerfels.api import demo_scene
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.methods import MethodContext
from nerfels.methods.memo import InversionMemo
from nerfels.methods.memo import PnPMemo
from nerfels.pipeline import MethodSpec, build_method, open_pair, start_pose
from nerfels.solve.joint import perturb_pose

scene = sys.argv[1] if len(sys.argv) > 1 and not sys.argv[1].startswith("--") else demo_scene()
n = int(sys.argv[sys.argv.index("--starts") + 1]) if "--starts" in sys.argv else 4
pair = open_pair(scene, "frame-000010", "frame-000018")
memo = InversionMemo()
once = PnPMemo()
base = MethodSpec("nerfels", MethodContext(features="sift-v1", model_path=Path("assets/demo/model.pt"),
                  options={"inversion_crop_size": 32, "solver": "lm"}, inversion_memo=memo))
T = start_pose(pair, base, memo=once)
build_method(base, memo=once).estimate(pair.ref, pair.query)  # invert and bake once (memo)
rows = {}
for k in range(n):
    T0 = perturb_pose(T, 0.1, 5.0, (0, k))
    for how in ("central-differences", "reverse-per-ray"):
        spec = dataclasses.replace(base, T_query_ref_init=T0,
                                   context=base.context.replace(options={**base.context.options, "lm_jacobian": how}))
        c0, w0 = time.process_time(), time.perf_counter()
        r = build_method(spec, memo=once).estimate(pair.ref, pair.query)
        c1, w1 = time.process_time(), time.perf_counter()
        rows.setdefault(how, []).append((c1 - c0, w1 - w0, r.extras["iterations"], r.T_query_ref,
                                         r.extras["refine"]["loss_final"]["total"], r.extras["refine"]["jacobian"]))
    a, b = rows["central-differences"][-1], rows["reverse-per-ray"][-1]
    dt, dr = pose_errors_np(a[3], b[3])
    te, re_ = pose_errors_np(a[3], pair.T_query_ref_gt) if pair.T_query_ref_gt is not None else (np.nan, np.nan)
    tb, rb = pose_errors_np(b[3], pair.T_query_ref_gt) if pair.T_query_ref_gt is not None else (np.nan, np.nan)
    print(f"start {k}: CD cpu {a[0]:.2f} s wall {a[1]:.2f} s iters {a[2]} cost {a[4]:.6g} err {100*te:.3f} cm {re_:.4f} deg | "
          f"reverse cpu {b[0]:.2f} s wall {b[1]:.2f} s iters {b[2]} cost {b[4]:.6g} err {100*tb:.3f} cm {rb:.4f} deg | "
          f"apart {1000*dt:.4f} mm {dr:.5f} deg | {a[5]} / {b[5]}", flush=True)
for how, rs in rows.items():
    c = np.array([r[0] for r in rs]); w = np.array([r[1] for r in rs]); it = np.array([r[2] for r in rs])
    print(f"{how}: median cpu {np.median(c):.2f} s, wall {np.median(w):.2f} s, iterations {np.median(it):.0f}; "
          f"per iteration cpu {np.median(c / it):.3f} s")
