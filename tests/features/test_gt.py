"""The ``gt`` preset on a tiny pair of frames seeing a known plane from a known relative
pose: exact projections (checked against the plane-induced homography), noise
statistics, visibility checks (occlusion, depth edges, holes, image bounds)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nerfels.data.frame import Frame
from nerfels.errors import ConfigError
from nerfels.features import get_config, get_features
from nerfels.features.base import Keypoints
from nerfels.features.gt import GtConfig, GtPipeline, project_to_query, snap_to_pixels

W, H = 80, 60
K = np.array([[70.0, 0.0, 39.5], [0.0, 70.0, 29.5], [0.0, 0.0, 1.0]])
K_QUERY = np.array([[75.0, 0.0, 41.0], [0.0, 74.0, 28.0], [0.0, 0.0, 1.0]])  # a different camera


def _pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


# Reference camera somewhere in the world; query = reference moved by a known motion.
T_WORLD_REF = _pose(Rotation.from_euler("xyz", [10, -20, 5], degrees=True).as_matrix(), [0.3, -0.2, 1.0])
T_QUERY_REF = _pose(Rotation.from_euler("xyz", [2, 6, -3], degrees=True).as_matrix(), [-0.12, 0.03, 0.05])
T_WORLD_QUERY = T_WORLD_REF @ np.linalg.inv(T_QUERY_REF)
# The plane n . X = c in reference-camera coordinates (slanted, about 2 m away).
N_REF, C_REF = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0]), 2.0


def plane_depth(K_: np.ndarray, n: np.ndarray, c: float) -> np.ndarray:
    """z at every pixel centre of a camera seeing the plane ``n . X = c`` (its coordinates)."""
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([uu, vv, np.ones_like(uu)], -1) @ np.linalg.inv(K_).T  # z = 1 rays
    return (c / (rays @ n)).astype(np.float32)


def plane_frames(query_depth: np.ndarray | None = None) -> tuple[Frame, Frame]:
    R, t = T_QUERY_REF[:3, :3], T_QUERY_REF[:3, 3]
    # n . X_ref = c  with  X_ref = R^T (X_q - t)  ->  (R n) . X_q = c + (R n) . t
    n_q = R @ N_REF
    depth_q = plane_depth(K_QUERY, n_q, C_REF + n_q @ t) if query_depth is None else query_depth
    rgb = np.zeros((H, W, 3), np.uint8)
    ref = Frame("ref", rgb, plane_depth(K, N_REF, C_REF), K, T_WORLD_REF)
    query = Frame("query", rgb, depth_q, K_QUERY, T_WORLD_QUERY)
    return ref, query


def plane_homography() -> np.ndarray:
    """Query pixel ~ H @ reference pixel for points on the plane: K_q (R + t n^T / c) K^-1."""
    R, t = T_QUERY_REF[:3, :3], T_QUERY_REF[:3, 3]
    return K_QUERY @ (R + np.outer(t, N_REF) / C_REF) @ np.linalg.inv(K)


def apply_h(Hm: np.ndarray, xy: np.ndarray) -> np.ndarray:
    p = np.c_[xy, np.ones(len(xy))] @ Hm.T
    return p[:, :2] / p[:, 2:]


@dataclass
class GridExtractor:
    """A base extractor returning fixed keypoints (every pixel on a grid, off-centre by
    up to half a pixel so that the snapping to pixel centres is exercised)."""

    step: int = 2
    name: str = "grid"

    def extract(self, frame: Frame) -> Keypoints:
        vv, uu = np.mgrid[0 : frame.height : self.step, 0 : frame.width : self.step]
        xy = np.stack([uu.ravel(), vv.ravel()], 1) + np.array([0.3, -0.4])
        n = len(xy)
        return Keypoints(xy, np.linspace(1, 0, n).astype(np.float32), np.zeros((n, 4), np.float32))


def gt(**options) -> GtPipeline:
    return GtPipeline(GtConfig(**options), base=GridExtractor())


def test_matches_at_zero_noise_are_the_exact_plane_homography():
    ref, query = plane_frames()
    m = gt().match_pair(ref, query, np.random.default_rng(0))
    assert len(m) > 0.7 * len(m.kp_ref)
    # Reference keypoints were moved to pixel centres; the query points are exact.
    assert np.all(m.kp_ref.xy == np.rint(m.kp_ref.xy))
    np.testing.assert_allclose(m.xy_query, apply_h(plane_homography(), m.xy_ref), atol=1e-4)
    np.testing.assert_array_equal(m.idx_query, np.arange(len(m)))
    assert np.all(m.scores == 1)
    # Exactly the points whose projection lands inside the query image were kept.
    proj = apply_h(plane_homography(), m.kp_ref.xy)
    inside = np.all((np.rint(proj) >= 0) & (np.rint(proj) < [W, H]), axis=1)
    np.testing.assert_array_equal(np.flatnonzero(inside), m.idx_ref)


def test_noise_has_the_requested_std_and_is_reproducible():
    ref, query = plane_frames()
    exact = gt().match_pair(ref, query, np.random.default_rng(0))
    p = gt(keypoint_noise_px=1.5)
    noisy = p.match_pair(ref, query, np.random.default_rng(7))
    np.testing.assert_array_equal(noisy.idx_ref, exact.idx_ref)  # visibility is decided noise-free
    off = noisy.xy_query - exact.xy_query  # [M, 2], M ~ 1000
    n = off.size
    assert abs(off.mean()) < 4 * 1.5 / np.sqrt(n)
    np.testing.assert_allclose(off.std(axis=0), 1.5, rtol=0.08)
    assert abs(np.corrcoef(off.T)[0, 1]) < 0.1  # independent in u and v
    again = p.match_pair(ref, query, np.random.default_rng(7))
    np.testing.assert_array_equal(again.xy_query, noisy.xy_query)
    other = p.match_pair(ref, query, np.random.default_rng(8))
    assert not np.allclose(other.xy_query, noisy.xy_query)
    np.testing.assert_array_equal(noisy.xy_ref, exact.xy_ref)  # the reference side stays exact


def test_points_behind_a_nearer_surface_in_the_query_are_dropped():
    ref, query = plane_frames()
    depth_q = query.depth.copy()
    depth_q[10:30, 20:50] *= 0.6  # an occluder 40% nearer than the plane
    _, occluded_query = plane_frames(depth_q)
    all_visible = gt().match_pair(ref, query)
    m = gt().match_pair(ref, occluded_query)
    proj = np.rint(apply_h(plane_homography(), all_visible.xy_ref)).astype(int)
    hidden = (proj[:, 1] >= 10) & (proj[:, 1] < 30) & (proj[:, 0] >= 20) & (proj[:, 0] < 50)
    assert hidden.sum() > 50
    np.testing.assert_array_equal(m.idx_ref, all_visible.idx_ref[~hidden])
    # with the check off they come back
    np.testing.assert_array_equal(gt(depth_rel_tol=None).match_pair(ref, occluded_query).idx_ref, all_visible.idx_ref)


def test_tolerance_farther_surfaces_and_holes():
    ref, query = plane_frames()
    base = gt().match_pair(ref, query).idx_ref
    # 3% farther everywhere: within the 5% tolerance, beyond a 2% one
    _, farther = plane_frames(query.depth * 1.03)
    np.testing.assert_array_equal(gt().match_pair(ref, farther).idx_ref, base)
    assert len(gt(depth_rel_tol=0.02).match_pair(ref, farther)) == 0
    # invalid query depth (0) cannot confirm visibility; invalid reference depth cannot lift
    depth_q = query.depth.copy()
    depth_q[:, : W // 2] = 0
    _, holes = plane_frames(depth_q)
    m = gt().match_pair(ref, holes)
    assert 0 < len(m) < len(base) and np.all(m.xy_query[:, 0] >= W // 2 - 0.5)
    ref_holes = Frame("ref", ref.rgb, np.where(np.arange(W) < 40, 0, ref.depth).astype(np.float32), K, T_WORLD_REF)
    m = gt().match_pair(ref_holes, query)
    assert len(m) > 0 and np.all(m.xy_ref[:, 0] >= 40)


def test_projection_rejects_points_behind_the_query_camera():
    depth = np.full((H, W), 2.0, np.float32)
    T_turned = _pose(Rotation.from_euler("y", 180, degrees=True).as_matrix(), [0, 0, 0])  # looks backwards
    uv = np.array([[39, 29], [10, 10]])
    _, visible = project_to_query(uv, depth, K, T_turned, K, depth, depth_rel_tol=None)
    assert not visible.any()


def test_snapping_keeps_one_keypoint_per_pixel_the_strongest():
    kp = Keypoints(
        np.array([[3.2, 4.4], [2.9, 3.6], [10.0, 10.0], [-0.4, 70.0]]),
        np.array([0.9, 0.5, 0.4, 0.3], np.float32),
        np.arange(8, dtype=np.float32).reshape(4, 2),
    )
    s = snap_to_pixels(kp, W, H)
    np.testing.assert_array_equal(s.xy, [[3, 4], [10, 10], [0, 59]])
    np.testing.assert_array_equal(s.scores, np.float32([0.9, 0.4, 0.3]))
    np.testing.assert_array_equal(s.descriptors, kp.descriptors[[0, 2, 3]])


def test_default_base_is_sift_and_its_matches_are_exact(homography_pair):
    # A textured reference on the plane: SIFT keypoints lifted and projected exactly.
    ref, query = plane_frames()
    tex = cv2.resize(homography_pair.ref.rgb, (W, H), interpolation=cv2.INTER_AREA)
    ref = Frame("ref", tex, ref.depth, K, T_WORLD_REF)
    p = get_features("gt")
    m = p.match_pair(ref, query, np.random.default_rng(0))
    assert p.base.name == "sift" and len(m) > 10
    np.testing.assert_allclose(m.xy_query, apply_h(plane_homography(), m.xy_ref), atol=1e-4)


def test_bad_config_and_inputs():
    with pytest.raises(ConfigError, match="keypoint_noise_px"):
        get_features("gt", keypoint_noise_px=-1.0)
    with pytest.raises(ConfigError, match="depth_rel_tol"):
        get_features("gt", depth_rel_tol=0.0)
    with pytest.raises(ConfigError, match="not 'gt' itself"):
        get_features("gt", base="gt")
    with pytest.raises(ConfigError, match="unknown feature preset 'orb'"):
        get_features("gt", base="orb")
    ref, query = plane_frames()
    with pytest.raises(ValueError, match="needs an rng"):
        gt(keypoint_noise_px=1.0).match_pair(ref, query)
    bad = Frame("query", query.rgb, query.depth[:10], K, T_WORLD_QUERY)
    with pytest.raises(ValueError, match="frame 'query': depth"):
        gt().match_pair(ref, bad)


def test_base_options_reach_the_base_extractor_and_the_config_is_hashable():
    config = get_config("gt", base_options={"max_keypoints": 500, "ratio": 0.8})
    assert config.base_options == (("max_keypoints", 500), ("ratio", 0.8))
    assert hash(config) == hash(GtConfig(base_options=(("ratio", 0.8), ("max_keypoints", 500))))
    p = GtPipeline(config)
    assert p.base.config.max_keypoints == 500
    with pytest.raises(ConfigError, match="no option nfeatures"):
        get_features("gt", base_options={"nfeatures": 5})
