"""Synthetic RGB-D sequences with exact ground truth, written in the 7-Scenes layout.

A :class:`Scene` is one triangle mesh whose faces carry, per corner, texel coordinates
into a texture (or an RGB colour), so a surface point's albedo is a fixed function of
its position. It is rendered by ray casting with Embree (one call per frame), exactly:

* the ray through pixel ``(u, v)`` (pixel centres at integer coordinates) has direction
  ``R_world_cam @ K^-1 [u, v, 1]``, whose camera-frame z is 1, so the hit's ray
  parameter *is* its z-depth;
* Embree (float32) only says which triangle a ray hits first; the hit point, its depth
  and barycentric coordinates are then recomputed in float64 from that triangle's plane;
* colour = albedo (bilinear texture lookup at the interpolated texel coordinates, or the
  interpolated corner colours) times ``ambient + (1 - ambient) |n . l|`` with ``l`` the
  direction to a point light: view-independent, two-sided Lambertian, no shadows;
* normals are the triangles' geometric normals, in the camera frame, turned to face the
  camera;
* ``supersample = N`` (default 1) antialiases the colour only: each pixel's colour is the
  mean of ``N x N`` rays on a regular grid inside the pixel, at offsets
  ``(k + 0.5) / N - 0.5`` (``k = 0 .. N - 1``) from its centre in u and in v (a box filter over
  the pixel's square, :func:`subpixel_offsets`), rounded to uint8 once; depth and normals
  stay those of the pixel centre's ray, exact. ``N = 1`` is one ray through the centre
  (point-sampled colour: textures finer than a pixel alias), the same images bit for bit
  as before the option existed.

Default scene (:func:`build_room`): a procedural room from ``nerfels.data.synth_room``
(world ``+z`` up, floor ``z = 0``), textured with images bundled in scikit-image, seen
from a closed smooth trajectory (:func:`room_trajectory`). ``write_synthetic_sequence``
with a mesh file renders that mesh instead, along an orbit (:func:`orbit_trajectory`).

Files written per frame: ``frame-XXXXXX.color.png`` (uint8 RGB), ``.depth.png`` (uint16
millimetres, 0 = no hit or beyond 65.534 m), ``.pose.txt`` (``T_world_cam``, ``%.9f``),
``.normal.npy`` (float16 ``[H, W, 3]``, camera frame, 0 where no hit); once per sequence
``camera-intrinsics.txt`` (3x3) and ``scene.json`` (how it was made).
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from nerfels._config import check_fields
from nerfels.errors import ConfigError, DatasetError, NerfelsError
from nerfels.jsonio import dumps

GENERATOR = "nerfels.synth"
GENERATOR_VERSION = 1
SCENE_FILE = "scene.json"
MAX_DEPTH_MM = 65534  # 65535 means "invalid" to 7-Scenes readers


INT_FIELDS = ("seed", "frames", "width", "height", "n_objects", "n_photos", "supersample")  # SynthConfig's integers


@dataclass(frozen=True)
class SynthConfig:
    """How to make a synthetic sequence.

    Attributes:
        seed: seeds the room layout, its textures' offsets and the trajectory's phase.
        frames: number of frames on the closed trajectory. Default 60: frames 10 apart
            are a median 20-30 degrees (10-50) and 0.5-0.7 m apart, and about 80% of
            such pairs overlap 40-80% (measured on seeds 0-2).
        width, height: image size in pixels.
        hfov_deg: horizontal field of view; the default gives fx = fy = 525 at 640 px,
            like a Kinect colour camera. The principal point is the image centre,
            ``((W - 1) / 2, (H - 1) / 2)`` in the pixel-centre convention.
        ambient: share of light that does not depend on the surface's orientation.
        n_objects: pieces of furniture to place (fewer if they do not fit).
        n_photos: framed photographs to hang on the walls.
        yaw_amplitude_deg: the look-at target drifts sideways so that the heading
            swings by about this much either side of the room's view axis per loop.
        pitch_deg: mean pitch (negative looks down).
        mesh_up: the up axis of a ``--mesh`` model ("x", "y" or "z") the orbit turns about.
        supersample: colour rays per pixel along each axis (1-16): the colour is the mean of
            ``supersample^2`` rays on a regular sub-pixel grid (box filter, see the module
            docstring); depth and normals are always the pixel centre's ray. 1 (default):
            point-sampled colour. The cost grows as ``supersample^2``.
    """

    seed: int = 0
    frames: int = 60
    width: int = 640
    height: int = 480
    hfov_deg: float = 62.71
    ambient: float = 0.35
    n_objects: int = 10
    n_photos: int = 7
    yaw_amplitude_deg: float = 30.0
    pitch_deg: float = -12.0
    mesh_up: str = "z"
    supersample: int = 1

    def __post_init__(self) -> None:
        # The integer fields take Python and numpy integers (np.int64 from an array, as
        # render_frame does) and keep them as Python ints, so that scene.json holds plain
        # numbers; never a bool (an int to Python: True was taken and written as true) nor
        # a float (frames=2.5 was taken).
        for name in INT_FIELDS:
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool):  # (np.bool_ is no np.integer)
                raise ConfigError(f"SynthConfig.{name} must be "
                                  f"{'an integer in [1, 16]' if name == 'supersample' else 'an integer'}, "
                                  f"got {value!r}")
            object.__setattr__(self, name, int(value))
        checks = [
            ("frames", self.frames >= 1, "at least 1"),
            ("width", self.width >= 8, "at least 8"),
            ("height", self.height >= 8, "at least 8"),
            ("hfov_deg", 5.0 <= self.hfov_deg <= 150.0, "in [5, 150]"),
            ("ambient", 0.0 <= self.ambient <= 1.0, "in [0, 1]"),
            ("n_objects", self.n_objects >= 0, ">= 0"),
            ("n_photos", self.n_photos >= 0, ">= 0"),
            ("yaw_amplitude_deg", 0.0 <= self.yaw_amplitude_deg <= 180.0, "in [0, 180]"),
            ("pitch_deg", -80.0 <= self.pitch_deg <= 80.0, "in [-80, 80]"),
            ("mesh_up", self.mesh_up in ("x", "y", "z"), "one of x, y, z"),
            ("seed", 0 <= self.seed < 2**63, "in [0, 2^63)"),
            ("supersample", 1 <= self.supersample <= 16, "an integer in [1, 16]"),
        ]
        check_fields(self, checks)

    @property
    def K(self) -> np.ndarray:
        """Intrinsics ``[3, 3]``: square pixels, principal point at the image centre."""
        f = (self.width / 2) / np.tan(np.radians(self.hfov_deg) / 2)
        return np.array([[f, 0.0, (self.width - 1) / 2], [0.0, f, (self.height - 1) / 2], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class Scene:
    """A textured triangle mesh ready for ray casting.

    Attributes:
        triangles: corner positions ``[F, 3, 3]`` (float64, world metres).
        face_texture: texture index per face ``[F]`` (int32), -1 where the face uses
            ``face_color`` instead.
        face_uv: texel coordinates per corner ``[F, 3, 2]`` (x = column, y = row, texel
            centres at integers); textures repeat outside ``[0, S)``.
        face_color: RGB albedo per corner ``[F, 3, 3]`` in ``[0, 1]`` (used where
            ``face_texture == -1``).
        face_tint: RGB multiplier of the texture per face ``[F, 3]``.
        textures: ``[T, S, S, 3]`` uint8 RGB (T may be 0); uint8 because sampling is
            bound by memory traffic.
        texture_names: one name per texture.
        light_position: the point light ``[3]`` (world).
        ambient: see ``SynthConfig.ambient``.
        description: JSON-able account of what the scene is (goes into scene.json).
    """

    triangles: np.ndarray  # [F, 3, 3]
    face_texture: np.ndarray  # [F]
    face_uv: np.ndarray  # [F, 3, 2]
    face_color: np.ndarray  # [F, 3, 3]
    face_tint: np.ndarray  # [F, 3]
    textures: np.ndarray  # [T, S, S, 3]
    texture_names: tuple[str, ...]
    light_position: np.ndarray  # [3]
    ambient: float
    description: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        F = len(self.triangles)
        shapes = {
            "triangles": (self.triangles, (F, 3, 3)), "face_texture": (self.face_texture, (F,)),
            "face_uv": (self.face_uv, (F, 3, 2)), "face_color": (self.face_color, (F, 3, 3)),
            "face_tint": (self.face_tint, (F, 3)),
        }
        for name, (arr, shape) in shapes.items():
            if arr.shape != shape:
                raise ValueError(f"Scene.{name} has shape {arr.shape}, expected {shape}")
        if F == 0:
            raise ValueError("Scene has no triangles")
        if self.textures.ndim != 4 or self.textures.shape[-1] != 3 or self.textures.dtype != np.uint8:
            raise ValueError(f"Scene.textures is {self.textures.dtype} {self.textures.shape}, expected uint8 [T, S, S, 3]")
        if self.face_texture.max() >= len(self.textures):
            raise ValueError(f"Scene.face_texture refers to texture {self.face_texture.max()} of {len(self.textures)}")

    @functools.cached_property
    def _geometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(unit normals ``[F, 3]``, barycentric dual basis ``[F, 2, 3]``, non-degenerate ``[F]``)."""
        e1 = self.triangles[:, 1] - self.triangles[:, 0]
        e2 = self.triangles[:, 2] - self.triangles[:, 0]
        n = np.cross(e1, e2)
        norm = np.linalg.norm(n, axis=1)
        ok = norm > 1e-12
        n = n / np.where(ok, norm, 1.0)[:, None]
        # p - v0 = b1 e1 + b2 e2  =>  b1 = (p - v0) . g1, b2 = (p - v0) . g2 (dual basis).
        d00, d01, d11 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
        den = np.where(ok, d00 * d11 - d01**2, 1.0)[:, None]
        g1 = (d11[:, None] * e1 - d01[:, None] * e2) / den
        g2 = (d00[:, None] * e2 - d01[:, None] * e1) / den
        return n, np.stack([g1, g2], axis=1), ok

    @functools.cached_property
    def _affine(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-face affine maps for the fast path, structure-of-arrays.

        Returns (``N [3, F]`` unit normals, ``A [3, 3, F]``, ``a [3, F]``) where, for a
        point ``p`` on face f, ``A[:, :, f] @ p + a[:, f]`` is its texel position
        ``(x, y, 0)`` on a textured face or its RGB albedo on a coloured face: barycentric
        interpolation of the corner attributes, folded into one affine map per face.
        """
        normals, dual, _ = self._geometry
        v0 = self.triangles[:, 0]
        attr = np.zeros((len(v0), 3, 3))  # [F, corner, attribute]
        textured = self.face_texture >= 0
        attr[textured, :, :2] = self.face_uv[textured]
        attr[~textured] = self.face_color[~textured]
        # attr(p) = attr0 + b1 (attr1 - attr0) + b2 (attr2 - attr0), b_k = (p - v0) . g_k
        d1, d2 = attr[:, 1] - attr[:, 0], attr[:, 2] - attr[:, 0]  # [F, 3]
        A = d1[:, :, None] * dual[:, 0, None, :] + d2[:, :, None] * dual[:, 1, None, :]  # [F, 3, 3]
        a = attr[:, 0] - np.einsum("fij,fj->fi", A, v0)
        return np.ascontiguousarray(normals.T), np.ascontiguousarray(A.transpose(1, 2, 0)), np.ascontiguousarray(a.T)

    @functools.cached_property
    def _intersector(self) -> "_EmbreeFirstHit":
        return _EmbreeFirstHit(self.triangles)

    @property
    def bounds(self) -> np.ndarray:
        """Axis-aligned bounds ``[2, 3]`` (min, max) of all triangles."""
        pts = self.triangles.reshape(-1, 3)
        return np.stack([pts.min(0), pts.max(0)])


class _EmbreeFirstHit:
    """Embree (via embreex) first-hit queries over triangles ``[F, 3, 3]``: which face each ray hits.

    Used directly rather than through trimesh's wrapper, which costs 3x Embree's own time
    in float64 copies and direction normalisation. Like that wrapper, vertices are shifted
    to the scene's corner and scaled to ~100 units before the cast to float32, so that
    float32 keeps sub-millimetre resolution; only the face index is used downstream.
    """

    def __init__(self, triangles: np.ndarray):
        try:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh
        except ImportError as exc:  # trimesh's pure-python fallback is ~100x slower: refuse it
            raise NerfelsError(f"synthetic rendering needs embreex (Embree ray casting): {exc}") from None
        pts = triangles.reshape(-1, 3)
        self.origin = pts.min(axis=0)
        self.scale = 100.0 / max(float(np.ptp(pts, axis=0).max()), 1e-9)
        self.scene = rtcore_scene.EmbreeScene()
        F = len(triangles)
        self._mesh = TriangleMesh(
            scene=self.scene,
            vertices=((pts - self.origin) * self.scale).astype(np.float32),
            indices=np.arange(3 * F, dtype=np.int32).reshape(F, 3),
        )
        # Embree builds its BVH on the first query: make that happen here, in one thread.
        self.first_hit(np.zeros(3), np.array([[0.0, 0.0, 1.0]]))

    def first_hit(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Face index ``[N]`` (int64, -1 = miss) of rays ``origins [N, 3]`` (or one ``[3]``), ``directions [N, 3]``."""
        directions = np.ascontiguousarray(directions, dtype=np.float32)
        o = ((np.asarray(origins, np.float64) - self.origin) * self.scale).astype(np.float32)
        o = np.ascontiguousarray(np.broadcast_to(o, directions.shape))
        return np.asarray(self.scene.run(o, directions), np.int64)


@dataclass(frozen=True, eq=False)
class RayHits:
    """First hits of a batch of N rays (float64; zeros where ``face == -1``).

    ``t`` is the ray parameter: the hit is ``origin + t * direction`` (for camera rays
    with unit camera-z directions, ``t`` is the z-depth).
    """

    face: np.ndarray  # [N] int, -1 = miss
    t: np.ndarray  # [N]
    points: np.ndarray  # [N, 3] world
    normals: np.ndarray  # [N, 3] world, unit, facing the ray's origin
    colors: np.ndarray  # [N, 3] shaded RGB in [0, 1]


def _sample_bilinear(textures: np.ndarray, tex: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear, repeating lookup of ``textures [T, S, S, 3]`` (uint8) at texels ``xy [N, 2]`` of textures ``tex [N]``.

    Texel ``(i, j)`` (row, column) has its centre at ``xy = (j, i)``. Returns float32
    ``[N, 3]`` in ``[0, 1]``.
    """
    T, Hs, Ws, _ = textures.shape
    flat = textures.reshape(-1, 3)
    x0f, y0f = np.floor(xy[:, 0]), np.floor(xy[:, 1])
    fx = (xy[:, 0] - x0f).astype(np.float32)[:, None]
    fy = (xy[:, 1] - y0f).astype(np.float32)[:, None]
    x0, y0 = np.mod(x0f, Ws).astype(np.int64), np.mod(y0f, Hs).astype(np.int64)
    x1, y1 = x0 + 1, y0 + 1
    x1[x1 == Ws] = 0
    y1[y1 == Hs] = 0
    row0 = tex.astype(np.int64) * (Hs * Ws) + y0 * Ws
    row1 = row0 + (y1 - y0) * Ws
    top = flat[row0 + x0].astype(np.float32)
    top += (flat[row0 + x1] - top) * fx
    bottom = flat[row1 + x0].astype(np.float32)
    bottom += (flat[row1 + x1] - bottom) * fx
    top += (bottom - top) * fy
    return top * np.float32(1 / 255)


def shade_points(scene: Scene, face: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Shaded colour ``[N, 3]`` in ``[0, 1]`` of ``points [N, 3]`` lying on faces ``face [N]`` (all hits).

    A function of the surface point alone (not of the viewer): this is what makes the
    colours of co-visible pixels agree exactly between views.
    """
    normals, dual, _ = scene._geometry
    w = points - scene.triangles[face, 0]
    b1 = np.einsum("nk,nk->n", w, dual[face, 0])[:, None]
    b2 = np.einsum("nk,nk->n", w, dual[face, 1])[:, None]
    albedo = np.empty_like(points)
    tex = scene.face_texture[face]
    textured = tex >= 0
    if textured.any():
        uv = scene.face_uv[face[textured]]  # [n, 3, 2]
        xy = uv[:, 0] + b1[textured] * (uv[:, 1] - uv[:, 0]) + b2[textured] * (uv[:, 2] - uv[:, 0])
        albedo[textured] = _sample_bilinear(scene.textures, tex[textured], xy) * scene.face_tint[face[textured]]
    if (~textured).any():
        c = scene.face_color[face[~textured]]
        albedo[~textured] = c[:, 0] + b1[~textured] * (c[:, 1] - c[:, 0]) + b2[~textured] * (c[:, 2] - c[:, 0])
    to_light = scene.light_position - points
    to_light /= np.linalg.norm(to_light, axis=1, keepdims=True)
    lambert = np.abs(np.einsum("nk,nk->n", normals[face], to_light))[:, None]  # two-sided
    return np.clip(albedo * (scene.ambient + (1 - scene.ambient) * lambert), 0.0, 1.0)


def cast_rays(scene: Scene, origins: np.ndarray, directions: np.ndarray) -> RayHits:
    """First hits of rays ``origins [N, 3]`` + t ``directions [N, 3]`` (t > 0) with the scene.

    The straightforward path (the reference for ``_cast_from_point``, which renders
    frames): one Embree call finds the triangle; the hit is then intersected again in
    float64 with that triangle's plane, so depths are exact to ~1e-12 m and not limited
    by Embree's float32.
    """
    origins = np.asarray(origins, np.float64).reshape(-1, 3)
    directions = np.asarray(directions, np.float64).reshape(-1, 3)
    if origins.shape != directions.shape:
        raise ValueError(f"origins {origins.shape} and directions {directions.shape} differ")
    N = len(origins)
    face = scene._intersector.first_hit(origins, directions)
    normals, _, ok = scene._geometry
    face[face >= 0] = np.where(ok[face[face >= 0]], face[face >= 0], -1)
    hit = face >= 0
    f = face[hit]
    o, d, n = origins[hit], directions[hit], normals[f]
    denom = np.einsum("nk,nk->n", d, n)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hit = np.einsum("nk,nk->n", scene.triangles[f, 0] - o, n) / denom
    # A ray grazing its triangle can give a meaningless plane intersection: drop it.
    good = np.isfinite(t_hit) & (t_hit > 0) & (np.abs(denom) > 1e-12)
    hit_idx = np.flatnonzero(hit)
    face[hit_idx[~good]] = -1
    hit_idx, f, o, d, t_hit, denom = hit_idx[good], f[good], o[good], d[good], t_hit[good], denom[good]
    pts = o + t_hit[:, None] * d
    nrm = n[good] * -np.sign(denom)[:, None]  # face the ray's origin
    out_t, out_p, out_n, out_c = np.zeros(N), np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3))
    out_t[hit_idx], out_p[hit_idx], out_n[hit_idx] = t_hit, pts, nrm
    out_c[hit_idx] = shade_points(scene, f, pts)
    return RayHits(face=face, t=out_t, points=out_p, normals=out_n, colors=out_c)


