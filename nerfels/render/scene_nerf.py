"""A full-scene NeRF: the paper's iNeRF baseline (Table 1, "Dense pixels / iNeRF").

The paper compares Nerfels with "a vanilla iNeRF network trained to capture an entire
scene using the same network architecture and capacity that is used in our rendering
decoder", trained with an iMAP-style depth loss (section 6, "Comparison to iNerf").
This module is that network and its renderer; ``nerfels.train.scene`` trains it and
``nerfels.methods.inerf`` inverts it for the query pose.

Network.  The Nerfel decoder's MLP (``nerfels.render.decoder.NerfelDecoder``, the same
``DecoderConfig`` presets: positional encoding, trunk, skip, density head, view branch)
with its code input reduced to one entry that is held at 0: the field is not code
conditioned.  (A 64-entry fixed code would only add dead columns to the first layer;
with ``code_dim = 1`` the scene NeRF has the decoder's parameters minus ``63 x width``.)

Bounds.  The scene lives in a box, axis-aligned in a *scene frame*: the frame whose
origin is the box centre and whose axes are the principal axes of the back-projected
depth points (so a long corridor gets a long, thin box, not a world-axes one).
``SceneBounds.from_depth`` takes the box from robust quantiles of those points plus a
margin, and the ray-length range ``[near, far]`` (metres along the ray) from quantiles
of the measured ray lengths.  A ray ``o + t d`` (world frame, any ``|d| > 0``) is
sampled on

    [t_0, t_1] = [max(t_box_in, near / |d|), min(t_box_out, far / |d|)]

with ``t_box`` the slab-test entry and exit of the box (in the scene frame), so the
samples of a room-sized box are spent between the nearest and farthest surfaces the
sensor saw, not on the whole box diagonal.  Rays with ``t_1 <= t_0`` render nothing.

Rendering reuses ``nerfels.render.volume`` unchanged: the hit rays become the renderer's
(ray, field) pairs with their box-clipped ``[near, far]`` and the fixed code, and its
coarse/fine sampling, interval lengths and compositing do the rest (``RenderConfig``:
``n_coarse``, ``n_fine``, density noise).  Points are handed to the MLP in the scene
frame divided by ``SceneBounds.scale`` (the largest box half-extent), so the box fits
in ``[-1, 1]^3`` where the positional encoding is meant to work; the renderer's
``radius`` field carries that scale.  Outputs are premultiplied (``RenderOutput``): a
caller composites over the fixed background with ``rgb + (1 - alpha) b``.  With camera
rays of ``z = 1`` directions (``PinholeCamera.rays(normalize=False)``) the premultiplied
ray parameter ``t`` is the premultiplied z-depth (rigid maps keep ``t``).

``nerfels.render.reference.render_scene_reference`` is the slow per-ray reference of
``SceneNerf.render`` (the box and clipping written out per axis, with that module's
interval, inverse-CDF and compositing helpers), for the tests.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from nerfels._config import Config
from nerfels.errors import ConfigError
from nerfels.render.decoder import DecoderConfig, NerfelDecoder
from nerfels.render.device import module_device
from nerfels.render.volume import RayPairs, RenderConfig, RenderResult, check_rays, render_pairs

SCENE_CODE_DIM = 1  # the fixed, zero code (module docstring)
_DIR_EPS = 1e-12  # |d_i| below this is treated as parallel to slab i


@dataclass(frozen=True)
class SceneNerfConfig(Config):
    """Network and sampling of a scene NeRF.

    Attributes:
        decoder: the Nerfel decoder sizes (``DecoderConfig.preset``) with ``code_dim = 1``.
        render: samples per ray (``n_coarse``, ``n_fine``) and training density noise; its
            ``radius`` is replaced by the scene's ``SceneBounds.scale`` when rendering.
        background: grey level in ``[0, 1]`` behind the scene (rays leaving the box).
    """

    decoder: DecoderConfig = dataclasses.field(
        default_factory=lambda: DecoderConfig.preset("cpu").replace(code_dim=SCENE_CODE_DIM))
    render: RenderConfig = dataclasses.field(default_factory=lambda: RenderConfig(n_coarse=32, n_fine=16))
    background: float = 0.0

    def __post_init__(self) -> None:
        if self.decoder.code_dim != SCENE_CODE_DIM:
            raise ConfigError(f"SceneNerfConfig.decoder.code_dim must be {SCENE_CODE_DIM} (the scene NeRF has no "
                              f"code), got {self.decoder.code_dim}")
        if not 0 <= self.background <= 1:
            raise ConfigError(f"SceneNerfConfig.background must be in [0, 1], got {self.background}")

    # ``"cpu"``: the `cpu` decoder (4 x 64, skip after layer 2, softplus density) with
    # 32 coarse + 16 fine samples on one shared MLP (a scene ray spans metres, not a
    # 0.6 m sphere, so it gets a fine pass the Nerfel preset does without).
    # ``"paper"``: NeRF's 8 x 256 coarse + fine pair with 64 + 128 samples, the paper
    # decoder.  Both: density noise 0.2, black background.
    PRESETS = {"cpu": {}, "paper": {"decoder": DecoderConfig.preset("paper").replace(code_dim=SCENE_CODE_DIM),
                                 "render": RenderConfig.preset("paper")}}
    PRESET_KIND = "scene NeRF"


@dataclass(frozen=True)
class SceneBounds(Config):
    """Where a scene NeRF's rays are sampled (module docstring).

    Attributes:
        T_scene_world: ``[4, 4]`` rigid map from world points to the scene frame (box
            centre at the origin, box axes along the scene frame's axes).
        half_extent: the box's half sizes along the scene axes (metres).
        near, far: the range of distances along a ray (metres, ``0 <= near < far``).

    Stored in ``scene_nerf.pt`` by ``to_dict`` / ``from_dict`` (Config; no presets).
    """

    T_scene_world: tuple  # 4 x 4 nested tuples (hashable, frozen); ``matrix`` gives the array
    half_extent: tuple[float, float, float]
    near: float
    far: float

    def __post_init__(self) -> None:
        try:
            T = np.asarray(self.T_scene_world, np.float64)
            h = tuple(float(x) for x in self.half_extent)
            near, far = float(self.near), float(self.far)
        except (TypeError, ValueError) as exc:  # e.g. a malformed "bounds" entry of a scene_nerf.pt
            raise ConfigError(f"SceneBounds fields must be numbers ({exc})") from None
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ConfigError(f"SceneBounds.T_scene_world must be a finite 4x4 matrix, got shape {T.shape}")
        R = T[:3, :3]
        if not (np.allclose(R.T @ R, np.eye(3), atol=1e-6) and abs(np.linalg.det(R) - 1) < 1e-6
                and np.allclose(T[3], [0, 0, 0, 1])):
            raise ConfigError("SceneBounds.T_scene_world must be a rigid transform (rotation + translation)")
        if len(h) != 3 or not all(x > 0 and math.isfinite(x) for x in h):
            raise ConfigError(f"SceneBounds.half_extent must be three positive lengths, got {self.half_extent!r}")
        if not (0 <= near < far and math.isfinite(far)):
            raise ConfigError(f"SceneBounds needs 0 <= near < far (metres), got near={self.near}, far={self.far}")
        object.__setattr__(self, "T_scene_world", tuple(tuple(float(x) for x in row) for row in T))
        object.__setattr__(self, "half_extent", h)
        object.__setattr__(self, "near", near)
        object.__setattr__(self, "far", far)

    @property
    def matrix(self) -> np.ndarray:
        """``T_scene_world`` as a ``[4, 4]`` float64 array."""
        return np.asarray(self.T_scene_world, np.float64)

    @property
    def scale(self) -> float:
        """The largest half-extent: points are divided by it before encoding."""
        return max(self.half_extent)

    @staticmethod
    def from_points(points: np.ndarray,  # [N, 3] world points on surfaces
                    ray_lengths: np.ndarray,  # [N] their distances from the camera centres (metres)
                    *, quantile: float = 0.002, margin: float = 0.05, min_margin_m: float = 0.1) -> "SceneBounds":
        """The box and ray range of a cloud of surface points (module docstring).

        The box axes are the principal axes of ``points``; its faces lie at the
        ``quantile`` and ``1 - quantile`` quantiles along each axis, pushed out by
        ``margin`` of the extent (at least ``min_margin_m``).  ``near`` is 0.8x the
        ``quantile`` quantile of ``ray_lengths``, ``far`` 1.2x the ``1 - quantile`` one.
        """
        P = np.asarray(points, np.float64).reshape(-1, 3)
        L = np.asarray(ray_lengths, np.float64).reshape(-1)
        ok = np.isfinite(P).all(1) & np.isfinite(L) & (L > 0)
        P, L = P[ok], L[ok]
        if len(P) < 10:
            raise ConfigError(f"scene bounds need surface points from the depth maps; got {len(P)} valid ones")
        if not 0 <= quantile < 0.5:
            raise ConfigError(f"quantile must be in [0, 0.5), got {quantile}")
        mean = P.mean(0)
        _, vecs = np.linalg.eigh(np.cov((P - mean).T))
        R = vecs[:, ::-1].T  # rows: principal axes, largest spread first
        if np.linalg.det(R) < 0:
            R[2] *= -1
        q = (P - mean) @ R.T  # [N, 3] in the principal frame
        lo, hi = np.quantile(q, quantile, axis=0), np.quantile(q, 1 - quantile, axis=0)
        pad = np.maximum(margin * (hi - lo), min_margin_m)
        lo, hi = lo - pad, hi + pad
        centre = mean + R.T @ ((lo + hi) / 2)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = -R @ centre
        near = 0.8 * float(np.quantile(L, quantile))
        far = 1.2 * float(np.quantile(L, 1 - quantile))
        return SceneBounds(T_scene_world=tuple(map(tuple, T)), half_extent=tuple((hi - lo) / 2), near=near, far=far)

    @staticmethod
    def from_depth(depths: list[np.ndarray],  # each [H, W] metres, 0 = invalid
                   Ks: list[np.ndarray],  # each [3, 3]
                   T_world_cams: list[np.ndarray],  # each [4, 4]
                   *, stride: int = 8, **kwargs: Any) -> "SceneBounds":
        """``from_points`` on every ``stride``-th pixel (both axes) of valid depth of the frames."""
        pts, lens = [], []
        for depth, K, T in zip(depths, Ks, T_world_cams):
            z = np.asarray(depth, np.float64)[::stride, ::stride]
            v, u = np.mgrid[0:depth.shape[0]:stride, 0:depth.shape[1]:stride].astype(np.float64)
            ok = z > 0
            K = np.asarray(K, np.float64)
            d = np.stack([(u[ok] - K[0, 2]) / K[0, 0], (v[ok] - K[1, 2]) / K[1, 1], np.ones(ok.sum())], -1)
            p_cam = d * z[ok][:, None]
            T = np.asarray(T, np.float64)
            pts.append(p_cam @ T[:3, :3].T + T[:3, 3])
            lens.append(np.linalg.norm(p_cam, axis=-1))
        if not pts:
            raise ConfigError("scene bounds need at least one frame with depth")
        return SceneBounds.from_points(np.concatenate(pts), np.concatenate(lens), **kwargs)


def box_near_far(rays_o: Tensor,  # [..., 3] in the scene frame
                 rays_d: Tensor,  # [..., 3] in the scene frame, any non-zero length
                 half_extent: tuple[float, float, float], near: float, far: float) -> tuple[Tensor, Tensor, Tensor]:
    """Ray-parameter interval ``[t_0, t_1]`` of each ray inside the box and the ray range.

    Slab test: ``t_in = max_i min(t_i^-, t_i^+)``, ``t_out = min_i max(t_i^-, t_i^+)``
    with ``t_i^-+ = (-+h_i - o_i) / d_i``; a direction parallel to slab ``i`` (``|d_i| <
    1e-12``) gets ``-+inf``-like bounds when the origin is between the slab's faces, an
    empty interval otherwise.  Then ``t_0 = max(t_in, near / |d|, 0)`` and ``t_1 =
    min(t_out, far / |d|)``.  Returns ``t_0 [...]``, ``t_1 [...]`` (both 0 for a miss) and
    ``hit [...]`` (bool, ``t_1 > t_0``).  Differentiable in ``o`` and ``d`` (the
    selected faces' planes).
    """
    h = torch.tensor(half_extent, dtype=rays_o.dtype, device=rays_o.device)
    parallel = rays_d.abs() < _DIR_EPS
    safe_d = torch.where(parallel, torch.full_like(rays_d, _DIR_EPS), rays_d)
    ta, tb = (-h - rays_o) / safe_d, (h - rays_o) / safe_d  # [..., 3]
    big = torch.full_like(ta, 1e30)
    inside_slab = rays_o.abs() <= h
    # A parallel ray never crosses its slab's faces: the whole line or nothing.
    lo = torch.where(parallel, torch.where(inside_slab, -big, big), torch.minimum(ta, tb))
    hi = torch.where(parallel, torch.where(inside_slab, big, -big), torch.maximum(ta, tb))
    t_in, t_out = lo.max(-1).values, hi.min(-1).values
    d_norm = torch.linalg.vector_norm(rays_d, dim=-1)
    t0 = torch.maximum(torch.maximum(t_in, near / d_norm), torch.zeros_like(t_in))
    t1 = torch.minimum(t_out, far / d_norm)
    hit = t1 > t0
    zero = torch.zeros_like(t0)
    return torch.where(hit, t0, zero), torch.where(hit, t1, zero), hit


def _to_scene(T_scene_world: Tensor, rays_o: Tensor, rays_d: Tensor) -> tuple[Tensor, Tensor]:
    R, t = T_scene_world[:3, :3], T_scene_world[:3, 3]
    return rays_o @ R.T + t, rays_d @ R.T


class SceneNerf:
    """A scene NeRF: the decoder MLP, the scene's bounds and the sampling config.

    ``render(rays_o, rays_d)`` takes world-frame rays ``[..., 3]`` (any batch shape,
    directions of any non-zero length) and returns the renderer's ``RenderResult``
    (premultiplied colour, opacity and ray parameter per ray; module docstring).  The
    decoder is an ``nn.Module``: train it through ``parameters()``.
    """

    def __init__(self, config: SceneNerfConfig, bounds: SceneBounds, decoder: NerfelDecoder | None = None):
        self.config = config
        self.bounds = bounds
        self.decoder = decoder if decoder is not None else NerfelDecoder(config.decoder)
        if self.decoder.config != config.decoder:
            raise ConfigError("SceneNerf: the decoder's config differs from SceneNerfConfig.decoder")
        self._render_config = config.render.replace(radius=bounds.scale)

    @property
    def render_config(self) -> RenderConfig:
        """The renderer's config (``radius`` = the normalising scale)."""
        return self._render_config

    def parameters(self):
        return self.decoder.parameters()

    @property
    def n_params(self) -> int:
        return sum(p.numel() for p in self.decoder.parameters())

    @property
    def device(self) -> torch.device:
        """Where the network lives: ``render`` takes rays there."""
        return module_device(self.decoder)

    def code(self, like: Tensor) -> Tensor:
        """The fixed zero code ``[1]`` in ``like``'s dtype and device."""
        return like.new_zeros(SCENE_CODE_DIM)

    def render(self, rays_o: Tensor,  # [..., 3] world frame
               rays_d: Tensor,  # [..., 3] world frame, any non-zero length
               *, train: bool = False, generator: torch.Generator | None = None,
               render_config: RenderConfig | None = None) -> RenderResult:
        """Render world rays (module docstring); ``render_config`` overrides the sample
        counts (its ``radius`` is ignored: the scale is the scene's)."""
        check_rays(rays_o, rays_d)
        config = self._render_config if render_config is None else render_config.replace(radius=self.bounds.scale)
        batch_shape = rays_o.shape[:-1]
        T = torch.as_tensor(self.bounds.matrix, dtype=rays_o.dtype, device=rays_o.device)
        o, d = _to_scene(T, rays_o.reshape(-1, 3), rays_d.reshape(-1, 3))
        b = self.bounds
        near, far, hit = box_near_far(o, d, b.half_extent, b.near, b.far)
        ray_index = torch.nonzero(hit, as_tuple=True)[0]
        code = self.code(o)
        pairs = RayPairs(ray_index=ray_index, nerfel_index=torch.zeros_like(ray_index), o=o[ray_index],
                       d=d[ray_index], near=near[ray_index], far=far[ray_index],
                       code=code.expand(ray_index.numel(), SCENE_CODE_DIM))
        return render_pairs(self.decoder, pairs, o.shape[0], batch_shape, config, train, generator)

    @torch.no_grad()
    def render_image(self, K: np.ndarray,  # [3, 3]
                     T_world_cam: np.ndarray,  # [4, 4]
                     width: int, height: int, *, chunk: int = 8192,
                     render_config: RenderConfig | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Deterministic render of a whole image: ``rgb [H, W, 3]`` (composited over the
        background, float32 in [0, 1]), z-depth ``[H, W]`` (``t / alpha``, 0 where alpha
        is ~0) and ``alpha [H, W]``."""
        from nerfels.geometry.camera import PinholeCamera

        cam = PinholeCamera.from_K(np.asarray(K, np.float64), int(width), int(height))
        o, d = cam.rays(cam.pixel_grid().reshape(-1, 2), torch.as_tensor(np.asarray(T_world_cam, np.float64)),
                        normalize=False)
        was = self.decoder.training
        self.decoder.eval()
        dev = self.device  # rays built on the CPU, rendered where the network is
        rgb, depth, alpha = [], [], []
        try:
            for s in range(0, o.shape[0], chunk):
                out = self.render(o[s:s + chunk].float().to(dev), d[s:s + chunk].float().to(dev),
                                  render_config=render_config).final
                rgb.append(out.rgb + (1 - out.alpha[:, None]) * self.config.background)
                depth.append(out.expected_t())  # z = 1 camera directions: t is the z-depth
                alpha.append(out.alpha)
        finally:
            self.decoder.train(was)
        shape = (int(height), int(width))
        return (torch.cat(rgb).reshape(*shape, 3).cpu().numpy(), torch.cat(depth).reshape(shape).cpu().numpy(),
                torch.cat(alpha).reshape(shape).cpu().numpy())


__all__ = ["SceneNerfConfig", "SceneBounds", "SceneNerf", "box_near_far", "SCENE_CODE_DIM"]
