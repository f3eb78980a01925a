"""Patch models: what the photometric term of the joint optimisation compares.

A patch model answers one question, differentiably with respect to the pose: *at the
current ``T_query_ref``, which colour should the query image have at which query
pixels?*  ``predict(T_query_ref)`` returns a ``PatchPrediction`` with, for each of
``P`` patches and ``S = h * w`` samples per patch,

- ``uv [P, S, 2]``: query pixel coordinates (pixel centres at integers),
- ``colour [P, S, 3]``: the predicted colours in ``[0, 1]``,
- ``mask [P, S]``: which samples count (in front of the query camera, inside the
  query image where bilinear sampling is defined, and whatever the model needs).

The joint optimiser samples the query image bilinearly at ``uv`` and compares.  The
gradient reaches the pose through ``uv`` (the models here move fixed reference
colours around) or through ``colour`` (a Nerfel renderer evaluates its radiance
field on fixed query pixels); either fits the interface.

Two models need no trained network:

``ColourPatches`` (method ``colour``; the paper's "naive colour baseline"):
    each selected keypoint's 3D point is projected into the query; its footprint is
    the ``(2r+1) x (2r+1)`` query pixels at integer offsets ``[-r, r]^2`` from the
    projection, compared with the reference colours at the same offsets from the
    reference keypoint (``r = footprint_radius``, default 1: 3 x 3).  ``r = 0`` is the
    single keypoint colour of the paper; the few pixels around it widen the basin of
    the bilinear gradient from one pixel to about three.  The footprint only
    translates: no rotation, scale or perspective.

``PlanarPatches`` (method ``planar``; the paper's planar-patch ablation):
    a ``size x size`` patch (default 32) centred on the reference keypoint, on the
    plane through its 3D point orthogonal to the reference camera's optical axis
    (fronto-parallel, ``z = z_kp``).  Each patch pixel ``x`` (offsets
    ``(i - (size - 1) / 2)`` around the keypoint) is back-projected onto that plane,
    ``X = z_kp K_ref^-1 [x, 1]``, moved into the query, ``T_query_ref X``, and projected,
    giving ``uv``; its colour is the reference image sampled at ``x``.  This is the
    plane-induced homography ``H = K_q (R + t n^T / z_kp) K_ref^-1`` with ``n = [0, 0, 1]``
    applied to the patch grid (tested against ``cv2.warpPerspective``), written point
    by point so that it stays differentiable and needs no matrix inverse.  Mask: the
    reference pixel lies in the reference image, the plane point lies in front of the
    query camera, and ``uv`` lies inside the query image.  That is ``plane="fronto"``
    (the default, the paper's); ``plane="fit"`` puts the patch on the plane through the
    keypoint's 3D point whose normal fits the reference depth inside the patch (robust
    principal axis; fronto-parallel where the depth cannot say), and ``plane="depth"``
    puts every patch pixel at the reference depth map's own value (pixels without depth
    at the keypoint's).  On a slanted surface the fronto-parallel patch mis-models the
    warp and biases the pose even at the exact truth (docs/results.md §3.16).

Bilinear sampling (``sample_bilinear``) uses ``grid_sample(align_corners=True)`` with
``x = 2 u / (W - 1) - 1``, which puts pixel centres at integers as
``docs/conventions.md`` does; samples count as inside where all four neighbouring
pixel centres exist (``0 <= u <= W - 1``, ``0 <= v <= H - 1``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from nerfels.errors import ConfigError
from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.se3 import transform_points

# Points closer than this to the query camera's plane (metres) are not projected.
_MIN_Z = 1e-6


def image_tensor(rgb: np.ndarray,  # [H, W, 3] uint8 (or float in [0, 1])
                 dtype=torch.float64) -> Tensor:
    """``[3, H, W]`` float image in ``[0, 1]`` from an ``[H, W, 3]`` array."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or min(rgb.shape[:2]) < 2:
        raise ValueError(f"image must have shape [H, W, 3] with H, W >= 2, got {rgb.shape}")
    x = torch.from_numpy(np.ascontiguousarray(rgb)).to(dtype)
    if rgb.dtype == np.uint8:
        x = x / 255.0
    return x.permute(2, 0, 1).contiguous()


