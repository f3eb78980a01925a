"""CPU seconds of the demo pair's inversion (6 textured Nerfels, the `depth` preset) by
variant, with the mean crop photometric error (docs/results.md §3.14).

    python scripts/inversion_variants.py DEMO_SCENE [--profile]
"""
import sys, time
import numpy as np, torch
from pathlib import Path
torch.set_num_threads(1)
from nerfels.methods import MethodContext, get_method
from nerfels.pipeline import open_pair
from nerfels.solve.inversion import invert_keypoints
from nerfels.geometry.camera import PinholeCamera
pair = open_pair(sys.argv[1], "frame-000010", "frame-000018")
m = get_method("nerfels", MethodContext(features="sift-v1", model_path=Path("assets/demo/model.pt"),
                                        options={"inversion_crop_size": 32}))
st = m.pnp.solve(pair.ref, pair.query)
from nerfels.solve.selection import select_keypoints
mt = st.matches; r = float(m.model.radius)
usable = st.inliers & np.isfinite(st.lifted.depth) & (st.lifted.depth > 1.05 * r)
sel = select_keypoints(mt.xy_ref, mt.kp_ref.scores[mt.idx_ref], usable, pair.ref.width, pair.ref.height, m.selection)
cam = PinholeCamera.from_K(pair.ref.K, pair.ref.width, pair.ref.height)
up = torch.as_tensor(np.asarray(pair.ref.T_world_cam)[:3, :3].T[:, 1].copy())
base = m.inversion
print("config", {k: getattr(base, k) for k in ("init", "n_hypotheses", "iters", "ray_budget", "n_coarse", "n_fine", "texture_iters", "crop_size")})
invert_keypoints(m.model, pair.ref.rgb, pair.ref.depth, cam, mt.xy_ref[sel][:1], st.lifted.depth[sel][:1], base, up_cam=up)  # warm-up
variants = {"default": {}, "iters=8": {"iters": 8}, "n_coarse=8": {"n_coarse": 8}, "texture_iters=5": {"texture_iters": 5},
            "texture_iters=0": {"texture_iters": 0}}
for name, ch in variants.items():
    cfg = base.replace(**ch)
    c0 = time.process_time()
    res = invert_keypoints(m.model, pair.ref.rgb, pair.ref.depth, cam, mt.xy_ref[sel], st.lifted.depth[sel], cfg, up_cam=up)
    c1 = time.process_time()
    print(f"{name:16s} cpu {c1-c0:6.2f} s for {len(res)} Nerfels; photometric error mean {np.mean([x.photometric_error for x in res]):.5f}")
if "--profile" in sys.argv:
    import cProfile, pstats
    pr = cProfile.Profile(time.process_time)
    pr.runcall(invert_keypoints, m.model, pair.ref.rgb, pair.ref.depth, cam, mt.xy_ref[sel], st.lifted.depth[sel], base, up_cam=up)
    pstats.Stats(pr).sort_stats("cumulative").print_stats(25)
