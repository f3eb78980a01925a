"""Auto-decoder training of the Nerfel decoder and codes (paper, section 4, Eq. 1).

The decoder weights ``Theta`` and one code ``c_i`` per Nerfel are optimised jointly on
the mined crops (``nerfels.mining.MinedSet``), with the codes kept on the unit sphere:

    Theta*, C* = argmin_{Theta, C} L(Theta, C),    C = {c : |c|_2 = 1}

Codes start from ``N(0, 1/d_c)`` and are normalised at once; after every Adam step they
are projected back onto the sphere (``c <- c / |c|``).  Adam's learning rate decays
exponentially from ``lr`` to ``lr * lr_final_factor`` over the run (supplementary,
"Training Settings": 5e-4 decayed by 0.1).

Rays.  Every pixel centre of a training crop gives one ray in its Nerfel's canonical
frame, ``PinholeCamera(crop).rays(uv, T_nerfel_cam, normalize=False)``: directions have
camera ``z = 1``, so a ray parameter ``t`` *is* the crop camera's z-depth (rigid
transforms keep ``t``).  A batch is ``batch_rays`` rays drawn uniformly across all
Nerfels and crops.  Pixels are classified by their RGB-D measurement and the sphere:

* **inside** (the crop's ``mask``): the back-projected depth lies in the sphere;
* **free**: the ray crosses the sphere and the measured surface lies beyond its exit,
  so the sphere is empty along this ray;
* **occluded** (surface in front of the sphere's entry), **no depth**, or **miss** (the
  ray does not meet the sphere: it renders ``alpha = 0`` whatever the weights): not
  drawn for training -- they say nothing about the sphere's content.

Loss per rendering pass (coarse and fine both, as NeRF's coarse-to-fine training):

    L = w_rgb   mean_{inside, free} |rgb + (1 - alpha) b - rgb*|^2      rgb* = crop colour inside, b on free
      + w_alpha mean_{inside, free} (alpha - [inside])^2
      + w_depth mean_{inside} |t_pm - alpha z*|                       (L1 in metres)
      + w_spread mean_{inside} sum_i w_i |t_i - z*|                   (metres; off at w_spread = 0)

with ``rgb`` and ``t_pm`` the renderer's premultiplied outputs, ``b`` a fixed background
colour and ``z*`` the crop's depth.  So a rendered Nerfel is opaque with the scene's
colour and depth where the scene surface passes through its sphere, and transparent
elsewhere: composited into a query image over its mask ``M_R = {alpha > 0.5}`` it shows
only the keypoint's 3D neighbourhood.  The depth term is ``alpha |E[t] - z*|``, which is
the L1 depth error once the pixel is opaque and stays bounded while ``alpha`` is small
(``E[t] = t_pm / alpha`` is not).

The depth term supervises only the weights' first moment: a ray whose weights sit in two
humps at ``z* - a`` and ``z* + a`` (or spread evenly about ``z*``) pays nothing for it.
The spread term (``TrainConfig.depth_spread_weight``, default 0: the loss as before, bit
for bit) is the first absolute moment of the weights about the measured depth, with
``p_i = w_i / alpha`` the ray's termination distribution:

    sum_i w_i |t_i - z*| = alpha E_p|t - z*| = alpha W_1(p, delta_{z*})

(the 1-Wasserstein distance from ``p`` to a point mass at ``z*``).  By the triangle
inequality it bounds the depth term from above, ``sum_i w_i |t_i - z*| >= |sum_i w_i (t_i
- z*)| = |t_pm - alpha z*|``, with equality exactly when no weight lies on both sides of
``z*``; the two humps above pay ``alpha a`` for it.  It is zero only for all the weight
at ``z*``: a surface.  It is DS-NeRF's aim (Deng et al. 2022, the ray-termination loss
``-sum_i log(w_i) exp(-(t_i - z*)^2 / 2 s^2) delta_i``) without that loss's two extras: no
sensor-noise scale ``s`` (whose optimum is a Gaussian of width ``s``, not a surface) and
no ``log w_i`` (unbounded where a weight vanishes); in metres like the depth term, so
its weight reads against ``depth_weight``.  Sampling sets it a floor: with ``S`` jittered
samples per chord of length ``L`` (bins ``Delta = L / S``, up to 1.9 cm for the ``cpu``
preset's 32 across a 0.3 m sphere) even an opaque step puts its weight on the first
sample past the step, e.g. ``U Delta`` past a step at a bin edge (``U`` uniform), which
costs ``alpha Delta / 4`` at best (the step half a bin before ``z*``).

Density noise (``RenderConfig.density_noise_std``, 0.2) perturbs the raw densities in
training.

The library gives the step (:meth:`AutoDecoder.step`); :func:`fit` is a loop with
observers (progress bar, validation, checkpoints) that the CLI drives.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from nerfels._config import Config, setting
from nerfels.errors import ConfigError
from nerfels.geometry import PinholeCamera
from nerfels.numerics import seeded_torch
from nerfels.render import DecoderConfig, NerfelDecoder, RenderConfig, render_rays, weight_spread
from nerfels.render.crops import FREE, INSIDE, classify_pixels, crop_surface_points
from nerfels.render.decoder import init_codes
from nerfels.render.texture import join_latents


@dataclass(frozen=True)
class ScheduleConfig(Config):
    """The schedule and loss weights both trainers share (``ScheduledTrainer``): the base
    of ``TrainConfig`` and ``nerfels.train.scene.SceneTrainConfig``.

    Attributes:
        batch_rays: rays per step (paper: 1024; cpu: 512); the Nerfel trainer draws
            them across all Nerfels and crops.
        lr: Adam's initial learning rate (paper: 5e-4).
        lr_final_factor: the rate decays exponentially to ``lr * lr_final_factor`` at
            the end of the run (paper: 0.1).
        iters: run length in steps, which fixes the schedule (unless a time limit is
            set; paper: 800k).
        rgb_weight, depth_weight: weights of the colour MSE and the depth L1 (metres)
            (module docstrings).
        coarse_weight: weight of the coarse pass's loss relative to the fine one (NeRF: 1).
    """

    batch_rays: int = setting(512, integer=True, ge=1)
    lr: float = setting(5e-4, gt=0)
    lr_final_factor: float = setting(0.1, gt=0, le=1)
    iters: int = setting(20000, integer=True, ge=1)
    rgb_weight: float = setting(1.0, ge=0)
    depth_weight: float = setting(0.5, ge=0)
    coarse_weight: float = setting(1.0, ge=0)


@dataclass(frozen=True)
class TrainConfig(ScheduleConfig):
    """How the decoder and codes are trained (module docstring for the loss); the
    schedule and the shared loss weights are ``ScheduleConfig``'s.

    Attributes:
        decoder: decoder sizes (``DecoderConfig.preset``).
        render: sampling and density noise (``RenderConfig.preset``); its ``radius``
            must be the mined sphere radius.
        alpha_weight: weight of the opacity loss (module docstring).
        background: grey level in ``[0, 1]`` behind a rendered Nerfel (RGB target of
            free pixels).
        texture_lr: Adam's initial rate on the textures of a textured decoder (logit
            units; decays with ``lr``'s schedule).
        texture_smooth: weight of the textures' roughness in the loss, ``w mean_n
            rough(T_n)`` (``render.texture.texture_roughness``: the mean squared
            gradient on the canonical square, logit units; 0, the default: off, the
            loss as before bit for bit).
        depth_spread_weight: weight of the spread term ``mean_inside sum_i w_i |t_i - z*|``
            (metres; module docstring); 0 (default) leaves it out of the loss.
        seed: seeds code initialisation, weight initialisation and ray draws.
        frame_pose_lr: Adam's rate on a pose correction per training frame
            (``nerfels.train.frame_poses``; 0, the default: none, training as before bit for bit).
        frame_pose_warmup: the corrections' rate ramps linearly from 0 over this many steps.
        frame_pose_prior: weight of ``mean_f |xi_f|^2`` (radians, metres) in the loss (the gauge
            is the corrections' mean removed; this is an extra, soft one).
    """

    decoder: DecoderConfig = field(default_factory=lambda: DecoderConfig.preset("cpu"))
    render: RenderConfig = field(default_factory=lambda: RenderConfig.preset("cpu"))
    alpha_weight: float = setting(0.5, ge=0)
    background: float = setting(0.0, ge=0, le=1)
    texture_lr: float = setting(0.01, gt=0)
    depth_spread_weight: float = setting(0.0, ge=0)
    seed: int = 0
    texture_smooth: float = setting(0.0, ge=0)
    frame_pose_lr: float = setting(0.0, ge=0)
    frame_pose_warmup: int = setting(100, integer=True, ge=0)
    frame_pose_prior: float = setting(0.0, ge=0)

    # Fields added after the shipped models were trained: a model's state digest
    # (``nerfels.methods.memo.model_digest``, the inversion caches' key) leaves each out
    # while it holds its default, so the caches of every model trained without it stay valid.
    DIGEST_OMITS_AT_DEFAULT = ("texture_smooth", "frame_pose_lr", "frame_pose_warmup", "frame_pose_prior",
                               "depth_spread_weight")

    # ``"cpu"`` (default): the ``cpu`` decoder and render presets (4 x 64 MLP, 32
    # samples, no fine pass) and 512-ray batches, the winner of an equal-wall-time sweep
    # (``DecoderConfig.preset`` has the numbers; ``scripts/results_train.sh`` the
    # commands; ~10 steps/s on one shared core vs ~0.8 for the previous 4 x 128, 32 + 32
    # preset); ``"paper"``: the paper's 8 x 256 NeRF MLP pair with 64 + 128 samples and
    # 1024 rays.  Both: Adam 5e-4 decayed to 0.1x, density noise 0.2.
    # ``"textured"``: the ``cpu`` preset with the ``textured`` decoder (16 x 16 colour
    # residuals per Nerfel, initialised from the back-projected training crops).
    # ``"cpu-mlp"``: ``"cpu"`` under the name the tables use.
    PRESETS = {name: {"decoder": DecoderConfig.preset(name),
                      "render": RenderConfig.preset("paper" if name == "paper" else "cpu"),
                      "batch_rays": 1024 if name == "paper" else 512} for name in ("cpu", "paper", "cpu-mlp", "textured")}
    PRESET_KIND = "training"


PRESETS = tuple(TrainConfig.PRESETS)


def learning_rate(config: TrainConfig, progress: float) -> float:
    """``lr * lr_final_factor ** progress`` for ``progress`` in ``[0, 1]`` (clamped)."""
    p = min(max(float(progress), 0.0), 1.0)
    return config.lr * config.lr_final_factor ** p


def textures_from_crops(mined, resolution: int, rows: np.ndarray | None = None) -> Tensor:
    """Initial textures ``[N, R, R, 3]`` of a textured model: for every Nerfel, the logit
    residual of its crops' in-sphere pixels (``rows``, default the training crops)
    back-projected with their depth into the canonical frame and splatted onto the ``xy``
    plane, around the Nerfel's mean colour (what the code and MLP are left to carry)."""
    from nerfels.render.texture import logit, splat_texture

    rows = np.flatnonzero(~np.asarray(mined.is_val)) if rows is None else np.asarray(rows, np.int64)
    R, r = int(resolution), float(mined.radius)
    N = mined.n_nerfels
    acc = torch.zeros(N, R * R, 3, dtype=torch.float64)
    tot = torch.zeros(N, R * R, dtype=torch.float64)
    mean_sum = torch.zeros(N, 3, dtype=torch.float64)
    mean_n = torch.zeros(N, dtype=torch.float64)
    xy_all, col_all, k_all = [], [], []
    for row in rows:
        pts, m = crop_surface_points(mined.depth[row], mined.mask[row], mined.K_crop[row])  # camera frame
        if not m.any():
            continue
        T = np.asarray(mined.T_nerfel_cam[row], np.float64)
        p_n = pts @ T[:3, :3].T + T[:3, 3]
        xy_all.append(p_n[:, :2] / r)
        col_all.append(np.asarray(mined.rgb[row], np.float64)[m] / 255.0)
        k_all.append(np.full(len(pts), int(mined.nerfel_index[row])))
    if not xy_all:
        return torch.zeros(N, R, R, 3)
    xy, col, k = (torch.as_tensor(np.concatenate(a)) for a in (xy_all, col_all, k_all))
    mean_sum.index_add_(0, k, col)
    mean_n.index_add_(0, k, torch.ones_like(k, dtype=torch.float64))
    mean = mean_sum / mean_n.clamp_min(1)[:, None]
    res = logit(col) - logit(mean[k])  # [n, 3]
    for n in torch.unique(k).tolist():
        sel = k == n
        a, t = splat_texture(xy[sel], res[sel], R)
        acc[n], tot[n] = a.reshape(-1, 3), t.reshape(-1)
    tex = torch.where(tot[..., None] > 1e-3, acc / tot.clamp_min(1e-3)[..., None], torch.zeros_like(acc))
    return tex.reshape(N, R, R, 3).float()


def project_codes_(codes: Tensor) -> None:  # [N, d_c], in place
    """Project codes back onto the unit sphere (after an optimiser step)."""
    with torch.no_grad():
        codes.div_(torch.linalg.vector_norm(codes, dim=-1, keepdim=True).clamp_min(1e-12))


# ------------------------------------------------------------------------ ray sets

def crop_rays(K_crop: np.ndarray,  # [M, 4] (fx, fy, cx, cy)
              T_nerfel_cam: np.ndarray,  # [M, 4, 4]
              size: int) -> tuple[Tensor, Tensor]:
    """Rays through every pixel centre of each crop, in its Nerfel's frame.

    Returns ``o [M, S*S, 3]`` and ``d [M, S*S, 3]`` (float32, ``z = 1`` in the crop
    camera, so ``t`` is the camera z-depth), pixels in row-major (``v``, then ``u``) order.
    """
    S = int(size)
    v, u = torch.meshgrid(torch.arange(S, dtype=torch.float64), torch.arange(S, dtype=torch.float64), indexing="ij")
    uv = torch.stack([u, v], -1).reshape(-1, 2)  # [S*S, 2]
    T = torch.as_tensor(np.asarray(T_nerfel_cam), dtype=torch.float64)
    o_all, d_all = [], []
    for k, T_k in zip(np.asarray(K_crop, dtype=np.float64), T):
        o, d = PinholeCamera(*map(float, k), S, S).rays(uv, T_k, normalize=False)
        o_all.append(o)
        d_all.append(d)
    if not o_all:
        return torch.zeros(0, S * S, 3), torch.zeros(0, S * S, 3)
    return torch.stack(o_all).float(), torch.stack(d_all).float()


@dataclass(frozen=True, eq=False)
class RaySet:
    """The training rays of a set of crops, only the pixels that are drawn (``INSIDE``/``FREE``).

    ``R`` pixels in all; ``crop`` indexes the crops given to :meth:`from_crops`.
    """

    o: Tensor  # [M, 3] crop camera centre in its Nerfel frame (shared by the crop's rays)
    d: Tensor  # [R, 3] z = 1 ray directions in the Nerfel frame
    crop: Tensor  # [R] long
    nerfel: Tensor  # [R] long, the ray's Nerfel (row of the codes)
    rgb: Tensor  # [R, 3] uint8 target colour
    depth: Tensor  # [R] float32 z-depth (metres)
    inside: Tensor  # [R] bool

    @property
    def n_rays(self) -> int:
        return int(self.d.shape[0])

    @staticmethod
    def from_crops(rgb: np.ndarray,  # [M, S, S, 3] uint8
                   depth: np.ndarray,  # [M, S, S]
                   mask: np.ndarray,  # [M, S, S] bool
                   K_crop: np.ndarray,  # [M, 4]
                   T_nerfel_cam: np.ndarray,  # [M, 4, 4]
                   nerfel_index: np.ndarray,  # [M]
                   radius: float) -> "RaySet":
        """Rays of every drawn pixel of the crops (module docstring for which)."""
        M, S = len(rgb), int(np.asarray(rgb).shape[1]) if len(rgb) else 0
        o, d = crop_rays(K_crop, T_nerfel_cam, S)  # [M, S*S, 3]
        z = torch.as_tensor(np.asarray(depth, np.float32)).reshape(M, -1)
        cls = classify_pixels(o, d, z, torch.as_tensor(np.asarray(mask, bool)).reshape(M, -1), radius)
        crop, pix = torch.nonzero(cls <= FREE, as_tuple=True)
        colours = torch.as_tensor(np.asarray(rgb, np.uint8)).reshape(M, -1, 3)
        nerfel = torch.as_tensor(np.asarray(nerfel_index, np.int64))
        return RaySet(o=o[:, 0].contiguous(), d=d[crop, pix].contiguous(), crop=crop, nerfel=nerfel[crop],
                      rgb=colours[crop, pix].contiguous(), depth=z[crop, pix].contiguous(),
                      inside=cls[crop, pix] == INSIDE)

    @staticmethod
    def from_mined(mined, rows: np.ndarray | None = None) -> "RaySet":
        """Rays of the crops ``rows`` of a ``MinedSet`` (default: its training crops)."""
        rows = np.flatnonzero(~np.asarray(mined.is_val)) if rows is None else np.asarray(rows, np.int64)
        return RaySet.from_crops(mined.rgb[rows], mined.depth[rows], mined.mask[rows], mined.K_crop[rows],
                                 mined.T_nerfel_cam[rows], mined.nerfel_index[rows], mined.radius)


@dataclass(frozen=True)
class Batch:
    """A training batch of ``B`` rays."""

    o: Tensor  # [B, 3]
    d: Tensor  # [B, 3]
    nerfel: Tensor  # [B] long
    rgb: Tensor  # [B, 3] float in [0, 1]
    depth: Tensor  # [B]
    inside: Tensor  # [B] bool

    def to(self, device: torch.device | str) -> "Batch":
        return Batch(*(getattr(self, f.name).to(device) for f in dataclasses.fields(self)))


def draw_batch(rays: RaySet, n: int, generator: torch.Generator) -> Batch:
    """``n`` rays drawn uniformly (with replacement) from all drawn pixels of all crops."""
    return batch_at(rays, draw_indices(rays, n, generator))


def draw_indices(rays: RaySet, n: int, generator: torch.Generator) -> Tensor:  # [n] long
    """The rows of ``n`` rays drawn uniformly (with replacement): :func:`draw_batch`'s draw."""
    if rays.n_rays == 0:
        raise ConfigError("no training ray: no crop pixel sees a surface inside or behind its Nerfel's sphere")
    return torch.randint(0, rays.n_rays, (n,), generator=generator)


def batch_at(rays: RaySet, i: Tensor) -> Batch:
    """The batch of the rays ``i [n]`` of ``rays``."""
    return Batch(o=rays.o[rays.crop[i]], d=rays.d[i], nerfel=rays.nerfel[i], rgb=rays.rgb[i].float() / 255.0,
                 depth=rays.depth[i], inside=rays.inside[i])


# ------------------------------------------------------------------------ losses


@dataclass(frozen=True)
class LossTerms:
    """Loss of one rendering pass (scalars)."""

    total: Tensor
    rgb: Tensor
    alpha: Tensor
    depth: Tensor
    psnr: float  # of the composited colour over the batch's rays
    spread: Tensor | None = None  # the spread term, where its weight is > 0


def pass_loss(out, batch: Batch, config: TrainConfig) -> LossTerms:
    """The module docstring's loss for one :class:`~nerfels.render.RenderOutput`."""
    inside = batch.inside.to(out.alpha.dtype)
    bg = config.background
    target = torch.where(batch.inside[:, None], batch.rgb, torch.full_like(batch.rgb, bg))
    pred = out.rgb + (1 - out.alpha[:, None]) * bg
    mse = ((pred - target) ** 2).mean()
    alpha = ((out.alpha - inside) ** 2).mean()
    n_in = inside.sum().clamp_min(1.0)
    depth = ((out.t - out.alpha * batch.depth).abs() * inside).sum() / n_in
    total = config.rgb_weight * mse + config.alpha_weight * alpha + config.depth_weight * depth
    spread = None
    if config.depth_spread_weight > 0:  # at 0 the loss is today's, bit for bit
        spread = (weight_spread(out, batch.depth) * inside).sum() / n_in
        total = total + config.depth_spread_weight * spread
        spread = spread.detach()
    psnr = -10.0 * math.log10(max(float(mse.detach()), 1e-10))
    return LossTerms(total=total, rgb=mse.detach(), alpha=alpha.detach(), depth=depth.detach(), psnr=psnr,
                     spread=spread)


def coarse_fine_loss(result, loss_of: Callable[[Any], Any], coarse_weight: float) -> tuple[Any, Tensor]:
    """NeRF's coarse-to-fine objective of a ``RenderResult``: ``(terms, total)`` with
    ``terms = loss_of(result.final)`` and ``total = terms.total + coarse_weight *
    loss_of(result.coarse).total`` when there is a fine pass (else ``terms.total``)."""
    final = loss_of(result.final)
    loss = final.total
    if result.fine is not None and coarse_weight > 0:
        loss = loss + coarse_weight * loss_of(result.coarse).total
    return final, loss


# ------------------------------------------------------------------------ the trainer


@dataclass(frozen=True)
class StepStats:
    """What one training step did (detached, CPU-side)."""

    iteration: int  # steps done after this one
    loss: float
    rgb_mse: float
    alpha_mse: float
    depth_l1: float  # metres, fine pass (or coarse when there is none)
    psnr: float  # training-batch PSNR of the final pass (composited colour)
    lr: float
    seconds: float  # training time so far (all sessions of a resumed run)
    depth_spread: float = math.nan  # metres, the spread term (final pass), NaN while its weight is 0


class ScheduledTrainer:
    """What every :func:`fit`-driven trainer shares: the learning-rate schedule over its
    step and time counters, and the optimiser, counter and RNG state a resumed run needs.

    A subclass sets ``config`` (with ``iters``, ``lr``, ``lr_final_factor``), ``optimizer``,
    ``generator`` (ray draws), ``render_generator`` (density noise), ``iteration``,
    ``seconds`` and ``max_seconds``, and implements ``step``.
    """

    def progress(self) -> float:
        """Fraction of the run done: steps over ``iters``, or time over ``max_seconds`` if further."""
        p = self.iteration / self.config.iters
        if self.max_seconds:
            p = max(p, self.seconds / self.max_seconds)
        return min(p, 1.0)

    def current_lr(self) -> float:
        return learning_rate(self.config, self.progress())

    def _update_lr(self) -> float:
        """Set the optimiser's rate to the schedule's current one (start of a step); returns it."""
        lr = self.current_lr()
        for group in self.optimizer.param_groups:
            group["lr"] = lr * group.get("lr_scale", 1.0)
        return lr

    def loop_state(self) -> dict:
        """Optimiser, counters and RNG states: the part of ``state_dict`` besides the weights."""
        return {"optimizer": self.optimizer.state_dict(), "iteration": self.iteration, "seconds": self.seconds,
                "max_seconds": self.max_seconds, "generator": self.generator.get_state(),
                "render_generator": self.render_generator.get_state()}

    def load_loop_state(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`loop_state` returned."""
        self.optimizer.load_state_dict(state["optimizer"])
        self.iteration = int(state["iteration"])
        self.seconds = float(state["seconds"])
        self.generator.set_state(state["generator"])
        # A generator's state fits only its own device type (a run resumed on another
        # device restarts the jitter stream from its seed).
        if state["render_generator"].numel() == self.render_generator.get_state().numel():
            self.render_generator.set_state(state["render_generator"])


class AutoDecoder(ScheduledTrainer):
    """Decoder + unit-norm codes + Adam: the state that :meth:`step` advances.

    ``iteration`` and ``seconds`` count all sessions of a resumed run; the learning
    rate depends only on them (``progress``), so a resumed run continues the schedule.
    """

    def __init__(self, config: TrainConfig, n_nerfels: int, *, device: str | torch.device = "cpu",
                 max_seconds: float | None = None):
        if n_nerfels < 1:
            raise ConfigError(f"training needs at least one Nerfel, got {n_nerfels}")
        self.config = config
        self.device = torch.device(device)
        self.max_seconds = max_seconds
        with seeded_torch(config.seed):  # decoder weight initialisation, the global generator left as it was
            self.decoder = NerfelDecoder(config.decoder)
        self.decoder = self.decoder.to(self.device)
        g = torch.Generator().manual_seed(config.seed)
        self.codes = torch.nn.Parameter(init_codes(n_nerfels, config.decoder.code_dim, g).to(self.device))
        groups = [{"params": list(self.decoder.parameters()) + [self.codes]}]
        self.textures = None  # [N, R, R, 3] logit colour residuals of a textured decoder
        if config.decoder.textured:
            R = config.decoder.texture_res
            self.textures = torch.nn.Parameter(torch.zeros(n_nerfels, R, R, 3, device=self.device))
            groups.append({"params": [self.textures], "lr_scale": config.texture_lr / config.lr})
        self.optimizer = torch.optim.Adam(groups, lr=config.lr)
        self.generator = torch.Generator().manual_seed(config.seed + 1)  # ray draws (CPU)
        self.render_generator = torch.Generator(device=self.device).manual_seed(config.seed + 2)
        self.iteration = 0
        self.seconds = 0.0
        self.frame_poses = None  # nerfels.train.frame_poses.FramePoses, attached by attach_frame_poses
        self._frame_pose_state = None  # a checkpoint's corrections, until they are attached

    @property
    def n_nerfels(self) -> int:
        return int(self.codes.shape[0])

    def attach_frame_poses(self, poses) -> None:
        """Train a pose correction per frame beside the decoder (``FramePoses``, bound to the
        ``RaySet`` that :meth:`step` gets); a checkpoint's stored corrections are loaded into it."""
        if self._frame_pose_state is not None:
            poses.load_state_dict(self._frame_pose_state)
            self._frame_pose_state = None
        self.frame_poses = poses

    def latents(self) -> Tensor:
        """``[N, d_c]`` codes, or ``[N, d_c + 3 R^2]`` codes and textures (the renderer's "codes")."""
        return join_latents(self.codes, self.textures)

    def init_textures(self, textures: Tensor) -> None:
        """Start the textures from ``textures [N, R, R, 3]`` (``textures_from_crops``)."""
        if self.textures is None or tuple(textures.shape) != tuple(self.textures.shape):
            raise ConfigError(f"initial textures of shape {tuple(textures.shape)} do not fit this trainer's "
                              f"{None if self.textures is None else tuple(self.textures.shape)}")
        with torch.no_grad():
            self.textures.copy_(textures.to(self.textures))

    def resample_textures(self, resolution: int) -> None:
        """Go on at texture side ``resolution``: every Nerfel's texture resampled
        (``render.texture.resample_texture``: bilinear, and where ``R' - 1`` is a multiple
        of ``R - 1`` a render identical to the old one), the config's ``texture_res`` with
        it, and the textures' Adam moments restarted (the old ones belong to other texels;
        the decoder's and codes' moments, the step count and the schedule go on)."""
        from nerfels.render.texture import resample_texture

        if self.textures is None:
            raise ConfigError("this model has no texture to resample (DecoderConfig.texture_res = 0)")
        R = int(resolution)
        if R < 2:
            raise ConfigError(f"a texture side must be >= 2, got {R}")
        if R == self.config.decoder.texture_res:
            return
        old = self.textures
        new = torch.nn.Parameter(resample_texture(old.detach(), R))
        for group in self.optimizer.param_groups:
            group["params"] = [new if p is old else p for p in group["params"]]
        self.optimizer.state.pop(old, None)
        self.textures = new
        decoder = self.config.decoder.replace(texture_res=R)
        self.config = self.config.replace(decoder=decoder)
        for mlp in (self.decoder, *self.decoder.children()):  # the decoder's own copy (it never reads R)
            if isinstance(getattr(mlp, "config", None), DecoderConfig):
                mlp.config = decoder

    def step(self, rays: RaySet) -> StepStats:
        """One Adam step on ``batch_rays`` rays drawn from ``rays``; codes re-projected after."""
        start = time.perf_counter()
        cfg = self.config
        lr_progress = self.progress()  # the schedule's, before this step (the corrections decay with it)
        lr = self._update_lr()
        i = draw_indices(rays, cfg.batch_rays, self.generator)
        fp = self.frame_poses
        batch = (batch_at(rays, i) if fp is None else fp.batch(rays, i, batch_at)).to(self.device)
        self.decoder.train()
        # textured: the latents table and a row per ray, so no texture is copied per ray;
        # untextured: one code per ray, as before textures (bit for bit)
        codes, index = (self.codes[batch.nerfel], None) if self.textures is None else (self.latents(), batch.nerfel)
        result = render_rays(self.decoder, codes, batch.o, batch.d, cfg.render, train=True,
                             generator=self.render_generator, code_index=index)
        final, loss = coarse_fine_loss(result, lambda out: pass_loss(out, batch, cfg), cfg.coarse_weight)
        if cfg.texture_smooth > 0 and self.textures is not None:  # at 0 the loss is as before, bit for bit
            from nerfels.render.texture import texture_roughness

            loss = loss + cfg.texture_smooth * texture_roughness(self.textures)
        self.optimizer.zero_grad(set_to_none=True)
        if fp is not None:
            fp.zero_grad()
            loss = loss + fp.prior_loss().to(loss)
        loss.backward()
        self.optimizer.step()
        project_codes_(self.codes)
        if fp is not None:
            fp.step(lr_progress, cfg.lr_final_factor)
        self.iteration += 1
        self.seconds += time.perf_counter() - start
        return StepStats(iteration=self.iteration, loss=float(loss.detach()), rgb_mse=float(final.rgb),
                         alpha_mse=float(final.alpha), depth_l1=float(final.depth), psnr=final.psnr, lr=lr,
                         seconds=self.seconds,
                         depth_spread=math.nan if final.spread is None else float(final.spread))

    # state for checkpoints (nerfels.train.checkpoint)
    def state_dict(self) -> dict:
        state = {"decoder": self.decoder.state_dict(), "codes": self.codes.detach().cpu().clone(), **self.loop_state()}
        if self.textures is not None:
            state["textures"] = self.textures.detach().cpu().clone()
        if self.frame_poses is not None:
            state["frame_poses"] = self.frame_poses.state_dict()
        elif self._frame_pose_state is not None:
            state["frame_poses"] = self._frame_pose_state
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        codes = state["codes"]
        if tuple(codes.shape) != tuple(self.codes.shape):
            raise ConfigError(f"checkpoint has codes of shape {tuple(codes.shape)}, this run needs "
                              f"{tuple(self.codes.shape)} (a different mined set?)")
        self.decoder.load_state_dict(state["decoder"])
        with torch.no_grad():
            self.codes.copy_(codes.to(self.device))
            if self.textures is not None:
                self.textures.copy_(state["textures"].to(self.device))
        self.load_loop_state(state)
        if state.get("frame_poses") is not None:
            self._frame_pose_state = state["frame_poses"]
            if self.frame_poses is not None:
                self.attach_frame_poses(self.frame_poses)


# ------------------------------------------------------------------------ the loop

Observer = Callable[["AutoDecoder", StepStats], None]


@dataclass(frozen=True)
class FitResult:
    """How :func:`fit` ended."""

    iterations: int  # total steps (all sessions)
    seconds: float  # total training seconds (all sessions)
    stopped: str  # "iters", "time" or "observer"
    last: StepStats | None


class StopTraining(Exception):
    """Raised by an observer to end :func:`fit` cleanly after the current step."""


def fit(trainer: AutoDecoder, rays: RaySet, *, max_iters: int | None = None, max_seconds: float | None = None,
        observers: Sequence[Observer] = (), progress: bool = True) -> FitResult:
    """Step until ``max_iters`` total steps or ``max_seconds`` total training seconds.

    Both count all sessions of a resumed run (``trainer.iteration``, ``trainer.seconds``);
    with neither, the run stops at ``config.iters``.  Each observer is called after every
    step with the trainer and the step's stats (checkpoints, validation, logging) and may
    raise :class:`StopTraining`.  A progress bar (``nerfels.progress``) shows loss and training PSNR.
    """
    from nerfels.progress import progress as progress_bar

    if max_iters is None and max_seconds is None:
        max_iters = trainer.config.iters
    total = max_iters if max_iters is not None else None
    bar = progress_bar(total=total, initial=trainer.iteration if total else 0, desc="train", unit="it",
               disable=not progress, dynamic_ncols=True)
    last, stopped = None, "iters"
    try:
        while True:
            if max_iters is not None and trainer.iteration >= max_iters:
                stopped = "iters"
                break
            if max_seconds is not None and trainer.seconds >= max_seconds:
                stopped = "time"
                break
            last = trainer.step(rays)
            bar.update(1)
            bar.set_postfix(loss=f"{last.loss:.4f}", psnr=f"{last.psnr:.2f}", lr=f"{last.lr:.1e}", refresh=False)
            try:
                for obs in observers:
                    obs(trainer, last)
            except StopTraining:
                stopped = "observer"
                break
    finally:
        bar.close()
    return FitResult(iterations=trainer.iteration, seconds=trainer.seconds, stopped=stopped, last=last)


# ------------------------------------------------------------------------ the trained model


@dataclass(frozen=True, eq=False)
class NerfelModel:
    """A trained Nerfel scene model (what ``load_model`` returns); treat it as read-only.

    Attributes:
        decoder: the decoder, in eval mode with gradients off.
        codes: ``[N, d_c]`` unit-norm codes.
        T_world_nerfel: ``[N, 4, 4]`` float64 canonical frames.
        config: the training config (decoder and render settings included).
        radius: sphere radius ``r_s`` (metres).
        mined_path: the mined set the model was trained on (may be None).
        iteration, seconds: training steps and seconds.
        meta: anything else stored with the model (dataset, mined hash, ...).
        textures: ``[N, R, R, 3]`` colour residuals of a textured decoder, else None.
    """

    decoder: NerfelDecoder
    codes: Tensor
    T_world_nerfel: Tensor
    config: TrainConfig
    radius: float
    mined_path: str | None = None
    iteration: int = 0
    seconds: float = 0.0
    meta: Mapping[str, Any] = field(default_factory=dict)
    textures: Tensor | None = None

    @property
    def n_nerfels(self) -> int:
        return int(self.codes.shape[0])

    @property
    def latents(self) -> Tensor:
        """What the renderer takes per Nerfel: the codes, with the textures when textured (``join_latents``)."""
        return join_latents(self.codes, self.textures)

    @property
    def render_config(self) -> RenderConfig:
        return self.config.render

    def render_crops(self, K_crop: np.ndarray,  # [M, 4]
                     T_nerfel_cam: np.ndarray,  # [M, 4, 4]
                     nerfel_index: np.ndarray,  # [M]
                     size: int, chunk: int = 8192) -> tuple[Tensor, Tensor, Tensor]:
        """Deterministic renders of crops: premultiplied ``rgb [M, S, S, 3]``, ``alpha [M, S, S]``
        and z-depth ``[M, S, S]`` (0 where alpha is ~0)."""
        return render_crops(self.decoder, self.latents, K_crop, T_nerfel_cam, nerfel_index, size, self.config.render,
                            chunk=chunk)

    @staticmethod
    def from_trainer(trainer: AutoDecoder, T_world_nerfel: np.ndarray, radius: float,
                     mined_path: str | None = None, meta: Mapping[str, Any] | None = None) -> "NerfelModel":
        """A detached, eval-mode copy of the trainer's decoder and codes."""
        import copy

        decoder = copy.deepcopy(trainer.decoder).eval().requires_grad_(False)
        textures = None if trainer.textures is None else trainer.textures.detach().clone()
        return NerfelModel(decoder=decoder, codes=trainer.codes.detach().clone(),
                           T_world_nerfel=torch.as_tensor(np.asarray(T_world_nerfel), dtype=torch.float64),
                           config=trainer.config, radius=float(radius), mined_path=mined_path,
                           iteration=trainer.iteration, seconds=trainer.seconds, meta=dict(meta or {}),
                           textures=textures)


@torch.no_grad()
def render_crops(decoder: NerfelDecoder, codes: Tensor,  # [N, d_c] codes (or latents, ``NerfelModel.latents``)
                 K_crop: np.ndarray,  # [M, 4]
                 T_nerfel_cam: np.ndarray,  # [M, 4, 4]
                 nerfel_index: np.ndarray,  # [M]
                 size: int, config: RenderConfig, chunk: int = 8192) -> tuple[Tensor, Tensor, Tensor]:
    """Deterministic renders of whole crops, ``chunk`` rays at a time (eval mode, no noise).

    Returns premultiplied ``rgb [M, S, S, 3]``, ``alpha [M, S, S]`` and z-depth
    ``[M, S, S]`` (the crop camera's; 0 where nothing was hit), all float32 on the CPU.
    """
    M, S = len(K_crop), int(size)
    device = codes.device
    o, d = crop_rays(K_crop, T_nerfel_cam, S)  # [M, S*S, 3]
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    per_ray = torch.as_tensor(np.asarray(nerfel_index, np.int64)).repeat_interleave(S * S)
    was_training = decoder.training
    decoder.eval()
    rgb, alpha, t = [], [], []
    try:
        for s in range(0, o.shape[0], chunk):
            out = render_rays(decoder, codes, o[s:s + chunk].to(device), d[s:s + chunk].to(device), config,
                              train=False, code_index=per_ray[s:s + chunk].to(device)).final
            rgb.append(out.rgb.float().cpu())
            alpha.append(out.alpha.float().cpu())
            t.append(out.expected_t().float().cpu())
    finally:
        decoder.train(was_training)
    if not rgb:
        return torch.zeros(0, S, S, 3), torch.zeros(0, S, S), torch.zeros(0, S, S)
    return (torch.cat(rgb).reshape(M, S, S, 3), torch.cat(alpha).reshape(M, S, S), torch.cat(t).reshape(M, S, S))
