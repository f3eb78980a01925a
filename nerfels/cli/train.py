"""``nerfels train``: mine (or reuse mined) Nerfels of a scene and train the decoder and codes."""

from __future__ import annotations

import argparse

from nerfels.cli._args import add_device_argument, add_training_arguments, device_arg
from nerfels.cli._mining import add_mining_arguments, mining_config_from_args

NAME = "train"
HELP = "Train the Nerfel decoder and one code per Nerfel on a scene's mined crops (writes model.pt + model.json)."
EPILOG = """\
Mines the dataset first (cached: an earlier result with the same settings is reused),
unless --mined names a mined .npz.  Checkpoints go to --out atomically every
--checkpoint-every iterations or --checkpoint-minutes minutes; --resume continues an
interrupted run from --out (iteration count, Adam state and learning-rate schedule).
Beside model.pt: model.json (val/train PSNR, planar-patch comparison, PSNR history,
footprint, and the cross-view PSNR: each Nerfel inverted from one held-out view and
rendered at another, against the planar warp and the depth splat of the same crop,
per baseline bin; nerfels.eval.crossview), model.crossview.png (those pairs:
observed | Nerfel | planar | splat), model.tsne.png and model.tsne.npy (t-SNE of the codes), model.strip.png
(held-out crops spread over the baseline angles: observed | Nerfel | planar patch).
--frame-pose-lr LR also learns a pose correction per training frame (its crops' cameras
moved by T_world_cam Exp(xi_f), the rays regenerated each batch; the corrections' mean is
held at zero), stored in model.pt and reported per frame in model.json with the held-out
PSNR at the corrected poses (val_psnr_corrected); with --resume it fine-tunes a model
trained without them.
Training runs on --threads torch threads (default 1: on 2 shared cores one thread
was 2-3x faster per step than two, measured with the cpu preset).

examples:
  nerfels train ../shared/data/hololens-000 --out runs/holo/model.pt --minutes 30
  nerfels train synth/ --out model.pt --iters 2000 --max-frames 40
  nerfels train synth/ --out model.pt --mined mined/synth.npz --preset paper --minutes 10
  nerfels train synth/ --out model.pt --iters 4000 --resume
  nerfels train synth/ --out model.pt --iters 6000 --resume --frame-pose-lr 3e-4
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="sequence folder (7-Scenes, HoloLens, ScanNet, TUM, synthetic)")
    parser.add_argument("--out", required=True, metavar="MODEL.pt", help="model file to write")
    parser.add_argument("--preset", choices=("cpu", "cpu-mlp", "textured", "paper"), default=None,
                        help="decoder/sampling preset (default textured: the 4 x 64 MLP with a 16 x 16 colour "
                        "residual per Nerfel, the shipped models' decoder; cpu = cpu-mlp: that MLP alone; "
                        "paper: NeRF's MLP)")
    add_training_arguments(parser, "rays per step (default: the preset's, cpu 512, paper 1024)",
                           "mine only the first N frames", seeds="codes, weights and ray draws", checkpoint_minutes=5.0)
    parser.add_argument("--texture-res", type=int, default=None, metavar="R",
                        help="texture side R of a textured decoder (default: the preset's 16, or the checkpoint's); "
                        "with --resume the stored textures are resampled to R (bilinear: the render is unchanged where "
                        "R - 1 is a multiple of the old R - 1, e.g. 16 -> 31, 61) and training goes on at R")
    parser.add_argument("--texture-smooth", type=float, default=None, metavar="W",
                        help="weight of the textures' roughness (their mean squared gradient on the canonical square, "
                        "nerfels.render.texture.texture_roughness) in the loss (default 0: off); also on --resume, "
                        "where it replaces the checkpoint's")
    parser.add_argument("--depth-spread-weight", type=float, default=None, metavar="W",
                        help="weight of the depth-spread term, mean over inside rays of sum_i w_i |t_i - z*| (metres: "
                        "the ray's weights concentrated at the measured depth, not only their mean; "
                        "nerfels.train.autodecoder; default 0, off); also on --resume, where it replaces the "
                        "checkpoint's")
    parser.add_argument("--mined", default=None, metavar="MINED.npz", help="use this mined set instead of mining")
    parser.add_argument("--mined-out", default=None, metavar="PATH", help="where mining caches its result "
                        "(default: beside --out, <stem>.mined.npz)")
    parser.add_argument("--features", default="sift", help="feature preset used for mining (default sift)")
    parser.add_argument("--checkpoint-every", type=int, default=500, metavar="N", help="checkpoint every N steps")
    parser.add_argument("--val-every", type=int, default=500, metavar="N", help="validate every N steps (default 500)")
    parser.add_argument("--val-crops", type=int, default=64, metavar="K", help="held-out crops in periodic validation")
    parser.add_argument("--final-val-crops", type=int, default=512, metavar="K", help="held-out crops in the final one")
    add_device_argument(parser, "decoder, codes, textures and batches train there, mining stays on the CPU "
                        "(scripts/train_gpu.sh)")
    parser.add_argument("--no-footprint", action="store_true", help="skip reading every frame's depth for the footprint")
    parser.add_argument("--no-tsne", action="store_true", help="skip the t-SNE plot")
    parser.add_argument("--strip", type=int, default=12, metavar="K",
                        help="held-out crops in model.strip.png (default 12; 0: none)")
    parser.add_argument("--cross-view", type=int, default=12, metavar="K",
                        help="held-out pairs per baseline bin for the cross-view PSNR (default 12; 0: skip)")
    parser.add_argument("--frame-pose-lr", type=float, default=None, metavar="LR",
                        help="also learn a pose correction per training frame at this Adam rate (radians and "
                             "metres per step; default 0: none; allowed with --resume; nerfels.train.frame_poses)")
    parser.add_argument("--frame-pose-warmup", type=int, default=None, metavar="N",
                        help="the corrections' rate ramps up over their first N steps (default 100)")
    parser.add_argument("--frame-pose-prior", type=float, default=None, metavar="W",
                        help="weight of the corrections' mean squared twist in the loss (default 0; the gauge is "
                             "their mean removed)")
    parser.add_argument("--report-minutes", type=float, default=None, metavar="M",
                        help="a wall-clock budget for the end-of-training reports (default: none, every unit that "
                             "--final-val-crops, --cross-view and --strip ask for is scored, so the figures do not "
                             "depend on the machine's load); with it, the held-out crops and cross-view pairs are "
                             "cut to fit, the first of a fixed order (a subset of the full report), and model.json's "
                             "reports say how many were scored")
    add_mining_arguments(parser)


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    import numpy as np

    from nerfels.cli._signals import note_written
    from nerfels.cli._training import ReportBudget, fit_with_checkpoint, preset_overrides, resume_from, run_limits
    from nerfels.errors import ConfigError
    from nerfels.mining import MinedSet, mine_dataset
    from nerfels.train import (AutoDecoder, NerfelModel, RaySet, TrainConfig, load_checkpoint, model_on,
                               resume_trainer, save_checkpoint, validate, validation_rows)
    from nerfels.train.validate import first_rows
    from nerfels.train.checkpoint import save_model_and_report

    args.device = device_arg(args)  # before the checkpoint, the mining and the frames
    out = Path(args.out)
    progress = not args.quiet
    max_seconds = run_limits(args)
    later = _resumable_overrides(args)  # loss weights checked before any file is read

    # ---- the checkpoint of --resume first: a wrong or unsafe file fails before mining
    def restore(path: Path):
        ckpt = load_checkpoint(path)
        return (resume_trainer(ckpt, device=args.device, max_seconds=max_seconds), [tuple(h) for h in ckpt.history],
                ckpt.meta.get("preset"))

    if args.texture_res is not None and args.texture_res < 2:
        raise ConfigError(f"--texture-res must be >= 2, got {args.texture_res}")
    trainer, history, preset = resume_from(args, out, restore)
    # the new trainer's config before the data: a bad flag (--lr nan) fails before minutes of mining
    config = TrainConfig.preset(preset, **preset_overrides(args, max_seconds), **later) if trainer is None else None
    if trainer is not None and later:  # a resumed run's from here on (fine-tuning with a term or the frame poses)
        trainer.config = trainer.config.replace(**later)
    if args.texture_res is not None:
        _retexture(trainer, config, args.texture_res, out)
        if config is not None:
            config = config.replace(decoder=config.decoder.replace(texture_res=args.texture_res))

    # ---- data
    if args.mined:
        mined_path = Path(args.mined)
        mined = MinedSet.load(mined_path)
    else:
        mined_path = Path(args.mined_out) if args.mined_out else out.with_name(out.stem + ".mined.npz")
        # a set of other settings is replaced only under --overwrite (STYLE principle 20)
        mined, reused = mine_dataset(args.dataset, mined_path, mining_config_from_args(args),
                                     format=args.format, max_frames=args.max_frames, progress=progress,
                                     overwrite=args.overwrite, flag="--mined-out")
        print(("reused " if reused else "mined ") + f"{mined_path}: {mined.summary()}")
        if not reused:
            note_written(args, f"the mined set {mined_path}")
    rays = RaySet.from_mined(mined)

    # ---- a new trainer (its sphere radius comes from the mined set)
    if trainer is None:
        config = config.replace(render=config.render.replace(radius=float(mined.radius)))
        trainer = AutoDecoder(config, mined.n_nerfels, device=args.device, max_seconds=max_seconds)
        if config.decoder.textured:
            from nerfels.train.autodecoder import textures_from_crops

            trainer.init_textures(textures_from_crops(mined, config.decoder.texture_res))
    if trainer.n_nerfels != mined.n_nerfels:
        raise ConfigError(f"{out} has {trainer.n_nerfels} codes but {mined_path} has {mined.n_nerfels} Nerfels")
    # what the model needs at test time travels inside it, never through the mined set's path
    if trainer.config.frame_pose_lr > 0 or trainer._frame_pose_state is not None:
        from nerfels.train.frame_poses import for_mined

        trainer.attach_frame_poses(for_mined(mined, rays, trainer.config))
    meta = {"dataset": str(args.dataset), "preset": preset, "crop_size": int(mined.crop_size)}
    val_rows = validation_rows(mined, args.val_crops, seed=0)
    cfg = trainer.config

    def checkpoint() -> None:
        save_checkpoint(out, trainer, mined.T_world_nerfel, mined.radius, mined_path=str(mined_path),
                        history=history, meta=meta)

    last = {"ckpt_it": trainer.iteration, "ckpt_t": time.monotonic(), "val_it": trainer.iteration,
            "val_t": time.monotonic()}

    def observer(tr: AutoDecoder, stats) -> None:
        now = time.monotonic()
        if (tr.iteration - last["val_it"] >= args.val_every or now - last["val_t"] >= 60 * args.val_minutes):
            rep = validate(tr.decoder, tr.latents().detach(), mined, cfg.render, background=cfg.background, rows=val_rows)
            history.append((tr.iteration, round(tr.seconds, 2), rep.val_psnr))
            if progress:
                from tqdm import tqdm

                tqdm.write(f"iter {tr.iteration}: {rep.summary()}")
            last["val_it"], last["val_t"] = tr.iteration, time.monotonic()
        if (tr.iteration - last["ckpt_it"] >= args.checkpoint_every or now - last["ckpt_t"] >= 60 * args.checkpoint_minutes):
            checkpoint()
            last["ckpt_it"], last["ckpt_t"] = tr.iteration, time.monotonic()

    started = {"iteration": trainer.iteration, "seconds": trainer.seconds}
    result = fit_with_checkpoint(trainer, rays, args, max_seconds, observer, checkpoint, out, progress)

    # ---- final validation, reports: every unit asked, unless --report-minutes (ReportBudget)
    budget = ReportBudget(args)
    # A crop costs a forward pass of crop_size^2 rays: a third of a training step's
    # seconds (forward and backward) per batch_rays rays, as this run measured them
    # (used only to fit a --report-minutes budget).
    step_s = (trainer.seconds - started["seconds"]) / max(trainer.iteration - started["iteration"], 1)
    per_crop = step_s * mined.crop_size ** 2 / cfg.batch_rays / 3
    final_rows = validation_rows(mined, args.final_val_crops, seed=0)
    # rendered twice: the held-out crops, then as many training crops for the train PSNR;
    # a cut scores the first n of a fixed order of the full set (first_rows)
    n = budget.count("held-out crops", len(final_rows), 2 * per_crop, share=0.5, least=1)
    final_rows = first_rows(final_rows, n, seed=0)
    rep = validate(trainer.decoder, trainer.latents().detach(), mined, cfg.render, background=cfg.background, rows=final_rows)
    history.append((trainer.iteration, round(trainer.seconds, 2), rep.val_psnr))
    from nerfels.train.validate import density_report

    # where along the rays the weight sits, on the same held-out crops (about one more render of them)
    dens = density_report(trainer.decoder, trainer.latents().detach(), mined, cfg.render, final_rows)
    checkpoint()
    # The reports build their tensors on the CPU: the codes come here, the decoder stays
    # on its device behind a DeviceField (model_on; on the CPU the model itself).
    model = model_on(NerfelModel.from_trainer(trainer, mined.T_world_nerfel, mined.radius, str(mined_path), meta),
                     trainer.device)
    train_psnr = _train_psnr(model, mined, final_rows, cfg)
    report = {
        "val_psnr": rep.val_psnr, "val_psnr_full": rep.nerfel.psnr_full, "train_psnr": train_psnr,
        "val_psnr_region": "masked (crop pixels whose depth lies in the sphere)",
        "n_nerfels": mined.n_nerfels, "iters": trainer.iteration, "seconds": round(trainer.seconds, 2),
        "stopped": result.stopped, "params": sum(p.numel() for p in model.decoder.parameters()),
        "bytes": None, "preset": preset, "config": cfg.to_dict(), "mined": str(mined_path),
        "validation": rep.to_dict(), "history": [list(h) for h in history], "density": dens.to_dict(),
        "planar": {"psnr_masked": rep.planar.psnr_masked, "psnr_full": rep.planar.psnr_full,
                   "nerfel_wide_psnr_masked": rep.nerfel_wide.psnr_masked,
                   "planar_wide_psnr_masked": rep.planar_wide.psnr_masked, "n_wide": rep.nerfel_wide.n_crops,
                   "nerfels_better": bool(rep.nerfel.psnr_masked > rep.planar.psnr_masked),
                   "nerfels_better_wide": bool(rep.nerfel_wide.psnr_masked > rep.planar_wide.psnr_masked)},
    }
    if trainer.frame_poses is not None:
        report.update(_frame_pose_report(trainer, mined, final_rows, cfg))
    from nerfels.train.footprint import count_valid_depth, footprint

    dense = 0
    if not args.no_footprint:
        from nerfels.data import open_sequence

        seq = open_sequence(mined.meta.get("dataset", args.dataset), format=mined.meta.get("format"))
        names = mined.meta.get("frames_used") or list(mined.frame_names)
        dense = count_valid_depth(seq, [seq.index(n) for n in names], progress=progress)
    fp = footprint(model, mined, dense)
    report["bytes"] = fp.model_bytes
    report["footprint"] = fp.to_dict()
    if not args.no_tsne:
        from nerfels.train.tsne import plot_tsne, thumbnails, tsne_codes

        xy = tsne_codes(model.codes.cpu().numpy(), seed=args.seed)
        np.save(out.with_suffix(".tsne.npy"), xy)
        plot_tsne(xy, thumbnails(mined), out.with_suffix(".tsne.png"))
        report["tsne"] = {"npy": out.with_suffix(".tsne.npy").name, "png": out.with_suffix(".tsne.png").name}
    n_strip = budget.count("strip crops", min(args.strip, len(rep.per_crop["row"])), per_crop, share=0.3, least=0)
    if n_strip > 0:
        import cv2

        from nerfels.train.validate import comparison_strip

        # crops at evenly spaced quantiles of the baseline angle, narrowest first
        by_angle = np.asarray(rep.per_crop["row"])[np.argsort(rep.per_crop["angle_deg"], kind="stable")]
        pick = by_angle[np.unique(np.linspace(0, len(by_angle) - 1, n_strip).round().astype(int))]
        strip = comparison_strip(model.decoder, model.latents, mined, cfg.render, pick, background=cfg.background)
        cv2.imwrite(str(out.with_suffix(".strip.png")), strip[..., ::-1])
        report["strip"] = {"png": out.with_suffix(".strip.png").name, "rows": pick.tolist()}
    cross = None
    # A cross-view pair inverts a crop (16 steps of up to crop_size^2 rays) and renders three:
    # skipped when even one pair per baseline bin does not fit what is left.
    per_pair = 16 * 3 * per_crop + 3 * per_crop
    if args.cross_view > 0 and budget.limited and budget.count("cross-view pairs per bin", args.cross_view,
                                                               5 * per_pair, share=0.9, least=0) == 0:
        print(f"cross-view PSNR skipped: one pair per bin would take ~{5 * per_pair:.0f} s of the reports' "
              f"{budget.seconds:.0f} s (--report-minutes to give it time)")
    elif args.cross_view > 0:
        import cv2

        from nerfels.eval.crossview import cross_view_psnr, cross_view_strip

        take = budget.count("cross-view pairs per bin", args.cross_view, 0.0, share=0.9)  # all of them, unless:
        if budget.limited:
            # one pair per bin first (the first of each bin's fixed order): its seconds say
            # how many per bin fit what is left
            t_probe = time.perf_counter()
            cross, images = cross_view_psnr(model, mined, per_bin=args.cross_view, take=1, progress=False,
                                            keep_images=True)
            take = budget.count("cross-view pairs per bin", args.cross_view, time.perf_counter() - t_probe, share=0.9)
        if not budget.limited or take > 1:
            cross, images = cross_view_psnr(model, mined, per_bin=args.cross_view, take=take, progress=progress,
                                            keep_images=True)
        report["cross_view_psnr"] = cross.to_dict()
        png = out.with_suffix(".crossview.png")
        cv2.imwrite(str(png), cross_view_strip(images)[..., ::-1])
        report["cross_view_psnr"]["png"] = png.name
    report["reports"] = budget.to_dict()
    # the model again with its report, as one pair (one id in both; neither replaced if a write fails)
    _, js = save_model_and_report(out, trainer, mined.T_world_nerfel, mined.radius, report, mined_path=str(mined_path),
                                  history=history, meta=meta)
    if budget.summary():
        print(budget.summary())
    print(rep.baseline_table())
    if cross is not None:
        print(cross.table())
    print(dens.summary())
    print(f"{trainer.iteration} iterations in {trainer.seconds:.0f} s: {rep.summary()}; train PSNR {train_psnr:.2f} dB "
          f"-> {out}, {js.name}")
    return 0


def _retexture(trainer, config, R: int, out) -> None:
    """``--texture-res R``: a resumed trainer's textures resampled to ``R`` (saying whether
    the render is kept exactly); a new run's decoder must be a textured one."""
    from nerfels.errors import ConfigError

    decoder = (trainer.config if trainer is not None else config).decoder
    if not decoder.textured:
        raise ConfigError(f"--texture-res {R}: {'the model in ' + str(out) if trainer is not None else 'this preset'} "
                          "has no texture (use --preset textured)")
    if trainer is None or R == decoder.texture_res:
        return
    old = decoder.texture_res
    trainer.resample_textures(R)
    exact = (R - 1) % (old - 1) == 0
    print(f"textures resampled {old} x {old} -> {R} x {R} ("
          + ("the render unchanged" if exact else f"bilinear; the render is kept exactly only where R - 1 is a "
             f"multiple of {old - 1}") + ")")


