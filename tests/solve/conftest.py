"""A textured fronto-parallel wall seen by two cameras, rendered analytically.

The reference camera sits at the world origin looking along +z at the plane ``z =
WALL_Z``; the wall's texture is a blurred photograph addressed by the hit's world
``(x, y)`` (one texel ~ one reference pixel), so every image is an exact function of
the pose and planar patches model the scene exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter, map_coordinates
from scipy.spatial.transform import Rotation

from nerfels.data.frame import Frame
from nerfels.geometry.numpy_ops import relative_pose, transform_points_np

WALL_Z = 3.0
TEXEL_M = 0.012  # texture pixel size on the wall, metres


def camera_K(width: int, height: int) -> np.ndarray:
    f = 0.82 * width
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


_TEXTURE: dict[str, np.ndarray] = {}


def texture() -> np.ndarray:
    """``[512, 512, 3]`` float64 in [0, 255]: the astronaut, blurred by 1.2 texels (so
    that bilinear sampling of the rendered images is close to the texture itself)."""
    if "tex" not in _TEXTURE:
        from skimage import data

        tex = data.astronaut().astype(np.float64)
        _TEXTURE["tex"] = np.stack([gaussian_filter(tex[..., c], 1.2, mode="wrap") for c in range(3)], -1)
    return _TEXTURE["tex"]


def render_wall(T_world_cam: np.ndarray, K: np.ndarray, width: int, height: int, name: str) -> Frame:
    """Frame of the wall: exact z-depth by ray-plane intersection, bilinear texture."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # camera z = 1
    R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
    d = rays @ R.T
    s = (WALL_Z - o[2]) / d[..., 2]  # ray parameter = camera z-depth (z = 1 directions)
    p = o + s[..., None] * d
    coords = np.stack([p[..., 1], p[..., 0]], 0) / TEXEL_M + 256.0  # (row, col) in the texture
    tex = texture()
    rgb = np.stack([map_coordinates(tex[..., c], coords, order=1, mode="wrap") for c in range(3)], -1)
    depth = np.where(s > 0, s, 0.0).astype(np.float32)
    return Frame(name=name, rgb=np.clip(np.round(rgb), 0, 255).astype(np.uint8), depth=depth, K=K.copy(),
                 T_world_cam=T_world_cam)


def query_pose(angle_scale: float = 1.0) -> np.ndarray:
    """The query camera: 30 cm right, 20 cm forward, turned 10 degrees left, tilted 4."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("yx", [-10.0 * angle_scale, 4.0 * angle_scale], degrees=True).as_matrix()
    T[:3, 3] = [0.3, -0.05, 0.2]
    return T


@dataclass(frozen=True, eq=False)
class WallPair:
    ref: Frame
    query: Frame
    T_gt: np.ndarray  # [4, 4] T_query_ref

    def matches(self, n: int, noise_px: float, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``n`` seeded reference keypoints inside the query view, their 3D points, their
        exact query projections plus ``N(0, noise_px^2)`` noise, and random scores."""
        rng = np.random.default_rng(seed)
        W, H = self.ref.width, self.ref.height
        xy, X, xq = [], [], []
        while len(xy) < n:
            p = rng.uniform([20, 20], [W - 21, H - 21])
            P = WALL_Z * (np.linalg.inv(self.ref.K) @ np.array([p[0], p[1], 1.0]))
            q = self.query.K @ transform_points_np(self.T_gt, P)
            q = q[:2] / q[2]
            if 20 <= q[0] <= W - 21 and 20 <= q[1] <= H - 21:
                xy.append(p), X.append(P), xq.append(q)
        xq = np.array(xq) + rng.normal(0.0, noise_px, (n, 2))
        return np.array(xy), np.array(X), xq, rng.uniform(0.1, 1.0, n)


def make_wall_pair(width: int = 320, height: int = 240, angle_scale: float = 1.0) -> WallPair:
    K = camera_K(width, height)
    ref = render_wall(np.eye(4), K, width, height, "ref")
    Tq = query_pose(angle_scale)
    query = render_wall(Tq, K, width, height, "query")
    return WallPair(ref, query, relative_pose(ref.T_world_cam, query.T_world_cam))


@pytest.fixture(scope="session")
def wall_pair() -> WallPair:
    return make_wall_pair()


@pytest.fixture
def one_torch_thread():
    """One intra-op torch thread for the test (restored after): small renders run faster
    on one thread than on two fighting over shared cores."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def wall_pnp(pair: WallPair, X: np.ndarray, xq: np.ndarray, **config):
    """PnP on a wall pair's matches, as the start of a refinement test, with the
    confidence test's ambiguity criterion off: 12 matches at 4 px noise on one plane
    leave the rotation undetermined (PnP 4.5-17 deg off, a pose 10 deg away explains
    them 90-97% as well), so the default ``accept_max_ambiguity`` (0.87) rightly refuses
    them; these tests need a start, not a verdict."""
    from nerfels.pose.confidence import ConfidenceConfig
    from nerfels.pose.pnp import PnPConfig, estimate_pnp

    return estimate_pnp(X, xq, pair.query.K, pair.query.width, pair.query.height,
                        PnPConfig(**config, accept=ConfidenceConfig(max_ambiguity=1.0)))
