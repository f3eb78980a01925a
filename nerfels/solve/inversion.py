"""Nerfel inversion (paper, section 5.1, Eq. 2): recover a Nerfel's code and canonical pose
from one RGB-D reference crop around a keypoint.

    crop = reference_crop(ref.rgb, ref.depth, camera, keypoint_xy, keypoint_depth, radius=0.3, size=32)
    res = invert_nerfel(model.decoder, crop, InversionConfig.preset("cpu"), model.render_config,
                        train_codes=model.codes, background=model.config.background)
    res.code, res.T_cam_nerfel          # the Nerfel in the reference camera frame
    res.nearest_code, res.nearest_cosine, res.photometric_error

**The crop** is the mining's (``nerfels.render.crops``): the square around the
projection of the sphere of radius ``r_s`` centred at the back-projected keypoint
``k = z K^-1 [u, v, 1]``, resampled to ``S x S`` (``extract_crops`` with the keypoint as
a Nerfel origin).  Its pixels are classified as in training
(``nerfels.render.crops.classify_pixels`` against the sphere around ``k``): *inside* (the
crop's mask: depth back-projects into the sphere) and *free* (the sphere is empty along
the ray: the surface lies beyond it) enter the loss; occluded pixels, pixels without
depth and rays that miss the sphere say nothing about its content and are left out.

**The loss** of a hypothesis ``(P_N, c)``, with ``rgb``/``alpha``/``t`` the renderer's
premultiplied outputs over the background ``b`` the model was trained with:

    L = w_rgb   mean_inside |rgb + (1 - alpha) b - I_k|^2          (Eq. 2 over the mask M)
      + w_alpha mean_{inside, free} (alpha - [inside])^2            (alpha agrees with M)
      + w_depth mean_inside |t - alpha z|                           (optional, off in `paper`)
      + w_spread mean_inside sum_i w_i |t_i - z|                    (optional, off in every preset)

the first term is the paper's photometric error restricted to the pixels the Nerfel
should explain, the second keeps the Nerfel transparent where the scene leaves its
sphere empty, which the photometric term alone cannot see; ``t`` is the camera z-depth
(rays have camera ``z = 1`` directions) and ``z`` the crop's depth.  The depth term holds
only the *expected* depth, which weight spread over both sides of ``z`` satisfies as well
as a surface at ``z``; the spread term (``depth_spread_weight``, the training loss's
``nerfels.render.weight_spread`` over the ray's samples ``t_i`` and compositing weights
``w_i``) is zero only for all the weight at ``z`` and bounds the depth term from above
(docs/results.md §3.78, §3.81).

**Poses** are ``T_cam_nerfel = exp(xi) P0`` (left-multiplied twists ``[omega, v]`` in
the camera frame, ``docs/conventions.md``) with ``xi ~ N(0, 1e-5)`` per component (the
paper's "10e-6") around ``n_hypotheses`` initial poses ``P0`` (``initial_poses``): the
origin at ``k``; the canonical ``+z`` axis -- which mining turns toward the observing
cameras -- spread over the cap of directions within ``cone_deg`` of the direction from
``k`` toward the camera (a Fibonacci spiral on the cap, its azimuth measured from the
camera's x axis: a set of directions rotated about the viewing ray); the roll about
``z`` fixed, as in mining, by ``up_cam`` (the world's ``[0, 1, 0]`` in the camera frame,
``R_cam_world[:, 1]``) when the reference pose is known, otherwise spread along a
golden-ratio sequence over ``[0, 2 pi)``.  **Codes** start from ``N(0, 1/d_c)``
normalised and are projected back onto the unit sphere after every step (as in
training).

**Optimisation.**  Adam on ``(omega, v, c)`` per hypothesis with separate rates and an
exponential decay to ``lr_final_factor``; all live hypotheses are rendered in one call
(rays of hypothesis ``h`` in the frame of ``h``, one code per ray), and the batched loss
is the *sum* of the per-hypothesis losses, so each hypothesis follows exactly the path
it would follow alone (Adam is elementwise).  Every step draws ``ray_budget / live`` of the
crop's loss pixels, the same for all hypotheses, so their losses are comparable; every
``prune_every`` steps the hypotheses are ranked by their mean loss since the last prune
and the best ``prune_keep`` fraction survive.  At the end the survivors are evaluated
on all loss pixels and the best is returned.  The loop is ``solve.problem``'s
(``NerfelInversion`` is a ``Problem``: ``AdamSolver`` with a ``Schedule``, ``Stop(iters)``;
``invert_nerfels`` runs its batch, ``_Batch``, the same way).

**Observers** (``nerfels.solve.events``) get ``StageStart`` / ``StepState`` /
``StageEnd`` with ``stage = "inversion"`` and ``nerfel`` the caller's index.  In this
stage the pose fields (``T_query_ref``) hold the hypotheses' ``T_cam_nerfel [H, 4, 4]``
(pruned ones frozen at their last pose; ``StageEnd``: the returned ``[4, 4]``).
``StepState.losses``: ``total``, ``photometric``, ``alpha``, ``depth`` (and ``spread``
while ``depth_spread_weight > 0``) of the best live hypothesis on this step's pixels,
``mean_total`` over live ones and ``alive``;
``patch_losses [H]`` each hypothesis's total (NaN once pruned), ``patch_counts [H]``
the inside pixels drawn.  Heavy fields: ``patches`` (``S x S`` crop images per
hypothesis: ``uv`` crop pixel centres, ``rendered`` composited colour, ``observed``
crop colour inside / background on free pixels, ``residual``, ``mask`` the pixels that
entered this step's loss -- all False for pruned hypotheses) and ``codes [H, d_c]``.
The last ``StepState`` (``step = iters``) is the final full-crop evaluation.

**Reuse.**  ``invert_nerfel`` is a pure function of the crop, the config (its seed
included), the up vector and the model (decoder weights, render settings, background,
training codes), so ``invert_keypoints(..., memo=...)`` answers a keypoint from a memo
(``nerfels.methods.memo.InversionMemo``) under ``inversion_key``: a SHA-256 of those
inputs' content (the model by a digest of its state), never of object ids.  A reused
Nerfel is the stored ``InversionResult`` (``reused=True``, its tensors copied), and its
observers get a ``StageStart`` and a ``StageEnd`` with ``info["reused"]`` /
``result["reused"]`` True and no ``StepState`` (``reused_events``).

**Never a NaN Nerfel.**  The run itself checks nothing (torch's Adam arithmetic, bit for
bit); its outcome is checked instead: a non-finite code, canonical pose or texture (a
model whose weights are not finite, a crop with NaN colours or depths) raises
:class:`InversionError` with one line naming the Nerfel and what was not finite
(``check_finite``; a memo's stored result is checked likewise before it is reused), so
nothing non-finite is handed to the bake or the refinement.  The ``nerfels`` method
fails the pair with that reason.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass, replace
from typing import Any, Sequence

import numpy as np
import torch
from torch import Tensor

from nerfels._config import Config, check_fields
from nerfels.errors import ConfigError, NerfelsError
from nerfels.geometry import PinholeCamera
from nerfels.geometry.se3 import make_pose, se3_exp, se3_inverse
from nerfels.render import RenderConfig, render_rays, weight_spread
from nerfels.render.canonical import canonical_rotation
from nerfels.render.crops import FREE, INSIDE, classify_pixels, crop_camera, extract_crops
from nerfels.render.decoder import RadianceField, init_codes
from nerfels.render.texture import join_latents
from nerfels.solve.events import Emitter, PatchImages, StageEnd, StageStart, StepState
from nerfels.solve.optim import Adam
from nerfels.solve.optim import StepInfo
from nerfels.solve.problem import AdamSolver, Evaluation, Minimisation, Problem, Schedule, Stop, minimise

STAGE = "inversion"
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0  # golden-ratio fraction: low-discrepancy 1D sequence
_GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))  # Fibonacci-spiral azimuth step

_PRESETS: dict[str, dict[str, Any]] = {
    # The paper: 16 initialisations optimised to the end, every pixel, the model's sampling.
    "paper": dict(iters=300, ray_budget=None, prune_every=0, n_coarse=None, n_fine=None),
    # CPU default: 1536 rays a step, coarse samples only, halving every 10 steps (16 -> 1 at step 40).
    "cpu": dict(),
    # RGB-D start: one hypothesis at the canonical frame the crop's own depth gives
    # (``depth_pose``, mining's rule on one view), 16 steps of 512 rays with the depth
    # term on and small pose rates (the depth already places the surface; measured on
    # HoloLens the cone preset's rates let an origin drift 0.5 m), then the texture.
    "depth": dict(init="depth", n_hypotheses=1, iters=16, ray_budget=512, prune_every=0, depth_weight=0.5,
                  lr_trans=0.002, lr_rot=0.005, texture_iters=10),
    # ``depth`` cut to 4 steps of 256 rays with twice the code rate (issue 21, docs/results.md
    # section 3.21): on 5 HoloLens pairs 4.0x less CPU than ``depth`` for the same
    # cross-view PSNR within 0.1 dB.
    "depth-fast": dict(init="depth", n_hypotheses=1, iters=4, ray_budget=256, prune_every=0, depth_weight=0.5,
                 lr_trans=0.002, lr_rot=0.005, lr_code=0.1, texture_iters=10),
    # ``depth-fast`` with its texture fitted on the final evaluation's samples
    # (``texture_solver="weights"``: the same fit up to rounding without a render per
    # step; issue 21, docs/results.md section 3.25).
    "depth-lean": dict(init="depth", n_hypotheses=1, iters=4, ray_budget=256, prune_every=0, depth_weight=0.5,
                       lr_trans=0.002, lr_rot=0.005, lr_code=0.1, texture_iters=10, texture_solver="weights"),
}
PRESETS = tuple(_PRESETS)


@dataclass(frozen=True)
class InversionConfig(Config):
    """Settings of the inversion (module docstring for the loss, poses and pruning).

    Attributes:
        n_hypotheses: initial poses (paper: 16).
        cone_deg: half-angle of the cap of initial ``+z`` directions around the
            direction toward the camera (90: the whole facing hemisphere).
        xi_init_var: variance of the initial twist components (paper: "10e-6" = 1e-5).
        iters: Adam steps.
        lr_rot, lr_trans, lr_code: Adam's initial rates on omega (rad), v (m) and the code.
        lr_final_factor: rates decay exponentially to this fraction at the last step.
        ray_budget: rays rendered per step over all live hypotheses: each draws
            ``ray_budget // live`` loss pixels (the same ones for every hypothesis), so a
            step costs about the same before and after pruning and the survivors see
            more pixels; None: every loss pixel every step.
        prune_every: steps between prunings (0: never prune).
        prune_keep: fraction of the live hypotheses a pruning keeps (rounded up).
        n_coarse, n_fine: samples per ray (None: the model's ``RenderConfig``).
        rgb_weight, alpha_weight, depth_weight: loss weights.
        depth_spread_weight: weight of the spread term (module docstring, "The loss";
            0: not computed, the loss as before it existed, bit for bit).
        crop_size: side ``S`` of the reference crop (the model's mined crop size).
        antialias: mip-mapped crop resampling, as mining does by default.
        emit_every: observers get a ``StepState`` every this many steps (and the last).
        init: ``"cone"`` (the paper: ``n_hypotheses`` poses over the cap of
            ``cone_deg``) or ``"depth"`` (one pose from the crop's depth, ``depth_pose``;
            the cone when the depth gives no normal).
        texture_res: side ``R`` of the texture a textured decoder's Nerfel is given
            after the code and pose (``fit_texture``); None: the decoder's training
            ``texture_res``; 0: none.  Ignored for an untextured decoder.
        texture_iters, lr_texture: Adam steps and rate (logit units) of the texture fit
            after its closed-form start.
        texture_solver: how the texture fit renders: ``"render"`` (``fit_texture``: every
            step through ``render_rays`` with the MLP's output cached) or ``"weights"``
            (``fit_texture_weights``: the same objective and Adam steps on the final
            evaluation's samples, compositing weights and colour logits, so neither the
            MLP nor the ray sampling runs again; equal to ``"render"`` up to rounding).
        step_coarse: coarse samples per ray of the optimisation steps only (None:
            ``n_coarse``); the final evaluation, and so the texture fit, keeps
            ``n_coarse``.
        code_init: the start code when none is given: ``"random"`` (``N(0, 1/d_c)``
            normalised, from the seed) or ``"mean"`` (the normalised mean of the model's
            training codes; the random code without them).
        seed: seeds the initial twists, codes and pixel draws.
    """

    n_hypotheses: int = 16
    cone_deg: float = 60.0
    xi_init_var: float = 1e-5
    iters: int = 60
    lr_rot: float = 0.02
    lr_trans: float = 0.01
    lr_code: float = 0.05
    lr_final_factor: float = 0.2
    ray_budget: int | None = 1536
    prune_every: int = 10
    prune_keep: float = 0.5
    n_coarse: int | None = 16
    n_fine: int | None = 0
    rgb_weight: float = 1.0
    alpha_weight: float = 0.5
    depth_weight: float = 0.0
    depth_spread_weight: float = 0.0
    crop_size: int = 32
    antialias: bool = True
    emit_every: int = 1
    init: str = "cone"
    texture_res: int | None = 32
    texture_iters: int = 15
    lr_texture: float = 0.1
    texture_solver: str = "render"
    step_coarse: int | None = None
    code_init: str = "random"
    seed: int = 0

    def __post_init__(self) -> None:
        def is_int(v, lo):
            return isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= lo

        checks = [
            ("n_hypotheses", is_int(self.n_hypotheses, 1), "an integer >= 1"),
            ("cone_deg", 0 <= self.cone_deg <= 90, "in [0, 90] degrees"),
            ("xi_init_var", self.xi_init_var >= 0, ">= 0"),
            ("iters", is_int(self.iters, 0), "an integer >= 0"),
            ("lr_rot", self.lr_rot > 0, "> 0"),
            ("lr_trans", self.lr_trans > 0, "> 0"),
            ("lr_code", self.lr_code >= 0, ">= 0"),
            ("lr_final_factor", 0 < self.lr_final_factor <= 1, "in (0, 1]"),
            ("ray_budget", self.ray_budget is None or is_int(self.ray_budget, 1), "None or an integer >= 1"),
            ("prune_every", is_int(self.prune_every, 0), "an integer >= 0"),
            ("prune_keep", 0 < self.prune_keep < 1, "in (0, 1)"),
            ("n_coarse", self.n_coarse is None or is_int(self.n_coarse, 1), "None or an integer >= 1"),
            ("n_fine", self.n_fine is None or is_int(self.n_fine, 0), "None or an integer >= 0"),
            ("rgb_weight", self.rgb_weight >= 0, ">= 0"),
            ("alpha_weight", self.alpha_weight >= 0, ">= 0"),
            ("depth_weight", self.depth_weight >= 0, ">= 0"),
            ("depth_spread_weight", self.depth_spread_weight >= 0, ">= 0"),
            ("crop_size", is_int(self.crop_size, 2), "an integer >= 2"),
            ("emit_every", is_int(self.emit_every, 1), "an integer >= 1"),
            ("init", self.init in ("cone", "depth"), "'cone' or 'depth'"),
            ("texture_res", self.texture_res is None or (is_int(self.texture_res, 0) and self.texture_res != 1),
             "None, 0 or an integer >= 2"),
            ("texture_iters", is_int(self.texture_iters, 0), "an integer >= 0"),
            ("lr_texture", self.lr_texture > 0, "> 0"),
            ("texture_solver", self.texture_solver in ("render", "weights"), "'render' or 'weights'"),
            ("step_coarse", self.step_coarse is None or is_int(self.step_coarse, 1), "None or an integer >= 1"),
            ("code_init", self.code_init in ("random", "mean"), "'random' or 'mean'"),
        ]
        check_fields(self, checks)

    # ``"cpu"`` (the defaults: 60 steps of 1536 rays with 16 coarse samples, halving
    # the hypotheses every 10 steps, so one is left for the last 20) or ``"paper"`` (300 steps on every pixel
    # with the model's sampling, no pruning), with ``overrides``.
    PRESETS = _PRESETS
    PRESET_KIND = "inversion"

    def render_config(self, model_render: RenderConfig) -> RenderConfig:
        """The model's ``RenderConfig`` with this config's sample counts, without density noise."""
        return model_render.replace(
            n_coarse=model_render.n_coarse if self.n_coarse is None else self.n_coarse,
            n_fine=model_render.n_fine if self.n_fine is None else self.n_fine, density_noise_std=0.0)


# ------------------------------------------------------------------ the reference crop


@dataclass(frozen=True, eq=False)
class ReferenceCrop:
    """The crop of a reference frame around one keypoint's sphere (``S x S`` pixels), or
    the crops of ``V`` views of that sphere stacked (``stack_views``: view 0 the
    reference, the others other frames, every ray expressed in the reference camera).

    Attributes:
        rgb: ``[S, S, 3]`` float32 in ``[0, 1]`` (stacked: ``[V, S, S, 3]``).
        depth: ``[S, S]`` float32 camera z-depth (0 = invalid) (stacked: ``[V, S, S]``,
            each view's own z-depth).
        mask: ``[S, S]`` bool, depth back-projects into the sphere around ``center_cam``.
        classes: ``[S, S]`` uint8 pixel classes (``nerfels.render.crops`` INSIDE, FREE, ...).
        rays_d: ``[S * S, 3]`` float64 camera-frame ray directions (``z = 1``), row-major
            (stacked: ``[V S S, 3]``, view ``v``'s rotated into the reference camera, so
            the ray parameter is still view ``v``'s z-depth).
        center_cam: ``[3]`` float64 the back-projected keypoint (sphere centre), camera frame.
        K_crop: ``[4]`` float64 crop intrinsics ``(fx, fy, cx, cy)`` (stacked: ``[V, 4]``).
        radius: sphere radius ``r_s`` (metres).
        rays_o: None (every ray starts at the camera centre, the origin), or stacked:
            ``[V S S, 3]`` float64 each ray's origin in the reference camera (view ``v``'s
            centre).
        view: None, or stacked: ``[V S S]`` int64 the view of each pixel.
        views: the frames' names, the reference first (stacked), else ``()``.
    """

    rgb: Tensor
    depth: Tensor
    mask: Tensor
    classes: Tensor
    rays_d: Tensor
    center_cam: Tensor
    K_crop: np.ndarray
    radius: float
    rays_o: Tensor | None = None
    view: Tensor | None = None
    views: tuple[str, ...] = ()

    @property
    def size(self) -> int:
        """The side ``S`` of each view's crop."""
        return int(self.rgb.shape[-2])

    @property
    def n_views(self) -> int:
        """``V``: 1 for one crop."""
        return 1 if self.view is None else int(self.rgb.shape[0])

    def reference_view(self) -> "ReferenceCrop":
        """The reference's own crop (view 0; this crop when it is one view)."""
        if self.view is None:
            return self
        n = self.size ** 2
        return ReferenceCrop(rgb=self.rgb[0], depth=self.depth[0], mask=self.mask[0], classes=self.classes[0],
                             rays_d=self.rays_d[:n], center_cam=self.center_cam, K_crop=self.K_crop[0],
                             radius=self.radius)

    @property
    def loss_pixels(self) -> Tensor:
        """Row-major indices ``[N]`` of the pixels that enter the loss (inside or free)."""
        return torch.nonzero((self.classes.reshape(-1) == INSIDE) | (self.classes.reshape(-1) == FREE),
                             as_tuple=True)[0]


def reference_crop(rgb: np.ndarray,  # [H, W, 3] uint8
                   depth: np.ndarray,  # [H, W] float32 metres, 0 = invalid
                   camera: PinholeCamera,
                   keypoint_xy: np.ndarray,  # [2] pixel (u, v)
                   keypoint_depth: float,  # metres (z)
                   radius: float, size: int, *, antialias: bool = True) -> ReferenceCrop:
    """Crop around the sphere of ``radius`` at the back-projected keypoint, as mining crops.

    ValueError when the depth is not positive or the sphere is not entirely in front of
    the camera (mining skips such observations too).
    """
    xy = np.asarray(keypoint_xy, dtype=np.float64).reshape(-1)
    if xy.shape != (2,) or not np.isfinite(xy).all():
        raise ValueError(f"keypoint_xy must be a finite (u, v) pair, got {keypoint_xy!r}")
    z = float(keypoint_depth)
    if not (math.isfinite(z) and z > 0):
        raise ValueError(f"keypoint_depth must be a positive z-depth in metres, got {keypoint_depth!r}")
    center = np.array([(xy[0] - camera.cx) / camera.fx * z, (xy[1] - camera.cy) / camera.fy * z, z])
    # The camera frame plays the world, the keypoint the Nerfel origin (identity rotation).
    T_cam_kp = np.eye(4)
    T_cam_kp[:3, 3] = center
    crops = extract_crops(rgb, depth, camera, np.eye(4), T_cam_kp[None], radius, size, antialias=antialias)
    if not crops.ok[0]:
        raise ValueError(f"the sphere of radius {radius} m around the keypoint at depth {z:.3f} m is not entirely "
                         f"in front of the camera: no crop")
    return crop_from_arrays(crops.rgb[0], crops.depth[0], crops.mask[0], crops.K_crop[0], center, radius)


def crop_from_arrays(rgb: np.ndarray,  # [S, S, 3] uint8
                     depth: np.ndarray,  # [S, S] float32 camera z-depth (0 = invalid)
                     mask: np.ndarray,  # [S, S] bool, depth inside the sphere
                     K_crop: np.ndarray,  # [4] (fx, fy, cx, cy)
                     center_cam: np.ndarray,  # [3] the sphere centre in the camera frame
                     radius: float) -> ReferenceCrop:
    """The ``ReferenceCrop`` of an already cut crop (``reference_crop``'s, or a mined one:
    ``nerfels.eval.crossview.crop_of``): its rays and pixel classes."""
    S = int(np.asarray(rgb).shape[0])
    cam = crop_camera(np.asarray(K_crop, np.float64), S)
    uv = cam.pixel_grid().reshape(-1, 2)  # [S*S, 2] row-major
    _, d = cam.rays(uv, normalize=False)  # [S*S, 3] camera frame, z = 1
    c = torch.as_tensor(np.asarray(center_cam, np.float64))
    dep = torch.as_tensor(np.asarray(depth, np.float32))
    m = torch.as_tensor(np.asarray(mask, bool))
    classes = classify_pixels((-c).expand_as(d), d, dep.reshape(-1), m.reshape(-1), radius).reshape(S, S)
    return ReferenceCrop(rgb=torch.as_tensor(np.asarray(rgb).astype(np.float32) / 255.0), depth=dep, mask=m,
                         classes=classes, rays_d=d, center_cam=c, K_crop=np.asarray(K_crop, np.float64).copy(),
                         radius=float(radius))


def stack_views(crops: Sequence[ReferenceCrop],  # V single-view crops, the reference's first
                T_ref_view: Sequence[np.ndarray],  # V [4, 4] each view's camera in the reference camera
                names: Sequence[str] = ()) -> ReferenceCrop:
    """The ``V`` crops of one sphere in ``V`` frames as one crop whose rays all live in the
    reference camera (``ReferenceCrop``'s stacked form): view ``v``'s ray ``o_v + t d_v``
    (``d_v`` with ``z = 1`` in view ``v``) becomes ``T_ref_view[v] o`` + ``t R d_v``, the
    same parameter ``t`` (a rotation keeps it), so the depth terms read each view's own
    z-depth.  Each view keeps its own pixel classes (cut and classified in its own frame,
    ``reference_crop`` around the centre's projection).  View 0 must be the reference
    (``T_ref_view[0]`` the identity): its rays are kept bit for bit."""
    if not crops or len(crops) != len(T_ref_view):
        raise ValueError(f"stack_views: {len(crops)} crops but {len(T_ref_view)} poses (at least one of each)")
    if any(c.view is not None for c in crops) or len({c.size for c in crops}) != 1:
        raise ValueError("stack_views: single-view crops of one size")
    if not np.allclose(np.asarray(T_ref_view[0], np.float64), np.eye(4), atol=1e-9):
        raise ValueError("stack_views: view 0 is the reference (T_ref_view[0] must be the identity)")
    n = crops[0].size ** 2
    d, o = [crops[0].rays_d], [torch.zeros(n, 3, dtype=torch.float64)]
    for c, T in zip(crops[1:], T_ref_view[1:]):
        T = torch.as_tensor(np.asarray(T, np.float64))
        d.append(c.rays_d.double() @ T[:3, :3].T)
        o.append(T[:3, 3].expand(n, 3).clone())
    return ReferenceCrop(rgb=torch.stack([c.rgb for c in crops]), depth=torch.stack([c.depth for c in crops]),
                         mask=torch.stack([c.mask for c in crops]), classes=torch.stack([c.classes for c in crops]),
                         rays_d=torch.cat(d), center_cam=crops[0].center_cam,
                         K_crop=np.stack([c.K_crop for c in crops]), radius=crops[0].radius, rays_o=torch.cat(o),
                         view=torch.arange(len(crops)).repeat_interleave(n), views=tuple(names))


# ------------------------------------------------------------------ initial poses


def initial_poses(center_cam: Tensor,  # [3] the back-projected keypoint, camera frame
                  n: int, cone_deg: float, up_cam: Tensor | None = None,  # [3]
                  ) -> Tensor:
    """``T_cam_nerfel [n, 4, 4]`` float64 (module docstring): origin at ``center_cam``,
    ``+z`` on a Fibonacci spiral over the cap within ``cone_deg`` of the direction toward
    the camera (hypothesis 0 on the axis when ``n == 1``), roll from ``up_cam`` or spread."""
    c = torch.as_tensor(center_cam, dtype=torch.float64).reshape(3)
    v = -c / torch.linalg.vector_norm(c)  # from the keypoint toward the camera
    # Azimuth origin: the camera's x axis made orthogonal to v (v is never near +-x for a
    # keypoint in front of the camera with a positive depth and a sane field of view).
    ex = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    e1 = ex - (ex @ v) * v
    e1 = e1 / torch.linalg.vector_norm(e1)
    e2 = torch.linalg.cross(v, e1)
    i = torch.arange(n, dtype=torch.float64)
    cos_a = math.cos(math.radians(cone_deg))
    # Equal-area cap samples: cos(theta) uniform in [cos_a, 1] at the strata centres.
    cos_t = 1.0 - (1.0 - cos_a) * (i + 0.5) / n if n > 1 else torch.ones(1, dtype=torch.float64)
    sin_t = torch.sqrt((1.0 - cos_t**2).clamp_min(0.0))
    phi = i * _GOLDEN_ANGLE
    z = cos_t[:, None] * v + sin_t[:, None] * (torch.cos(phi)[:, None] * e1 + torch.sin(phi)[:, None] * e2)
    if up_cam is not None:
        up = tuple(float(u) for u in torch.as_tensor(up_cam, dtype=torch.float64).reshape(3))
        R = torch.as_tensor(canonical_rotation(z.numpy(), up=up)[0])
    else:
        # An upright camera's up (-y) as a start, then roll about z by a golden-ratio sequence.
        R0 = torch.as_tensor(canonical_rotation(z.numpy(), up=(0.0, -1.0, 0.0))[0])
        psi = 2 * math.pi * ((i * _GOLDEN) % 1.0)
        cp, sp = torch.cos(psi), torch.sin(psi)
        Rz = torch.zeros(n, 3, 3, dtype=torch.float64)
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = cp, -sp, sp, cp, 1.0
        R = R0 @ Rz
    return make_pose(R, c.expand(n, 3))


def depth_pose(crop: ReferenceCrop, up_cam: Tensor | None = None,  # [3]
               ) -> Tensor | None:
    """``T_cam_nerfel [4, 4]`` float64 from the crop's own depth, mining's rule
    (``nerfels.render.canonical``) on one view: the origin at the mean of the in-sphere
    points, ``+z`` the mean of their depth normals (facing the camera), the roll from
    ``up_cam`` (else an upright camera's up, ``-y``).  None when no normal is valid."""
    from nerfels.geometry.depth import depth_to_normals

    crop = crop.reference_view()  # several views: the reference's own depth, as with one
    S = crop.size
    inside = (crop.classes == INSIDE) & (crop.depth > 0)
    if not bool(inside.any()):
        return None
    pts = crop.rays_d.reshape(S, S, 3) * crop.depth.double()[..., None]  # [S, S, 3] camera frame
    origin = pts[inside].mean(0)
    normals, ok = depth_to_normals(crop.depth.double(), crop_camera(crop.K_crop, S))
    ok = ok & inside
    if not bool(ok.any()):
        return None
    z = normals[ok].mean(0)
    if float(torch.linalg.vector_norm(z)) < 1e-3:
        return None
    z = z / torch.linalg.vector_norm(z)
    up = (0.0, -1.0, 0.0) if up_cam is None else tuple(float(u) for u in torch.as_tensor(up_cam).reshape(3))
    R = torch.as_tensor(canonical_rotation(z.numpy()[None], up=up)[0][0])
    return make_pose(R[None], origin[None])[0]


class _FixedField:
    """A textured decoder with its MLP evaluated once: the first call records density and
    colour logits at the renderer's (deterministic) samples, later calls add only the
    texture.  Rendering the same rays again then costs a texture lookup and compositing."""

    def __init__(self, decoder):
        self.decoder, self.config = decoder, decoder.config
        self.cache: tuple[Tensor, Tensor, Tensor] | None = None

    def __call__(self, x: Tensor, d: Tensor, code: Tensor, *, fine: bool = False,
                 density_noise: Tensor | None = None, texture=None) -> tuple[Tensor, Tensor]:
        if self.cache is None or self.cache[0].shape != x.shape:
            with torch.no_grad():
                self.cache = (x, *self.decoder.field(x, d, code, fine=fine))
        x0, sigma, logit = self.cache
        if texture is None:
            return sigma, torch.sigmoid(logit)
        return sigma, torch.sigmoid(logit + texture.sample(x0))


def fit_texture(decoder: RadianceField, crop: ReferenceCrop, code: Tensor,  # [d_c]
                T_cam_nerfel: Tensor,  # [4, 4]
                resolution: int, render: RenderConfig, *, iters: int = 15, lr: float = 0.1,
                background: float = 0.0) -> tuple[Tensor, float, float]:
    """The colour residual ``[R, R, 3]`` of a textured decoder's Nerfel with ``code`` at
    ``T_cam_nerfel``, fitted to the crop; ``(texture, photometric error before, after)``.

    Closed-form start: the crop's in-sphere pixels back-projected with their depth into
    the Nerfel frame and splatted onto its ``xy`` plane, as the logit residual between
    the observed colour and the colour the code alone renders at that pixel
    (``nerfels.render.texture.residual_texture``); then ``iters`` Adam steps on the
    texture alone over every loss pixel (code, pose and density fixed, so the MLP is
    evaluated once: ``_FixedField``), minimised by ``solve.problem``'s loop (a non-finite
    loss or gradient ends it early).
    """
    from nerfels.render.texture import residual_texture

    dtype = _field_dtype(decoder, torch.float32)
    R = int(resolution)
    pix = crop.loss_pixels
    inside = (crop.classes.reshape(-1) == INSIDE)[pix]
    T_nc = se3_inverse(T_cam_nerfel.double())
    d_cam = crop.rays_d[pix]  # [n, 3] z = 1
    d_n = (d_cam @ T_nc[:3, :3].T).to(dtype)
    if crop.rays_o is None:
        o_n = T_nc[:3, 3].expand_as(d_cam).to(dtype)
    else:  # several views: each ray from its own camera centre
        o_n = (crop.rays_o[pix] @ T_nc[:3, :3].T + T_nc[:3, 3]).to(dtype)
    target = crop.rgb.reshape(-1, 3)[pix].to(dtype)
    code = code.detach().to(dtype)
    n_in = max(int(inside.sum()), 1)
    field = _FixedField(decoder)

    def photometric(latent: Tensor) -> tuple[Tensor, Any]:
        out = render_rays(field, latent, o_n, d_n, render, train=False).final
        pred = out.rgb + (1 - out.alpha[..., None]) * background
        return (((pred - target) ** 2).mean(-1) * inside).sum() / n_in, out

    with torch.no_grad():
        before, out = photometric(code)
        base = out.rgb / out.alpha.clamp_min(1e-6)[..., None]  # the code's own colour at each pixel
        depth = crop.depth.reshape(-1)[pix].double()
        has = inside & (depth > 0) & (out.alpha > 1e-3)
        p_n = _lifted(crop, pix, has, depth, T_nc)
        tex = residual_texture((p_n[:, :2] / crop.radius).to(dtype), target[has], base[has], R)
    fit = _TextureFit(tex.clone().requires_grad_(True), lambda t: photometric(join_latents(code, t))[0])
    run = minimise(fit, AdamSolver(Schedule.constant(lr), rule="torch"), Stop(int(iters)))
    return fit.texture.detach(), float(before), float(run.last.cost)


def _lifted(crop: ReferenceCrop, pix: Tensor,  # [n] loss pixels
            has: Tensor,  # [n] bool, the pixels lifted
            depth: Tensor,  # [n] float64 their z-depth
            T_nc: Tensor,  # [4, 4] T_nerfel_cam
            ) -> Tensor:  # [m, 3]
    """The crop's pixels ``pix[has]`` lifted with their depth into the Nerfel frame
    (several views: each from its own camera centre, ``rays_o``)."""
    p = crop.rays_d[pix][has] * depth[has, None]
    if crop.rays_o is not None:
        p = crop.rays_o[pix][has] + p
    return p @ T_nc[:3, :3].T + T_nc[:3, 3]


class _TextureFit(Problem):
    """``fit_texture``'s objective: the photometric error of the texture ``[R, R, 3]`` alone."""

    def __init__(self, texture: Tensor, loss):
        self.texture, self.loss = texture, loss

    def parameters(self) -> list[Tensor]:
        return [self.texture]

    def objective(self, k: int, *, last: bool, jacobian: bool) -> Evaluation:
        return Evaluation(self.loss(self.texture))


class _RecordingField:
    """A decoder that keeps what it computed: ``decoder(...)``'s output, with the samples
    ``x``, density and colour logits of its (last) call kept for a texture fit on them
    (``fit_texture_weights``).  Bit-identical to calling the decoder."""

    def __init__(self, decoder):
        self.decoder, self.config = decoder, decoder.config
        self.x: Tensor | None = None
        self.logit: Tensor | None = None

    def __call__(self, x: Tensor, d: Tensor, code: Tensor, *, fine: bool = False,
                 density_noise: Tensor | None = None, texture=None) -> tuple[Tensor, Tensor]:
        sigma, logit = self.decoder.field(x, d, code, fine=fine, density_noise=density_noise)
        self.x, self.logit = x.detach(), logit.detach()
        if texture is not None:
            logit = logit + texture.sample(x)
        return sigma, torch.sigmoid(logit)


@dataclass(frozen=True, eq=False)
class FrozenSamples:
    """One Nerfel's final rendering of a crop's loss pixels (``ReferenceCrop.loss_pixels``,
    ``n`` rays of which ``P`` meet the sphere), as a texture fit needs it: the code's own
    premultiplied ``rgb [n, 3]`` and ``alpha [n]``, and per sample of the ``P`` rays that
    meet the sphere its normalised canonical point ``x [P, S, 3]``, the MLP's colour
    ``logit [P, S, 3]`` and its compositing ``weights [P, S]``; ``ray [P]`` the loss
    pixel of each."""

    rgb: Tensor
    alpha: Tensor
    x: Tensor
    logit: Tensor
    weights: Tensor
    ray: Tensor


def _bilinear(x: Tensor,  # [..., 3] normalised canonical points
              R: int) -> tuple[Tensor, Tensor]:
    """``(flat texel indices [..., 4], weights [..., 4])`` of ``TextureLookup.sample``'s
    bilinear read of an ``R x R`` texture at ``(x_x, x_y)`` (clamped to the square)."""
    scale = 0.5 * (R - 1)
    u = (x[..., 0].clamp(-1.0, 1.0) + 1.0) * scale
    v = (x[..., 1].clamp(-1.0, 1.0) + 1.0) * scale
    j0, i0 = u.floor().clamp(0, R - 2), v.floor().clamp(0, R - 2)
    fu, fv = u - j0, v - i0
    base = i0.long() * R + j0.long()
    idx = torch.stack([base, base + 1, base + R, base + R + 1], -1)
    w = torch.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], -1)
    return idx, w


def fit_texture_weights(crop: ReferenceCrop, samples: FrozenSamples, T_cam_nerfel: Tensor,  # [4, 4]
                        resolution: int, *, iters: int = 15, lr: float = 0.1,
                        background: float = 0.0) -> tuple[Tensor, float, float]:
    """``fit_texture`` on precomputed samples: the same closed-form start, objective and
    Adam steps, with the code's final rendering (``samples``: compositing weights and
    colour logits, which a texture does not change) standing in for a render per step.

    A texture changes only the colour of each sample, ``sigmoid(logit + tex(x))``; the
    density, and so the compositing weights ``w``, stay.  Each step's rendering is then
    ``sum_s w_s sigmoid(logit_s + tex(x_s))`` per ray with the texels and bilinear
    weights of every sample gathered once: no sampling, no MLP, no compositing.
    ``(texture [R, R, 3], photometric error before, after)`` as ``fit_texture``'s.
    """
    from nerfels.render.texture import residual_texture

    dtype = samples.logit.dtype
    R = int(resolution)
    pix = crop.loss_pixels
    n = int(pix.numel())
    inside = (crop.classes.reshape(-1) == INSIDE)[pix]
    target = crop.rgb.reshape(-1, 3)[pix].to(dtype)
    n_in = max(int(inside.sum()), 1)
    alpha = samples.alpha.to(dtype)
    with torch.no_grad():
        pred0 = samples.rgb.to(dtype) + (1 - alpha[..., None]) * background
        before = (((pred0 - target) ** 2).mean(-1) * inside).sum() / n_in
        T_nc = se3_inverse(T_cam_nerfel.double())
        d_cam = crop.rays_d[pix]
        base = samples.rgb / samples.alpha.clamp_min(1e-6)[..., None]
        depth = crop.depth.reshape(-1)[pix].double()
        has = inside & (depth > 0) & (samples.alpha > 1e-3)
        p_n = _lifted(crop, pix, has, depth, T_nc)
        tex = residual_texture((p_n[:, :2] / crop.radius).to(dtype), target[has], base[has].to(dtype), R)
    P, S = samples.weights.shape
    idx, bw = _bilinear(samples.x.reshape(P * S, 3), R)  # [P S, 4]
    idx = idx.reshape(-1)
    bw = bw.to(dtype)[..., None]  # [P S, 4, 1]
    logit = samples.logit.reshape(P * S, 3)
    w = samples.weights.to(dtype)[..., None]  # [P, S, 1]
    ray = samples.ray
    inside_f = inside.to(dtype)
    back = alpha.new_zeros(n, 3) + (1 - alpha[..., None]) * background  # [n, 3] what the rays leave

    def photometric(texture: Tensor) -> Tensor:
        t = (texture.reshape(R * R, 3).index_select(0, idx).reshape(P * S, 4, 3) * bw).sum(1)  # [P S, 3]
        rgb_p = (w * torch.sigmoid(logit + t).reshape(P, S, 3)).sum(1)  # [P, 3]
        pred = back.index_add(0, ray, rgb_p) if P else back
        return (((pred - target) ** 2).mean(-1) * inside_f).sum() / n_in

    fit = _TextureFit(tex.clone().requires_grad_(True), photometric)
    run = minimise(fit, AdamSolver(Schedule.constant(lr), rule="torch"), Stop(int(iters)))
    return fit.texture.detach(), float(before), float(run.last.cost)


def frozen_samples(decoder: RadianceField, crop: ReferenceCrop, code: Tensor,  # [d_c]
                   T_cam_nerfel: Tensor,  # [4, 4]
                   render: RenderConfig) -> FrozenSamples:
    """The ``FrozenSamples`` of ``code`` at ``T_cam_nerfel`` over the crop's loss pixels
    (one decoder evaluation, no gradient): what ``fit_texture_weights`` fits on when the
    inversion's own final evaluation did not keep them."""
    dtype = _field_dtype(decoder, torch.float32)
    pix = crop.loss_pixels
    T_nc = se3_inverse(T_cam_nerfel.double())
    d_n = (crop.rays_d[pix] @ T_nc[:3, :3].T).to(dtype)
    o_n = T_nc[:3, 3].expand_as(d_n).to(dtype)
    field = _RecordingField(decoder)
    with torch.no_grad():
        out = render_rays(field, code.detach().to(dtype), o_n, d_n, render, train=False).final
    return FrozenSamples(rgb=out.rgb, alpha=out.alpha, x=field.x, logit=field.logit, weights=out.weights,
                         ray=out.ray_index)


# ------------------------------------------------------------------ results


@dataclass(frozen=True, eq=False)
class InversionResult:
    """Outcome of one Nerfel's inversion.

    Attributes:
        code: ``[d_c]`` unit-norm recovered code (float32, detached).
        T_cam_nerfel: ``[4, 4]`` float64, the Nerfel's canonical frame in the reference
            camera frame (``p_cam = T_cam_nerfel p_nerfel``).
        loss_history: ``[iters]`` float64, the best live hypothesis's loss at every step
            (on that step's pixel draw).
        photometric_error: final mean squared colour error over the crop's mask (all
            inside pixels), composited over the background.
        alpha_error: final mean ``(alpha - [inside])^2`` over all loss pixels.
        loss_final: final total loss over all loss pixels.
        hypothesis: index of the returned hypothesis among the initial poses.
        hypothesis_losses: ``[H]`` each hypothesis's mean loss over its last ranking
            window (pruned ones) or its final full evaluation (survivors).
        T_cam_nerfel_init: ``[H, 4, 4]`` the initial poses ``P0``.
        nearest_code, nearest_cosine, nearest_l2: the training code closest to ``code``
            (largest cosine = smallest L2 distance on the unit sphere, ``sqrt(2 - 2 cos)``);
            None when no training codes were given.
        normal_error_deg, translation_error, rotation_error_deg: against a ground-truth
            canonical frame when given: angle between the recovered and exact ``+z`` (the
            normal), distance between the origins (metres), geodesic rotation angle.
        n_inside, n_free: the crop's loss pixels.
        seconds: wall time.
        texture: ``[R, R, 3]`` the colour residual fitted for a textured decoder, else None.
        photometric_error_base: the photometric error before the texture (None without one).
        reused: True when this result came from a memo (``invert_keypoints``' ``memo``)
            instead of being computed now; ``seconds`` is then the original inversion's.
    """

    code: Tensor
    T_cam_nerfel: Tensor
    loss_history: np.ndarray
    photometric_error: float
    alpha_error: float
    loss_final: float
    hypothesis: int
    hypothesis_losses: np.ndarray
    T_cam_nerfel_init: Tensor
    nearest_code: int | None
    nearest_cosine: float | None
    nearest_l2: float | None
    normal_error_deg: float | None
    translation_error: float | None
    rotation_error_deg: float | None
    n_inside: int
    n_free: int
    seconds: float
    texture: Tensor | None = None
    photometric_error_base: float | None = None
    reused: bool = False

    @property
    def latent(self) -> Tensor:
        """What the renderer takes for this Nerfel: the code, with the texture when there is one."""
        return join_latents(self.code, self.texture)

    @property
    def T_nerfel_cam(self) -> Tensor:
        """``[4, 4]`` the inverse pose (what ``render_nerfels`` takes)."""
        return se3_inverse(self.T_cam_nerfel)

    def summary(self) -> dict:
        """JSON-ready scalars (``StageEnd.result``)."""
        keys = ("photometric_error", "alpha_error", "loss_final", "hypothesis", "nearest_code", "nearest_cosine",
                "nearest_l2", "normal_error_deg", "translation_error", "rotation_error_deg", "n_inside", "n_free",
                "seconds", "photometric_error_base")
        return {"status": "ok", "iterations": int(len(self.loss_history)), **{k: getattr(self, k) for k in keys},
                "reused": bool(self.reused)}

    def copy(self, **changes: Any) -> "InversionResult":
        """This result with its tensors and arrays copied (a memo hands out copies, so no
        caller can change what it stores), with ``changes`` applied."""
        def dup(v):
            return v.clone() if isinstance(v, Tensor) else v.copy() if isinstance(v, np.ndarray) else v

        copied = {f: dup(getattr(self, f)) for f in ("code", "T_cam_nerfel", "loss_history", "hypothesis_losses",
                                                     "T_cam_nerfel_init", "texture")}
        return replace(self, **{**copied, **changes})  # a change of a copied field replaces its copy


class InversionError(NerfelsError):
    """An inversion's outcome is not finite (module docstring, "Never a NaN Nerfel")."""


def check_finite(result: InversionResult, nerfel: int | None = None, where: str = "") -> InversionResult:
    """``result`` when its code, canonical pose and texture are finite, else
    ``InversionError`` naming ``nerfel`` (``where``: e.g. the keypoint) and the first
    non-finite part."""
    parts = [("code", result.code), ("canonical pose T_cam_nerfel", result.T_cam_nerfel)]
    if result.texture is not None:
        parts.append(("texture", result.texture))
    _raise_non_finite(parts, nerfel, where)
    return result


def _raise_non_finite(parts: Sequence[tuple[str, Tensor]], nerfel: int | None, where: str) -> None:
    """``InversionError`` for the first of ``(name, tensor)`` with a NaN or inf."""
    for name, t in parts:
        bad = ~torch.isfinite(torch.as_tensor(t).detach())
        if bool(bad.any()):
            who = "the Nerfel" if nerfel is None else f"Nerfel {nerfel}"
            raise InversionError(
                f"the inversion of {who}{' ' + where if where else ''} gave a non-finite {name} "
                f"({int(bad.sum())} of {bad.numel()} values NaN or inf; a model with non-finite weights or a crop "
                f"with non-finite colours or depths?)")


def pose_errors_to(T_cam_nerfel: Tensor,  # [4, 4]
                   T_cam_nerfel_gt: Tensor,  # [4, 4]
                   ) -> tuple[float, float, float]:
    """``(normal angle deg, origin distance m, rotation angle deg)`` between two canonical frames."""
    T, G = T_cam_nerfel.double(), torch.as_tensor(T_cam_nerfel_gt, dtype=torch.float64)
    cos_n = float((T[:3, 2] @ G[:3, 2]).clamp(-1.0, 1.0))
    cos_r = float(((torch.trace(T[:3, :3].T @ G[:3, :3]) - 1) / 2).clamp(-1.0, 1.0))
    return math.degrees(math.acos(cos_n)), float(torch.linalg.vector_norm(T[:3, 3] - G[:3, 3])), \
        math.degrees(math.acos(cos_r))


def mean_code(train_codes: Tensor,  # [N, d_c] codes, or [N, d_c + 3 R^2] latents
              code_dim: int) -> Tensor:
    """``[d_c]`` float32: the normalised mean of the training codes (their first ``code_dim``
    numbers: a textured model's latents carry the texture after the code)."""
    m = train_codes[:, :code_dim].double().mean(0)
    return (m / torch.linalg.vector_norm(m).clamp_min(1e-12)).float()


def nearest_code(code: Tensor,  # [d_c] unit norm
                 train_codes: Tensor,  # [N, d_c] unit norm
                 ) -> tuple[int, float, float]:
    """``(index, cosine, L2)`` of the training code closest to ``code`` on the unit sphere."""
    c = code.double() / torch.linalg.vector_norm(code.double())
    C = train_codes.double() / torch.linalg.vector_norm(train_codes.double(), dim=-1, keepdim=True)
    cos = C @ c
    i = int(torch.argmax(cos))
    return i, float(cos[i]), float(torch.sqrt((2 - 2 * cos[i]).clamp_min(0.0)))


# ------------------------------------------------------------------ the optimiser


def _field_dtype(decoder: RadianceField, default: torch.dtype) -> torch.dtype:
    """The dtype a decoder computes in: its first parameter's, else ``default`` (analytic fields)."""
    params = getattr(decoder, "parameters", None)
    first = next(iter(params()), None) if callable(params) else None
    return first.dtype if first is not None else default


@dataclass(frozen=True)
class _Terms:
    """Per-hypothesis loss terms ``[A]`` of one rendering (``spread`` None while its weight is 0)."""

    total: Tensor
    photometric: Tensor
    alpha: Tensor
    depth: Tensor
    spread: Tensor | None = None


class NerfelInversion(Problem):
    """Batched inversion of one crop from given initial states, as a ``solve.problem.Problem``
    run by ``run`` (a ``Minimisation``): Adam (``AdamSolver``, ``torch.optim.Adam``'s
    arithmetic) on ``(omega, v, code)`` with the rates decayed to ``lr_final_factor``
    over ``iters`` steps, the codes projected back onto the unit sphere after each,
    pruning every ``prune_every`` steps (``begin``), and a last evaluation of the
    survivors on every loss pixel (``finish``).  :meth:`step` is one step of that run.

    ``invert_nerfel`` drives it; tests and debuggers may drive it themselves.  All ``H``
    hypotheses start live; ``prune`` keeps the best; ``finish`` evaluates the survivors
    on every loss pixel.
    """

    def __init__(self, decoder: RadianceField, crop: ReferenceCrop, config: InversionConfig, render: RenderConfig,
                 T0: Tensor,  # [H, 4, 4] initial T_cam_nerfel
                 xi0: Tensor,  # [H, 6] initial twists
                 code0: Tensor,  # [H, d_c] initial codes (normalised here)
                 *, background: float = 0.0, generator: torch.Generator | None = None,
                 emitter: Emitter | None = None, nerfel: int | None = None):
        H = T0.shape[0]
        if T0.shape != (H, 4, 4) or xi0.shape != (H, 6) or code0.dim() != 2 or code0.shape[0] != H:
            raise ValueError(f"T0 must be [H, 4, 4], xi0 [H, 6] and code0 [H, d_c]; got {tuple(T0.shape)}, "
                             f"{tuple(xi0.shape)}, {tuple(code0.shape)}")
        if abs(render.radius - crop.radius) > 1e-12:
            raise ConfigError(f"RenderConfig.radius is {render.radius} but the crop was cut for radius {crop.radius}")
        self.decoder, self.crop, self.config, self.render = decoder, crop, config, render
        self.render_steps = render if config.step_coarse is None else render.replace(n_coarse=config.step_coarse)
        self.background = float(background)
        self.generator = generator or torch.Generator().manual_seed(config.seed)
        self.dtype = _field_dtype(decoder, code0.dtype)
        self.T0 = T0.double()
        self.omega = xi0[:, :3].double().clone().requires_grad_(True)
        self.v = xi0[:, 3:].double().clone().requires_grad_(True)
        c = code0.to(self.dtype)
        self.code = (c / torch.linalg.vector_norm(c, dim=-1, keepdim=True).clamp_min(1e-12)).requires_grad_(True)
        # torch.optim.Adam's arithmetic (bit-identical to the results before solve.optim)
        # without its torch._dynamo import (seconds of start-up); no finiteness checks.
        self.solver = AdamSolver(Schedule((config.lr_rot, config.lr_trans, config.lr_code), config.lr_final_factor,
                                          max(config.iters, 1)), rule="torch", check_finite=False)
        self.alive = torch.arange(H)
        self.step_index = 0
        self.pixels = crop.loss_pixels  # [N]
        if self.pixels.numel() == 0:
            raise ValueError("the reference crop has no pixel inside or behind the sphere: nothing to invert")
        flat_cls = crop.classes.reshape(-1)
        self.inside_all = flat_cls == INSIDE  # [S*S]
        self.target_all = torch.where(self.inside_all[:, None], crop.rgb.reshape(-1, 3),
                                      torch.full((crop.classes.numel(), 3), self.background)).to(self.dtype)
        self.depth_all = crop.depth.reshape(-1).to(self.dtype)
        # several views (a stacked crop): each view's loss pixels, drawn and normalised per view
        self.view_pixels = None if crop.view is None else [self.pixels[crop.view[self.pixels] == v]
                                                           for v in range(crop.n_views)]
        self.window = torch.zeros(H, dtype=torch.float64)  # summed losses since the last prune
        self.window_steps = 0
        self.frozen_loss = torch.full((H,), float("nan"), dtype=torch.float64)
        self.frozen_T = self.poses().detach().clone()
        self.last: dict[str, Any] = {}
        self.nerfel = nerfel
        self.history = np.zeros(config.iters)  # the best live hypothesis's loss at each step
        self.best: int | None = None  # after the last evaluation: the returned hypothesis, its terms
        self.final: _Terms | None = None
        self.kept: tuple | None = None  # the last evaluation's samples (render_terms(keep=True))
        self.run = Minimisation(self, self.solver, Stop(int(config.iters), finite=False), emitter)

    @property
    def optim(self) -> Adam:
        """The run's Adam (its parameters: ``omega``, ``v``, ``code``)."""
        return self.solver.adam

    @property
    def n_hypotheses(self) -> int:
        return int(self.T0.shape[0])

    def poses(self) -> Tensor:
        """``T_cam_nerfel [H, 4, 4]`` of every hypothesis at the current parameters."""
        return se3_exp(torch.cat([self.omega, self.v], -1)) @ self.T0

    def draw(self) -> Tensor:
        """This step's loss pixels ``[n]`` (row-major crop indices), shared by all hypotheses."""
        budget = self.config.ray_budget
        n = None if budget is None else max(1, budget // max(int(self.alive.numel()), 1))
        if self.view_pixels is not None:  # several views: each draws its own n (the cost grows with V)
            return torch.cat([p if n is None or n >= p.numel() else
                              p[torch.randperm(p.numel(), generator=self.generator)[:n]] for p in self.view_pixels])
        if n is None or n >= self.pixels.numel():
            return self.pixels
        return self.pixels[torch.randperm(self.pixels.numel(), generator=self.generator)[:n]]

    def ray_batch(self, which: Tensor,  # [A] hypothesis indices
                  pix: Tensor,  # [n] crop pixels
                  ) -> tuple[Tensor, Tensor, Tensor]:
        """``(o_n, d_n [A, n, 3], codes [A, n, d_c])``: the rays of hypotheses ``which`` at
        crop pixels ``pix``, each in its hypothesis's Nerfel frame (differentiable in the
        pose and code parameters)."""
        A, n = which.numel(), pix.numel()
        T_nc = se3_inverse(self.poses()[which]).to(self.dtype)  # [A, 4, 4]
        d = self.crop.rays_d[pix].to(self.dtype)  # [n, 3] camera frame
        d_n = d @ T_nc[:, :3, :3].transpose(-1, -2)  # [A, n, 3] in each hypothesis's frame
        if self.crop.rays_o is None:
            o_n = T_nc[:, None, :3, 3].expand(A, n, 3)
        else:  # several views: each ray from its view's camera centre
            o_n = self.crop.rays_o[pix].to(self.dtype) @ T_nc[:, :3, :3].transpose(-1, -2) + T_nc[:, None, :3, 3]
        codes = self.code[which][:, None, :].expand(A, n, self.code.shape[-1])
        return o_n, d_n, codes

    def terms_of(self, rgb: Tensor,  # [A, n, 3] premultiplied
                 alpha: Tensor,  # [A, n]
                 t: Tensor,  # [A, n]
                 pix: Tensor,  # [n]
                 spread: Tensor | None = None,  # [A, n] weight_spread per ray (depth_spread_weight > 0)
                 ) -> tuple[_Terms, Tensor]:
        """Per-hypothesis loss terms of a rendering of ``ray_batch(which, pix)``, and the
        composited colours ``[A, n, 3]``.  Several views: each term is the sum over the
        views of that view's own term (its means over its own pixels)."""
        if self.view_pixels is not None:
            return self._view_terms(rgb, alpha, t, pix, spread)
        return self._single_terms(rgb, alpha, t, pix, spread)

    def _single_terms(self, rgb: Tensor, alpha: Tensor, t: Tensor, pix: Tensor, spread: Tensor | None
                      ) -> tuple[_Terms, Tensor]:
        """``terms_of``'s arithmetic on one view's pixels ``pix``."""
        inside = self.inside_all[pix].to(self.dtype)  # [n]
        pred = rgb + (1 - alpha[..., None]) * self.background  # [A, n, 3]
        n_in = inside.sum().clamp_min(1.0)
        photo = (((pred - self.target_all[pix]) ** 2).mean(-1) * inside).sum(-1) / n_in
        alpha_err = ((alpha - inside) ** 2).mean(-1)
        depth = ((t - alpha * self.depth_all[pix]).abs() * inside).sum(-1) / n_in
        c = self.config
        total = c.rgb_weight * photo + c.alpha_weight * alpha_err + c.depth_weight * depth
        spread_mean = None
        if c.depth_spread_weight > 0:  # at 0 not computed: the loss as before the term, bit for bit
            spread_mean = (spread * inside).sum(-1) / n_in
            total = total + c.depth_spread_weight * spread_mean
        return _Terms(total=total, photometric=photo, alpha=alpha_err, depth=depth, spread=spread_mean), pred

    def _view_terms(self, rgb: Tensor, alpha: Tensor, t: Tensor, pix: Tensor, spread: Tensor | None
                    ) -> tuple[_Terms, Tensor]:
        """``terms_of`` over several views: one crop's terms per view, summed."""
        view = self.crop.view[pix]
        parts = []
        for v in range(self.crop.n_views):
            m = view == v
            if bool(m.any()):
                parts.append(self._single_terms(rgb[:, m], alpha[:, m], t[:, m], pix[m],
                                                None if spread is None else spread[:, m])[0])
        pred = rgb + (1 - alpha[..., None]) * self.background
        total = torch.stack([q.total for q in parts]).sum(0)
        spread_sum = None if parts[0].spread is None else torch.stack([q.spread for q in parts]).sum(0)
        return _Terms(total=total, photometric=torch.stack([q.photometric for q in parts]).sum(0),
                      alpha=torch.stack([q.alpha for q in parts]).sum(0),
                      depth=torch.stack([q.depth for q in parts]).sum(0), spread=spread_sum), pred

    def spread_of(self, out: Any, A: int, pix: Tensor,  # [n]
                  ) -> Tensor | None:
        """``weight_spread [A, n]`` of a rendering ``out`` of ``A`` hypotheses' rays at crop
        pixels ``pix`` about the crop's depth; None while ``depth_spread_weight`` is 0."""
        if self.config.depth_spread_weight <= 0:
            return None
        return weight_spread(out, self.depth_all[pix].expand(A, pix.numel()))

    def render_terms(self, which: Tensor,  # [A] hypothesis indices
                     pix: Tensor,  # [n] crop pixels
                     *, keep: bool = False, final: bool = True) -> tuple[_Terms, Any]:
        """Render hypotheses ``which`` at pixels ``pix`` in one call; per-hypothesis losses.
        ``keep``: also keep the samples' points, colour logits and weights (``kept``, for
        ``frozen_of``); ``final=False``: with an optimisation step's samples
        (``step_coarse``)."""
        o_n, d_n, codes = self.ray_batch(which, pix)
        field = _RecordingField(self.decoder) if keep else self.decoder
        out = render_rays(field, codes, o_n, d_n, self.render if final else self.render_steps, train=False).final
        if keep:
            self.kept = (field.x, field.logit, out, pix.numel())
        terms, pred = self.terms_of(out.rgb, out.alpha, out.t, pix, self.spread_of(out, which.numel(), pix))
        return terms, (out, pred, pix)

    @property
    def keeps_samples(self) -> bool:
        """Whether the last evaluation keeps its samples: a textured decoder whose texture
        ``fit_texture_weights`` fits (``texture_solver="weights"``)."""
        cfg = getattr(self.decoder, "config", None)
        R = getattr(cfg, "texture_res", 0) if self.config.texture_res is None else self.config.texture_res
        return self.config.texture_solver == "weights" and bool(getattr(cfg, "texture_res", 0)) and bool(R) \
            and hasattr(self.decoder, "field")

    def frozen_of(self, j: int) -> FrozenSamples:
        """The ``FrozenSamples`` of the ``j``-th hypothesis of the last evaluation (kept by
        ``render_terms(..., keep=True)``: the final one on every loss pixel)."""
        x, logit, out, n = self.kept
        A = out.alpha.shape[0]
        mine = (out.ray_index // n) == j
        P = int(mine.sum())
        S = out.weights.shape[-1]
        return FrozenSamples(rgb=out.rgb.reshape(A, n, 3)[j].detach(), alpha=out.alpha.reshape(A, n)[j].detach(),
                             x=x[mine].reshape(P, S, 3), logit=logit[mine].reshape(P, S, 3),
                             weights=out.weights[mine].detach(), ray=out.ray_index[mine] % n)

    def lrs(self) -> list[float]:
        """This step's learning rates of ``(omega, v, code)``."""
        return self.solver.schedule.rates(self.step_index)

    # -- the run (solve.problem) ------------------------------------------------------------

    def parameters(self) -> list[Tensor]:
        return [self.omega, self.v, self.code]

    def project(self) -> None:
        """The codes back on the unit sphere."""
        with torch.no_grad():
            self.code.div_(torch.linalg.vector_norm(self.code, dim=-1, keepdim=True).clamp_min(1e-12))

    def begin(self, k: int, run: Minimisation) -> None:
        if self.config.prune_every and k > 0 and k % self.config.prune_every == 0 and not run.over(k):
            self.prune()

    def check_point(self, k: int) -> None:
        """``InversionError`` when a live hypothesis's pose or code is not finite before step
        ``k`` (an update on a NaN gradient: the run itself checks nothing)."""
        with torch.no_grad():
            _raise_non_finite([("canonical pose", self.poses()[self.alive]), ("code", self.code[self.alive])],
                              self.nerfel, f"at step {k}")

    def objective(self, k: int, *, last: bool, jacobian: bool) -> Evaluation:
        """Step ``k``: every live hypothesis on a fresh pixel draw (the last: the survivors
        on every loss pixel).  The cost is the *sum* of their losses, so each hypothesis's
        gradient is what it would be alone."""
        self.check_point(k)
        terms, render = self.render_terms(self.alive, self.pixels if last else self.draw(),
                                          keep=last and self.keeps_samples, final=last)
        return Evaluation(terms.total.sum(), data=(terms, render))

    def record(self, k: int, ev: Evaluation, *, last: bool, reason: str) -> None:
        terms, render = ev.data
        if last:
            self.last = {"terms": terms, "render": render, "which": self.alive.clone(),
                         "lr": self.config.lr_rot * self.config.lr_final_factor}
            self.frozen_loss[self.alive] = terms.total.double()
            self.best, self.final = int(self.alive[int(torch.argmin(terms.total))]), terms
        else:
            self._note(k, terms, render)

    def _note(self, k: int, terms: _Terms, render: Any) -> None:
        """Step ``k``'s evaluation: what its event shows, the history."""
        self.last = {"terms": terms, "render": render, "which": self.alive.clone(),
                     "lr": self.solver.schedule.rate(k)}
        self.history[k] = float(terms.total.detach().min())

    def stepped(self, k: int, info: StepInfo) -> None:
        """The pruning window after update ``k``."""
        self.window[self.alive] += self.last["terms"].total.detach().double()
        self.window_steps += 1
        self.step_index += 1

    def event(self, k: int, ev: Evaluation, info: StepInfo | None) -> StepState:
        return _step_event(self, k)

    def step(self) -> _Terms:
        """One step of the run (an Adam step of every live hypothesis on a fresh pixel
        draw, after a due pruning; at step ``iters`` the final evaluation); the terms
        evaluated."""
        self.run.step()
        return self.last["terms"]

    def prune(self) -> Tensor:
        """Keep the best ``prune_keep`` of the live hypotheses by mean loss since the last
        prune (rounded up, at least one); returns the pruned indices."""
        A = self.alive.numel()
        keep = max(1, math.ceil(A * self.config.prune_keep))
        if keep >= A or self.window_steps == 0:
            return self.alive[:0]
        mean = self.window[self.alive] / self.window_steps
        order = torch.argsort(mean, stable=True)
        dropped = self.alive[order[keep:]]
        with torch.no_grad():
            self.frozen_T[dropped] = self.poses()[dropped].detach()
        self.frozen_loss[dropped] = mean[order[keep:]]
        self.alive = torch.sort(self.alive[order[:keep]]).values
        self.window.zero_()
        self.window_steps = 0
        return dropped

    def current_poses(self) -> Tensor:
        """``[H, 4, 4]``: live hypotheses at their current pose, pruned ones frozen."""
        with torch.no_grad():
            T = self.frozen_T.clone()
            T[self.alive] = self.poses()[self.alive]
        return T

    @torch.no_grad()
    def finish(self) -> tuple[int, _Terms, Any]:
        """Evaluate the survivors on every loss pixel (the run's last evaluation);
        ``(best index, its terms [A], render)``."""
        ev = self.objective(self.config.iters, last=True, jacobian=False)
        self.record(self.config.iters, ev, last=True, reason="")
        return self.best, *ev.data


# ------------------------------------------------------------------ events


def _patch_images(inv: NerfelInversion) -> PatchImages:
    """``PatchImages`` over all ``H`` hypotheses from the last rendering (module docstring)."""
    H, S = inv.n_hypotheses, inv.crop.size
    out, pred, pix = inv.last["render"]
    which = inv.last["which"]
    if inv.crop.view is not None:  # several views: the images show the reference's crop
        ref = pix < S * S
        pred, pix = pred[:, ref], pix[ref]
    rendered = torch.zeros(H, S * S, 3, dtype=torch.float64)
    mask = torch.zeros(H, S * S, dtype=torch.bool)
    rendered[which[:, None], pix[None, :]] = pred.detach().double()
    mask[which[:, None], pix[None, :]] = True
    observed = inv.target_all[:S * S].double()[None].expand(H, -1, -1)
    residual = torch.where(mask[..., None], rendered - observed, torch.zeros_like(rendered))
    v, u = torch.meshgrid(torch.arange(S, dtype=torch.float64), torch.arange(S, dtype=torch.float64), indexing="ij")
    uv = torch.stack([u, v], -1)[None].expand(H, S, S, 2)
    return PatchImages(uv=uv.numpy().copy(), rendered=rendered.reshape(H, S, S, 3).numpy(),
                       observed=observed.reshape(H, S, S, 3).numpy().copy(),
                       residual=residual.reshape(H, S, S, 3).numpy(), mask=mask.reshape(H, S, S).numpy())


def _step_event(inv: NerfelInversion, step: int) -> StepState:
    """The ``StepState`` of ``inv``'s last evaluation (module docstring, "Observers")."""
    emitter, nerfel = inv.run.emitter, inv.nerfel
    t = inv.last["terms"]
    terms = _Terms(t.total.detach(), t.photometric.detach(), t.alpha.detach(), t.depth.detach(),
                   None if t.spread is None else t.spread.detach())
    which = inv.last["which"]
    j = int(torch.argmin(terms.total.detach()))
    H = inv.n_hypotheses
    per = np.full(H, np.nan)
    per[which.numpy()] = terms.total.detach().double().numpy()
    n_in = int(inv.inside_all[inv.last["render"][2]].sum())
    counts = np.zeros(H, np.int64)
    counts[which.numpy()] = n_in
    losses = {"total": float(terms.total[j]), "photometric": float(terms.photometric[j]),
              "alpha": float(terms.alpha[j]), "depth": float(terms.depth[j]),
              "mean_total": float(terms.total.detach().mean()), "alive": float(which.numel())}
    if terms.spread is not None:  # the spread term on (depth_spread_weight > 0)
        losses["spread"] = float(terms.spread[j])
    return StepState(
        stage=STAGE, step=step, nerfel=nerfel, T_query_ref=inv.current_poses().numpy(), losses=losses,
        lr=float(inv.last["lr"]), patch_losses=per, patch_counts=counts,
        patches=_patch_images(inv) if emitter.wants("patches") else None,
        codes=inv.code.detach().double().numpy().copy() if emitter.wants("codes") else None)


# ------------------------------------------------------------------ entry points


def invert_nerfel(decoder: RadianceField, crop: ReferenceCrop, config: InversionConfig | None = None,
                  render: RenderConfig | None = None, *,
                  train_codes: Tensor | None = None,  # [N, d_c] for the nearest-code report
                  background: float = 0.0,
                  up_cam: Tensor | None = None,  # [3] world up in the camera frame, if known
                  T_cam_nerfel_gt: Tensor | None = None,  # [4, 4] exact canonical frame, if known
                  T0: Tensor | None = None,  # [H, 4, 4] initial poses (default: initial_poses)
                  xi0: Tensor | None = None,  # [H, 6] initial twists (default: N(0, xi_init_var))
                  code0: Tensor | None = None,  # [H, d_c] initial codes (default: N(0, 1/d_c) normalised)
                  nerfel: int | None = None, observers: Sequence[Any] = ()) -> InversionResult:
    """Recover a Nerfel's code and pose from ``crop`` (module docstring for every step).

    ``render`` is the model's ``RenderConfig`` (its sample counts are overridden by the
    config's ``n_coarse``/``n_fine``); ``background`` the grey level it was trained with.
    """
    t_start = time.perf_counter()
    config = config or InversionConfig()
    emitter = Emitter(observers, int(config.emit_every))
    inv, T0, render = _prepare(decoder, crop, config, render, background, up_cam, T0, xi0, code0, emitter, nerfel,
                               train_codes)
    H = T0.shape[0]
    if emitter.active:
        info = {"n_hypotheses": H, "crop_size": crop.size, "n_inside": int(inv.inside_all.sum()),
                "n_loss_pixels": int(inv.pixels.numel()), "center_cam": crop.center_cam.tolist(),
                "code_dim": int(inv.code.shape[-1])}
        emitter.emit(StageStart(stage=STAGE, nerfel=nerfel, config=config.to_dict(), T_query_ref=T0.double().numpy(),
                                info=info))
    inv.run.run()
    res = _conclude(decoder, inv, inv.best, inv.final, T0, config, render, inv.history, train_codes, background,
                    T_cam_nerfel_gt, t_start)
    if emitter.active:
        emitter.emit(StageEnd(stage=STAGE, nerfel=nerfel, result=res.summary(), T_query_ref=res.T_cam_nerfel.numpy().copy(),
                              seconds=res.seconds))
    return res


def _prepare(decoder: RadianceField, crop: ReferenceCrop, config: InversionConfig, render: RenderConfig | None,
             background: float, up_cam: Tensor | None, T0: Tensor | None, xi0: Tensor | None,
             code0: Tensor | None, emitter: Emitter | None = None,
             nerfel: int | None = None, train_codes: Tensor | None = None,
             ) -> tuple[NerfelInversion, Tensor, RenderConfig]:
    """``invert_nerfel``'s start: the initial poses, twists and codes from the config's
    seed, and the ``NerfelInversion`` over them; ``(inversion, T0 [H, 4, 4], render)``."""
    render = config.render_config(render or RenderConfig(radius=crop.radius))
    gen = torch.Generator().manual_seed(config.seed)
    if T0 is None and config.init == "depth":
        T_depth = depth_pose(crop, up_cam)
        T0 = None if T_depth is None else T_depth[None]
    if T0 is None:
        T0 = initial_poses(crop.center_cam, config.n_hypotheses, config.cone_deg, up_cam)
    H = T0.shape[0]
    if xi0 is None:
        xi0 = math.sqrt(config.xi_init_var) * torch.randn(H, 6, generator=gen, dtype=torch.float64)
    if code0 is None:
        code_dim = getattr(getattr(decoder, "config", None), "code_dim", None)
        if code_dim is None:
            raise ValueError("code0 is required for a decoder without config.code_dim")
        code0 = init_codes(H, int(code_dim), gen)  # drawn in every case: the pixel draws after it stay the same
        if config.code_init == "mean" and train_codes is not None and len(train_codes):
            code0 = mean_code(train_codes, int(code_dim))[None].expand(H, -1).clone()
    inv = NerfelInversion(decoder, crop, config, render, T0, xi0, code0, background=background, generator=gen,
                          emitter=emitter, nerfel=nerfel)
    return inv, T0, render


def _conclude(decoder: RadianceField, inv: NerfelInversion, best: int, terms: _Terms, T0: Tensor,
              config: InversionConfig, render: RenderConfig, history: np.ndarray, train_codes: Tensor | None,
              background: float, T_cam_nerfel_gt: Tensor | None, t_start: float) -> InversionResult:
    """``invert_nerfel``'s end: the best survivor, its texture (a textured decoder), the
    nearest training code, the ``InversionResult``."""
    crop = inv.crop
    j = int(torch.argmin(terms.total))
    with torch.no_grad():
        T_best = inv.poses()[best].detach().clone()
        code = inv.code[best].detach().float().clone()
    texture, photo_base, photo = None, None, float(terms.photometric[j])
    dec_cfg = getattr(decoder, "config", None)
    R = getattr(dec_cfg, "texture_res", 0) if config.texture_res is None else config.texture_res
    if getattr(dec_cfg, "texture_res", 0) and R and getattr(inv, "kept", None) is not None:
        # the final evaluation's samples (texture_solver="weights"): the MLP is not run again
        texture, photo_base, photo = fit_texture_weights(crop, inv.frozen_of(j), T_best, R,
                                                         iters=config.texture_iters, lr=config.lr_texture,
                                                         background=background)
    elif getattr(dec_cfg, "texture_res", 0) and R:
        texture, photo_base, photo = fit_texture(decoder, crop, code, T_best, R, render, iters=config.texture_iters,
                                                 lr=config.lr_texture, background=background)
    if train_codes is not None and dec_cfg is not None and train_codes.shape[-1] > dec_cfg.code_dim:
        train_codes = train_codes[:, :dec_cfg.code_dim]  # latents: the codes are their first d_c numbers
    near = nearest_code(code, train_codes) if train_codes is not None and len(train_codes) else (None, None, None)
    errs = pose_errors_to(T_best, T_cam_nerfel_gt) if T_cam_nerfel_gt is not None else (None, None, None)
    return check_finite(InversionResult(
        code=code, T_cam_nerfel=T_best, loss_history=history, photometric_error=photo,
        texture=texture, photometric_error_base=photo_base,
        alpha_error=float(terms.alpha[j]), loss_final=float(terms.total[j]), hypothesis=best,
        hypothesis_losses=inv.frozen_loss.numpy().copy(), T_cam_nerfel_init=T0.double().clone(),
        nearest_code=near[0], nearest_cosine=near[1], nearest_l2=near[2], normal_error_deg=errs[0],
        translation_error=errs[1], rotation_error_deg=errs[2], n_inside=int(inv.inside_all.sum()),
        n_free=int(inv.pixels.numel() - inv.inside_all.sum()), seconds=time.perf_counter() - t_start), inv.nerfel)


def invert_nerfels(decoder: RadianceField, crops: Sequence[ReferenceCrop], configs: Sequence[InversionConfig],
                   render: RenderConfig | None = None, *, train_codes: Tensor | None = None,
                   background: float = 0.0, up_cam: Tensor | None = None,
                   nerfels: Sequence[int] | None = None) -> list[InversionResult]:
    """``[invert_nerfel(decoder, crops[i], configs[i], ...) for i]`` in one batched solve.

    Every Nerfel keeps its own generator, initial state, pixel draws, Adam moments and
    pruning (so each follows the path it would follow alone: the batched loss is the sum
    of the Nerfels' losses and Adam is elementwise), but at every step the rays of all
    Nerfels and all their live hypotheses go through *one* ``render_rays`` call (one
    decoder evaluation for the batch) and one backward pass (``invert_keypoints(...,
    batch=True)``; on the CPU no faster than one by one, docs/results.md section 3.19).  The results equal
    ``invert_nerfel``'s up to the rounding of a larger matrix product (tested); the
    texture fits and the final full-crop evaluations run per Nerfel.  No observers:
    ``invert_keypoints`` drives ``invert_nerfel`` one Nerfel at a time when there are
    (the events are per Nerfel).  ``configs`` may differ only in ``seed``.  ``nerfels``:
    each crop's Nerfel index (what an ``InversionError`` names).
    """
    if len(crops) != len(configs):
        raise ValueError(f"invert_nerfels: {len(crops)} crops but {len(configs)} configs")
    if not crops:
        return []
    base = configs[0].replace(seed=0)
    if any(c.replace(seed=0) != base for c in configs):
        raise ConfigError("invert_nerfels: the configs may differ only in seed (one schedule for the batch)")
    t_start = time.perf_counter()
    ids = list(nerfels) if nerfels is not None else [None] * len(crops)
    prepared = [_prepare(decoder, crop, cfg, render, background, up_cam, None, None, None, nerfel=i,
                         train_codes=train_codes) for crop, cfg, i in zip(crops, configs, ids)]
    invs = [p[0] for p in prepared]
    batch = _Batch(decoder, invs, prepared[0][2])
    base_rates = tuple(r for inv in invs for r in inv.solver.schedule.base)
    solver = AdamSolver(Schedule(base_rates, configs[0].lr_final_factor, max(configs[0].iters, 1)), rule="torch",
                        check_finite=False)
    minimise(batch, solver, Stop(int(configs[0].iters), finite=False))
    out_list = [_conclude(decoder, inv, inv.best, inv.final, T0, cfg_i, render_i, inv.history, train_codes,
                          background, None, time.perf_counter() - own)
                for inv, (_, T0, render_i), cfg_i, own in zip(invs, prepared, configs, batch.seconds)]
    # each Nerfel's seconds: its share of the batched solve plus its own end
    shared = (time.perf_counter() - t_start - sum(r.seconds for r in out_list)) / len(out_list)
    return [r.copy(seconds=r.seconds + shared) for r in out_list]


class _Batch(Problem):
    """``invert_nerfels``' objective: the Nerfels' ``NerfelInversion``s side by side, their
    parameters one list (Adam is elementwise, so each follows its own path), every step's
    rays of all Nerfels and live hypotheses through one ``render_rays`` call; the last
    evaluation is each Nerfel's own ``finish`` (``seconds``: how long each took)."""

    def __init__(self, decoder: RadianceField, invs: list[NerfelInversion], render: RenderConfig):
        self.decoder, self.invs, self.render = decoder, invs, render
        self.seconds = [0.0] * len(invs)

    def parameters(self) -> list[Tensor]:
        return [p for inv in self.invs for p in inv.parameters()]

    def project(self) -> None:
        for inv in self.invs:
            inv.project()

    def begin(self, k: int, run: Minimisation) -> None:
        for inv in self.invs:
            inv.begin(k, run)

    def objective(self, k: int, *, last: bool, jacobian: bool) -> Evaluation:
        if last:
            for i, inv in enumerate(self.invs):
                t0 = time.perf_counter()
                inv.finish()
                self.seconds[i] = time.perf_counter() - t0
            return Evaluation(torch.stack([inv.final.total.min() for inv in self.invs]).sum().double())
        for inv in self.invs:
            inv.check_point(k)
        draws = [inv.draw() for inv in self.invs]
        batches = [inv.ray_batch(inv.alive, pix) for inv, pix in zip(self.invs, draws)]
        sizes = [b[0].shape[0] * b[0].shape[1] for b in batches]
        o = torch.cat([b[0].reshape(-1, 3) for b in batches])
        d = torch.cat([b[1].reshape(-1, 3) for b in batches])
        codes = torch.cat([b[2].reshape(-1, b[2].shape[-1]) for b in batches])
        out = render_rays(self.decoder, codes, o, d, self.invs[0].render_steps, train=False).final
        rgbs, alphas, ts = out.rgb.split(sizes), out.alpha.split(sizes), out.t.split(sizes)
        spreads: Sequence[Tensor | None] = [None] * len(self.invs)
        if self.invs[0].config.depth_spread_weight > 0:  # one schedule for the batch: all or none
            z = torch.cat([inv.depth_all[pix].expand(b[0].shape[0], pix.numel()).reshape(-1)
                           for inv, b, pix in zip(self.invs, batches, draws)])
            spreads = weight_spread(out, z).split(sizes)
        terms_list, preds = [], []
        for inv, b, pix, rgb, alpha, t, sp in zip(self.invs, batches, draws, rgbs, alphas, ts, spreads):
            A, n = b[0].shape[:2]
            terms, pred = inv.terms_of(rgb.reshape(A, n, 3), alpha.reshape(A, n), t.reshape(A, n), pix,
                                       None if sp is None else sp.reshape(A, n))
            terms_list.append(terms)
            preds.append(pred)
        loss = torch.stack([terms.total.sum() for terms in terms_list]).sum()
        return Evaluation(loss, data=(terms_list, preds, draws))

    def record(self, k: int, ev: Evaluation, *, last: bool, reason: str) -> None:
        if not last:
            for inv, terms, pred, pix in zip(self.invs, *ev.data):
                inv._note(k, terms, (None, pred, pix))

    def stepped(self, k: int, info: StepInfo) -> None:
        for inv in self.invs:
            inv.stepped(k, info)


# Bump when what decides an inversion changes (the key's inputs or invert_nerfel's
# arithmetic): stored results under an older version then simply miss.
MEMO_VERSION = 1
# Config fields added after MEMO_VERSION 1's results were stored: a key names them only
# when they differ from these defaults (which reproduce the inversion as it was).
_LATER_FIELDS = {"texture_solver": "render", "step_coarse": None, "code_init": "random", "depth_spread_weight": 0.0}


def feed_digest(h, name: str, a: Any) -> None:
    """Feed ``name``, dtype, shape and bytes of ``a`` (a tensor, an array or None) into ``h``."""
    h.update(name.encode())
    if a is None:
        h.update(b"none")
        return
    a = np.ascontiguousarray(a.detach().cpu().numpy() if isinstance(a, Tensor) else np.asarray(a))
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())


def inversion_key(model_digest: str, crop: ReferenceCrop, config: InversionConfig,
                  up_cam: Tensor | None = None,  # [3]
                  ) -> str:
    """The hex SHA-256 of everything that decides ``invert_nerfel`` on ``crop`` with
    ``config`` (its seed included) and ``up_cam`` for the model whose state digests to
    ``model_digest`` (``nerfels.methods.memo.model_digest``: decoder weights, render
    settings, background, training codes): the crop's content (colour, depth, mask, pixel
    classes, rays, centre, intrinsics, radius), the config's fields and ``MEMO_VERSION``."""
    h = hashlib.sha256()
    cfg = config.to_dict()
    for name, default in _LATER_FIELDS.items():  # at their default: the key of the results stored before them
        if cfg.get(name) == default:
            del cfg[name]
    h.update(json.dumps({"version": MEMO_VERSION, "model": str(model_digest), "config": cfg,
                         "radius": float(crop.radius)}, sort_keys=True).encode())
    for name in ("rgb", "depth", "mask", "classes", "rays_d", "center_cam", "K_crop"):
        feed_digest(h, name, getattr(crop, name))
    if crop.view is not None:  # several views (one view: the key of the results stored before them)
        for name in ("rays_o", "view"):
            feed_digest(h, name, getattr(crop, name))
        h.update(json.dumps({"views": list(crop.views)}).encode())
    feed_digest(h, "up_cam", None if up_cam is None else torch.as_tensor(up_cam, dtype=torch.float64).reshape(3))
    return h.hexdigest()


def reused_events(observers: Sequence[Any], result: InversionResult, config: InversionConfig,
                  crop: ReferenceCrop, nerfel: int | None, seconds: float) -> None:
    """The events of an inversion answered from a memo: ``StageStart`` (the initial poses,
    ``info["reused"] = True``) and ``StageEnd`` (the stored result, ``result["reused"] =
    True``, ``seconds`` the lookup's wall time), no ``StepState``: nothing was optimised."""
    emitter = Emitter(observers, int(config.emit_every))
    if not emitter.active:
        return
    info = {"n_hypotheses": int(result.T_cam_nerfel_init.shape[0]), "crop_size": crop.size,
            "n_inside": int(result.n_inside), "n_loss_pixels": int(result.n_inside + result.n_free),
            "center_cam": crop.center_cam.tolist(), "code_dim": int(result.code.shape[-1]), "reused": True}
    emitter.emit(StageStart(stage=STAGE, nerfel=nerfel, config=config.to_dict(),
                            T_query_ref=result.T_cam_nerfel_init.double().numpy(), info=info))
    emitter.emit(StageEnd(stage=STAGE, nerfel=nerfel, result=result.summary(),
                          T_query_ref=result.T_cam_nerfel.double().numpy().copy(), seconds=float(seconds)))


def invert_keypoints(model, rgb: np.ndarray,  # [H, W, 3] uint8 reference image
                     depth: np.ndarray,  # [H, W] float32 reference depth (metres)
                     camera: PinholeCamera,
                     keypoints_xy: np.ndarray,  # [K, 2]
                     keypoint_depths: np.ndarray,  # [K] metres
                     config: InversionConfig | None = None, *,
                     up_cam: Tensor | None = None,  # [3]
                     observers: Sequence[Any] = (), progress: bool = False,
                     skip_unusable: bool = False, memo: Any = None,
                     batch: bool = False, views: Any = None) -> list[InversionResult | ValueError]:
    """Invert one Nerfel per keypoint with a trained ``NerfelModel`` (``nerfels.train.load_model``).

    Nerfel ``i`` of the events is keypoint ``i``; seeds are ``config.seed + i``.  A
    keypoint whose crop has no usable pixel raises ValueError, or with ``skip_unusable``
    leaves that ValueError in its place in the list (the ``nerfels`` method skips it).
    A non-finite outcome raises ``InversionError`` (module docstring), skipped or not.
    ``memo`` (``nerfels.methods.memo.InversionMemo.bind(model)``: ``model_digest``,
    ``get(key)``, ``put(key, result)``) answers a keypoint inverted before under the same
    ``inversion_key`` (module docstring, "Reuse") and keeps every new inversion.
    ``batch``: invert the keypoints the memo does not answer in one batched solve
    (``invert_nerfels``: one decoder call per step for all of them; the same results up
    to rounding) rather than one after the other (``invert_nerfel``, the default, and
    always when an observer listens: it streams each Nerfel's steps).  Off by default:
    on the CPU the batch costs the same CPU seconds as the Nerfels one by one (the
    decoder's arithmetic dominates, not the calls; docs/results.md section 3.19).
    ``views``: None (each Nerfel from its reference crop alone), or a callable
    ``views(i, crop) -> ReferenceCrop`` giving keypoint ``i``'s crop stacked with its
    crops in other frames (``stack_views``; the crop itself when no other frame sees it):
    the Nerfel is then fitted to every view's crop (the loss summed over the views;
    ``nerfels.methods.nerfels.ViewSource``, docs/results.md §3.83).
    """
    from nerfels.progress import progress as progress_bar

    config = config or InversionConfig()
    xy = np.asarray(keypoints_xy, np.float64).reshape(-1, 2)
    z = np.asarray(keypoint_depths, np.float64).reshape(-1)
    if len(xy) != len(z):
        raise ValueError(f"keypoints_xy has {len(xy)} rows but keypoint_depths {len(z)} entries")
    batch = bool(batch) and not Emitter(observers, 1).active  # observers get each Nerfel's steps: one by one
    out: list = [None] * len(xy)
    todo: list[tuple[int, ReferenceCrop, InversionConfig, str | None]] = []  # what the batch inverts
    for i in progress_bar(range(len(xy)), desc="inversion", unit="nerfel", disable=not progress):
        try:
            t0 = time.perf_counter()
            crop = reference_crop(rgb, depth, camera, xy[i], float(z[i]), model.radius, config.crop_size,
                                  antialias=config.antialias)
            if views is not None:
                crop = views(i, crop)
            cfg = config.replace(seed=config.seed + i)
            key = None if memo is None else inversion_key(memo.model_digest, crop, cfg, up_cam)
            found = None if key is None else memo.get(key)
            if found is not None:
                check_finite(found, i, "(reused from the inversion memo)")
                reused_events(observers, found, cfg, crop, i, time.perf_counter() - t0)
                out[i] = found
                continue
            if batch:
                if crop.loss_pixels.numel() == 0:  # NerfelInversion's own check, before the batch
                    raise ValueError("the reference crop has no pixel inside or behind the sphere: nothing to invert")
                todo.append((i, crop, cfg, key))
                continue
            res = invert_nerfel(model.decoder, crop, cfg, model.render_config, train_codes=model.codes,
                                background=model.config.background, up_cam=up_cam, nerfel=i, observers=observers)
            if key is not None:
                memo.put(key, res)
            out[i] = res
        except ValueError as exc:
            if not skip_unusable:
                raise
            out[i] = exc
    if todo:
        results = invert_nerfels(model.decoder, [t[1] for t in todo], [t[2] for t in todo], model.render_config,
                                 train_codes=model.codes, background=model.config.background, up_cam=up_cam,
                                 nerfels=[t[0] for t in todo])
        for (i, _, _, key), res in zip(todo, results):
            if key is not None:
                memo.put(key, res)
            out[i] = res
    return out


__all__ = ["STAGE", "PRESETS", "InversionConfig", "ReferenceCrop", "reference_crop", "stack_views",
           "initial_poses",
           "crop_from_arrays", "InversionResult", "pose_errors_to", "nearest_code", "NerfelInversion", "invert_nerfel", "invert_nerfels", "depth_pose",
           "fit_texture",
           "fit_texture_weights", "frozen_samples", "FrozenSamples", "mean_code",
           "invert_keypoints", "inversion_key", "InversionError", "check_finite", "reused_events", "feed_digest",
           "MEMO_VERSION"]
