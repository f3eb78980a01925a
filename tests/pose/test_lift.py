"""Lifting keypoints with depth: against analytic planes, depth edges and holes."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.pose.lift import (
    LIFT_DISCONTINUOUS,
    LIFT_INVALID_DEPTH,
    LIFT_OK,
    LIFT_OUTSIDE,
    LiftConfig,
    lift_keypoints,
)
from nerfels.pose.reference import lift_keypoints_reference

H, W = 48, 64
K = np.array([[60.0, 0.0, 31.5], [0.0, 58.0, 23.5], [0.0, 0.0, 1.0]])


def plane_depth(n: np.ndarray, d: float, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z of the plane ``n . X = d`` along the ray through pixel (u, v) (ray-plane intersection)."""
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    return d / (rays @ n)


def plane_depth_map(n: np.ndarray, d: float) -> np.ndarray:
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    return plane_depth(n, d, uu, vv).astype(np.float32)


def on_plane(points: np.ndarray, n: np.ndarray, d: float) -> np.ndarray:
    """Signed distance of ``points [M, 3]`` from the plane ``n . X = d`` (unit n)."""
    return points @ n - d


N_SLANT = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])


def test_pixel_centres_lift_exactly():
    """At integer pixels both modes return depth[v, u] * K^-1 [u, v, 1]."""
    depth = plane_depth_map(N_SLANT, 2.0)
    xy = np.array([[5.0, 7.0], [40.0, 30.0], [0.0, 0.0], [W - 1.0, H - 1.0]])
    for mode in ("bilinear", "nearest"):
        lifted = lift_keypoints(xy, depth, K, LiftConfig(interpolation=mode))
        assert lifted.status.tolist() == [LIFT_OK] * 4
        z = depth[xy[:, 1].astype(int), xy[:, 0].astype(int)]
        np.testing.assert_allclose(lifted.depth, z, rtol=1e-7)
        expect = z[:, None] * np.stack([(xy[:, 0] - 31.5) / 60.0, (xy[:, 1] - 23.5) / 58.0, np.ones(4)], -1)
        np.testing.assert_allclose(lifted.points, expect, rtol=1e-6)


def test_bilinear_vs_nearest_on_known_plane():
    """Sub-pixel keypoints on a fronto-parallel-tilted plane: bilinear lands on the plane
    to interpolation accuracy, nearest is off by up to half a pixel's depth change."""
    # Tilt only along u so depth is affine-ish in u and the tolerance does not trigger.
    n = np.array([0.25, 0.0, 1.0]) / np.linalg.norm([0.25, 0.0, 1.0])
    depth = plane_depth_map(n, 2.0).astype(np.float64)
    rng = np.random.default_rng(0)
    xy = np.stack([rng.uniform(1, W - 2, 200), rng.uniform(1, H - 2, 200)], -1)
    bil = lift_keypoints(xy, depth, K, LiftConfig(interpolation="bilinear"))
    near = lift_keypoints(xy, depth, K, LiftConfig(interpolation="nearest"))
    assert bil.n_valid == near.n_valid == 200
    z_true = plane_depth(n, 2.0, xy[:, 0], xy[:, 1])
    err_bil = np.abs(bil.depth - z_true)
    err_near = np.abs(near.depth - z_true)
    # Bilinear error is second order in the (tiny) curvature of 1/z over one pixel.
    assert err_bil.max() < 2e-4
    # Nearest: |dz/du| * |u - round(u)|; on average ~ |dz/du| / 4 ~ 2 mm here.
    assert err_near.mean() > 10 * err_bil.mean()
    assert np.abs(on_plane(bil.points, n, 2.0)).max() < 2e-4
    # Points sit on the keypoint's ray exactly for both modes.
    for lifted in (bil, near):
        proj = lifted.points @ K.T
        np.testing.assert_allclose(proj[:, :2] / proj[:, 2:], xy, atol=1e-9)


def test_bilinear_matches_hand_computed_weights():
    depth = np.array([[1.0, 2.0], [3.0, 4.0]], np.float32)
    lifted = lift_keypoints(np.array([[0.25, 0.5]]), depth, np.eye(3), LiftConfig(max_relative_range=10.0))
    # (1 - .25)(1 - .5) 1 + .25 (1 - .5) 2 + (1 - .25) .5 3 + .25 .5 4 = 2.25
    np.testing.assert_allclose(lifted.depth, [2.25])
    np.testing.assert_allclose(lifted.points, [[0.25 * 2.25, 0.5 * 2.25, 2.25]])


def test_depth_edge_is_rejected():
    """A step from 1 m to 3 m at column 32: keypoints touching both sides are dropped."""
    depth = np.ones((H, W), np.float32)
    depth[:, 32:] = 3.0
    xy = np.array([[31.5, 10.0], [31.0, 10.0], [32.0, 10.0], [30.0, 10.0], [33.9, 10.0], [31.2, 20.3]])
    bil = lift_keypoints(xy, depth, K, LiftConfig(interpolation="bilinear"))
    # 31.5 and 31.2 interpolate across the step; 31.0 and 32.0 sit exactly on a column
    # but the 2x2 cell still spans it (u0 = 31 -> 32; u0 = 32 -> 33 stays on 3 m).
    assert bil.status.tolist() == [
        LIFT_DISCONTINUOUS, LIFT_DISCONTINUOUS, LIFT_OK, LIFT_OK, LIFT_OK, LIFT_DISCONTINUOUS
    ]
    near = lift_keypoints(xy, depth, K, LiftConfig(interpolation="nearest"))
    # 3x3 windows around 32 (31.5 rounds to 32), 31, 32 span the step; 30 and 34 do not.
    assert near.status.tolist() == [
        LIFT_DISCONTINUOUS, LIFT_DISCONTINUOUS, LIFT_DISCONTINUOUS, LIFT_OK, LIFT_OK, LIFT_DISCONTINUOUS
    ]
    assert np.all(near.points[near.status != LIFT_OK] == 0)
    assert bil.counts() == {"ok": 3, "outside_image": 0, "invalid_depth": 0, "depth_discontinuity": 3}


