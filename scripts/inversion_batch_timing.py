"""Issue 21 item 2: the nerfels method's inversion one Nerfel at a time (``invert_nerfel``
per keypoint) against the batched solve (``invert_nerfels``: one decoder call per step),
side by side in one process, one torch thread, fresh memos: CPU and wall seconds of the
invert stage, and how far the recovered Nerfels and the final poses are apart.

    python scripts/inversion_batch_timing.py [DATASET REF QUERY MODEL] [--repeats N] [--option K=V ...]

Default: the demo pair (frame-000010 / frame-000018, assets/demo/model.pt).
"""
import functools
import sys
import time
from pathlib import Path

import numpy as np

from nerfels.numerics import set_threads

set_threads(1)
import torch

import nerfels.solve.inversion as inversion
from nerfels.api import demo_scene
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.methods import MethodContext
from nerfels.methods.memo import InversionMemo
from nerfels.methods.memo import PnPMemo
from nerfels.pipeline import MethodSpec, build_method, open_pair

args = [a for a in sys.argv[1:] if not a.startswith("--")]
opts = dict(a.split("=", 1) for a in sys.argv[sys.argv.index("--option") + 1:] if "=" in a) if "--option" in sys.argv else {}
args = [a for a in args if "=" not in a]
repeats = int(sys.argv[sys.argv.index("--repeats") + 1]) if "--repeats" in sys.argv else 2
if len(args) >= 4:
    scene, ref, query, model = args[0], args[1], args[2], Path(args[3])
    args = args[4:]
else:
    scene, ref, query, model = demo_scene(), "frame-000010", "frame-000018", Path("assets/demo/model.pt")
    opts.setdefault("inversion_crop_size", 32)
if args and args[0].isdigit():
    repeats = int(args[0])
pair = open_pair(scene, ref, query)
once = PnPMemo()
original = inversion.invert_keypoints
rows = {}
for rep in range(repeats):
    for mode in ("one-by-one", "batched"):
        inversion.invert_keypoints = functools.partial(original, batch=(mode == "batched"))
        spec = MethodSpec("nerfels", MethodContext(features="sift-v1", model_path=model, options=dict(opts),
                                                   inversion_memo=InversionMemo()))
        m = build_method(spec, memo=once)
        c0, w0 = time.process_time(), time.perf_counter()
        r = m.estimate(pair.ref, pair.query)
        rows.setdefault(mode, []).append((r.seconds["invert"], time.process_time() - c0, time.perf_counter() - w0,
                                          r.T_query_ref, r.extras["inversion"], r.seconds))
inversion.invert_keypoints = original
for mode, rs in rows.items():
    print(f"{mode}: invert wall {np.median([x[0] for x in rs]):.2f} s (median of {len(rs)}); whole pair cpu "
          f"{np.median([x[1] for x in rs]):.2f} s wall {np.median([x[2] for x in rs]):.2f} s; stages "
          f"{ {k: round(v, 2) for k, v in rs[-1][5].items()} }")
a, b = rows["one-by-one"][-1], rows["batched"][-1]
dt, dr = pose_errors_np(a[3], b[3])
print(f"final poses apart: {1000 * dt:.4f} mm, {dr:.5f} deg; per-Nerfel loss_final one-by-one "
      f"{[round(x['loss_final'], 6) for x in a[4]]} batched {[round(x['loss_final'], 6) for x in b[4]]}")
if pair.T_query_ref_gt is not None:
    for mode, x in (("one-by-one", a), ("batched", b)):
        t, r_ = pose_errors_np(x[3], pair.T_query_ref_gt)
        print(f"{mode}: error {100 * t:.3f} cm {r_:.4f} deg")
