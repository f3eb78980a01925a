"""Training a full-scene NeRF on a sequence's frames (the iNeRF baseline's map).

The scene NeRF (``nerfels.render.scene_nerf``) is fitted to the frames of a sequence
with their ground-truth poses.  Every step draws ``batch_rays`` pixels uniformly over
all training frames and pixels (at ``1 / downsample`` of the frames' resolution, colour
averaged over each block of pixels, so intrinsics scale exactly by
docs/conventions.md), and renders the rays through the pixel centres with ``z = 1``
camera directions, so the ray parameter is the z-depth.  Loss per rendering pass
(coarse and fine, NeRF's coarse-to-fine training):

    L = w_rgb   mean_rays |rgb + (1 - alpha) b - rgb*|^2
      + w_depth mean_{rays with depth} |t_pm - z*|                 (L1, metres)

with ``rgb`` and ``t_pm = sum_i w_i t_i`` the renderer's premultiplied colour and ray
parameter, ``b`` the fixed background and ``z*`` the measured depth.  The depth term is
iMAP's geometric loss (Sucar et al. 2021, eq. 5, without its variance normalisation),
which the paper adds to iNeRF "to make the comparison more fair" (its ray-rendered depth
``D = sum_i w_i d_i`` is the premultiplied ``t_pm``, so free space is pushed towards
opaque surfaces as well).  Adam's learning rate decays exponentially from ``lr`` to
``lr * lr_final_factor`` over the run (the Nerfel decoder's schedule).

Held-out frames: every ``val_stride``-th frame (from ``val_stride // 2``) is kept out
of training; validation renders them whole at ``1 / val_downsample`` resolution and
reports PSNR over all pixels, the PSNR of predicting the training frames' mean colour
everywhere (the bar any model must clear), and the L1 error of the rendered depth where
the sensor has depth.

Checkpoints (``save_scene_checkpoint``) hold the model, the optimiser, iteration count,
seconds and RNG states; writes are atomic, and ``SceneTrainer.load_state_dict`` resumes
the schedule where it stopped.  ``fit`` (``nerfels.train.autodecoder.fit``) drives the
steps with a progress bar and observers; ``nerfels train-scene`` drives it all.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from nerfels._config import setting
from nerfels.errors import ConfigError, DatasetError
from nerfels.numerics import seeded_torch
from nerfels.render.device import check_device
from nerfels.render.scene_nerf import SceneBounds, SceneNerf, SceneNerfConfig
from nerfels.train.autodecoder import ScheduleConfig, ScheduledTrainer, coarse_fine_loss
from nerfels.train.checkpoint import (TrainedCounters, read_checkpoint_file, report_mismatch, report_path,
                                     write_blob_and_report, write_checkpoint_file)
from nerfels.train.validate import psnr_from_mse

FORMAT = "nerfels-scene-nerf"
VERSION = 1


@dataclass(frozen=True)
class SceneTrainConfig(ScheduleConfig):
    """How a scene NeRF is trained (module docstring for the loss); the schedule and the
    loss weights are ``ScheduleConfig``'s (the coarse weight counts when there is a fine
    pass).

    Attributes:
        model: network and sampling (``SceneNerfConfig.preset``).
        downsample: integer factor the training frames are reduced by (block means).
        val_stride: every ``val_stride``-th frame is held out (0: none).
        val_downsample: factor the held-out frames are rendered at in validation.
        seed: weight initialisation and ray draws.
    """

    model: SceneNerfConfig = field(default_factory=SceneNerfConfig)
    downsample: int = setting(2, integer=True, ge=1)
    val_stride: int = setting(10, integer=True, ge=0)
    val_downsample: int = setting(4, integer=True, ge=1)
    seed: int = 0

    # ``"cpu"``: the `cpu` scene NeRF, 512 rays per step, half-resolution frames;
    # ``"paper"``: the paper decoder (NeRF's MLP pair, 64 + 128 samples) on 1024 rays.
    # Both: Adam 5e-4 decayed to 0.1x, depth weight 0.5 (the Nerfel decoder's).
    PRESETS = {name: {"model": SceneNerfConfig.preset(name), "batch_rays": 512 if name == "cpu" else 1024}
               for name in ("cpu", "paper")}
    PRESET_KIND = "scene training"


PRESETS = tuple(SceneTrainConfig.PRESETS)


# ------------------------------------------------------------------------ frames


def downsample_frame(rgb: np.ndarray,  # [H, W, 3] uint8
                     depth: np.ndarray,  # [H, W] metres, 0 = invalid
                     K: np.ndarray,  # [3, 3]
                     factor: int, max_rel_spread: float = 0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Block-average a frame by an integer ``factor``: ``(rgb [h, w, 3], depth [h, w], K')``.

    Colour is the mean of each ``factor x factor`` block; depth the block mean where every
    pixel of the block has depth and they spread by at most ``max_rel_spread`` of the
    mean (else 0: a block across an edge has no single depth).  ``K'`` follows the
    conventions' scaling, ``f' = f / s``, ``c' = (c + 0.5) / s - 0.5``.  Rows and columns
    that do not fill a block are dropped.
    """
    if factor == 1:
        return rgb, depth.astype(np.float32), np.asarray(K, np.float64)
    H, W = depth.shape
    h, w = H // factor, W // factor
    blocks = rgb[:h * factor, :w * factor].reshape(h, factor, w, factor, 3).astype(np.float32)
    rgb_s = np.clip(np.rint(blocks.mean((1, 3))), 0, 255).astype(np.uint8)
    z = depth[:h * factor, :w * factor].reshape(h, factor, w, factor).astype(np.float32)
    zmin, zmax, zmean = z.min((1, 3)), z.max((1, 3)), z.mean((1, 3))
    ok = (zmin > 0) & (zmax - zmin <= max_rel_spread * zmean)
    K2 = np.asarray(K, np.float64).copy()
    K2[0, 0] /= factor
    K2[1, 1] /= factor
    K2[0, 2] = (K2[0, 2] + 0.5) / factor - 0.5
    K2[1, 2] = (K2[1, 2] + 0.5) / factor - 0.5
    return rgb_s, np.where(ok, zmean, 0.0).astype(np.float32), K2