def cast_rays_brute_force(scene: Scene, origins: np.ndarray, directions: np.ndarray, chunk: int = 256) -> RayHits:
    """Slow reference for ``cast_rays``: every ray against every triangle (Moller-Trumbore, float64).

    No Embree, no acceleration structure; ``O(N F)`` work, for tests on a few hundred rays.
    """
    origins = np.asarray(origins, np.float64).reshape(-1, 3)
    directions = np.asarray(directions, np.float64).reshape(-1, 3)
    v0 = scene.triangles[:, 0]
    e1, e2 = scene.triangles[:, 1] - v0, scene.triangles[:, 2] - v0  # [F, 3]
    face = np.full(len(origins), -1, np.int64)
    best = np.full(len(origins), np.inf)
    for s in range(0, len(origins), chunk):
        o, d = origins[s:s + chunk, None], directions[s:s + chunk, None]  # [n, 1, 3]
        pvec = np.cross(d, e2)  # [n, F, 3]
        det = (e1 * pvec).sum(-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tvec = o - v0
            b1 = (tvec * pvec).sum(-1) * inv
            qvec = np.cross(tvec, e1)
            b2 = (d * qvec).sum(-1) * inv
            t = (e2 * qvec).sum(-1) * inv
        ok = (np.abs(det) > 1e-15) & (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (t > 0)
        t = np.where(ok, t, np.inf)
        face[s:s + chunk] = np.where(np.isfinite(t.min(1)), t.argmin(1), -1)
        best[s:s + chunk] = t.min(1)
    hit = face >= 0
    N = len(origins)
    out_t, out_p, out_n, out_c = np.zeros(N), np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3))
    out_t[hit] = best[hit]
    out_p[hit] = origins[hit] + best[hit, None] * directions[hit]
    n = scene._geometry[0][face[hit]]
    out_n[hit] = n * -np.sign((n * directions[hit]).sum(1))[:, None]
    out_c[hit] = shade_points(scene, face[hit], out_p[hit])
    return RayHits(face=face, t=out_t, points=out_p, normals=out_n, colors=out_c)


