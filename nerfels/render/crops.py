"""Fixed-size crops of a frame around the projection of a Nerfel's sphere.

A crop is the square image region that covers the projected sphere of radius ``r_s``
around a Nerfel's canonical origin, resampled to ``S x S`` pixels.  It is a camera in
its own right: the frame's camera (same pose) with intrinsics scaled and shifted so
that its pixel centres are the resampling positions.  With the pixel-centre convention
of ``docs/conventions.md`` (pixel ``(u, v)`` covers ``[u - 0.5, u + 0.5]``), a region of
the frame spanning ``[u_c - h, u_c + h]`` mapped onto the crop span ``[-0.5, S - 0.5]``
gives, with ``s = S / (2 h)``,

    u' = s (u - u_c + h) - 0.5,   i.e.   fx' = s fx,   cx' = s (cx - u_c + h) - 0.5,

which is ``PinholeCamera.crop`` at top-left pixel ``u_c - h + 0.5`` followed by
``PinholeCamera.scale(s)``.  The centre of the crop, ``((S - 1) / 2, (S - 1) / 2)``,
is the projection of the sphere centre.

Resampling: RGB is bilinear.  A sphere 0.3 m across seen from a few metres covers
hundreds of pixels, so an ``S = 32`` crop shrinks it by 5-10x and plain bilinear
sampling would alias; with ``antialias`` the crop samples level ``L`` of a 2x2
box-filter pyramid (mip-mapping) chosen so that the sampling step there is between 1
and 2 level pixels.  Depth is nearest-neighbour from the full-resolution depth (never
averaged across depth edges), and the mask marks crop pixels whose back-projected depth
lies inside the sphere.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from nerfels.geometry import PinholeCamera
from nerfels.render.sampling import intersect_sphere

# The sphere must lie at least this far (metres) in front of the camera plane for its
# projection to be a bounded ellipse we can crop; closer observations are skipped.
MIN_SPHERE_CLEARANCE = 0.05


def sphere_bounds(
    center_cam: np.ndarray,  # [..., 3] sphere centres in the camera frame
    radius: float,
    camera: PinholeCamera,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Square pixel window around the projected centre that contains a sphere's projection.

    The extreme ``u`` of the projected sphere come from the planes ``x = m z`` through
    the camera centre tangent to the sphere: ``|x_c - m z_c| = r sqrt(1 + m^2)``, i.e.
    ``m = (x_c z_c +- r sqrt(x_c^2 + z_c^2 - r^2)) / (z_c^2 - r^2)`` and ``u = fx m + cx``
    (likewise for ``v``).  The projected centre is not the centre of the ellipse when
    the sphere is off-axis, so the half side is the largest distance from the projected
    centre to any of the four extremes.

    Returns:
        ``uv_center [..., 2]`` (projection of the centre), ``half [...]`` (half side of
        the square in pixels) and ``ok [...]``: the sphere lies entirely at
        ``z > MIN_SPHERE_CLEARANCE``.  ``half`` is NaN where not ok.
    """
    c = np.asarray(center_cam, dtype=np.float64)
    x, y, z = c[..., 0], c[..., 1], c[..., 2]
    r = float(radius)
    ok = z - r > MIN_SPHERE_CLEARANCE
    zs = np.where(ok, z, 1.0)
    denom = np.where(ok, zs**2 - r**2, 1.0)
    u_c = camera.fx * x / zs + camera.cx
    v_c = camera.fy * y / zs + camera.cy
    half = np.zeros_like(z)
    for coord, f in ((x, camera.fx), (y, camera.fy)):
        root = r * np.sqrt(np.maximum(coord**2 + zs**2 - r**2, 0.0))
        for sign in (1.0, -1.0):
            m = (coord * zs + sign * root) / denom
            # extreme minus projected centre: (f m + c) - (f coord / z + c)
            half = np.maximum(half, np.abs(f * (m - coord / zs)))
    half = np.where(ok, half, np.nan)
    return np.stack([u_c, v_c], -1), half, ok