def _resumable_overrides(args) -> dict:
    """The config fields the flags give that a resumed run takes too (a new run's, or a
    resumed one's from here on): the loss weights (``--texture-smooth``,
    ``--depth-spread-weight``: ConfigError naming the flag unless a finite number >= 0) and
    the frame poses' ``frame_pose_*``."""
    import math

    from nerfels.errors import ConfigError

    weights = {"texture_smooth": ("--texture-smooth", args.texture_smooth),
               "depth_spread_weight": ("--depth-spread-weight", args.depth_spread_weight)}
    for flag, value in weights.values():
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise ConfigError(f"{flag} must be a finite number >= 0, got {value}")
    given = {**{k: value for k, (_, value) in weights.items()}, "frame_pose_lr": args.frame_pose_lr,
             "frame_pose_warmup": args.frame_pose_warmup, "frame_pose_prior": args.frame_pose_prior}
    return {k: v for k, v in given.items() if v is not None}


def _frame_pose_report(trainer, mined, val_rows, cfg) -> dict:
    """model.json's ``frame_poses`` (per frame, degrees and cm) and the held-out PSNR with
    every crop placed at its frame's corrected pose (``val_psnr_corrected``; the corrections
    of a held-out crop's frame come from that frame's other, training crops)."""
    import dataclasses

    import numpy as np

    from nerfels.train import validate
    from nerfels.train.frame_poses import correct_poses, report

    poses = trainer.frame_poses
    train = ~np.asarray(mined.is_val)
    counts = np.bincount(np.asarray(mined.frame_index)[train], minlength=poses.n_frames)
    corrected = dataclasses.replace(mined, T_nerfel_cam=correct_poses(mined.T_nerfel_cam, mined.frame_index,
                                                                      poses.twist.detach()).astype(
                                                                          np.asarray(mined.T_nerfel_cam).dtype))
    rep = validate(trainer.decoder, trainer.latents().detach(), corrected, cfg.render, background=cfg.background,
                   rows=val_rows)
    return {"frame_poses": report(poses, counts), "val_psnr_corrected": rep.val_psnr,
            "val_psnr_corrected_full": rep.nerfel.psnr_full}


def _train_psnr(model, mined, val_rows, cfg) -> float:
    """Masked PSNR of rendered training crops (as many as validated, fixed subset)."""
    import numpy as np

    from nerfels.train.autodecoder import render_crops
    from nerfels.train.validate import psnr_from_mse

    rows = np.flatnonzero(~np.asarray(mined.is_val))
    if len(rows) > max(len(val_rows), 1):
        rows = np.sort(np.random.default_rng(1).choice(rows, size=max(len(val_rows), 1), replace=False))
    rgb, alpha, _ = render_crops(model.decoder, model.latents, mined.K_crop[rows], mined.T_nerfel_cam[rows],
                                 mined.nerfel_index[rows], mined.crop_size, cfg.render)
    pred = (rgb + (1 - alpha[..., None]) * cfg.background).numpy()
    target = mined.rgb[rows].astype(np.float64) / 255.0
    m = mined.mask[rows]
    return psnr_from_mse(float(((pred - target) ** 2)[m].mean())) if m.any() else float("nan")