def inside_bilinear(uv: Tensor,  # [..., 2]
                    width: int, height: int) -> Tensor:
    """``[...]`` bool: ``uv`` has all four bilinear neighbours inside a ``width x height`` image."""
    u, v = uv[..., 0], uv[..., 1]
    return (u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1)


def sample_bilinear(image: Tensor,  # [C, H, W]
                    uv: Tensor,  # [..., 2]
                    ) -> tuple[Tensor, Tensor]:
    """Bilinear samples ``[..., C]`` of ``image`` at ``uv`` and ``inside [...]``.

    Differentiable with respect to ``image`` and ``uv``.  Outside the image the value
    is the border pixel's (clamped), so gradients stay finite; callers mask with
    ``inside``.
    """
    C, H, W = image.shape
    batch = uv.shape[:-1]
    grid = torch.stack([2 * uv[..., 0] / (W - 1) - 1, 2 * uv[..., 1] / (H - 1) - 1], -1)
    out = F.grid_sample(image[None].to(uv.dtype), grid.reshape(1, 1, -1, 2), mode="bilinear",
                        padding_mode="border", align_corners=True)  # [1, C, 1, N]
    return out[0, :, 0].transpose(0, 1).reshape(*batch, C), inside_bilinear(uv, W, H)


@dataclass(frozen=True, eq=False)
class PatchPrediction:
    """A patch model's answer at one pose (module docstring).

    ``uv [P, S, 2]``, ``colour [P, S, 3]``, ``mask [P, S]`` bool.
    """

    uv: Tensor  # [P, S, 2]
    colour: Tensor  # [P, S, 3]
    mask: Tensor  # [P, S]


@runtime_checkable
class PatchModel(Protocol):
    """What the joint optimiser needs from a photometric model.

    Attributes:
        name: short name (``"colour"``, ``"planar"``, ``"nerfels"``).
        patch_shape: ``(h, w)`` layout of the ``S = h * w`` samples of every patch,
            for displays (``PatchImages``).
        n_patches: ``P``.
    """

    name: str
    patch_shape: tuple[int, int]
    n_patches: int

    def predict(self, T_query_ref: Tensor) -> PatchPrediction:
        """Predictions at ``T_query_ref [4, 4]`` (float64, differentiable)."""
        ...

    def codes(self) -> Tensor | None:
        """Current latent codes ``[P, D]``, or None for models without codes."""
        ...

    def config(self) -> dict:
        """JSON-ready settings of the model (for ``StageStart.config``)."""
        ...


def _offsets(size: int, centred_half: bool) -> Tensor:
    """``[size * size, 2]`` (du, dv) offsets of a patch grid, rows (v) outer, u inner.

    ``centred_half``: offsets ``i - (size - 1) / 2`` (centred for even sizes too);
    else integer offsets ``i - size // 2``.
    """
    a = torch.arange(size, dtype=torch.float64)
    a = a - (size - 1) / 2 if centred_half else a - size // 2
    dv, du = torch.meshgrid(a, a, indexing="ij")
    return torch.stack([du.reshape(-1), dv.reshape(-1)], -1)