def crop_intrinsics(
    camera: PinholeCamera,
    uv_center: np.ndarray,  # [M, 2]
    half: np.ndarray,  # [M]
    size: int,
) -> np.ndarray:
    """Intrinsics ``[M, 4]`` ``(fx, fy, cx, cy)`` of ``size x size`` crops of ``camera``.

    The crop spans ``[u_c - half, u_c + half] x [v_c - half, v_c + half]`` of the frame
    (see the module docstring for the formula).
    """
    uv_center = np.asarray(uv_center, dtype=np.float64)
    s = size / (2.0 * np.asarray(half, dtype=np.float64))
    return np.stack([
        s * camera.fx,
        s * camera.fy,
        s * (camera.cx - uv_center[:, 0] + half) - 0.5,
        s * (camera.cy - uv_center[:, 1] + half) - 0.5,
    ], -1)


def crop_camera(K_crop: np.ndarray, size: int) -> PinholeCamera:
    """The :class:`PinholeCamera` of one crop from its ``(fx, fy, cx, cy)`` row."""
    fx, fy, cx, cy = (float(k) for k in K_crop)
    return PinholeCamera(fx, fy, cx, cy, int(size), int(size))


def crop_pixel_centres(size: int) -> np.ndarray:
    """Pixel centres ``[S, S, 2]`` (u, v) of an ``S x S`` crop."""
    v, u = np.meshgrid(np.arange(size, dtype=np.float64), np.arange(size, dtype=np.float64), indexing="ij")
    return np.stack([u, v], -1)


def crop_surface_points(depth: np.ndarray,  # [S, S] z-depth (0 = invalid)
                        mask: np.ndarray,  # [S, S] bool, depth inside the sphere
                        K_crop: np.ndarray,  # [4] (fx, fy, cx, cy)
                        ) -> tuple[np.ndarray, np.ndarray]:
    """The crop's in-sphere surface points ``[n, 3]`` (float64, crop camera frame,
    row-major, ``geometry.depth.depth_to_points``) and which pixels they are ``[S, S]``."""
    from nerfels.geometry.depth import depth_to_points

    d = torch.as_tensor(np.asarray(depth, np.float64))
    pts, valid = depth_to_points(d, crop_camera(K_crop, d.shape[-1]))
    m = np.asarray(mask, bool) & valid.numpy()
    return pts.numpy()[m], m


def crop_to_frame_pixels(
    K_crop: np.ndarray,  # [M, 4]
    camera: PinholeCamera,
    size: int,
) -> np.ndarray:
    """Frame pixel coordinates ``[M, S, S, 2]`` of every crop pixel centre.

    Crop and frame share the camera pose, so the same ray passes through crop pixel
    ``u'`` and frame pixel ``u = fx (u' - cx') / fx' + cx``.
    """
    K_crop = np.asarray(K_crop, dtype=np.float64)
    g = crop_pixel_centres(size)  # [S, S, 2]
    fx, fy, cx, cy = (K_crop[:, i, None, None] for i in range(4))
    u = camera.fx * (g[None, ..., 0] - cx) / fx + camera.cx
    v = camera.fy * (g[None, ..., 1] - cy) / fy + camera.cy
    return np.stack([u, v], -1)


def box_pyramid(image: np.ndarray, levels: int) -> list[np.ndarray]:  # image: [H, W, C]
    """``levels + 1`` images: ``image`` as float32, then repeated 2x2 box averages.

    An odd last row/column is dropped before averaging, which leaves the camera of the
    level unchanged apart from the scale: level ``L`` has intrinsics
    ``camera.scale(2**-L)`` (pixel ``(u, v)`` of level ``L`` covers frame pixels
    ``[2^L u, 2^L (u + 1))``).
    """
    out = [np.asarray(image, dtype=np.float32)]
    for _ in range(levels):
        prev = out[-1]
        H, W = prev.shape[0] // 2, prev.shape[1] // 2
        if H == 0 or W == 0:
            break
        out.append(prev[: 2 * H, : 2 * W].reshape(H, 2, W, 2, -1).mean((1, 3)))
    return out


