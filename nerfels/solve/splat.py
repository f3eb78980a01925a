"""Simulated Nerfels: exact coloured point clouds splatted differentiably into the query.

The paper's synthetic experiment ("Synthetic Results") replaces the Nerfel decoder by
a differentiable point renderer (PyTorch3D's Pulsar) drawing, for each selected
keypoint, the coloured point cloud that the reference frame's ground-truth depth gives
inside the Nerfel sphere: what a perfect decoder would render.  ``SplatPatches`` is
that model, with a small splatting renderer of our own (``splat``) in place of Pulsar.

**Points** (once, from the reference frame): every valid pixel of the reference depth
is back-projected; those within ``radius`` (``r_s``, 0.3 m) of keypoint ``p``'s 3D
point form its cloud, coloured by the reference image at their pixel.  A cloud larger
than ``max_points`` keeps the pixels on a grid of stride ``s = ceil(sqrt(n /
max_points))`` (``u % s == 0 and v % s == 0``), each then standing for ``s x s``
reference pixels.

**Query pixels** (at the first pose: ``T_query_ref_init`` when given, else the first
``predict`` call, which ``refine_pose`` makes at the PnP pose; again only by
``choose_pixels``, the ``regrid`` option's rounds, ``nerfels.solve.regrid``): as
``NerfelPatches`` -- the bounding box of the sphere's projection, sampled by a
``patch_size x patch_size`` grid of integer pixels (``nerfel_patches.patch_pixels``).
A sphere not entirely in front of the query camera has no finite box; its pixels then
cover the box of its cloud's projected points instead.

**Splatting** at pose ``T`` (Pulsar-like, differentiable through the projections):
point ``i`` of a patch lands at ``uv_i`` with query depth ``z_i``.  It stands for a
surface element of ``a_i = (s z_ref,i f_q / (f_ref z_i))^2`` query pixels (its
reference pixel area, scaled by depth; foreshortening ignored), and draws an isotropic
Gaussian of

    sigma_i^2 = (sigma_scale * sqrt(a_i))^2 + sigma_min_px^2

(footprint proportional to the projected point spacing, plus about half a pixel for
the pixel's own area).  At query pixel ``x``, with ``d_i = |x - uv_i|``,

    g_i   = exp(-d_i^2 / (2 sigma_i^2))                  footprint
    w_i   = g_i * exp(-(z_i - z_min) / tau)             soft z-test (z_min cancels)
    c(x)  = sum_i w_i c_i / sum_i w_i                    colour
    a(x)  = sum_i a_i / (2 pi sigma_i^2) * g_i           coverage (~1 on a surface)

The colour is computed as a softmax over ``log w_i = -d_i^2 / (2 sigma_i^2) - z_i /
tau`` (stable; ``z_min`` is only the shift that softmax does itself).  A point of the
nearest surface outweighs one ``tau`` behind it by ``e``, so a surface 0.1 m behind
another (``tau`` = 0.02 m) is hidden.  ``a(x)`` is the normalised Gaussians' sum, 1
inside a densely sampled surface and 1/2 on its border; the mask is ``a(x) >
mask_alpha`` (0.5): where the cloud covers the pixel.

**Which points a pixel sees** (memory and time): ``splat`` gives each pixel its
``neighbours`` nearest points by normalised distance ``d_i / sigma_i``, chosen under
``no_grad`` patch by patch (``nearest_points``: ``[S, N]`` per patch, never ``[P, S,
N]`` with the autograd graph); values and gradients then use those ``[P, S, K]`` only.
``SplatPatches`` keeps a choice until some point has moved more than ``reselect_px``
(0.25 px) from where it was when chosen: late iterations, which move the pose little,
skip the ``topk``.  A point beyond the ``K``-th neighbour has ``g_i <= g_K``: on one surface sampled at the
projected spacing ``a`` the 32 nearest fill a disc of radius ~3.2 ``sqrt(a)``, so
``d / sigma >~ 4.5`` (``g < 4e-5``); two overlapping surfaces (an occlusion) halve
the disc's area, ``d / sigma >~ 3.2`` (``g < 0.006``); the tests bound the difference
from ``splat_reference``, the dense slow path over all points.  The choice is discrete,
so the gradient is that of the rendering with the chosen neighbours (exact: it is
constant near any pose).

``depth_patches``: this splat on a Nerfel model's centres and query pixels, coloured by the
reference or by the Nerfels' own reference-view render (docs/results.md §3.71; the ``nerfels``
method's ``geometry=depth``; ``nerfels.solve.nerfel_patches``' hybrids).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import Tensor

from nerfels._config import check_fields, setting
from nerfels.errors import ConfigError
from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.se3 import transform_points
from nerfels.solve.nerfel_patches import APPEARANCES, NerfelPatches, _axis_pixels, nerfel_reference_colours, patch_pixels
from nerfels.solve.patches import PatchPrediction, inside_bilinear

# Points closer than this to the query camera's plane (metres) are not splatted.
_MIN_Z = 1e-6
# Log-weight of padding / invalid points: exp() of it is 0, softmax stays finite.
_NEG = -1e30
_FINITE = "a finite number"


@dataclass(frozen=True)
class SplatConfig:
    """Settings of the simulated Nerfels (module docstring for the formulas).

    Attributes:
        radius: the Nerfel sphere radius ``r_s`` in metres (paper 0.3).
        patch_size: at most ``patch_size^2`` query pixels per Nerfel.
        max_points: at most about this many points per cloud (stride subsampling).
        sigma_scale: footprint sigma per projected point spacing.
        sigma_min_px: footprint sigma added in quadrature (pixels); with
            ``sigma_scale = 0`` the footprint is this fixed radius.
        tau: soft z-test depth scale in metres.
        mask_alpha: coverage above which a pixel counts.
        neighbours: ``K``, points blended per pixel (``splat``).
        reselect_px: ``SplatPatches`` chooses the neighbours again once a point has
            moved more than this (pixels) since the last choice (0: at every pose).
    """

    radius: float = setting(0.3, gt=0, noun=_FINITE, unit="(metres)")
    patch_size: int = setting(16, integer=True, ge=2, le=128)
    max_points: int = setting(2048, integer=True, ge=1, le=1 << 20, text="an integer in [1, 2^20]")
    sigma_scale: float = setting(0.5, ge=0, noun=_FINITE)
    sigma_min_px: float = setting(0.5, ge=0, noun=_FINITE)
    tau: float = setting(0.02, gt=0, noun=_FINITE, unit="(metres)")
    mask_alpha: float = setting(0.5, ge=0, noun=_FINITE)
    neighbours: int = setting(32, integer=True, ge=1, le=4096)
    reselect_px: float = setting(0.25, ge=0, noun=_FINITE)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.sigma_scale == 0 and self.sigma_min_px == 0:
            raise ConfigError("SplatConfig: sigma_scale and sigma_min_px cannot both be 0 (zero-width footprints)")


def _log_weights(pix: Tensor,  # [..., S, 1, 2] or [..., S, K, 2] broadcastable
                 uv: Tensor,  # [..., S|1, K, 2]
                 z: Tensor, sigma2: Tensor, valid: Tensor,  # [..., S|1, K]
                 tau: float) -> tuple[Tensor, Tensor]:
    """Footprints ``g`` and soft-z log-weights ``log w`` ``[..., S, K]`` (module docstring)."""
    diff = pix - uv
    d2 = diff[..., 0] ** 2 + diff[..., 1] ** 2  # [..., S, K]; not .sum(-1): slow over a last dim of 2
    log_g = -d2 / (2 * sigma2)
    g = torch.where(valid, torch.exp(log_g), torch.zeros((), dtype=d2.dtype))
    log_w = torch.where(valid, log_g - z / tau, torch.full((), _NEG, dtype=d2.dtype))
    return g, log_w


def _blend(g: Tensor, log_w: Tensor,  # [..., S, K]
           colour: Tensor,  # [..., S|1, K, 3]
           opacity: Tensor,  # [..., S|1, K]
           ) -> tuple[Tensor, Tensor]:
    w = torch.softmax(log_w, -1)  # [..., S, K]; all-invalid rows: uniform, masked by alpha = 0
    return (w[..., None] * colour).sum(-2), (opacity * g).sum(-1)


def splat_reference(pixels: Tensor,  # [P, S, 2] query pixels
                    uv: Tensor,  # [P, N, 2] projected points
                    z: Tensor,  # [P, N] their query depths
                    colour: Tensor,  # [P, N, 3]
                    sigma2: Tensor,  # [P, N] footprint variances, px^2
                    opacity: Tensor,  # [P, N] a_i / (2 pi sigma_i^2)
                    valid: Tensor,  # [P, N] bool
                    tau: float) -> tuple[Tensor, Tensor]:
    """Slow path: every pixel blends every point of its patch.  ``(colour [P, S, 3],
    alpha [P, S])``; memory ``O(P S N)``."""
    g, log_w = _log_weights(pixels[:, :, None, :], uv[:, None], z[:, None], sigma2[:, None], valid[:, None], tau)
    return _blend(g, log_w, colour[:, None], opacity[:, None])


@torch.no_grad()
def nearest_points(pixels: Tensor,  # [P, S, 2]
                   uv: Tensor,  # [P, N, 2]
                   sigma2: Tensor,  # [P, N]
                   valid: Tensor,  # [P, N]
                   neighbours: int) -> Tensor:
    """``[P, S, K]`` indices of each pixel's ``K = min(neighbours, N)`` nearest valid
    points by ``d / sigma`` (invalid ones only where fewer are valid).  ``[S, N]``
    distances one patch at a time, without the autograd graph."""
    P, S = pixels.shape[:2]
    K = min(int(neighbours), uv.shape[1])
    idx = torch.empty(P, S, K, dtype=torch.long)
    for p in range(P):
        d2 = torch.cdist(pixels[p], uv[p].detach()) ** 2 / sigma2[p].detach()  # [S, N]
        d2 = torch.where(valid[p], d2, torch.full((), math.inf, dtype=d2.dtype))
        idx[p] = torch.topk(d2, K, dim=-1, largest=False, sorted=False).indices
    return idx


def splat(pixels: Tensor,  # [P, S, 2]
          uv: Tensor,  # [P, N, 2]
          z: Tensor,  # [P, N]
          colour: Tensor,  # [P, N, 3]
          sigma2: Tensor,  # [P, N]
          opacity: Tensor,  # [P, N]
          valid: Tensor,  # [P, N]
          tau: float, neighbours: int = 32,
          index: Tensor | None = None,  # [P, S, K] from nearest_points
          ) -> tuple[Tensor, Tensor]:
    """Fast path of ``splat_reference``: each pixel blends its ``neighbours`` nearest
    points by ``d / sigma`` (module docstring), or the points ``index`` names.
    ``(colour [P, S, 3], alpha [P, S])``."""
    P, S = pixels.shape[:2]
    if index is None:
        if min(int(neighbours), uv.shape[1]) == uv.shape[1]:
            return splat_reference(pixels, uv, z, colour, sigma2, opacity, valid, tau)
        index = nearest_points(pixels, uv, sigma2, valid, neighbours)
    idx = index
    K = idx.shape[-1]
    # One gather of every per-point quantity (and one scatter in the backward pass).
    packed = torch.cat([uv, z[..., None], sigma2[..., None], opacity[..., None], colour], -1)  # [P, N, 8]
    ix = idx.reshape(P, S * K, 1).expand(P, S * K, packed.shape[-1])
    near = torch.gather(packed, 1, ix).reshape(P, S, K, -1)  # [P, S, K, 8]
    ok = torch.gather(valid, 1, idx.reshape(P, S * K)).reshape(P, S, K)
    g, log_w = _log_weights(pixels[:, :, None, :], near[..., :2], near[..., 2], near[..., 3], ok, tau)
    return _blend(g, log_w, near[..., 5:], near[..., 4])


@dataclass(frozen=True, eq=False)
class PointClouds:
    """The simulated Nerfels: padded per-keypoint clouds in the reference camera.

    ``points [P, N, 3]`` (metres), ``colour [P, N, 3]`` in ``[0, 1]``, ``valid [P, N]``,
    ``stride [P]`` (reference pixels per point side), ``n_points [P]``.
    """

    points: Tensor  # [P, N, 3]
    colour: Tensor  # [P, N, 3]
    valid: Tensor  # [P, N]
    stride: Tensor  # [P]
    n_points: np.ndarray  # [P]


def extract_clouds(ref_image: Tensor,  # [3, H, W] in [0, 1]
                   depth_ref: np.ndarray,  # [H, W] metres, 0 = invalid
                   centres: np.ndarray,  # [P, 3] sphere centres in the reference camera
                   camera_ref: PinholeCamera, radius: float, max_points: int) -> PointClouds:
    """Back-project the reference depth and keep, per centre, the points within
    ``radius`` (subsampled to about ``max_points``; module docstring)."""
    depth = np.asarray(depth_ref, dtype=np.float64)
    H, W = camera_ref.height, camera_ref.width
    if depth.shape != (H, W) or tuple(ref_image.shape) != (3, H, W):
        raise ValueError(f"reference depth {depth.shape} and image {tuple(ref_image.shape)} must be [{H}, {W}] and "
                         f"[3, {H}, {W}] (the reference camera's size)")
    ok = np.isfinite(depth) & (depth > 0)
    v, u = np.nonzero(ok)
    z = depth[v, u]
    X = np.stack([(u - camera_ref.cx) / camera_ref.fx * z, (v - camera_ref.cy) / camera_ref.fy * z, z], -1)
    img = ref_image.to(torch.float64).permute(1, 2, 0).numpy()  # [H, W, 3]
    clouds, strides = [], []
    for c in np.asarray(centres, np.float64):
        inside = np.nonzero(((X - c) ** 2).sum(-1) <= radius * radius)[0]
        s = max(1, math.ceil(math.sqrt(len(inside) / max_points)))
        if s > 1:
            inside = inside[(u[inside] % s == 0) & (v[inside] % s == 0)]
        clouds.append(inside)
        strides.append(s)
    n = np.array([len(i) for i in clouds], dtype=np.int64)
    N = max(1, int(n.max(initial=0)))
    P = len(clouds)
    pts, col = np.zeros((P, N, 3)), np.zeros((P, N, 3))
    valid = np.zeros((P, N), dtype=bool)
    for p, ix in enumerate(clouds):
        pts[p, : len(ix)] = X[ix]
        col[p, : len(ix)] = img[v[ix], u[ix]]
        valid[p, : len(ix)] = True
    return PointClouds(torch.from_numpy(pts), torch.from_numpy(col), torch.from_numpy(valid),
                       torch.tensor(strides, dtype=torch.float64), n)


class SplatPatches:
    """Simulated Nerfels splatted into the query (module docstring).

    Args:
        ref_image: reference image ``[3, H, W]`` in ``[0, 1]`` (``image_tensor``).
        depth_ref: the reference frame's ground-truth depth ``[H, W]`` (metres, 0 = invalid).
        points_ref: the selected keypoints' 3D points ``[P, 3]`` in the reference camera
            (the sphere centres).
        camera_ref, camera_query: the two cameras.
        config: ``SplatConfig``.
        T_query_ref_init: ``[4, 4]`` pose at which the query pixels are chosen; None:
            at the first ``predict`` call.
    """

    name = "simulated"

    def __init__(self, ref_image: Tensor, depth_ref: np.ndarray, points_ref: np.ndarray, camera_ref: PinholeCamera,
                 camera_query: PinholeCamera, config: SplatConfig = SplatConfig(), T_query_ref_init=None):
        X = np.asarray(points_ref, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != 3 or not np.isfinite(X).all():
            raise ValueError(f"points_ref must be a finite [P, 3] array, got shape {X.shape}")
        self.settings = config
        self.camera_ref, self.camera = camera_ref, camera_query
        self.centres = X
        self.clouds = extract_clouds(ref_image, depth_ref, X, camera_ref, config.radius, config.max_points)
        self.n_patches = len(X)
        self.patch_shape = (config.patch_size, config.patch_size)
        # Reference pixel side of each point in metres per metre of depth, times f_q: the
        # projected spacing is this times z_ref / z_query (module docstring).
        f_ref = math.sqrt(camera_ref.fx * camera_ref.fy)
        f_q = math.sqrt(camera_query.fx * camera_query.fy)
        self._spacing_num = self.clouds.stride[:, None] * self.clouds.points[..., 2] * (f_q / f_ref)  # [P, N]
        self.uv: Tensor | None = None  # [P, S, 2] once chosen
        self.inside: Tensor | None = None
        self._index: Tensor | None = None  # [P, S, K] neighbour choice and the uv [P, N, 2] it was made at
        self._index_uv: Tensor | None = None
        if T_query_ref_init is not None:
            self.choose_pixels(T_query_ref_init)

    def choose_pixels(self, T_query_ref) -> None:
        """Fix the query pixels at ``T_query_ref [4, 4]`` (module docstring)."""
        T = torch.as_tensor(np.asarray(T_query_ref.detach() if isinstance(T_query_ref, Tensor) else T_query_ref,
                                       np.float64))
        c_q = transform_points(T, torch.from_numpy(self.centres)).numpy()  # [P, 3]
        size, out = self.settings.patch_size, []
        for p in range(self.n_patches):
            try:
                out.append(patch_pixels(c_q[p : p + 1], self.settings.radius, self.camera, size)[0])
            except ValueError:  # sphere crosses the camera plane: the box of its points in front
                out.append(self._points_box_pixels(T, p))
        self.uv = torch.from_numpy(np.stack(out))  # [P, S, 2] integer pixels
        self._index = self._index_uv = None
        self.inside = inside_bilinear(self.uv, self.camera.width, self.camera.height)

    def forget_neighbours(self) -> None:
        """Drop the kept neighbour choice (module docstring), so that the next ``predict``
        chooses at its own pose: a cost evaluated at scattered poses
        (``nerfels.solve.information.pose_cost``) then does not depend on their order."""
        self._index = self._index_uv = None

    def _points_box_pixels(self, T: Tensor, p: int) -> np.ndarray:
        pts = transform_points(T, self.clouds.points[p][self.clouds.valid[p]])
        front = pts[:, 2] > _MIN_Z
        size = self.settings.patch_size
        if not bool(front.any()):
            lo, hi = np.zeros(2), np.zeros(2)  # nothing visible: any pixels, masked out below
        else:
            uv, _ = self.camera.project(pts[front])
            lim = np.array([self.camera.width - 1.0, self.camera.height - 1.0])
            lo = np.clip(uv.min(0).values.numpy(), 0, lim)
            hi = np.clip(uv.max(0).values.numpy(), 0, lim)
        vv, uu = np.meshgrid(_axis_pixels(lo[1], hi[1], size), _axis_pixels(lo[0], hi[0], size), indexing="ij")
        return np.stack([uu.reshape(-1), vv.reshape(-1)], -1)

    def render(self, T_query_ref: Tensor, reference: bool = False) -> tuple[Tensor, Tensor]:
        """``(colour [P, S, 3], alpha [P, S])`` at ``T_query_ref [4, 4]`` on the chosen
        pixels; ``reference``: the dense ``splat_reference`` instead of ``splat``."""
        if self.uv is None:
            self.choose_pixels(T_query_ref)
        c = self.clouds
        p = transform_points(T_query_ref, c.points.reshape(-1, 3)).reshape(c.points.shape)  # [P, N, 3]
        uv, zq = self.camera.project(p, eps=_MIN_Z)  # [P, N, 2], [P, N]
        valid = c.valid & (zq > _MIN_Z)
        zs = torch.where(valid, zq, torch.ones((), dtype=zq.dtype))
        area = (self._spacing_num / zs) ** 2  # [P, N] query px^2 per point
        sigma2 = self.settings.sigma_scale ** 2 * area + self.settings.sigma_min_px ** 2
        opacity = area / (2 * math.pi * sigma2)
        if reference:
            return splat_reference(self.uv, uv, zs, c.colour, sigma2, opacity, valid, self.settings.tau)
        cfg = self.settings
        moved = math.inf  # how far a valid point went since the last choice (padding moves arbitrarily)
        if self._index_uv is not None:
            moved = float(torch.where(valid[..., None], (uv.detach() - self._index_uv).abs(), 0.0).max())
        if moved > cfg.reselect_px:
            self._index = nearest_points(self.uv, uv, sigma2, valid, cfg.neighbours)
            self._index_uv = uv.detach().clone()
        return splat(self.uv, uv, zs, c.colour, sigma2, opacity, valid, cfg.tau, index=self._index)

    def predict(self, T_query_ref: Tensor) -> PatchPrediction:
        colour, alpha = self.render(T_query_ref)
        return PatchPrediction(uv=self.uv, colour=colour, mask=(alpha > self.settings.mask_alpha) & self.inside)

    def codes(self) -> None:
        return None

    def config(self) -> dict:
        return {"model": self.name, **asdict(self.settings), "n_points": self.clouds.n_points.tolist()}


def depth_patches(base: NerfelPatches, ref_image: Tensor,  # [3, H, W] in [0, 1]
                  depth_ref: np.ndarray,  # [H, W] metres, 0 = invalid
                  camera_ref: PinholeCamera, appearance: str, config: SplatConfig | None = None) -> SplatPatches:
    """The oracle's splat of the reference depth around the Nerfels' centres, on their query
    pixels, coloured by the reference (``appearance="reference"``) or by each Nerfel's own
    reference render (``"field"``; module docstring)."""
    if appearance not in APPEARANCES:
        raise ConfigError(f"depth_patches: appearance must be one of {', '.join(APPEARANCES)}, got {appearance!r}")
    cfg = config or SplatConfig(radius=float(base.render.radius), patch_size=base.size)
    if abs(cfg.radius - float(base.render.radius)) > 1e-12 or cfg.patch_size != base.size:
        raise ValueError("depth_patches: the splat's radius and patch size must be the Nerfels'")
    centres = base.T_ref_nerfel[:, :3, 3].numpy()
    sp = SplatPatches(ref_image, depth_ref, centres, camera_ref, base.camera, cfg)
    sp.uv, sp.inside = base.uv.clone(), base.inside.clone()  # the Nerfels' own query pixels
    if appearance == "field":
        col = nerfel_reference_colours(base, sp.clouds.points, sp.clouds.valid)
        sp.clouds = dataclasses.replace(sp.clouds, colour=col)
    return sp


__all__ = ["SplatConfig", "SplatPatches", "PointClouds", "depth_patches", "extract_clouds", "nearest_points", "splat",
           "splat_reference"]
