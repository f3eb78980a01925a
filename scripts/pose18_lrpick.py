"""LR pick: resume the shipped HoloLens model, 300 steps with the frame corrections at each rate
(the schedule as the real run's: --iters 7000), then val PSNR at the file and at the corrected poses."""
import dataclasses, json, sys, time
import numpy as np, torch
from nerfels.mining import MinedSet
from nerfels.train import load_checkpoint, resume_trainer, RaySet, validate, validation_rows
from nerfels.train.frame_poses import for_mined, correct_poses, sizes
torch.set_num_threads(1)
steps = int(sys.argv[1]); out = sys.argv[2]
# each arm "LR" or "LR@SEED": SEED reseeds the ray draws and the density noise (a replicate)
arms = [(float(x.split("@")[0]), int(x.split("@")[1]) if "@" in x else None) for x in sys.argv[3:]]
m = MinedSet.load('/work/runs18/tex/holo.mined.npz')
rays = RaySet.from_mined(m)
rows = validation_rows(m, 512, seed=0)
res = []
for lr, seed in arms:
    tr = resume_trainer(load_checkpoint('assets/models/hololens-000/model.pt'))
    if seed is not None:
        tr.generator.manual_seed(1000 + seed); tr.render_generator.manual_seed(2000 + seed)
    tr.config = tr.config.replace(iters=7000, frame_pose_lr=lr)
    if lr > 0:
        tr.attach_frame_poses(for_mined(m, rays, tr.config))
    t = time.process_time()
    for k in range(steps):
        tr.step(rays)
    cpu = time.process_time() - t
    cfg = tr.config
    rep = validate(tr.decoder, tr.latents().detach(), m, cfg.render, background=cfg.background, rows=rows)
    row = {"lr": lr, "seed": seed, "steps": steps, "cpu_s": round(cpu, 1), "val_psnr": rep.val_psnr}
    if lr > 0:
        tw = tr.frame_poses.twist.detach()
        mc = dataclasses.replace(m, T_nerfel_cam=correct_poses(m.T_nerfel_cam, m.frame_index, tw).astype(m.T_nerfel_cam.dtype))
        rc = validate(tr.decoder, tr.latents().detach(), mc, cfg.render, background=cfg.background, rows=rows)
        r, c = sizes(tw.numpy()); obs = tr.frame_poses.observed.numpy()
        row.update(val_psnr_corrected=rc.val_psnr, rot_med_deg=float(np.median(r[obs])), t_med_cm=float(np.median(c[obs])),
                   rot_max_deg=float(r.max()), t_max_cm=float(c.max()))
        np.save(f"{out}-{lr:g}" + ("" if seed is None else f"@{seed}") + ".npy", tw.numpy())
    print(json.dumps(row), flush=True)
    res.append(row)
json.dump(res, open(out + ".json", "w"), indent=1)
