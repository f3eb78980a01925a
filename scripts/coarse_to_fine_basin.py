"""Basin of the photometric term with and without coarse to fine (JointConfig.blur_sigmas, issue 11).

LM, weighting=noise, photometric term only, six 32x32 planar patches on the analytic wall of
tests/solve/conftest.py; 8 seeded starts perturbed by exactly T_M metres and R_DEG degrees.
Usage: python scripts/coarse_to_fine_basin.py lm T_M R_DEG [SIGMAS e.g. 8,4,2,0]; prints each
start's final error and how many end within 1 cm / 0.1 deg.
"""
import sys, time
from pathlib import Path
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "solve")); sys.path.insert(0, str(ROOT))
import numpy as np, torch
torch.set_num_threads(1)
from conftest import make_wall_pair
from nerfels.geometry.camera import PinholeCamera
from nerfels.solve.blur import blur_rgb
from nerfels.solve.joint import JointConfig, perturb_pose, refine_pose
from nerfels.solve.patches import PlanarPatches, image_tensor
from nerfels.geometry.numpy_ops import relative_pose

pair = make_wall_pair()
xy, X, xq, _ = pair.matches(6, 0.0, 0)
cam = PinholeCamera.from_K(pair.ref.K, pair.ref.width, pair.ref.height)
def model(sigma, size=32):
    return PlanarPatches(image_tensor(blur_rgb(pair.ref.rgb, sigma)), xy, X[:, 2], cam, cam, size)
def inputs(sigma):
    return image_tensor(blur_rgb(pair.query.rgb, sigma)), model(sigma)
def err(T):
    dT = T @ np.linalg.inv(pair.T_gt)
    return np.linalg.norm(T[:3,3]-pair.T_gt[:3,3]), np.degrees(np.arccos(np.clip((np.trace(T[:3,:3].T@pair.T_gt[:3,:3])-1)/2,-1,1)))
solver = sys.argv[1]; t_m=float(sys.argv[2]); r_deg=float(sys.argv[3]); sig = tuple(float(s) for s in sys.argv[4].split(",")) if len(sys.argv)>4 and sys.argv[4] else ()
kw = dict(solver=solver, reprojection=False)
if solver=="lm": kw.update(weighting="noise", lambda_photo=1.0, iters=30)
else: kw.update(iters=200, lambda_photo=1e4)
img = image_tensor(pair.query.rgb); m0 = model(0)
ok=0
for seed in range(8):
    T0 = perturb_pose(pair.T_gt, t_m, r_deg, seed)
    t=time.perf_counter()
    r = refine_pose(T0, X, xq, cam, img, m0, JointConfig(**kw, blur_sigmas=sig), level_inputs=inputs)
    e = err(r.T_query_ref); ok += e[0]<0.01 and e[1]<0.1
    print(seed, "%.4f m %.3f deg  it %d  %.1fs" % (*e, r.iterations, time.perf_counter()-t), r.status, r.info.get("levels"))
print("converged", ok, "/ 8")