def test_tolerance_is_relative_and_configurable():
    """A 4 cm step at 1 m (4 %) passes the default 5 % and fails at 3 %."""
    depth = np.ones((H, W), np.float32)
    depth[:, 32:] = 1.04
    xy = np.array([[31.5, 10.0]])
    assert lift_keypoints(xy, depth, K).status[0] == LIFT_OK
    assert lift_keypoints(xy, depth, K, LiftConfig(max_relative_range=0.03)).status[0] == LIFT_DISCONTINUOUS
    # The same 4 cm step at 0.5 m is 8 %: rejected by the default.
    near = np.where(depth > 1.0, 0.54, 0.5).astype(np.float32)
    assert lift_keypoints(xy, near, K).status[0] == LIFT_DISCONTINUOUS


def test_invalid_depth_is_skipped():
    depth = np.full((H, W), 2.0, np.float32)
    depth[10, 20] = 0.0
    depth[30, 40] = np.nan
    depth[5, 5] = -1.0
    xy = np.array([[20.0, 10.0], [19.6, 9.6], [40.0, 30.0], [5.0, 5.0], [21.0, 10.0], [10.0, 10.0]])
    bil = lift_keypoints(xy, depth, K, LiftConfig(interpolation="bilinear"))
    # (21, 10) has all four neighbours (21..22, 10..11) valid; (19.6, 9.6) needs (20, 10).
    assert bil.status.tolist() == [LIFT_INVALID_DEPTH] * 4 + [LIFT_OK, LIFT_OK]
    near = lift_keypoints(xy, depth, K, LiftConfig(interpolation="nearest"))
    # Nearest: (19.6, 9.6) rounds to (20, 10), invalid.  (21, 10) is valid and its
    # invalid neighbour is ignored by the edge test.
    assert near.status.tolist() == [LIFT_INVALID_DEPTH] * 4 + [LIFT_OK, LIFT_OK]
    assert np.all(np.isfinite(bil.points)) and np.all(np.isfinite(near.points))
    assert np.all(bil.points[:4] == 0)
    # Depth range limits are configurable.
    far = lift_keypoints(xy[5:], depth, K, LiftConfig(max_depth=1.5))
    assert far.status.tolist() == [LIFT_INVALID_DEPTH]


def test_outside_image():
    depth = np.full((H, W), 2.0, np.float32)
    xy = np.array([[-0.4, 3.0], [W - 0.6, 3.0], [W - 0.5, 3.0], [3.0, -0.6], [np.nan, 3.0], [W - 1.0, H - 1.0]])
    near = lift_keypoints(xy, depth, K, LiftConfig(interpolation="nearest"))
    assert near.status.tolist() == [LIFT_OK, LIFT_OK, LIFT_OUTSIDE, LIFT_OUTSIDE, LIFT_OUTSIDE, LIFT_OK]
    bil = lift_keypoints(xy, depth, K, LiftConfig(interpolation="bilinear"))
    # Bilinear needs a centre on each side: u in [0, W-1].
    assert bil.status.tolist() == [LIFT_OUTSIDE] * 5 + [LIFT_OK]
    np.testing.assert_allclose(bil.depth[5], 2.0)


@pytest.mark.parametrize("mode", ["bilinear", "nearest"])
def test_fast_path_matches_reference_loop(mode):
    """Vectorised sampling equals the per-keypoint loop on a depth map with edges and holes."""
    rng = np.random.default_rng(1)
    depth = plane_depth_map(N_SLANT, 1.5)
    depth[:, 40:] += 0.7  # an edge
    depth[rng.random((H, W)) < 0.05] = 0  # holes
    depth[5:9, 5:9] = np.nan
    xy = np.stack([rng.uniform(-1.5, W + 0.5, 2000), rng.uniform(-1.5, H + 0.5, 2000)], -1)
    xy[:50] = np.round(xy[:50])  # exact pixel centres and borders
    config = LiftConfig(interpolation=mode)
    fast = lift_keypoints(xy, depth, K, config)
    slow = lift_keypoints_reference(xy, depth, K, config)
    np.testing.assert_array_equal(fast.status, slow.status)
    np.testing.assert_allclose(fast.depth, slow.depth, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(fast.points, slow.points, rtol=1e-10, atol=1e-12)
    assert len(set(fast.status.tolist())) == 4  # every outcome was exercised


def test_bad_input_raises_clearly():
    with pytest.raises(ConfigError, match="interpolation"):
        LiftConfig(interpolation="cubic")
    with pytest.raises(ConfigError, match="max_relative_range"):
        LiftConfig(max_relative_range=0)
    with pytest.raises(ValueError, match=r"xy must have shape \[M, 2\]"):
        lift_keypoints(np.zeros((3, 3)), np.ones((4, 4)), K)
    with pytest.raises(ValueError, match="K must be"):
        lift_keypoints(np.zeros((3, 2)), np.ones((4, 4)), np.zeros((3, 3)))
    empty = lift_keypoints(np.zeros((0, 2)), np.ones((4, 4)), K)
    assert empty.points.shape == (0, 3) and empty.n_valid == 0
