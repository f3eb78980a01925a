"""A replicate of §3.77's fine-tune with other ray draws and density noise (docs/results.md §3.77):
the shipped HoloLens model resumed to --iters with the corrections at --frame-pose-lr (0: none, the
control's replicate), its two generators reseeded with SEED, written to OUT (model.pt, no report).

    python scripts/pose18_replicate.py MINED.npz MODEL.pt OUT.pt --seed 1 --frame-pose-lr 3e-4 [--iters 7000]

`nerfels train --resume` restores the checkpoint's generators, so every resumed run draws the same rays;
this is the same training with another stream (the seed's spread of the figures, the corrections' noise)."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mined")
    ap.add_argument("model")
    ap.add_argument("out")
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--frame-pose-lr", type=float, default=0.0)
    ap.add_argument("--iters", type=int, default=7000)
    a = ap.parse_args(argv)
    import torch

    from nerfels.mining import MinedSet
    from nerfels.train import RaySet, fit, load_checkpoint, resume_trainer, save_checkpoint
    from nerfels.train.frame_poses import for_mined

    torch.set_num_threads(1)
    mined = MinedSet.load(a.mined)
    ckpt = load_checkpoint(a.model)
    trainer = resume_trainer(ckpt)
    trainer.generator.manual_seed(1000 + a.seed)
    trainer.render_generator.manual_seed(2000 + a.seed)
    trainer.config = trainer.config.replace(iters=a.iters, frame_pose_lr=a.frame_pose_lr)
    rays = RaySet.from_mined(mined)
    if a.frame_pose_lr > 0:
        trainer.attach_frame_poses(for_mined(mined, rays, trainer.config))
    fit(trainer, rays, max_iters=a.iters, progress=False)
    save_checkpoint(a.out, trainer, mined.T_world_nerfel, mined.radius, mined_path=a.mined, history=list(ckpt.history),
                    meta=dict(ckpt.meta))
    print(f"{trainer.iteration} iterations, {trainer.seconds:.0f} s -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