@dataclass(frozen=True, eq=False)
class FrameSet:
    """Frames at one resolution, stacked for ray draws (``F`` frames of ``H x W``)."""

    names: tuple[str, ...]
    rgb: Tensor  # [F, H, W, 3] uint8
    depth: Tensor  # [F, H, W] float32 metres, 0 = invalid
    K: Tensor  # [F, 3, 3] float64
    T_world_cam: Tensor  # [F, 4, 4] float64

    def __len__(self) -> int:
        return len(self.names)

    @property
    def height(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[2])

    def mean_colour(self) -> Tensor:
        """Mean colour ``[3]`` in ``[0, 1]`` over all pixels of all frames."""
        return self.rgb.reshape(-1, 3).double().mean(0) / 255.0

    @staticmethod
    def from_frames(frames: Sequence[Any], downsample: int = 1) -> "FrameSet":
        """Stack ``nerfels.data.Frame``s reduced by ``downsample`` (``downsample_frame``)."""
        if not frames:
            raise ConfigError("a FrameSet needs at least one frame")
        rgb, depth, K, T, names = [], [], [], [], []
        for f in frames:
            r, d, k = downsample_frame(f.rgb, f.depth, f.K, downsample)
            if rgb and r.shape != rgb[0].shape:
                raise DatasetError(f.name, f"frame is {r.shape[1]}x{r.shape[0]} after downsampling, the first frame "
                                           f"{rgb[0].shape[1]}x{rgb[0].shape[0]}: a sequence must have one image size")
            rgb.append(r)
            depth.append(d)
            K.append(k)
            T.append(np.asarray(f.T_world_cam, np.float64))
            names.append(f.name)
        return FrameSet(names=tuple(names), rgb=torch.as_tensor(np.stack(rgb)), depth=torch.as_tensor(np.stack(depth)),
                        K=torch.as_tensor(np.stack(K)), T_world_cam=torch.as_tensor(np.stack(T)))