def _cast_from_point(scene: Scene, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, ...]:
    """Fast ``cast_rays`` for rays sharing one ``origin [3]``, directions ``dirs [3, N]`` (SoA).

    Same numbers as ``cast_rays`` (tested), but everything that depends only on the face
    and the common origin is computed per face, and per-hit work is on contiguous rows.
    Returns (face ``[N]``, t ``[N]``, normals facing the origin ``[3, N]``, colours ``[3, N]``),
    zeros where ``face == -1``.
    """
    N = dirs.shape[1]
    nrm_f, A_f, a_f = scene._affine
    _, _, ok = scene._geometry
    face = scene._intersector.first_hit(origin, dirs.T)
    hit = face >= 0
    hit[hit] = ok[face[hit]]
    idx = np.flatnonzero(hit)
    f, d = face[idx], dirs[:, idx]
    n = nrm_f[:, f]  # [3, M]
    # Plane n . p = n . v0 of face f: t = (n . v0 - n . o) / (n . d), numerator per face.
    num_f = np.einsum("if,if->f", nrm_f, scene.triangles[:, 0].T) - origin @ nrm_f
    denom = n[0] * d[0] + n[1] * d[1] + n[2] * d[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num_f[f] / denom
    good = np.isfinite(t) & (t > 0) & (np.abs(denom) > 1e-12)
    if not good.all():
        idx, f, d, n, t, denom = idx[good], f[good], d[:, good], n[:, good], t[good], denom[good]
    p = origin[:, None] + t * d  # [3, M]
    # Attributes (texel xy or albedo) = A p + a, per face: A o + a folded per face too.
    base_f = np.einsum("ijf,j->if", A_f, origin) + a_f  # [3, F]
    Af = A_f[:, :, f]  # [3, 3, M]
    attr = base_f[:, f] + t * (Af[:, 0] * d[0] + Af[:, 1] * d[1] + Af[:, 2] * d[2])  # [3, M]
    tex = scene.face_texture[f]
    albedo = attr.copy()
    textured = tex >= 0
    if textured.any():
        col = _sample_bilinear(scene.textures, tex[textured], attr[:2, textured].T) * scene.face_tint[f[textured]]
        albedo[:, textured] = col.T
    to_light = scene.light_position[:, None] - p
    lambert = np.abs(n[0] * to_light[0] + n[1] * to_light[1] + n[2] * to_light[2]) / np.sqrt(
        to_light[0] ** 2 + to_light[1] ** 2 + to_light[2] ** 2)
    color = np.clip(albedo * (scene.ambient + (1 - scene.ambient) * lambert), 0.0, 1.0)
    out_face = np.full(N, -1, np.int64)
    out_t, out_n, out_c = np.zeros(N), np.zeros((3, N)), np.zeros((3, N))
    out_face[idx], out_t[idx] = f, t
    out_n[:, idx] = n * -np.sign(denom)
    out_c[:, idx] = color
    return out_face, out_t, out_n, out_c


@functools.lru_cache(maxsize=8)
def _camera_directions(K_bytes: bytes, width: int, height: int) -> np.ndarray:
    """Camera-frame directions ``K^-1 [u, v, 1]`` of every pixel centre, ``[3, H * W]`` (cached)."""
    K_inv = np.linalg.inv(np.frombuffer(K_bytes, np.float64).reshape(3, 3))
    v, u = np.mgrid[0:height, 0:width]
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)]).astype(np.float64)
    d = K_inv @ pix
    d.setflags(write=False)
    return d