# The last few images' box pyramids (``cached_box_pyramid``): digest of the image -> levels.
_PYRAMID_CACHE: "OrderedDict[tuple, list[np.ndarray]]" = OrderedDict()
PYRAMID_CACHE_SIZE = 4
_PYRAMID_LOCK = threading.Lock()


def _image_digest(image: np.ndarray) -> tuple:
    """What a pyramid depends on: the image's shape, dtype and bytes (a content digest, so
    an image changed in place, or a new one at the same address, is a different key)."""
    a = np.ascontiguousarray(image)
    return (a.shape, a.dtype.str, hashlib.blake2b(memoryview(a).cast("B"), digest_size=16).digest())


def cached_box_pyramid(image: np.ndarray, levels: int) -> list[np.ndarray]:
    """``box_pyramid(image, levels)``, equal to it bit for bit, from a small cache keyed on
    the image's content (``_image_digest``; the ``PYRAMID_CACHE_SIZE`` latest images).

    ``extract_crops`` cuts one crop per call for an inversion's keypoints and again for
    every re-run of a pair (the memo's key is the crop), and the pyramid of the whole
    frame was its cost (≈12 ms a call on a 540 x 360 frame, docs/results.md §3.26).  The
    levels are read-only arrays shared between callers; a request for more levels than
    cached extends the entry.
    """
    key = _image_digest(image)
    with _PYRAMID_LOCK:
        hit = _PYRAMID_CACHE.get(key)
        # a cached pyramid serves a request for fewer levels, or one that stopped early (1 pixel)
        if hit is not None and (len(hit) > levels or min(hit[-1].shape[:2]) < 2):
            _PYRAMID_CACHE.move_to_end(key)
            return hit[: levels + 1]
    pyramid = box_pyramid(image, levels)
    if np.shares_memory(pyramid[0], image):  # a float32 image is its own level 0: keep the caller's writable
        pyramid[0] = pyramid[0].copy()
    for level in pyramid:
        level.setflags(write=False)
    with _PYRAMID_LOCK:
        _PYRAMID_CACHE[key] = pyramid
        _PYRAMID_CACHE.move_to_end(key)
        while len(_PYRAMID_CACHE) > PYRAMID_CACHE_SIZE:
            _PYRAMID_CACHE.popitem(last=False)
    return pyramid


def bilinear(image: np.ndarray,  # [H, W, C]
             uv: np.ndarray,  # [..., 2] pixel positions, centres at integers
             edge: str = "half") -> tuple[np.ndarray, np.ndarray]:
    """Bilinear samples ``[..., C]`` of ``image`` at ``uv`` and ``inside [...]``: the one
    numpy bilinear sampler (crops, the planar prediction ``planar_warp``).

    The interpolation between the four pixel centres around ``uv`` is the same for both
    edge rules; they differ in which positions count as inside:

    - ``edge="half"``: the whole image area; positions in the outer half pixel
      (``[-0.5, 0]``, ``[W - 1, W - 0.5]``) take the edge value;
    - ``edge="centres"``: only where all four neighbouring centres exist (``0 <= u <=
      W - 1``, ``0 <= v <= H - 1``), the rule of ``nerfels.solve.patches.sample_bilinear``.

    Samples outside (and at non-finite positions) are 0 with ``inside = False``.
    """
    if edge not in ("half", "centres"):
        raise ValueError(f"bilinear: edge must be 'half' or 'centres', got {edge!r}")
    H, W = image.shape[:2]
    u, v = uv[..., 0], uv[..., 1]
    m = 0.5 if edge == "half" else 0.0
    inside = np.isfinite(u) & np.isfinite(v) & (u >= -m) & (u <= W - 1 + m) & (v >= -m) & (v <= H - 1 + m)
    u = np.clip(np.where(inside, u, 0.0), 0.0, W - 1.0)
    v = np.clip(np.where(inside, v, 0.0), 0.0, H - 1.0)
    u0 = np.minimum(np.floor(u).astype(np.int64), max(W - 2, 0))
    v0 = np.minimum(np.floor(v).astype(np.int64), max(H - 2, 0))
    u1, v1 = np.minimum(u0 + 1, W - 1), np.minimum(v0 + 1, H - 1)
    a, b = (u - u0)[..., None], (v - v0)[..., None]
    out = ((1 - a) * (1 - b) * image[v0, u0] + a * (1 - b) * image[v0, u1]
           + (1 - a) * b * image[v1, u0] + a * b * image[v1, u1])
    return np.where(inside[..., None], out, 0.0), inside


