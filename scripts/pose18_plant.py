"""docs/results.md §3.77 table 5: per-frame pose errors planted into the demo room's mined set (the crops of
every 5th frame), a fine-tune of assets/demo/model.pt with the corrections recovers them?

    python scripts/pose18_plant.py LR STEPS NFRAMES MINED.npz   (§3.77: 1e-3 400 12 runs/p18/demo.mined.npz)

Prints the twists' errors every 50 steps and, per frame, planted / recovered rotation (deg) and translation (cm)."""
import sys, time
import numpy as np, torch
from nerfels.mining import MinedSet
from nerfels.train import load_checkpoint, resume_trainer, RaySet
from nerfels.train.frame_poses import FramePoses, sizes
from nerfels.geometry.se3 import se3_exp
torch.set_num_threads(1)
lr = float(sys.argv[1]); steps = int(sys.argv[2]); nfr = int(sys.argv[3])
m = MinedSet.load(sys.argv[4])
ck = load_checkpoint('assets/demo/model.pt')
tr = resume_trainer(ck)
frames = np.arange(0, 60, 60 // nfr)[:nfr]
rows = np.flatnonzero(~m.is_val & np.isin(m.frame_index, frames))
planted = {frames[2]: [0.6, 0, 0, 0, 0, 0], frames[5]: [0, -0.6, 0, 0, 0, 0],
           frames[8]: [0, 0, 0, 0, 0, 0.02], frames[10]: [-0.4, 0.4, 0, 0, 0, -0.02]}
eps = np.zeros((len(m.frame_names), 6))
for f, v in planted.items():
    eps[f, :3] = np.radians(v[:3]); eps[f, 3:] = v[3:]
eps[list(planted)] -= eps[list(planted)].mean(0)  # zero mean: the gauge's
T = m.T_nerfel_cam[rows].astype(np.float64) @ se3_exp(torch.as_tensor(-eps[m.frame_index[rows]])).numpy()
rays = RaySet.from_crops(m.rgb[rows], m.depth[rows], m.mask[rows], m.K_crop[rows], T, m.nerfel_index[rows], m.radius)
fp = FramePoses(len(m.frame_names), lr=lr, warmup=20).bind(rays, m.frame_index[rows], T)
tr.config = tr.config.replace(iters=tr.iteration + steps)
tr.attach_frame_poses(fp)
print(len(rows), 'crops', rays.n_rays, 'rays', tr.current_lr())
t = time.time()
for k in range(steps):
    s = tr.step(rays)
    if (k + 1) % 50 == 0:
        tw = fp.twist.detach().numpy()
        err = tw - eps
        r, tt = sizes(err[frames])
        print(k + 1, f'loss {s.loss:.4f} psnr {s.psnr:.2f}', 'err deg', np.round(r, 3), 'cm', np.round(tt, 2), f'{time.time()-t:.0f}s', flush=True)
tw = fp.twist.detach().numpy()
for f in frames:
    print(f, np.round(np.degrees(eps[f, :3]), 3), np.round(np.degrees(tw[f, :3]), 3), np.round(100 * eps[f, 3:], 2), np.round(100 * tw[f, 3:], 2))