def _check_keypoints(xy_ref: np.ndarray, n_cols: int, what: str, other: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    xy = np.asarray(xy_ref, dtype=np.float64)
    o = np.asarray(other, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"xy_ref must have shape [P, 2], got {xy.shape}")
    if o.shape[:1] != (len(xy),) or (n_cols and o.shape[1:] != (n_cols,)) or (not n_cols and o.ndim != 1):
        want = f"[{len(xy)}, {n_cols}]" if n_cols else f"[{len(xy)}]"
        raise ValueError(f"{what} must have shape {want}, got {o.shape}")
    if not (np.isfinite(xy).all() and np.isfinite(o).all()):
        raise ValueError(f"xy_ref and {what} must be finite")
    return xy, o


class ColourPatches:
    """The naive colour baseline (module docstring).

    Args:
        ref_image: reference image ``[3, H, W]`` in ``[0, 1]`` (``image_tensor``).
        xy_ref: selected reference keypoints ``[P, 2]``.
        points_ref: their 3D points ``[P, 3]`` in the reference camera.
        camera_query: the query camera (image size for the mask).
        footprint_radius: ``r`` (footprint ``(2r+1)^2`` pixels).
    """

    name = "colour"

    def __init__(self, ref_image: Tensor, xy_ref: np.ndarray, points_ref: np.ndarray,
                 camera_query: PinholeCamera, footprint_radius: int = 1):
        if not (isinstance(footprint_radius, (int, np.integer)) and 0 <= footprint_radius <= 16):
            raise ConfigError(f"colour patches: footprint_radius must be an integer in [0, 16], got {footprint_radius!r}")
        xy, X = _check_keypoints(xy_ref, 3, "points_ref", points_ref)
        self.radius = int(footprint_radius)
        size = 2 * self.radius + 1
        self.patch_shape = (size, size)
        self.n_patches = len(xy)
        self.camera = camera_query
        self.offsets = _offsets(size, centred_half=False)  # [S, 2] integers
        self.points_ref = torch.from_numpy(X)  # [P, 3]
        ref_uv = torch.from_numpy(xy)[:, None, :] + self.offsets  # [P, S, 2]
        self.ref_colour, self.ref_inside = sample_bilinear(ref_image.to(torch.float64), ref_uv)  # [P, S, 3], [P, S]

    def predict(self, T_query_ref: Tensor) -> PatchPrediction:
        p = transform_points(T_query_ref, self.points_ref)  # [P, 3]
        centre, z = self.camera.project(p, eps=_MIN_Z)  # [P, 2], [P]
        uv = centre[:, None, :] + self.offsets  # [P, S, 2]
        mask = self.ref_inside & (z > _MIN_Z)[:, None] & inside_bilinear(uv, self.camera.width, self.camera.height)
        return PatchPrediction(uv=uv, colour=self.ref_colour, mask=mask)

    def codes(self) -> None:
        return None

    def config(self) -> dict:
        return {"model": self.name, "footprint_radius": self.radius}


PLANES = ("fronto", "depth", "fit")  # PlanarPatches' geometry
# plane="fit": depth samples farther than this fraction of the keypoint's depth from it do
# not inform the normal (another surface behind or in front), and a normal needs this many.
_FIT_REL_DEPTH = 0.1
_FIT_MIN_POINTS = 12


def _fitted_depths(depth: np.ndarray,  # [H, W]
                   ref_uv: Tensor,  # [P, S, 2] the patch pixels
                   centres: Tensor,  # [P, 3] the keypoints' 3D points
                   camera: PinholeCamera) -> Tensor:
    """``[P, S]`` z-depths of the patch pixels on the plane through each keypoint's 3D
    point whose normal fits the reference depth in the patch (``plane="fit"``): the
    smallest principal axis of the back-projected depth samples within
    ``_FIT_REL_DEPTH`` of the keypoint's depth, iterated once without the samples more
    than 3 robust sigmas off the plane.  Where too few samples are valid or the plane
    is seen edge-on, the fronto-parallel plane (the keypoint's depth)."""
    z_pix, ok = _nearest_depth(depth, ref_uv)  # [P, S]
    X = camera.unproject(ref_uv, z_pix)  # [P, S, 3]
    rays = camera.unproject(ref_uv, torch.ones_like(z_pix))  # [P, S, 3], z = 1
    out = centres[:, 2:3].expand(-1, ref_uv.shape[1]).clone()
    for p in range(len(centres)):
        c = centres[p]
        keep = ok[p] & ((z_pix[p] - c[2]).abs() <= _FIT_REL_DEPTH * c[2])
        n = None
        for _ in range(2):
            if int(keep.sum()) < _FIT_MIN_POINTS:
                n = None
                break
            Q = X[p][keep] - c
            n = torch.linalg.svd(Q - Q.mean(0), full_matrices=False).Vh[-1]
            dist = (X[p] - c) @ n  # [S] distance of every sample from the plane through c
            mad = dist[keep].abs().median()
            keep = keep & (dist.abs() <= max(3 * 1.4826 * float(mad), 1e-4 * float(c[2])))
        if n is None:
            continue
        denom = rays[p] @ n  # [S]
        z = (c @ n) / denom
        # edge-on or behind the camera, or far off the keypoint's depth: keep the fronto plane
        if bool((denom.abs() > 1e-3).all() & (z > 0.5 * c[2]).all() & (z < 2.0 * c[2]).all()):
            out[p] = z
    return out


def _nearest_depth(depth: np.ndarray,  # [H, W] metres (0 / non-finite: none)
                   uv: Tensor,  # [..., 2]
                   ) -> tuple[Tensor, Tensor]:
    """The depth map's value at the pixel nearest each ``uv`` and whether it is valid (``[...]``)."""
    d = torch.from_numpy(np.asarray(depth, dtype=np.float64))
    H, W = d.shape
    u = torch.round(uv[..., 0]).long()
    v = torch.round(uv[..., 1]).long()
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    z = d[v.clamp(0, H - 1), u.clamp(0, W - 1)]
    ok = inside & torch.isfinite(z) & (z > 0)
    return torch.where(ok, z, torch.ones_like(z)), ok


class PlanarPatches:
    """Fronto-parallel planar patches around the reference keypoints (module docstring).

    Args:
        ref_image: reference image ``[3, H, W]`` in ``[0, 1]``.
        xy_ref: selected reference keypoints ``[P, 2]``.
        depth_ref: their z-depths ``[P]`` (metres, > 0).
        camera_ref: the reference camera.
        camera_query: the query camera.
        size: patch side in reference pixels.
    """

    name = "planar"

    def __init__(self, ref_image: Tensor, xy_ref: np.ndarray, depth_ref: np.ndarray,
                 camera_ref: PinholeCamera, camera_query: PinholeCamera, size: int = 32,
                 plane: str = "fronto", ref_depth: np.ndarray | None = None):
        if not (isinstance(size, (int, np.integer)) and 1 <= size <= 256):
            raise ConfigError(f"planar patches: size must be an integer in [1, 256], got {size!r}")
        if plane not in PLANES:
            raise ConfigError(f"planar patches: plane must be one of {', '.join(PLANES)}, got {plane!r}")
        if plane != "fronto" and ref_depth is None:
            raise ConfigError(f"planar patches: plane={plane} needs the reference frame's depth map")
        xy, z = _check_keypoints(xy_ref, 0, "depth_ref", depth_ref)
        if not (z > 0).all():
            raise ValueError(f"depth_ref must be > 0, got {z}")
        self.size = int(size)
        self.plane = plane
        self.patch_shape = (self.size, self.size)
        self.n_patches = len(xy)
        self.camera = camera_query
        self.ref_uv = torch.from_numpy(xy)[:, None, :] + _offsets(self.size, centred_half=True)  # [P, S, 2]
        self.ref_colour, self.ref_inside = sample_bilinear(ref_image.to(torch.float64), self.ref_uv)
        zz = torch.from_numpy(z)[:, None].expand(-1, self.ref_uv.shape[1])  # [P, S]
        if plane == "depth":
            zz, ok = _nearest_depth(ref_depth, self.ref_uv)
            self.ref_inside = self.ref_inside & ok
            zz = torch.where(ok, zz, torch.from_numpy(z)[:, None].expand_as(zz))
        elif plane == "fit":
            centres = camera_ref.unproject(torch.from_numpy(xy), torch.from_numpy(z))  # [P, 3]
            zz = _fitted_depths(ref_depth, self.ref_uv, centres, camera_ref)
        self.points_ref = camera_ref.unproject(self.ref_uv, zz)  # [P, S, 3] on the fronto-parallel planes

    def predict(self, T_query_ref: Tensor) -> PatchPrediction:
        p = transform_points(T_query_ref, self.points_ref.reshape(-1, 3)).reshape(self.points_ref.shape)
        uv, zq = self.camera.project(p, eps=_MIN_Z)  # [P, S, 2], [P, S]
        mask = self.ref_inside & (zq > _MIN_Z) & inside_bilinear(uv, self.camera.width, self.camera.height)
        return PatchPrediction(uv=uv, colour=self.ref_colour, mask=mask)

    def codes(self) -> None:
        return None

    def config(self) -> dict:
        return {"model": self.name, "size": self.size, "plane": self.plane}


__all__ = [
    "PatchModel", "PatchPrediction", "ColourPatches", "PlanarPatches", "sample_bilinear", "inside_bilinear",
    "image_tensor",
]