def planar_warp(image: np.ndarray,  # [H, W, C] the source view (uint8, or float)
                K_src: np.ndarray,  # [3, 3]
                K_dst: np.ndarray,  # [3, 3]
                T_dst_src: np.ndarray,  # [4, 4] maps source-camera points into the destination camera
                plane_z: float,  # metres: the plane z = plane_z in the source camera (fronto-parallel)
                uv: np.ndarray,  # [..., 2] destination pixels (centres at integers)
                fill: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The planar-patch prediction (the paper's planar baseline): ``([..., C]`` colours,
    ``[...]`` bool valid``) that the plane ``z = plane_z`` of the source camera, textured
    with the source image, shows at destination pixels ``uv``.  The one numpy planar
    prediction (training validation's planar baseline, the viewer's planar column); the
    solver's ``nerfels.solve.patches.PlanarPatches`` is its forward, differentiable twin
    (source pixels moved onto the plane and into the destination), and
    ``tests/render/test_planar_warp.py`` checks the two agree.

    The destination ray ``r = K_dst^-1 [u, v, 1]`` meets the plane, moved into the source
    frame, at ``X = R^T (lambda r - t)`` with ``lambda = (z_p + (R^T t)_z) / (R^T r)_z``
    (the z row of ``R^T (lambda r - t) = z_p``); the source image is sampled there,
    at ``K_src X / z``, bilinearly (``bilinear(..., edge="centres")``).  Valid: the plane
    point lies in front of both cameras and its source pixel between the source's pixel
    centres; colours are 0 elsewhere.  With ``fill`` the source is surrounded by a
    one-pixel border of that colour instead (OpenCV's ``BORDER_CONSTANT``): a sample
    within a pixel of the source's edge blends with it, one farther out is ``fill``;
    ``valid`` is unchanged.  A uint8 image is scaled to [0, 1].
    """
    if not plane_z > 0:
        raise ValueError(f"plane_z must be > 0 metres (a plane in front of the source camera), got {plane_z}")
    img = np.asarray(image, np.float64)
    if np.asarray(image).dtype == np.uint8:
        img = img / 255.0
    T = np.asarray(T_dst_src, np.float64)
    R, t = T[:3, :3], T[:3, 3]
    uv = np.asarray(uv, np.float64)
    rays = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], -1) @ np.linalg.inv(np.asarray(K_dst, np.float64)).T
    rr = rays @ R  # [..., 3] R^T r (row form)
    Rt_t = R.T @ t
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (plane_z + Rt_t[2]) / rr[..., 2]
    X = lam[..., None] * rr - Rt_t  # [..., 3] in the source camera
    p = X @ np.asarray(K_src, np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = p[..., :2] / p[..., 2:]
    colours, inside = bilinear(img, xy, edge="centres")
    front = np.isfinite(lam) & (lam > 0) & (X[..., 2] > 0)
    valid = inside & front
    if fill is None:
        return np.where(valid[..., None], colours, 0.0), valid
    padded = np.pad(img, ((1, 1), (1, 1), (0, 0)), constant_values=float(fill))
    colours, near = bilinear(padded, xy + 1.0, edge="centres")
    return np.where((near & front)[..., None], colours, float(fill)), valid


def nearest(image: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-pixel samples of ``image [H, W, ...]`` at ``uv [..., 2]`` (0 outside)."""
    H, W = image.shape[:2]
    iu = np.floor(uv[..., 0] + 0.5).astype(np.int64)
    iv = np.floor(uv[..., 1] + 0.5).astype(np.int64)
    inside = (iu >= 0) & (iu < W) & (iv >= 0) & (iv < H)
    vals = image[np.clip(iv, 0, H - 1), np.clip(iu, 0, W - 1)]
    mask = inside.reshape(inside.shape + (1,) * (vals.ndim - inside.ndim))
    return np.where(mask, vals, 0).astype(image.dtype), inside


def mip_level(K_crop: np.ndarray, camera: PinholeCamera, max_level: int) -> np.ndarray:
    """Pyramid level ``[M]`` per crop: ``floor(log2(step))`` for a step of ``fx / fx'`` pixels."""
    step = camera.fx / np.asarray(K_crop, dtype=np.float64)[:, 0]
    level = np.floor(np.log2(np.maximum(step, 1.0)) + 1e-9).astype(np.int64)
    return np.clip(level, 0, max_level)


@dataclass(frozen=True, eq=False)
class Crops:
    """Crops of one frame (``M`` crops of ``S x S`` pixels).

    Attributes:
        rgb: ``[M, S, S, 3]`` uint8 (0 outside the frame).
        depth: ``[M, S, S]`` float32 z-depth in metres, nearest-neighbour (0 = invalid).
        mask: ``[M, S, S]`` bool, back-projected depth inside the sphere.
        K_crop: ``[M, 4]`` float64 crop intrinsics ``(fx, fy, cx, cy)``.
        T_nerfel_cam: ``[M, 4, 4]`` float64, the crop camera in the Nerfel's frame.
        level: ``[M]`` pyramid level the RGB was sampled from (0 = full resolution).
        ok: ``[M]`` bool, False where the sphere is not entirely in front of the camera
            (those rows are all zeros and must be dropped).
    """

    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    K_crop: np.ndarray
    T_nerfel_cam: np.ndarray
    level: np.ndarray
    ok: np.ndarray


def extract_crops(
    rgb: np.ndarray,  # [H, W, 3] uint8
    depth: np.ndarray,  # [H, W] float32 metres
    camera: PinholeCamera,
    T_world_cam: np.ndarray,  # [4, 4]
    T_world_nerfel: np.ndarray,  # [M, 4, 4]
    radius: float,
    size: int,
    antialias: bool = True,
    max_level: int = 4,
) -> Crops:
    """Crops of one frame around the spheres (radius ``radius``) at the Nerfels' origins."""
    M = len(T_world_nerfel)
    T_world_nerfel = np.asarray(T_world_nerfel, dtype=np.float64).reshape(M, 4, 4)
    T_world_cam = np.asarray(T_world_cam, dtype=np.float64)
    R_wc, t_wc = T_world_cam[:3, :3], T_world_cam[:3, 3]
    # T_nerfel_cam = inv(T_world_nerfel) @ T_world_cam, batched
    R_wn, t_wn = T_world_nerfel[:, :3, :3], T_world_nerfel[:, :3, 3]
    R_nw = np.swapaxes(R_wn, -1, -2)
    T_nerfel_cam = np.zeros((M, 4, 4))
    T_nerfel_cam[:, :3, :3] = R_nw @ R_wc
    T_nerfel_cam[:, :3, 3] = np.einsum("mij,mj->mi", R_nw, t_wc - t_wn)
    T_nerfel_cam[:, 3, 3] = 1.0
    # sphere centres (Nerfel origins) in the camera frame
    center_cam = (t_wn - t_wc) @ R_wc  # [M, 3] = R_wc^T (t_wn - t_wc)

    uv_c, half, ok = sphere_bounds(center_cam, radius, camera)
    S = int(size)
    rgb_out = np.zeros((M, S, S, 3), np.uint8)
    depth_out = np.zeros((M, S, S), np.float32)
    mask_out = np.zeros((M, S, S), bool)
    K_crop = np.zeros((M, 4))
    level = np.zeros(M, np.int64)
    idx = np.flatnonzero(ok)
    if len(idx):
        K_crop[idx] = crop_intrinsics(camera, uv_c[idx], half[idx], S)
        uv = crop_to_frame_pixels(K_crop[idx], camera, S)  # [m, S, S, 2] frame pixels
        level[idx] = mip_level(K_crop[idx], camera, max_level) if antialias else 0
        pyramid = cached_box_pyramid(rgb, int(level.max()))
        colour = np.zeros((len(idx), S, S, 3), np.float32)
        for L in np.unique(level[idx]):
            sel = level[idx] == L
            L = min(int(L), len(pyramid) - 1)
            # frame pixel u -> level-L pixel (u + 0.5) / 2^L - 0.5 (camera.scale(2^-L))
            uv_L = (uv[sel] + 0.5) / 2.0**L - 0.5
            colour[sel], _ = bilinear(pyramid[L], uv_L)
            level[idx[sel]] = L
        rgb_out[idx] = np.clip(np.round(colour), 0, 255).astype(np.uint8)
        z, _ = nearest(np.asarray(depth, np.float32), uv)
        z = np.where(np.isfinite(z) & (z > 0), z, 0.0).astype(np.float32)
        depth_out[idx] = z
        # back-project along the crop rays (z-depth is shared: same camera pose)
        g = crop_pixel_centres(S)
        Kc = K_crop[idx]
        x = (g[None, ..., 0] - Kc[:, 2, None, None]) / Kc[:, 0, None, None] * z
        y = (g[None, ..., 1] - Kc[:, 3, None, None]) / Kc[:, 1, None, None] * z
        p_cam = np.stack([x, y, z], -1)  # [m, S, S, 3]
        T = T_nerfel_cam[idx]
        p_n = np.einsum("mij,mhwj->mhwi", T[:, :3, :3], p_cam) + T[:, None, None, :3, 3]
        mask_out[idx] = (z > 0) & (np.linalg.norm(p_n, axis=-1) <= radius)
    return Crops(rgb_out, depth_out, mask_out, K_crop, T_nerfel_cam, level, ok)


# Classes of a crop's pixels by their RGB-D measurement and the sphere (training draws
# INSIDE and FREE; the inversion fits the same two): nerfels.train.autodecoder's docstring.
INSIDE, FREE, OCCLUDED, NO_DEPTH, MISS = 0, 1, 2, 3, 4


def classify_pixels(rays_o: Tensor,  # [..., 3] z = 1 camera directions in the Nerfel frame
                    rays_d: Tensor,  # [..., 3]
                    depth: Tensor,  # [...] camera z-depth in metres, 0 = invalid
                    mask: Tensor,  # [...] bool, back-projected depth inside the sphere
                    radius: float) -> Tensor:
    """Pixel classes ``[...]`` (``INSIDE``, ``FREE``, ``OCCLUDED``, ``NO_DEPTH``, ``MISS``; ``nerfels.train.autodecoder``).

    ``mask`` is authoritative for ``INSIDE`` (it is the mining's in-sphere test); the
    others compare the depth with the ray's sphere entry and exit ``t`` (= z-depth).
    """
    near, far, hit = intersect_sphere(rays_o.double(), rays_d.double(), radius)
    z = depth.double()
    cls = torch.full(depth.shape, MISS, dtype=torch.uint8)
    cls[hit & ~(z > 0)] = NO_DEPTH
    cls[hit & (z > 0) & (z < near)] = OCCLUDED
    cls[hit & (z > 0) & (z > far)] = FREE
    cls[mask] = INSIDE
    # a masked pixel on a grazing ray with no sampled interval cannot be rendered
    cls[mask & ~hit] = MISS
    return cls
