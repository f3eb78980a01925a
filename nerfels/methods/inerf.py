"""The ``inerf`` method: PnP, then iNeRF on a full-scene NeRF (paper, Table 1 "Dense pixels / iNeRF").

iNeRF (Yen-Chen et al., "iNeRF: Inverting Neural Radiance Fields for Pose Estimation",
IROS 2021) inverts a trained NeRF for a camera pose: render rays through some of the
observed image's pixels at the current pose estimate and follow the gradient of the
photometric error.  The paper compares against it with a scene NeRF of the Nerfel
decoder's capacity (``nerfels train-scene``) and the same initial pose as Nerfels: PnP.
Per pair, with ``context.model_path`` a ``scene_nerf.pt``:

1. ``features``, ``pnp``: exactly the ``pnp`` method; its pose is ``T_query_ref_init``.
   A failed PnP is a failed pair.
2. ``interest``: iNeRF's interest regions: the query image's detected keypoints (all of
   the feature preset's, ``keypoints=detected``; or only the matched ones,
   ``keypoints=matched``) dilated by ``dilate_px`` pixels (a square of side ``2 r + 1``:
   iNeRF's 3 x 3 kernel dilated ``r`` times).
3. ``inerf``: Adam on the twist ``xi`` (``[omega, v]``, from 0) of ``T_query_ref =
   exp(xi) @ T_query_ref_init`` (left update, docs/conventions.md).  The NeRF lives in the
   world frame of the sequence; the reference frame's pose is known (a mapped frame, as
   for the ``nerfels`` method's inversion), so the query camera is ``T_world_query =
   T_world_ref @ inv(T_query_ref)``.  Every iteration draws a fresh batch of
   ``batch_rays`` query pixels, a share ``interest_fraction`` from the interest regions
   and the rest uniformly over the image (iNeRF resamples its batch every step; the
   uniform share keeps the whole image in the loss where keypoints cluster), renders
   them (deterministic bin-centre samples, no density noise) and minimises

       L = (1 / B) sum_b |c_b(T) - I_q(u_b, v_b)|^2          (RGB in [0, 1], summed over channels)

   The rendered colours are composited over the model's background; the observed colour
   is the query pixel itself (pixel centres: no interpolation).  Update ``k`` (0-based)
   uses ``lr * lr_decay ** (k / lr_decay_steps)`` (iNeRF's ``0.8 ** ((k + 1) / 100)``
   schedule, shifted by one step as ``nerfels.solve.joint`` does).  The returned pose is
   the last iterate (the loss is a fresh random batch per step, so the lowest batch
   loss is no better estimate); a non-finite loss or gradient stops the run and returns
   the last finite iterate with ``status = "fallback"``.

Settings (``InerfConfig``), presets: ``inerf`` (the default: iNeRF's published
optimiser, lr 0.01, decay 0.8 per 100 steps, 300 iterations, 2048 rays, the model's
coarse + fine samples) and ``cpu`` (100 iterations of 512 rays, coarse samples only --
the shared coarse/fine MLP of the `cpu` scene NeRF is trained on both passes, so its
coarse pass is a trained renderer too -- about 1/12 of the work: what the CPU budget of
this project's evaluation allows; ``docs/results.md`` §4 measures both speeds).

Options (``context.options``; strings are converted): ``preset``, every ``InerfConfig``
field by name (``iters``, ``lr``, ``lr_decay``, ``lr_decay_steps``, ``batch_rays``,
``interest_fraction``, ``dilate_px``, ``render_coarse``, ``render_fine`` (-1: the
model's samples), ``patch_grid``, ``emit_every``), ``keypoints`` (``detected`` or
``matched``), and everything the ``pnp`` method takes.

Observer events (``nerfels.solve.events``), stage ``"inerf"``: ``StageStart`` (config,
the PnP pose, ``info`` with the image size, the interest pixel count and the model's
parameters), one ``StepState`` per ``emit_every`` steps and at the final pose (losses
``photometric`` = ``total`` = L, the pose, the learning rate; ``patch_losses`` and
``patch_counts`` for two groups of rays, 0 = interest-region rays and 1 = uniform
rays; no reprojection term), ``StageEnd`` (the summary).  With ``"patches"`` wanted, a
``PatchImages`` with those two groups, each the batch's first ``patch_grid^2`` rays of
the group laid out row-major on a ``patch_grid x patch_grid`` grid: ``uv`` their query
pixels, ``rendered`` and ``observed`` colours, ``residual`` and ``mask`` (False where a
group has fewer rays) -- scattered samples, not an image patch: what the optimiser
compared at that step, copied from its forward pass.

``extras``: the ``pnp`` extras plus ``iterations``, ``it_per_s`` (optimisation
iterations per second, the paper's runtime unit), ``loss_initial``/``loss_final``,
``n_interest_pixels``, ``inerf`` (status, message) and ``inerf_config``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch
from torch import Tensor

from nerfels._config import Config, check_fields, setting
from nerfels.data.frame import Frame
from nerfels.errors import ConfigError, did_you_mean
from nerfels.methods import register
from nerfels.methods.base import MethodContext, load_method_model
from nerfels.methods.options import config_options, parse_option
from nerfels.methods.pnp import PnPMethod, make_pnp_stage
from nerfels.methods.stages import PairFailed, PnPBasedMethod
from nerfels.solve.problem import AdamSolver, DecayingRate, Evaluation, Minimisation, Problem, Stop

STAGE = "inerf"
KEYPOINT_SOURCES = ("detected", "matched")

_PRESETS: dict[str, dict[str, Any]] = {
    "inerf": {},
    "cpu": {"iters": 100, "batch_rays": 512, "render_fine": 0},
}
PRESETS = tuple(_PRESETS)


@dataclass(frozen=True)
class InerfConfig(DecayingRate, Config):
    """iNeRF's pose optimisation (module docstring).

    Attributes:
        iters: Adam updates (iNeRF: 300).
        lr: initial learning rate on the twist (iNeRF: 0.01).
        lr_decay, lr_decay_steps: the rate decays by ``lr_decay`` every ``lr_decay_steps``
            updates, smoothly (iNeRF: 0.8 per 100).
        batch_rays: rays per iteration (iNeRF: 2048).
        interest_fraction: share of the rays drawn from the interest regions.
        dilate_px: interest-region radius around each keypoint (pixels).
        render_coarse, render_fine: samples per ray (-1: the model's own).
        patch_grid: side of the grid of rays per group in ``PatchImages``.
        emit_every: observers get every ``emit_every``-th step (and the last).
        seed: seeds the pixel draws (the method adds the pair's seed).
    """

    iters: int = setting(300, integer=True, ge=0)
    lr: float = setting(0.01, gt=0)
    lr_decay: float = setting(0.8, gt=0, le=1)
    lr_decay_steps: int = setting(100, integer=True, ge=1)
    batch_rays: int = setting(2048, integer=True, ge=1)
    interest_fraction: float = setting(0.75, ge=0, le=1)
    dilate_px: int = setting(3, integer=True, ge=0)
    render_coarse: int = -1
    render_fine: int = setting(-1, ge=-1)
    patch_grid: int = setting(8, integer=True, ge=1)
    emit_every: int = setting(1, integer=True, ge=1)
    seed: int = 0

    def __post_init__(self) -> None:
        check_fields(self, [("render_coarse", self.render_coarse == -1 or self.render_coarse >= 1, "-1 or >= 1")])

    # preset(name, **overrides) (Config): ``inerf`` (iNeRF's settings) or ``cpu`` (100 x
    # 512 coarse-only rays).
    PRESETS = _PRESETS
    PRESET_KIND = "inerf"


def interest_mask(xy: np.ndarray,  # [N, 2] keypoints (u, v)
                  width: int, height: int, dilate_px: int) -> np.ndarray:
    """``[H, W]`` bool: pixels within ``dilate_px`` (Chebyshev distance) of a keypoint's
    nearest pixel centre (iNeRF's dilated interest regions)."""
    import cv2

    mask = np.zeros((height, width), np.uint8)
    uv = np.rint(np.asarray(xy, np.float64).reshape(-1, 2)).astype(np.int64)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
    mask[uv[ok, 1], uv[ok, 0]] = 1
    if dilate_px > 0:
        mask = cv2.dilate(mask, np.ones((2 * dilate_px + 1, 2 * dilate_px + 1), np.uint8))
    return mask.astype(bool)


# (world ray origins [B, 3], directions [B, 3], float32) -> composited colours [B, 3]
RenderFn = Callable[[Tensor, Tensor], Tensor]


def scene_render_fn(model, render_config=None) -> RenderFn:
    """``RenderFn`` of a ``SceneNerf``: deterministic rendering over its background, on
    the model's device (the rays go there, the colours come back to the rays' device)."""
    bg = float(model.config.background)
    dev = model.device

    def render(o: Tensor, d: Tensor) -> Tensor:
        out = model.render(o.to(dev), d.to(dev), render_config=render_config).final
        return (out.rgb + (1 - out.alpha[:, None]) * bg).to(o.device)

    return render


@dataclass(frozen=True, eq=False)
class InerfResult:
    """Outcome of ``refine_inerf``."""

    T_query_ref: np.ndarray  # [4, 4] the returned pose
    status: str  # "ok" or "fallback"
    message: str
    iterations: int  # updates done
    losses: np.ndarray  # [iterations + 1] photometric loss at each evaluated step (batch of that step)
    seconds: float
    it_per_s: float

    def summary(self) -> dict:
        return {"status": self.status, "message": self.message, "iterations": self.iterations,
                "loss_initial": {"photometric": float(self.losses[0]), "total": float(self.losses[0])},
                "loss_final": {"photometric": float(self.losses[-1]), "total": float(self.losses[-1])},
                "seconds": self.seconds, "it_per_s": self.it_per_s}


class InerfProblem(Problem):
    """iNeRF's objective as a ``nerfels.solve.problem.Problem`` (module docstring, step 3):
    the twist ``xi`` of ``exp(xi) @ T_query_ref_init``, each evaluation on a fresh batch
    of rays.  Built by ``refine_inerf``; ``losses`` and ``T_last`` are the finite
    evaluations' batch losses and the last finite pose."""

    def __init__(self, render: RenderFn, T_world_ref: np.ndarray, T_query_ref_init: np.ndarray, K: np.ndarray,
                 image: np.ndarray, interest: np.ndarray, config: InerfConfig, seed: int, emitter):
        H, W = image.shape[:2]
        if interest.shape != (H, W):
            raise ValueError(f"interest mask must be [{H}, {W}] like the image, got {interest.shape}")
        self.render, self.config, self.emitter, self.H, self.W = render, config, emitter, H, W
        self.T_wr = torch.as_tensor(np.asarray(T_world_ref, np.float64))
        self.T0 = torch.as_tensor(np.asarray(T_query_ref_init, np.float64))
        self.K = torch.as_tensor(np.asarray(K, np.float64))
        self.img = torch.as_tensor(np.asarray(image)).float() / 255.0  # [H, W, 3]
        self.interest_idx = torch.as_tensor(np.flatnonzero(interest.reshape(-1)))
        self.gen = torch.Generator().manual_seed(int(seed) + int(config.seed))
        self.n_int = int(round(config.batch_rays * config.interest_fraction)) if self.interest_idx.numel() else 0
        self.xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
        self.losses: list[float] = []
        self.T_last = self.T0.clone()

    def parameters(self) -> list[Tensor]:
        return [self.xi]

    def draw(self) -> Tensor:
        """``[B]`` flat pixel indices, interest rays first."""
        config, idx, n_int = self.config, self.interest_idx, self.n_int
        parts = []
        if n_int:
            if idx.numel() >= n_int:  # without replacement, as iNeRF
                parts.append(idx[torch.randperm(idx.numel(), generator=self.gen)[:n_int]])
            else:
                parts.append(idx[torch.randint(0, idx.numel(), (n_int,), generator=self.gen)])
        if config.batch_rays - n_int:
            parts.append(torch.randint(0, self.H * self.W, (config.batch_rays - n_int,), generator=self.gen))
        return torch.cat(parts)

    def objective(self, k: int, *, last: bool, jacobian: bool):
        from nerfels.geometry.se3 import se3_exp, se3_inverse
        from nerfels.train.scene import pixel_rays

        T = se3_exp(self.xi) @ self.T0  # T_query_ref
        T_wq = self.T_wr @ se3_inverse(T)
        pix = self.draw()
        v, u = pix // self.W, pix % self.W
        o, d = pixel_rays(self.K, T_wq, u, v)
        pred = self.render(o.float(), d.float())  # [B, 3]
        obs = self.img[v, u]
        r2 = ((pred - obs) ** 2).sum(-1)  # [B]
        loss = r2.mean()
        value = float(loss.detach())
        finite = np.isfinite(value) and bool(torch.isfinite(T).all())
        return Evaluation(loss, data=(value, T, pred, obs, r2, u, v),
                          stop="" if finite else f"non-finite loss or pose at step {k}")

    def record(self, k: int, ev, *, last: bool, reason: str) -> None:
        if not reason:
            self.losses.append(ev.data[0])
            self.T_last = ev.data[1].detach().clone()

    def event(self, k: int, ev, info):
        from nerfels.solve.events import PatchImages, StepState

        config, g, n_int = self.config, self.config.patch_grid, self.n_int
        loss, T, pred, obs, r2, u, v = ev.data
        lr = info.lr if info is not None else config.lr_at(min(k, max(config.iters - 1, 0)))
        groups = [slice(0, n_int), slice(n_int, config.batch_rays)]
        losses = np.array([float(r2[s].detach().mean()) if s.stop > s.start else np.nan for s in groups])
        counts = np.array([s.stop - s.start for s in groups], np.int64)
        patches = None
        if self.emitter.wants("patches"):
            P, n = 2, g * g
            arr = {k2: np.zeros((P, n, c), np.float64) for k2, c in (("uv", 2), ("rendered", 3), ("observed", 3))}
            mask = np.zeros((P, n), bool)
            for p, s in enumerate(groups):
                m = min(n, s.stop - s.start)
                sl = slice(s.start, s.start + m)
                arr["uv"][p, :m] = torch.stack([u[sl], v[sl]], -1).double().numpy()
                arr["rendered"][p, :m] = pred[sl].detach().double().numpy()
                arr["observed"][p, :m] = obs[sl].double().numpy()
                mask[p, :m] = True
            residual = np.where(mask[..., None], arr["rendered"] - arr["observed"], 0.0)
            patches = PatchImages(uv=arr["uv"].reshape(P, g, g, 2), rendered=arr["rendered"].reshape(P, g, g, 3),
                                  observed=arr["observed"].reshape(P, g, g, 3), residual=residual.reshape(P, g, g, 3),
                                  mask=mask.reshape(P, g, g))
        shown = T if not ev.stop else self.T_last
        return StepState(stage=STAGE, step=k, T_query_ref=shown.detach().numpy().copy(),
                         losses={"photometric": loss, "total": loss}, lr=float(lr), patch_losses=losses,
                         patch_counts=counts, patches=patches)


def refine_inerf(render: RenderFn,
                 T_world_ref: np.ndarray,  # [4, 4]
                 T_query_ref_init: np.ndarray,  # [4, 4]
                 K: np.ndarray,  # [3, 3] query intrinsics
                 image: np.ndarray,  # [H, W, 3] uint8 query image
                 interest: np.ndarray,  # [H, W] bool interest regions
                 config: InerfConfig, observers: Sequence[Any] = (), *, seed: int = 0,
                 info: dict | None = None) -> InerfResult:
    """iNeRF's pose optimisation from ``T_query_ref_init`` (module docstring, step 3): the
    ``InerfProblem`` minimised by Adam with iNeRF's schedule (``nerfels.solve.problem``)."""
    from nerfels.solve.events import Emitter, StageEnd, StageStart

    emitter = Emitter(observers, config.emit_every)
    problem = InerfProblem(render, T_world_ref, T_query_ref_init, K, image, interest, config, seed, emitter)
    H, W = image.shape[:2]
    start = time.perf_counter()
    if emitter.active:
        emitter.emit(StageStart(stage=STAGE, config=config.to_dict(), T_query_ref=problem.T0.numpy().copy(),
                                info={"image_size": [W, H], "n_interest_pixels": int(problem.interest_idx.numel()),
                                      "n_rays": config.batch_rays, "n_interest_rays": problem.n_int,
                                      **(info or {})}))
    run = Minimisation(problem, AdamSolver(config.schedule()), Stop(int(config.iters)), emitter).run()
    status, message = "ok", ""
    if run.stopped:
        status, message = "fallback", f"{run.stopped}; returned step {len(problem.losses) - 1}"
    done = run.k
    seconds = time.perf_counter() - start
    result = InerfResult(T_query_ref=problem.T_last.numpy().copy(), status=status, message=message, iterations=done,
                         losses=np.asarray(problem.losses if problem.losses else [np.nan]), seconds=seconds,
                         it_per_s=done / seconds if seconds > 0 else float("nan"))
    if emitter.active:
        emitter.emit(StageEnd(stage=STAGE, result=result.summary(), T_query_ref=result.T_query_ref.copy(),
                              seconds=seconds))
    return result


# ------------------------------------------------------------------------ the method

_OWN = config_options(InerfConfig, exclude=("seed",))


def split_options(options: dict[str, Any]) -> tuple[InerfConfig, str, dict[str, Any]]:
    """``(InerfConfig, keypoint source, the rest for the pnp parser)``."""
    preset, kw, keypoints, rest = "inerf", {}, "detected", {}
    for key, value in options.items():
        if key == "preset":
            preset = str(value)
        elif key == "keypoints":
            keypoints = str(value)
            if keypoints not in KEYPOINT_SOURCES:
                raise ConfigError(f"inerf option 'keypoints': expected one of {', '.join(KEYPOINT_SOURCES)}, "
                                  f"got {value!r}{did_you_mean(value, KEYPOINT_SOURCES)}")
        elif key in _OWN:
            kw[key] = parse_option(_OWN[key], value, "inerf")
        else:
            rest[key] = value
    return InerfConfig.preset(preset, **kw), keypoints, rest


def _load(path: Path | None, device: str = "cpu"):
    from nerfels.train.scene import load_scene_nerf

    return load_method_model("inerf", path, lambda p: load_scene_nerf(p, device=device),
                             "a scene NeRF: pass --model scene_nerf.pt (from `nerfels train-scene`; "
                             "MethodContext.model_path)")


class InerfMethod(PnPBasedMethod):
    """PnP -> interest regions -> iNeRF on a scene NeRF (module docstring).

    Args:
        model: a ``SceneNerf`` (``nerfels.train.scene.load_scene_nerf``).
        pnp: the ``PnPMethod`` giving the initial pose and the query keypoints.
        config: ``InerfConfig``; keypoints: ``detected`` or ``matched``.
    """

    name = "inerf"

    def __init__(self, model, pnp: PnPMethod, config: InerfConfig, keypoints: str = "detected"):
        self.model, self.pnp, self.config, self.keypoints = model, pnp, config, keypoints
        render = model.render_config
        if config.render_coarse >= 1:
            render = render.replace(n_coarse=config.render_coarse)
        if config.render_fine >= 0:
            render = render.replace(n_fine=config.render_fine)
        self.render_config = render.replace(density_noise_std=0.0)

    def refine_pnp(self, st, ref: Frame, query: Frame, observers: Sequence[Any], seconds: dict,
                   extras: dict) -> np.ndarray:  # [4, 4]
        """``T_query_ref`` from the PnP stage's output ``st`` (``PnPBasedMethod.estimate``);
        ``observers`` see the ``inerf`` stage."""
        T_wr = np.asarray(ref.T_world_cam, np.float64)
        if T_wr.shape != (4, 4) or not np.isfinite(T_wr).all():
            raise PairFailed("the reference frame has no pose: iNeRF needs it to place the query in the "
                             "scene NeRF's world frame")
        t0 = time.perf_counter()
        m = st.matches
        xy = m.xy_query if self.keypoints == "matched" else m.kp_query.xy
        interest = interest_mask(xy, query.width, query.height, self.config.dilate_px)
        t1 = time.perf_counter()
        self.model.decoder.eval()
        res = refine_inerf(scene_render_fn(self.model, self.render_config), T_wr, st.pnp.T_query_ref, query.K,
                           query.rgb, interest, self.config, observers, seed=st.seed,
                           info={"model_params": self.model.n_params, "keypoints": self.keypoints,
                                 "n_keypoints": int(len(xy))})
        seconds.update(interest=t1 - t0, inerf=res.seconds)
        summary = res.summary()
        extras.update(iterations=res.iterations, it_per_s=res.it_per_s, loss_initial=summary["loss_initial"],
                      loss_final=summary["loss_final"], n_interest_pixels=int(interest.sum()),
                      inerf={"status": res.status, "message": res.message}, inerf_config=self.config.to_dict(),
                      keypoints=self.keypoints, render_config=dataclasses.asdict(self.render_config))
        return res.T_query_ref


@register("inerf")
def make_inerf(context: MethodContext) -> InerfMethod:
    """Factory for ``get_method("inerf", context)`` (module docstring for the options)."""
    config, keypoints, rest = split_options(dict(context.options))
    pnp = make_pnp_stage("inerf", context, rest, ["preset", "keypoints", *_OWN])
    return InerfMethod(_load(context.model_path, context.device), pnp, config, keypoints)


__all__ = ["InerfConfig", "InerfMethod", "InerfProblem", "InerfResult", "interest_mask", "refine_inerf", "scene_render_fn",
           "make_inerf", "split_options", "PRESETS", "STAGE"]