def camera_rays(K: np.ndarray, T_world_cam: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rays (origins ``[N, 3]``, directions ``[N, 3]``) through pixel positions ``uv [N, 2]``.

    Directions are ``R_world_cam @ K^-1 [u, v, 1]``: unit z in the camera, so the ray
    parameter of a hit is its z-depth.
    """
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    d_cam = np.concatenate([uv, np.ones((len(uv), 1))], axis=1) @ np.linalg.inv(K).T
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    return np.broadcast_to(t, d_cam.shape).copy(), d_cam @ R.T


def pixel_grid(width: int, height: int) -> np.ndarray:
    """Pixel centres ``[H * W, 2]`` as (u, v), row-major (``img[v, u]`` order)."""
    v, u = np.mgrid[0:height, 0:width]
    return np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)


def subpixel_offsets(supersample: int) -> np.ndarray:
    """Offsets ``[N * N, 2]`` (du, dv) from a pixel's centre of a regular ``N x N`` grid inside
    the pixel's square ``[-0.5, 0.5)^2``: ``(k + 0.5) / N - 0.5`` for ``k = 0 .. N - 1``, v outer.
    Their mean is 0, so the grid is centred on the pixel centre (integer coordinates);
    ``N = 1`` is the centre alone."""
    n = int(supersample)
    if n < 1:
        raise ValueError(f"supersample must be at least 1, got {supersample}")
    k = (np.arange(n) + 0.5) / n - 0.5
    dv, du = np.meshgrid(k, k, indexing="ij")
    return np.stack([du.ravel(), dv.ravel()], axis=1)


def subpixel_directions(K: np.ndarray, width: int, height: int, supersample: int) -> list[np.ndarray]:
    """Camera-frame directions ``[3, H * W]`` of every pixel, one array per sub-pixel offset of
    :func:`subpixel_offsets`: ``K^-1 [u + du, v + dv, 1]`` (camera z stays 1). With
    ``supersample = 1`` the one array is the pixel centres' ``K^-1 [u, v, 1]`` itself."""
    K = np.asarray(K, np.float64)
    centre = _camera_directions(K.tobytes(), int(width), int(height))
    if supersample == 1:
        return [centre]
    K_inv = np.linalg.inv(K)
    # K^-1 [u + du, v + dv, 1] = K^-1 [u, v, 1] + K^-1 [du, dv, 0]: one shift per offset.
    return [centre + (K_inv @ np.array([du, dv, 0.0]))[:, None] for du, dv in subpixel_offsets(supersample)]


def render_frame(
    scene: Scene, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int, supersample: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render one view.

    Args:
        K: intrinsics ``[3, 3]``; T_world_cam: camera-to-world pose ``[4, 4]``.
        supersample: N: the colour is the mean of N x N rays on a regular grid inside each
            pixel (box filter, :func:`subpixel_offsets`), rounded once; 1 (default) is the
            centre ray alone. Depth and normals are the centre ray's whatever N.

    Returns:
        rgb ``[H, W, 3]`` uint8, depth ``[H, W]`` float32 z-depth in metres (0 = no hit),
        normals ``[H, W, 3]`` float32 unit camera-frame normals facing the camera
        (0 where no hit).
    """
    K = np.asarray(K, np.float64)
    T_world_cam = np.asarray(T_world_cam, np.float64)
    if K.shape != (3, 3) or T_world_cam.shape != (4, 4):
        raise ValueError(f"K must be [3, 3] and T_world_cam [4, 4], got {K.shape} and {T_world_cam.shape}")
    if not (isinstance(supersample, (int, np.integer)) and supersample >= 1):
        raise ValueError(f"supersample must be an integer >= 1, got {supersample!r}")
    R, origin = T_world_cam[:3, :3], T_world_cam[:3, 3].copy()
    dirs = R @ _camera_directions(K.tobytes(), int(width), int(height))  # [3, H * W] world
    face, t, normals, colors = _cast_from_point(scene, origin, dirs)
    if supersample > 1:  # the colour alone from the sub-pixel rays; a miss adds black, as at N = 1
        colors = np.zeros_like(colors)
        for d_cam in subpixel_directions(K, width, height, int(supersample)):
            colors += _cast_from_point(scene, origin, R @ d_cam)[3]
        colors /= int(supersample) ** 2
    rgb = np.round(colors.T * 255.0).astype(np.uint8).reshape(height, width, 3)
    depth = t.astype(np.float32).reshape(height, width)
    normals_cam = (R.T @ normals).T.astype(np.float32).reshape(height, width, 3)
    return rgb, depth, normals_cam


# --------------------------------------------------------------------------- scenes


def build_room(config: SynthConfig) -> Scene:
    """The procedural room of ``config.seed`` (see ``nerfels.data.synth_room``), textures loaded."""
    from nerfels.data.synth_room import build_room_geometry, load_texture

    rng = np.random.default_rng(config.seed)
    builder, layout = build_room_geometry(rng, config.n_objects, config.n_photos)
    tris, uv, tex, tint = builder.arrays()
    textures = np.stack([np.round(load_texture(name)[0] * 255).astype(np.uint8) for name in builder.texture_names])
    description = {
        "kind": "room",
        "world_up": [0.0, 0.0, 1.0],
        "room_size": list(layout.size),
        "light_position": list(layout.light_position),
        "ambient": config.ambient,
        "objects": list(layout.objects),
        "textures": list(builder.texture_names),
        "view_axis": list(layout.view_axis),
        "camera_ellipse": {"centre": list(layout.camera_centre), "axis_forward": list(layout.camera_axes[0]),
                           "axis_lateral": list(layout.camera_axes[1])},
        "triangles": int(len(tris)),
    }
    return Scene(
        triangles=tris, face_texture=tex, face_uv=uv, face_color=np.zeros((len(tris), 3, 3), np.float32),
        face_tint=tint, textures=textures, texture_names=tuple(builder.texture_names),
        light_position=np.asarray(layout.light_position), ambient=config.ambient, description=description,
    )


def load_mesh_scene(path: str | Path, config: SynthConfig) -> Scene:
    """A scene of one mesh file (.ply, .obj, ... anything trimesh loads) with its texture or colours.

    Texture-mapped meshes (UVs plus an image) are sampled bilinearly; otherwise the
    mesh's colours (vertex or face, via ``visual.to_color()``) are interpolated. The
    light sits above and to the side of the mesh's bounding box.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "mesh file is missing")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise DatasetError(path, f"trimesh cannot read it as a mesh ({type(exc).__name__}: {exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise DatasetError(path, "holds no triangles")
    F = len(mesh.faces)
    tris = np.asarray(mesh.vertices, np.float64)[mesh.faces]
    face_texture = np.full(F, -1, np.int32)
    face_uv = np.zeros((F, 3, 2))
    face_color = np.ones((F, 3, 3), np.float32) * 0.7
    textures = np.zeros((0, 1, 1, 3), np.uint8)
    names: tuple[str, ...] = ()
    visual = mesh.visual
    material = getattr(visual, "material", None) if visual.kind == "texture" else None
    # SimpleMaterial (OBJ) has .image, PBRMaterial (glTF) .baseColorTexture.
    image = getattr(material, "image", None) or getattr(material, "baseColorTexture", None)
    uv = getattr(visual, "uv", None)
    if image is not None and uv is not None and len(uv) == len(mesh.vertices):
        import cv2

        img = np.asarray(image.convert("RGB"), np.uint8)
        S = max(img.shape[:2])
        # Square the texture (as the sampler expects) by resampling; UVs are relative.
        img = cv2.resize(img, (S, S), interpolation=cv2.INTER_LINEAR)
        textures = img[None]
        names = (path.name,)
        face_texture[:] = 0
        uvf = np.asarray(uv, np.float64)[mesh.faces]  # [F, 3, 2], origin bottom-left
        face_uv = np.stack([uvf[..., 0] * S - 0.5, (1.0 - uvf[..., 1]) * S - 0.5], axis=-1)
    elif visual.kind in ("vertex", "face", "texture"):
        colors = visual.to_color() if visual.kind == "texture" else visual
        if colors.kind == "face":
            face_color = np.repeat(np.asarray(colors.face_colors, np.float32)[:, None, :3] / 255.0, 3, axis=1)
        else:
            face_color = np.asarray(colors.vertex_colors, np.float32)[mesh.faces][..., :3] / 255.0
    lo, hi = tris.reshape(-1, 3).min(0), tris.reshape(-1, 3).max(0)
    centre, radius = (lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2)
    up = np.eye(3)["xyz".index(config.mesh_up)]
    side = np.eye(3)[("xyz".index(config.mesh_up) + 1) % 3]
    light = centre + radius * (3.0 * up + 1.5 * side)
    description = {
        "kind": "mesh", "mesh_file": str(path.resolve()), "world_up": up.tolist(),
        "bounds": [lo.tolist(), hi.tolist()], "light_position": light.tolist(), "ambient": config.ambient,
        "colour_source": "texture" if names else f"{visual.kind} colours", "triangles": F,
    }
    return Scene(
        triangles=tris, face_texture=face_texture, face_uv=face_uv, face_color=face_color,
        face_tint=np.ones((F, 3), np.float32), textures=textures, texture_names=names,
        light_position=light, ambient=config.ambient, description=description,
    )


# --------------------------------------------------------------------------- trajectories


def look_at(centre: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``T_world_cam [4, 4]`` of a camera at ``centre [3]`` looking at ``target [3]`` (OpenCV axes, image up ~ ``up``)."""
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to the up axis")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # image down
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = centre
    return T


def room_trajectory(scene: Scene, config: SynthConfig) -> tuple[np.ndarray, dict]:
    """Closed, smooth trajectory inside a room: poses ``[N, 4, 4]`` and its parameters.

    Camera centres go once round the room's camera ellipse (in the back half of the room,
    kept free of furniture), the height varying by +-0.12 m. Each camera looks at a
    target that drifts along the far part of the room: sideways by ``sin(phi + psi)``
    (``psi`` from the seed) with an amplitude set so that the heading swings about
    ``yaw_amplitude_deg`` either side of the room's view axis, and up and down around
    the height that gives a mean pitch of ``pitch_deg``. A full turn of the heading in 60
    frames would put frames 10 apart 60 degrees apart; this swing keeps most such pairs
    at 20-40 degrees and a 0.5-1.2 m baseline. Poses are periodic (frame N == frame 0).
    """
    desc = scene.description
    rng = np.random.default_rng([config.seed, 1])
    ell = desc["camera_ellipse"]
    c, ax_f, ax_l = (np.asarray(ell[k]) for k in ("centre", "axis_forward", "axis_lateral"))
    forward = np.asarray(desc["view_axis"])
    lateral = ax_l / np.linalg.norm(ax_l)
    L, D, H = desc["room_size"]
    # Targets on a line 2.5 m ahead of the ellipse centre (inside the room).
    room_centre = np.array([L / 2, D / 2])
    reach = min(2.5, float(np.abs((room_centre + forward * np.array([L, D]) / 2 - c) @ forward)) - 0.3)
    height = float(rng.uniform(1.3, 1.55))
    swing = reach * np.tan(np.radians(min(config.yaw_amplitude_deg, 80.0)))
    psi = float(rng.uniform(0, 2 * np.pi))
    params = {
        "type": "ellipse, looking at drifting targets",
        "centre": c.tolist(), "axis_forward": ax_f.tolist(), "axis_lateral": ax_l.tolist(),
        "height_m": height, "height_amplitude_m": 0.12,
        "target_distance_m": reach, "target_swing_m": float(swing), "target_phase_deg": float(np.degrees(psi)),
        "pitch_deg": config.pitch_deg, "pitch_amplitude_deg": 6.0,
        "frames": config.frames, "closed": True,
    }
    poses = []
    for phi in 2 * np.pi * np.arange(config.frames) / config.frames:
        xy = c + np.cos(phi) * ax_f + np.sin(phi) * ax_l
        centre = np.array([*xy, height + 0.12 * np.sin(2 * phi)])
        target_xy = c + forward * reach + lateral * swing * np.sin(phi + psi)
        pitch = np.radians(config.pitch_deg + 6.0 * np.sin(3 * phi))
        dist = np.linalg.norm(target_xy - xy)
        target = np.array([*target_xy, centre[2] + dist * np.tan(pitch)])
        poses.append(look_at(centre, target, np.array([0.0, 0.0, 1.0])))
    return np.stack(poses), params


def orbit_trajectory(scene: Scene, config: SynthConfig) -> tuple[np.ndarray, dict]:
    """One turn round a mesh, looking at its bounding-box centre, framing the sphere round it.

    Elevation varies smoothly between 10 and 40 degrees; the distance keeps the
    bounding sphere inside the narrower field of view.
    """
    lo, hi = scene.bounds
    centre = (lo + hi) / 2
    radius = float(np.linalg.norm(scene.triangles.reshape(-1, 3) - centre, axis=1).max())  # encloses the mesh
    K = config.K
    half_fov = min(np.arctan(config.width / 2 / K[0, 0]), np.arctan(config.height / 2 / K[1, 1]))
    dist = 1.1 * radius / np.sin(half_fov)
    k = "xyz".index(config.mesh_up)
    up, e1, e2 = np.eye(3)[k], np.eye(3)[(k + 1) % 3], np.eye(3)[(k + 2) % 3]
    phase = np.random.default_rng([config.seed, 2]).uniform(0, 2 * np.pi)
    phi = 2 * np.pi * np.arange(config.frames) / config.frames
    poses = []
    for p in phi:
        elev = np.radians(25.0 + 15.0 * np.sin(2 * p))
        direction = np.cos(elev) * (np.cos(p + phase) * e1 + np.sin(p + phase) * e2) + np.sin(elev) * up
        poses.append(look_at(centre + dist * direction, centre, up))
    params = {"type": "orbit", "centre": centre.tolist(), "distance_m": float(dist),
              "elevation_deg": [10.0, 40.0], "phase_deg": float(np.degrees(phase)), "frames": config.frames, "closed": True}
    return np.stack(poses), params


# --------------------------------------------------------------------------- writing



def antialiased_room_pair(ref: int = 0, query: int = 1, config: SynthConfig | None = None):
    """Frames ``ref`` and ``query`` of the synthetic room (default: the 60-frame room at
    320 x 240) as ``(ref_frame, query_frame, T_query_ref)``, with exact depth and colours
    rendered at twice the size and averaged over each pixel's 2 x 2: an antialiased image,
    where point-sampled textures alias and move a photometric optimum off the true pose.
    The 2x camera puts pixel ``u`` over fine pixels ``2u, 2u + 1``: ``u_fine = 2 (u +
    0.5) - 0.5`` (docs/conventions.md)."""
    from nerfels.data.frame import Frame
    from nerfels.geometry.numpy_ops import relative_pose

    config = config or SynthConfig(frames=60, width=320, height=240)
    scene = build_room(config)
    poses, _ = room_trajectory(scene, config)
    S = np.array([[2.0, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]])
    frames = []
    for i in (ref, query):
        _, depth, _ = render_frame(scene, config.K, poses[i], config.width, config.height)
        fine, _, _ = render_frame(scene, S @ config.K, poses[i], 2 * config.width, 2 * config.height)
        rgb = fine.astype(np.float64).reshape(config.height, 2, config.width, 2, 3).mean((1, 3))
        frames.append(Frame(f"frame-{i:06d}", np.round(rgb).astype(np.uint8), depth, config.K.copy(), poses[i]))
    return frames[0], frames[1], relative_pose(poses[ref], poses[query])

def _is_synth_output(path: Path) -> bool:
    try:
        return json.loads((path / SCENE_FILE).read_text()).get("generator") == GENERATOR
    except (OSError, ValueError, AttributeError):
        return False


def _check_target(out: Path, overwrite: bool) -> None:
    """``out`` may be written: missing or an empty folder, or any folder with ``overwrite``
    (``OutputExistsError`` naming it otherwise, the rule of every library writer); a file
    is never replaced by a folder."""
    from nerfels.errors import keep_existing

    if out.exists() and not out.is_dir():
        raise DatasetError(out, "exists and is not a folder; choose another output path")
    keep_existing("out", out, overwrite=overwrite, how="pass overwrite=True (the CLI's --overwrite) to replace it")


def write_frame(folder: Path, index: int, rgb: np.ndarray, depth: np.ndarray, normals: np.ndarray, T_world_cam: np.ndarray) -> None:
    """Write one frame's four files (see the module docstring) into ``folder``."""
    import cv2

    stem = folder / f"frame-{index:06d}"
    if not cv2.imwrite(f"{stem}.color.png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise DatasetError(f"{stem}.color.png", "could not be written")
    mm = np.round(depth.astype(np.float64) * 1000.0)
    mm[(mm > MAX_DEPTH_MM) | ~np.isfinite(mm)] = 0
    if not cv2.imwrite(f"{stem}.depth.png", mm.astype(np.uint16)):
        raise DatasetError(f"{stem}.depth.png", "could not be written")
    np.savetxt(f"{stem}.pose.txt", T_world_cam, fmt="%.9f")
    np.save(f"{stem}.normal.npy", normals.astype(np.float16))


def write_synthetic_sequence(
    out: str | Path, config: SynthConfig = SynthConfig(), mesh: str | Path | None = None, *,
    overwrite: bool = False, progress: bool = True, workers: int | None = None,
) -> Path:
    """Render and write a sequence into folder ``out``; returns its path.

    With ``mesh`` None the scene is ``build_room(config)`` seen along
    ``room_trajectory``; otherwise the mesh file along ``orbit_trajectory``. Everything
    is written into a temporary sibling folder that replaces ``out`` only when complete,
    so an interrupted run never leaves half a scene over a good one. ``out`` may be
    missing or empty; a non-empty folder, an earlier output of this generator too, is
    kept (``nerfels.errors.OutputExistsError``, one line naming it, before anything is
    rendered) unless ``overwrite``, as every library writer and command keeps its output
    (STYLE principle 20; before session 20 an earlier output of this generator was
    replaced silently).  ``nerfels synth --overwrite`` passes ``overwrite=True``; the demo's
    scene cache passes it over a stale scene of its own (``nerfels.data.demo.ensure_scene``).
    Same config and mesh -> byte-identical files, whatever ``workers``.

    ``workers`` frames are rendered at once in threads (Embree, NumPy's large-array
    loops and the PNG encoder release the GIL); default: one per CPU, at most 4.
    """
    from concurrent.futures import ThreadPoolExecutor

    from nerfels.progress import progress as progress_bar

    if workers is not None and workers < 1:
        raise ConfigError(f"workers must be at least 1, got {workers}")

    out = Path(out)
    _check_target(out, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    if mesh is None:
        scene = build_room(config)
        poses, traj = room_trajectory(scene, config)
    else:
        scene = load_mesh_scene(mesh, config)
        poses, traj = orbit_trajectory(scene, config)
    K = config.K
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    tmp.chmod(0o755)  # mkdtemp makes it private; the finished folder should read like any other
    n_workers = min(workers or min(4, os.cpu_count() or 1), config.frames)

    def render_and_write(i: int) -> None:
        rgb, depth, normals = render_frame(scene, K, poses[i], config.width, config.height, config.supersample)
        write_frame(tmp, i, rgb, depth, normals, poses[i])

    # Build the lazily cached per-scene data now, not concurrently inside the threads.
    scene._affine, scene._intersector  # noqa: B018
    try:
        bar = progress_bar(total=config.frames, desc=f"synth {out.name}", unit="frame", disable=not progress)
        if n_workers == 1:
            for i in range(config.frames):
                render_and_write(i)
                bar.update()
        else:
            pool = ThreadPoolExecutor(n_workers, thread_name_prefix="synth")
            try:
                for _ in pool.map(render_and_write, range(config.frames)):
                    bar.update()
            finally:  # on an error or Ctrl-C, do not render the frames still queued
                pool.shutdown(wait=True, cancel_futures=True)
        bar.close()
        np.savetxt(tmp / "camera-intrinsics.txt", K, fmt="%.9f")
        info = {
            "generator": GENERATOR, "generator_version": GENERATOR_VERSION, "seed": config.seed,
            "frames": config.frames, "width": config.width, "height": config.height, "K": K.tolist(),
            "files": {
                "color": "frame-XXXXXX.color.png: uint8 RGB",
                "depth": "frame-XXXXXX.depth.png: uint16 z-depth in millimetres (rounded), 0 = no surface",
                "pose": "frame-XXXXXX.pose.txt: 4x4 T_world_cam (camera-to-world), OpenCV camera axes",
                "normal": "frame-XXXXXX.normal.npy: float16 [H, W, 3] unit surface normals in the CAMERA frame, "
                          "facing the camera (n . ray < 0); 0 where there is no surface",
            },
            "pixel_convention": "pixel centres at integer (u, v); the ray through (u, v) is K^-1 [u, v, 1]",
            "supersample": config.supersample,
            "colour_filter": ("point-sampled: the colour of the pixel centre's ray" if config.supersample == 1 else
                              f"box filter: the mean colour of {config.supersample}x{config.supersample} rays through "
                              "(u + du, v + dv), du, dv = (k + 0.5) / N - 0.5, k = 0..N-1; depth and normals are "
                              "the pixel centre's ray"),
            "shading": "albedo * (ambient + (1 - ambient) * |n . l|), point light, no shadows, view-independent",
            "scene": scene.description, "trajectory": traj, "config": asdict(config),
        }
        (tmp / SCENE_FILE).write_text(dumps(info, indent=2, sort_keys=True) + "\n")
        _replace_folder(tmp, out, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _replace_folder(tmp: Path, out: Path, overwrite: bool) -> None:
    """Move the finished ``tmp`` into place at ``out``, replacing what is allowed to be replaced."""
    _check_target(out, overwrite)  # again: something may have appeared while we rendered
    if out.exists():
        # Renaming onto an empty folder is allowed: a unique one avoids leftovers of a crash.
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)
