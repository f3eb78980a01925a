"""Canonical coordinate frames of Nerfels.

Paper, section 3: a Nerfel's frame has its origin at the centre of mass of the scene
inside its sphere and its orientation from the mean surface normal and an arbitrary
``up = [0, 1, 0]``.  Concretely, for one 3D keypoint ``k``:

* scene points: the back-projected depth of the frames observing ``k``, sampled on a
  ``grid x grid`` lattice over the square that bounds the projection of the sphere of
  radius ``r_s`` around ``k`` in each frame (a fixed number of samples per frame, so a
  close frame does not outweigh a far one), keeping the points within ``r_s`` of ``k``;
* origin ``o``: their mean;
* ``z``: the normalised mean of their unit surface normals, turned to point toward the
  observing cameras (``z . mean(unit(c_i - k)) > 0``): the canonical ``+z`` leaves the
  surface on the side it is seen from.  Where the normals cancel (``|mean| < 1e-3``, a
  thin structure seen from both sides) or no normal was valid, ``z`` is the mean
  viewing direction itself;
* ``y``: Gram-Schmidt of ``up = [0, 1, 0]`` (world) against ``z``; ``x = y x z`` so that
  ``(x, y, z)`` is right-handed.  When ``z`` is within ~2.6 degrees of ``+-up``
  (``|z . up| > 0.999``) the fallback ``up = [0, 0, 1]`` is used instead, so the
  frame never comes from normalising a near-zero vector.

``T_world_nerfel = [[x y z, o], [0 0 0 1]]`` maps Nerfel coordinates to world coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nerfels.geometry import PinholeCamera
from nerfels.render.crops import nearest, sphere_bounds

UP = (0.0, 1.0, 0.0)
FALLBACK_UP = (0.0, 0.0, 1.0)
PARALLEL_COS = 0.999
MIN_MEAN_NORMAL = 1e-3


def canonical_rotation(
    z: np.ndarray,  # [..., 3] unit canonical z axes in world coordinates
    up: tuple[float, float, float] = UP,
    fallback_up: tuple[float, float, float] = FALLBACK_UP,
    parallel_cos: float = PARALLEL_COS,
) -> tuple[np.ndarray, np.ndarray]:
    """``R_world_nerfel [..., 3, 3]`` with columns ``(x, y, z)`` and whether the fallback was used ``[...]``."""
    z = np.asarray(z, dtype=np.float64)
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    up_v = np.broadcast_to(np.asarray(up, dtype=np.float64), z.shape)
    fallback = np.abs((z * up_v).sum(-1)) > parallel_cos
    up_v = np.where(fallback[..., None], np.asarray(fallback_up, dtype=np.float64), up_v)
    y = up_v - (up_v * z).sum(-1, keepdims=True) * z
    y = y / np.linalg.norm(y, axis=-1, keepdims=True)
    x = np.cross(y, z)
    return np.stack([x, y, z], -1), fallback


def canonical_pose(
    origin: np.ndarray,  # [..., 3]
    z: np.ndarray,  # [..., 3]
    **kwargs,
) -> tuple[np.ndarray, np.ndarray]:
    """``T_world_nerfel [..., 4, 4]`` from an origin and a z axis (see :func:`canonical_rotation`)."""
    R, fallback = canonical_rotation(z, **kwargs)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = origin
    T[..., 3, 3] = 1.0
    return T, fallback


@dataclass(frozen=True, eq=False)
class CanonicalFrames:
    """Canonical frames of ``N`` Nerfels.

    Attributes:
        T_world_nerfel: ``[N, 4, 4]``.
        n_points: ``[N]`` scene points inside the sphere that fixed the origin.
        normal_coherence: ``[N]`` ``|mean of unit normals|`` in ``[0, 1]`` (1: planar).
        normal_from_views: ``[N]`` bool, z came from the viewing directions (no usable normals).
        up_fallback: ``[N]`` bool, z was parallel to ``up`` and ``[0, 0, 1]`` was used.
    """

    T_world_nerfel: np.ndarray
    n_points: np.ndarray
    normal_coherence: np.ndarray
    normal_from_views: np.ndarray
    up_fallback: np.ndarray


class SpherePoints:
    """Accumulates scene points and normals inside each Nerfel's sphere, frame by frame.

    Call :meth:`add_frame` for every frame observing some of the Nerfels, then
    :meth:`finish`.  Only sums are kept, so memory is ``O(N)`` whatever the number of
    frames.
    """

    def __init__(
        self,
        keypoints: np.ndarray,  # [N, 3] world
        view_dirs: np.ndarray,  # [N, 3] unit mean direction from keypoint toward its cameras
        radius: float,
        grid: int = 24,
    ):
        self.keypoints = np.asarray(keypoints, dtype=np.float64).reshape(-1, 3)
        self.view_dirs = np.asarray(view_dirs, dtype=np.float64).reshape(-1, 3)
        self.radius = float(radius)
        self.grid = int(grid)
        N = len(self.keypoints)
        self.sum_points = np.zeros((N, 3))
        self.n_points = np.zeros(N, np.int64)
        self.sum_normals = np.zeros((N, 3))
        self.n_normals = np.zeros(N, np.int64)

    def add_frame(
        self,
        nerfels: np.ndarray,  # [M] indices of the Nerfels this frame observes
        depth: np.ndarray,  # [H, W] metres
        normals_cam: np.ndarray,  # [H, W, 3] camera-frame unit normals, 0 where invalid
        camera: PinholeCamera,
        T_world_cam: np.ndarray,  # [4, 4]
    ) -> None:
        """Add one frame's grid samples inside the spheres of ``nerfels``."""
        nerfels = np.asarray(nerfels, dtype=np.int64)
        if len(nerfels) == 0:
            return
        T = np.asarray(T_world_cam, dtype=np.float64)
        R, t = T[:3, :3], T[:3, 3]
        k_cam = (self.keypoints[nerfels] - t) @ R  # [M, 3]
        uv_c, half, ok = sphere_bounds(k_cam, self.radius, camera)
        # Spheres reaching behind the camera: sample the whole image instead.
        diag = 0.5 * np.hypot(camera.width, camera.height)
        half = np.where(ok, half, diag)
        uv_c = np.where(ok[:, None], uv_c, [(camera.width - 1) / 2, (camera.height - 1) / 2])
        G = self.grid
        steps = (np.arange(G) + 0.5) / G * 2 - 1  # [G] in (-1, 1)
        su, sv = np.meshgrid(steps, steps, indexing="xy")
        uv = uv_c[:, None, None, :] + half[:, None, None, None] * np.stack([su, sv], -1)  # [M, G, G, 2]
        z, inside = nearest(np.asarray(depth, np.float32), uv)
        n_cam, _ = nearest(np.asarray(normals_cam, np.float32), uv)
        iu, iv = np.floor(uv[..., 0] + 0.5), np.floor(uv[..., 1] + 0.5)
        valid = inside & np.isfinite(z) & (z > 0)
        z = np.where(valid, z, 0.0)
        p_cam = np.stack([(iu - camera.cx) / camera.fx * z, (iv - camera.cy) / camera.fy * z, z], -1)
        p_world = p_cam @ R.T + t  # [M, G, G, 3]
        near = valid & (np.linalg.norm(p_world - self.keypoints[nerfels][:, None, None], axis=-1) <= self.radius)
        n_world = n_cam.astype(np.float64) @ R.T
        has_normal = near & (np.linalg.norm(n_world, axis=-1) > 0.5)
        np.add.at(self.sum_points, nerfels, (p_world * near[..., None]).sum((1, 2)))
        np.add.at(self.n_points, nerfels, near.sum((1, 2)))
        np.add.at(self.sum_normals, nerfels, (n_world * has_normal[..., None]).sum((1, 2)))
        np.add.at(self.n_normals, nerfels, has_normal.sum((1, 2)))

    def finish(self) -> CanonicalFrames:
        """The canonical frames (see the module docstring for every rule)."""
        n = np.maximum(self.n_points, 1)[:, None]
        origin = np.where(self.n_points[:, None] > 0, self.sum_points / n, self.keypoints)
        mean_n = self.sum_normals / np.maximum(self.n_normals, 1)[:, None]
        coherence = np.linalg.norm(mean_n, axis=-1)
        from_views = coherence < MIN_MEAN_NORMAL
        view = self.view_dirs / np.maximum(np.linalg.norm(self.view_dirs, axis=-1, keepdims=True), 1e-12)
        z = np.where(from_views[:, None], view, mean_n / np.maximum(coherence, 1e-12)[:, None])
        # face the cameras: +z leaves the surface on the side it is observed from
        z = np.where(((z * view).sum(-1) < 0)[:, None], -z, z)
        T, fallback = canonical_pose(origin, z)
        return CanonicalFrames(T, self.n_points.copy(), coherence, from_views, fallback)
