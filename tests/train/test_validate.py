"""Planar-patch baseline: exact homography of a fronto-parallel plane, warps, nearest crops."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from nerfels.geometry.numpy_ops import invert_pose
from nerfels.train.validate import (K_matrix, nearest_train_crops, planar_prediction, plane_homography, psnr_from_mse,
                                    view_directions)


def _look_at(centre, target):
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x = x / np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = centre
    return T


def _plane_scene():
    """Nerfel frame = training camera axes with origin on the plane z = d of that camera.

    Crop t looks straight at the plane from distance d; crop v from 30 degrees off."""
    d = 1.5
    T_nerfel_t = np.eye(4)
    T_nerfel_t[2, 3] = -d  # training camera centre at (0, 0, -d), axes = Nerfel axes
    a = math.radians(30)
    T_nerfel_v = _look_at(np.array([d * math.sin(a), 0.1, -d * math.cos(a)]), np.zeros(3))
    return d, np.stack([T_nerfel_t, T_nerfel_v])


def _texture(X, Y):  # smooth RGB texture on the plane, values in [0.1, 0.9]
    return np.stack([0.5 + 0.4 * np.sin(7 * X) * np.cos(5 * Y), 0.5 + 0.4 * np.cos(6 * X + 2 * Y),
                     0.5 + 0.4 * np.sin(4 * Y - 3 * X)], -1)


def _render_plane(T_nerfel_cam, k, S):
    """Crop of the textured plane z = 0 (Nerfel frame): colours [S, S, 3] in [0, 1]."""
    v, u = np.meshgrid(np.arange(S, dtype=float), np.arange(S, dtype=float), indexing="ij")
    dirs = np.stack([(u - k[2]) / k[0], (v - k[3]) / k[1], np.ones_like(u)], -1) @ T_nerfel_cam[:3, :3].T
    o = T_nerfel_cam[:3, 3]
    t = -o[2] / dirs[..., 2]
    p = o + t[..., None] * dirs
    return _texture(p[..., 0], p[..., 1])


def test_plane_homography_maps_plane_points_exactly():
    d, T = _plane_scene()
    K_t, K_v = K_matrix([40.0, 40.0, 15.5, 15.5]), K_matrix([35.0, 36.0, 14.0, 16.5])
    T_v_t = invert_pose(T[1]) @ T[0]
    rng = np.random.default_rng(0)
    X_t = np.concatenate([rng.uniform(-0.3, 0.3, (50, 2)), np.full((50, 1), d)], 1)  # on z = d, camera t
    X_v = X_t @ T_v_t[:3, :3].T + T_v_t[:3, 3]
    uv_t, uv_v = X_t @ K_t.T, X_v @ K_v.T
    uv_t, uv_v = uv_t[:, :2] / uv_t[:, 2:], uv_v[:, :2] / uv_v[:, 2:]
    H = plane_homography(K_t, K_v, T_v_t, np.array([0.0, 0.0, 1.0]), d)
    p = np.concatenate([uv_t, np.ones((50, 1))], 1) @ H.T
    assert np.abs(p[:, :2] / p[:, 2:] - uv_v).max() < 1e-9


def test_planar_warp_reproduces_other_view_of_textured_plane():
    S = 32
    d, T = _plane_scene()
    K = np.array([[40.0, 40.0, 15.5, 15.5], [40.0, 40.0, 15.5, 15.5]])
    imgs = np.stack([_render_plane(T[i], K[i], S) for i in range(2)])
    mined = SimpleNamespace(crop_size=S, T_nerfel_cam=T, K_crop=K, rgb=np.round(imgs * 255).astype(np.uint8),
                            mask=np.ones((2, S, S), bool))
    raw, tgt, covered = planar_prediction(mined, val_row=1, train_row=0, background=0.0)
    assert covered.mean() > 0.8
    err = np.abs(raw - imgs[1])[covered]
    assert err.max() < 0.03 and err.mean() < 0.006  # uint8 quantisation + bilinear interpolation only
    assert np.abs(raw - tgt)[covered].max() < 1e-6  # the mask is full: same warp
    # pixels mapping more than a pixel outside the training crop are the background
    H = plane_homography(K_matrix(K[0]), K_matrix(K[1]), invert_pose(T[1]) @ T[0], np.array([0.0, 0.0, 1.0]), d)
    v, u = np.meshgrid(np.arange(S, dtype=float), np.arange(S, dtype=float), indexing="ij")
    q = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(H).T
    q = q[..., :2] / q[..., 2:]
    far_out = ((q < -1) | (q > S)).any(-1)
    assert far_out.any() and np.all(raw[far_out] == 0.0)
    # the unwarped training crop is far worse: the test does exercise the homography
    assert np.abs(imgs[0] - imgs[1])[covered].mean() > 5 * err.mean()


def test_nearest_train_crop_by_viewing_direction():
    def cam_at(p):
        return _look_at(np.asarray(p, float), np.zeros(3))

    T = np.stack([cam_at([0, 0, -2]), cam_at([2, 0, -2]), cam_at([0.3, 0, -2]), cam_at([5, 0, 0])])
    nerfel = np.array([0, 0, 0, 1])
    best, angle = nearest_train_crops(T, nerfel, val_rows=np.array([2, 3]), train_rows=np.array([0, 1]))
    assert best.tolist() == [0, -1]
    assert angle[0] == pytest.approx(math.degrees(math.atan2(0.3, 2)), abs=1e-9)
    assert np.isnan(angle[1])
    assert np.allclose(view_directions(T[:1]), [[0, 0, 1]])


def test_psnr_from_mse():
    assert psnr_from_mse(0.01) == pytest.approx(20.0)
    assert psnr_from_mse(0.0) == float("inf")