def split_frames(n: int, val_stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(train, held_out)`` of ``n`` frames: every ``val_stride``-th from
    ``val_stride // 2`` is held out (none for 0; always at least one training frame)."""
    idx = np.arange(n)
    if val_stride <= 0 or n < 2:
        return idx, idx[:0]
    held = (idx % val_stride) == (val_stride // 2)
    return idx[~held], idx[held]


def pixel_rays(K: Tensor,  # [..., 3, 3] float64
               T_world_cam: Tensor,  # [..., 4, 4] float64
               u: Tensor,  # [...] pixel columns
               v: Tensor,  # [...] pixel rows
               ) -> tuple[Tensor, Tensor]:
    """World rays through pixels ``(u, v)`` with ``z = 1`` camera directions:
    ``o [..., 3]``, ``d [..., 3]`` (float64; ``t`` along them is the z-depth)."""
    x = (u.double() - K[..., 0, 2]) / K[..., 0, 0]
    y = (v.double() - K[..., 1, 2]) / K[..., 1, 1]
    d_cam = torch.stack([x, y, torch.ones_like(x)], -1)
    R, t = T_world_cam[..., :3, :3], T_world_cam[..., :3, 3]
    d = (R @ d_cam[..., None])[..., 0]
    return t.expand_as(d), d


@dataclass(frozen=True)
class RayBatch:
    """``B`` training rays and their targets."""

    o: Tensor  # [B, 3] float32 world
    d: Tensor  # [B, 3] float32 world, z = 1 in the camera
    rgb: Tensor  # [B, 3] float in [0, 1]
    depth: Tensor  # [B] metres, 0 = none

    def to(self, device: torch.device | str) -> "RayBatch":
        return RayBatch(o=self.o.to(device), d=self.d.to(device), rgb=self.rgb.to(device),
                        depth=self.depth.to(device))


def draw_rays(frames: FrameSet, n: int, generator: torch.Generator) -> RayBatch:
    """``n`` pixels drawn uniformly (with replacement) over all frames and pixels."""
    f = torch.randint(0, len(frames), (n,), generator=generator)
    v = torch.randint(0, frames.height, (n,), generator=generator)
    u = torch.randint(0, frames.width, (n,), generator=generator)
    o, d = pixel_rays(frames.K[f], frames.T_world_cam[f], u, v)
    return RayBatch(o=o.float(), d=d.float(), rgb=frames.rgb[f, v, u].float() / 255.0, depth=frames.depth[f, v, u])


# ------------------------------------------------------------------------ training


@dataclass(frozen=True)
class SceneLoss:
    """Loss of one rendering pass."""

    total: Tensor
    rgb_mse: float
    depth_l1: float  # metres, over rays with depth
    psnr: float


def scene_loss(out, batch: RayBatch, config: SceneTrainConfig) -> SceneLoss:
    """The module docstring's loss for one ``RenderOutput``."""
    bg = config.model.background
    pred = out.rgb + (1 - out.alpha[:, None]) * bg
    mse = ((pred - batch.rgb) ** 2).mean()
    has = batch.depth > 0
    depth = (out.t - batch.depth).abs()[has].mean() if bool(has.any()) else mse.new_zeros(())
    total = config.rgb_weight * mse + config.depth_weight * depth
    m = float(mse.detach())
    return SceneLoss(total=total, rgb_mse=m, depth_l1=float(depth.detach()), psnr=psnr_from_mse(max(m, 1e-10)))


@dataclass(frozen=True)
class SceneStepStats:
    """What one training step did (``fit`` reads ``loss``, ``psnr`` and ``lr``)."""

    iteration: int
    loss: float
    rgb_mse: float
    depth_l1: float
    psnr: float  # training-batch PSNR of the final pass
    lr: float
    seconds: float


class SceneTrainer(ScheduledTrainer):
    """Scene NeRF + Adam: the state that :meth:`step` advances (a ``fit``-compatible trainer).

    ``iteration`` and ``seconds`` count every session of a resumed run; the learning
    rate depends only on them, so a resumed run continues the schedule.  On ``device``
    live the network, the rendering and the loss; rays are drawn on the CPU (the
    frames stay there) and moved, so the draws do not depend on the device.
    """

    def __init__(self, config: SceneTrainConfig, bounds: SceneBounds, *, device: str | torch.device = "cpu",
                 max_seconds: float | None = None):
        self.config = config
        self.max_seconds = max_seconds
        self.device = check_device(device)
        with seeded_torch(config.seed):  # weight initialisation (on the CPU: the same weights on any device)
            self.model = SceneNerf(config.model, bounds)
        self.model.decoder.to(self.device)
        self.optimizer = torch.optim.Adam(list(self.model.parameters()), lr=config.lr)
        self.generator = torch.Generator().manual_seed(config.seed + 1)  # ray draws (CPU)
        self.render_generator = torch.Generator(device=self.device).manual_seed(config.seed + 2)  # jitter, noise
        self.iteration = 0
        self.seconds = 0.0

    def step(self, frames: FrameSet) -> SceneStepStats:
        """One Adam step on ``batch_rays`` rays drawn from ``frames``."""
        start = time.perf_counter()
        cfg = self.config
        lr = self._update_lr()
        batch = draw_rays(frames, cfg.batch_rays, self.generator).to(self.device)
        self.model.decoder.train()
        result = self.model.render(batch.o, batch.d, train=True, generator=self.render_generator)
        final, loss = coarse_fine_loss(result, lambda out: scene_loss(out, batch, cfg), cfg.coarse_weight)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.iteration += 1
        self.seconds += time.perf_counter() - start
        return SceneStepStats(iteration=self.iteration, loss=float(loss.detach()), rgb_mse=final.rgb_mse,
                              depth_l1=final.depth_l1, psnr=final.psnr, lr=lr, seconds=self.seconds)

    def state_dict(self) -> dict:
        return {"decoder": {k: v.detach().cpu().clone() for k, v in self.model.decoder.state_dict().items()},
                **self.loop_state()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.model.decoder.load_state_dict(state["decoder"])
        self.load_loop_state(state)


# ------------------------------------------------------------------------ validation


@dataclass(frozen=True)
class SceneValidation:
    """Held-out frames rendered whole (module docstring)."""

    psnr: float  # over all pixels of all held-out frames
    mean_colour_psnr: float  # predicting the training frames' mean colour everywhere
    depth_l1: float  # metres, pixels with sensor depth
    per_frame_psnr: tuple[float, ...]
    names: tuple[str, ...]
    width: int
    height: int

    def summary(self) -> str:
        return (f"val PSNR {self.psnr:.2f} dB (mean colour {self.mean_colour_psnr:.2f} dB), depth L1 "
                f"{self.depth_l1:.3f} m on {len(self.names)} frames at {self.width}x{self.height}")

    def to_dict(self) -> dict:
        return {"psnr": self.psnr, "mean_colour_psnr": self.mean_colour_psnr, "depth_l1_m": self.depth_l1,
                "per_frame_psnr": list(self.per_frame_psnr), "frames": list(self.names),
                "resolution": [self.width, self.height]}


def render_frames(model: SceneNerf, frames: FrameSet, chunk: int = 8192) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic renders ``rgb [F, H, W, 3]`` (composited) and z-depth ``[F, H, W]``."""
    rgb, depth = [], []
    for i in range(len(frames)):
        r, d, _ = model.render_image(frames.K[i].numpy(), frames.T_world_cam[i].numpy(), frames.width, frames.height,
                                     chunk=chunk)
        rgb.append(r)
        depth.append(d)
    return np.stack(rgb), np.stack(depth)


def validate_scene(model: SceneNerf, held_out: FrameSet, mean_colour: Tensor,  # [3]
                   chunk: int = 8192) -> SceneValidation:
    """PSNR, mean-colour PSNR and depth L1 of ``model`` on the ``held_out`` frames."""
    rgb, depth = render_frames(model, held_out, chunk)
    target = held_out.rgb.numpy().astype(np.float64) / 255.0
    err = ((rgb.astype(np.float64) - target) ** 2).mean(-1)  # [F, H, W]
    mean_err = ((target - mean_colour.numpy()) ** 2).mean(-1)
    z = held_out.depth.numpy()
    has = z > 0
    return SceneValidation(psnr=psnr_from_mse(float(err.mean())), mean_colour_psnr=psnr_from_mse(float(mean_err.mean())),
                           depth_l1=float(np.abs(depth - z)[has].mean()) if has.any() else float("nan"),
                           per_frame_psnr=tuple(psnr_from_mse(float(e.mean())) for e in err), names=held_out.names,
                           width=held_out.width, height=held_out.height)


def comparison_image(model: SceneNerf, frames: FrameSet, chunk: int = 8192) -> np.ndarray:
    """Rows of ``observed | rendered | sensor depth | rendered depth`` per frame, uint8 RGB."""
    import matplotlib

    rgb, depth = render_frames(model, frames, chunk)
    z = frames.depth.numpy()
    top = max(float(np.quantile(z[z > 0], 0.99)) if (z > 0).any() else 1.0, 1e-3)
    cmap = matplotlib.colormaps["turbo"]

    def colour_depth(d):
        out = (cmap(np.clip(d / top, 0, 1))[..., :3] * 255).astype(np.uint8)
        out[d <= 0] = 0
        return out

    rows = [np.concatenate([frames.rgb[i].numpy(), (np.clip(rgb[i], 0, 1) * 255).astype(np.uint8),
                            colour_depth(z[i]), colour_depth(depth[i])], 1) for i in range(len(frames))]
    return np.concatenate(rows, 0)


# ------------------------------------------------------------------------ checkpoints


@dataclass(frozen=True, eq=False)
class SceneCheckpoint(TrainedCounters):
    """Everything in a ``scene_nerf.pt``."""

    config: SceneTrainConfig
    bounds: SceneBounds
    decoder_state: Mapping[str, Tensor]
    trainer_state: Mapping[str, Any] | None
    history: list = field(default_factory=list)
    meta: Mapping[str, Any] = field(default_factory=dict)
    path: str | None = None

    def model(self) -> SceneNerf:
        """The frozen model (decoder in eval mode, no gradients)."""
        model = SceneNerf(self.config.model, self.bounds)
        model.decoder.load_state_dict(self.decoder_state)
        model.decoder.eval().requires_grad_(False)
        return model

    def trainer(self, max_seconds: float | None = None, device: str | torch.device = "cpu") -> SceneTrainer:
        """A trainer on ``device`` restored to this checkpoint (optimiser, iteration, RNG states)."""
        tr = SceneTrainer(self.config, self.bounds, device=device,
                          max_seconds=self.resume_max_seconds(max_seconds, "scene_nerf.pt"))
        return self.restore(tr, "scene_nerf.pt")


def _scene_blob(trainer: SceneTrainer, history: list | None, meta: Mapping[str, Any] | None) -> dict:
    state = trainer.state_dict()
    return {"format": FORMAT, "version": VERSION, "config": trainer.config.to_dict(),
            "bounds": trainer.model.bounds.to_dict(), "decoder": state["decoder"], "trainer": state,
            "history": [list(h) for h in (history or [])],
            "meta": {**dict(meta or {}), "iteration": trainer.iteration, "seconds": trainer.seconds}}


def save_scene_checkpoint(path: str | Path, trainer: SceneTrainer, *, history: list | None = None,
                          meta: Mapping[str, Any] | None = None) -> Path:
    """Write ``path`` atomically (``nerfels.train.checkpoint.write_checkpoint_file``): a
    checkpoint during training, with no report id."""
    return write_checkpoint_file(path, _scene_blob(trainer, history, meta))


def save_scene_nerf_and_report(path: str | Path, trainer: SceneTrainer, report: Mapping[str, Any], *,
                               history: list | None = None, meta: Mapping[str, Any] | None = None) -> tuple[Path, Path]:
    """The end of ``train-scene``: ``scene_nerf.pt`` and its report ``scene_nerf.json`` as one
    pair with one id (``train.checkpoint.write_blob_and_report``, as ``model.pt`` /
    ``model.json``): a failed write replaces neither; :func:`load_scene_nerf` refuses a pair
    whose ids differ."""
    return write_blob_and_report(path, _scene_blob(trainer, history, meta), report)


def load_scene_checkpoint(path: str | Path) -> SceneCheckpoint:
    """Read a ``scene_nerf.pt``; DatasetError naming the file if it is missing or not one."""
    blob = read_checkpoint_file(path, FORMAT, VERSION, "scene NeRF", "train one with `nerfels train-scene`",
                                hints={"nerfels-model": " (a Nerfel model.pt: use it with --method nerfels)"})
    try:
        trainer = blob.get("trainer")
        if not (trainer is None or isinstance(trainer, dict)) or not isinstance(blob["decoder"], dict):
            raise ConfigError("decoder and trainer states must be dicts")
        return SceneCheckpoint(config=SceneTrainConfig.from_dict(blob["config"]),
                               bounds=SceneBounds.from_dict(blob["bounds"]), decoder_state=blob["decoder"],
                               trainer_state=trainer, history=[tuple(h) for h in blob.get("history", [])],
                               meta=blob.get("meta", {}), path=str(path))
    except (KeyError, ConfigError) as exc:
        raise DatasetError(path, f"scene NeRF file is incomplete or malformed ({exc})") from None


def load_scene_nerf(path: str | Path, device: str | torch.device = "cpu") -> SceneNerf:
    """The trained scene NeRF in ``path``, ready to render (eval mode, no gradients), its
    network on ``device`` (checked before the file is read; ``SceneNerf.render`` takes
    rays there, ``render_image`` returns numpy)."""
    dev = check_device(device)
    ckpt = load_scene_checkpoint(path)
    problem = report_mismatch(path, ckpt.meta, "nerfels train-scene")  # a scene_nerf.json that is not its model's
    if problem is not None:
        raise DatasetError(report_path(path), problem)
    try:
        model = ckpt.model()
    except RuntimeError as exc:  # state dict does not fit the config
        raise DatasetError(path, f"weights do not match the stored config ({exc})") from None
    model.decoder.to(dev)
    return model


def scene_bounds(frames: Sequence[Any], stride: int = 8) -> SceneBounds:
    """``SceneBounds.from_depth`` of full-resolution ``Frame``s."""
    return SceneBounds.from_depth([f.depth for f in frames], [f.K for f in frames], [f.T_world_cam for f in frames],
                                  stride=stride)


__all__ = ["SceneTrainConfig", "FrameSet", "RayBatch", "SceneLoss", "SceneStepStats", "SceneTrainer",
           "SceneValidation", "SceneCheckpoint", "downsample_frame", "split_frames", "pixel_rays", "draw_rays",
           "scene_loss", "render_frames", "validate_scene", "comparison_image", "save_scene_checkpoint",
           "load_scene_checkpoint", "load_scene_nerf", "scene_bounds", "FORMAT", "VERSION"]
