"""``nerfels train-scene``: train a full-scene NeRF (the iNeRF baseline's map) on a sequence."""

from __future__ import annotations

import argparse

from nerfels.cli._args import add_device_argument, add_training_arguments, device_arg

NAME = "train-scene"
HELP = "Train a full-scene NeRF on a sequence's frames and poses, for --method inerf (writes scene_nerf.pt + .json)."
EPILOG = """\
The network is the Nerfel decoder's MLP (same --preset) without a code, bounded by a
box fitted to the depth maps (nerfels.render.scene_nerf); the loss is colour MSE plus
an iMAP-style L1 depth term (nerfels.train.scene).  Every --val-stride-th frame is
held out; beside --out go OUT.json (validation PSNR on the held-out frames, the
mean-colour PSNR they must beat, depth L1, history, parameters) and OUT.png (held-out
frames: observed | rendered | sensor depth | rendered depth).  Checkpoints are atomic;
--resume continues the iteration count and learning-rate schedule.

examples:
  nerfels train-scene ../shared/data/hololens-000 --out runs/scene/holo.pt --minutes 8 --max-frames 250
  nerfels train-scene synth/ --out scene_nerf.pt --iters 2000 --preset cpu
  nerfels train-scene synth/ --out scene_nerf.pt --iters 4000 --resume
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="sequence folder (7-Scenes, HoloLens, ScanNet, TUM, synthetic)")
    parser.add_argument("--out", required=True, metavar="SCENE_NERF.pt", help="model file to write")
    parser.add_argument("--preset", choices=("cpu", "paper"), default=None, help="network/sampling preset (default cpu)")
    add_training_arguments(parser, "rays per step (cpu 512, paper 1024)", "use only the first N frames",
                           seeds="weights and ray draws", checkpoint_minutes=2.0)
    parser.add_argument("--depth-weight", type=float, default=0.5, help="weight of the L1 depth loss (default 0.5)")
    parser.add_argument("--downsample", type=int, default=2, metavar="S", help="train on frames reduced S times (2)")
    parser.add_argument("--val-stride", type=int, default=10, metavar="K", help="hold out every K-th frame (10)")
    parser.add_argument("--val-downsample", type=int, default=4, metavar="S",
                        help="render held-out frames at 1/S resolution (4)")
    parser.add_argument("--val-frames", type=int, default=4, metavar="N", help="held-out frames per periodic check")
    parser.add_argument("--final-val-frames", type=int, default=16, metavar="N", help="held-out frames at the end")
    parser.add_argument("--figure-frames", type=int, default=4, metavar="N", help="held-out frames in OUT.png (4)")
    add_device_argument(parser, "the network, its rendering and the loss run there, frames and ray draws stay on "
                        "the CPU")


def _pick(n: int, k: int):
    import numpy as np

    return np.unique(np.linspace(0, n - 1, min(k, n)).round().astype(int)) if n and k > 0 else np.zeros(0, int)


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from tqdm import tqdm

    from nerfels.progress import progress as progress_bar

    from nerfels.cli._training import fit_with_checkpoint, preset_overrides, resume_from, run_limits
    from nerfels.data import open_sequence
    from nerfels.errors import ConfigError
    from nerfels.train.scene import (FrameSet, SceneTrainConfig, SceneTrainer, comparison_image,
                                     load_scene_checkpoint, save_scene_checkpoint, save_scene_nerf_and_report,
                                     scene_bounds, split_frames, validate_scene)

    args.device = device_arg(args)  # before the checkpoint and the frames
    out = Path(args.out)
    progress = not args.quiet
    max_seconds = run_limits(args)
    if args.max_frames is not None and args.max_frames < 2:
        raise ConfigError(f"--max-frames must be at least 2 (one to train on, one to hold out), got {args.max_frames}")

    # the checkpoint of --resume first: a wrong or unsafe file fails before the frames load
    def restore(path: Path):
        ckpt = load_scene_checkpoint(path)
        return ckpt.trainer(max_seconds=max_seconds, device=args.device), list(ckpt.history), ckpt.meta.get("preset")

    trainer, history, preset = resume_from(args, out, restore, default_preset="cpu")
    if trainer is not None:
        cfg = trainer.config
    else:
        cfg = SceneTrainConfig.preset(preset, depth_weight=args.depth_weight, downsample=args.downsample,
                                      val_stride=args.val_stride, val_downsample=args.val_downsample,
                                      **preset_overrides(args, max_seconds))
    seq = open_sequence(args.dataset, format=args.format, max_frames=args.max_frames)
    train_idx, val_idx = split_frames(len(seq), cfg.val_stride)
    t0 = time.perf_counter()
    train_frames = [seq[int(i)] for i in progress_bar(train_idx, desc="load frames", disable=not progress)]
    if trainer is None:
        trainer = SceneTrainer(cfg, scene_bounds(train_frames), device=args.device, max_seconds=max_seconds)
    frames = FrameSet.from_frames(train_frames, cfg.downsample)
    mean_colour = frames.mean_colour()
    del train_frames
    held = [seq[int(i)] for i in val_idx]
    val_all = FrameSet.from_frames(held, cfg.val_downsample) if held else None
    print(f"{len(frames)} training frames at {frames.width}x{frames.height}, {len(val_idx)} held out; "
          f"box {'x'.join(f'{2 * h:.2f}' for h in trainer.model.bounds.half_extent)} m, rays "
          f"{trainer.model.bounds.near:.2f}-{trainer.model.bounds.far:.2f} m; {trainer.model.n_params} parameters "
          f"(loaded in {time.perf_counter() - t0:.0f} s)")

    def subset(k: int):
        if val_all is None:
            return None
        rows = _pick(len(val_all), k)
        return FrameSet(names=tuple(val_all.names[i] for i in rows), rgb=val_all.rgb[rows], depth=val_all.depth[rows],
                        K=val_all.K[rows], T_world_cam=val_all.T_world_cam[rows])

    val_quick = subset(args.val_frames)
    meta = {"dataset": str(args.dataset), "format": seq.format, "preset": preset,
            "train_frames": [seq.names[int(i)] for i in train_idx], "held_out": [seq.names[int(i)] for i in val_idx]}

    def checkpoint() -> None:
        save_scene_checkpoint(out, trainer, history=history, meta=meta)

    last = {"ckpt": time.monotonic(), "val": time.monotonic()}

    def observer(tr, stats) -> None:
        now = time.monotonic()
        if val_quick is not None and now - last["val"] >= 60 * args.val_minutes:
            rep = validate_scene(tr.model, val_quick, mean_colour)
            history.append((tr.iteration, round(tr.seconds, 2), rep.psnr))
            if progress:
                tqdm.write(f"iter {tr.iteration}: {rep.summary()}")
            last["val"] = time.monotonic()
        if now - last["ckpt"] >= 60 * args.checkpoint_minutes:
            checkpoint()
            last["ckpt"] = time.monotonic()

    result = fit_with_checkpoint(trainer, frames, args, max_seconds, observer, checkpoint, out, progress)

    report: dict = {"iters": trainer.iteration, "seconds": round(trainer.seconds, 2), "stopped": result.stopped,
                    "steps_per_second": trainer.iteration / max(trainer.seconds, 1e-9), "preset": preset,
                    "params": trainer.model.n_params, "n_train_frames": len(frames), "n_held_out": len(val_idx),
                    "train_resolution": [frames.width, frames.height], "bounds": trainer.model.bounds.to_dict(),
                    "config": cfg.to_dict(), "last_batch_psnr": result.last.psnr if result.last else None}
    model = trainer.model
    model.decoder.eval()
    if val_all is not None:
        rep = validate_scene(model, subset(args.final_val_frames), mean_colour)
        history.append((trainer.iteration, round(trainer.seconds, 2), rep.psnr))
        report.update(val_psnr=rep.psnr, mean_colour_psnr=rep.mean_colour_psnr, val_depth_l1_m=rep.depth_l1,
                      validation=rep.to_dict())
        if args.figure_frames > 0:
            import cv2

            fig = comparison_image(model, subset(args.figure_frames))
            cv2.imwrite(str(out.with_suffix(".png")), fig[..., ::-1])
            report["figure"] = out.with_suffix(".png").name
    report["history"] = [list(h) for h in history]
    _, js = save_scene_nerf_and_report(out, trainer, report, history=history, meta=meta)  # one pair, one id
    summary = rep.summary() if val_all is not None else "no held-out frames"
    print(f"{trainer.iteration} iterations in {trainer.seconds:.0f} s: {summary} -> {out}, {js.name}")
    return 0
