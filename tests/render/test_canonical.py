"""Canonical Nerfel frames: rotation rules, and origins/normals from analytic planes."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.geometry import PinholeCamera
from nerfels.render.canonical import SpherePoints, canonical_pose, canonical_rotation
from nerfels.mining.mine import frame_normals

CAM = PinholeCamera(300.0, 300.0, 99.5, 79.5, 200, 160)


def test_canonical_rotation_rules():
    rng = np.random.default_rng(0)
    z = rng.normal(size=(500, 3))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    z[:3] = [[0, 1, 0], [0, -1, 0], [0.001, 0.9999995, 0]]  # parallel to up -> fallback
    R, fallback = canonical_rotation(z)
    np.testing.assert_allclose(R.swapaxes(-1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(R[..., 2], z, atol=1e-12)
    up = np.where(fallback[:, None], [0.0, 0, 1], [0.0, 1, 0])
    # y is the Gram-Schmidt of up against z: in span(up, z), positive along up
    y = up - (up * z).sum(1, keepdims=True) * z
    np.testing.assert_allclose(R[..., 1], y / np.linalg.norm(y, axis=1, keepdims=True), atol=1e-9)
    np.testing.assert_array_equal(fallback[:3], True)
    np.testing.assert_array_equal(fallback, np.abs(z[:, 1]) > 0.999)
    T, _ = canonical_pose(np.array([1.0, 2, 3]), np.array([0, 0, -1.0]))
    np.testing.assert_allclose(T, [[-1, 0, 0, 1], [0, 1, 0, 2], [0, 0, -1, 3], [0, 0, 0, 1]], atol=1e-12)


def plane_depth(n_cam: np.ndarray, offset: float) -> np.ndarray:
    """Depth of the plane ``n . p = offset`` (camera frame) at every pixel (float64)."""
    v, u = np.meshgrid(np.arange(CAM.height), np.arange(CAM.width), indexing="ij")
    ray = np.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, np.ones(u.shape)], -1)
    return offset / (ray @ n_cam)


def random_pose(rng, centre):
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R[:, 0] *= np.sign(np.linalg.det(R))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, centre
    return T


def test_fronto_parallel_plane_origin_is_the_keypoint():
    rng = np.random.default_rng(1)
    T = random_pose(rng, rng.normal(size=3))
    depth = np.full((CAM.height, CAM.width), 2.0)
    # keypoint on the optical axis through the principal point: the sampled disk is symmetric
    kp_cam = np.array([0.0, 0.0, 2.0])
    kp = T[:3, :3] @ kp_cam + T[:3, 3]
    view = T[:3, 3] - kp
    sp = SpherePoints(kp[None], view[None] / np.linalg.norm(view), radius=0.3, grid=24)
    sp.add_frame(np.array([0]), depth, frame_normals(depth, CAM), CAM, T)
    cf = sp.finish()
    np.testing.assert_allclose(cf.T_world_nerfel[0, :3, 3], kp, atol=1e-9)
    # the plane's normal faces the camera: -z of the camera, in the world
    np.testing.assert_allclose(cf.T_world_nerfel[0, :3, 2], -T[:3, 2], atol=1e-9)
    assert cf.normal_coherence[0] == pytest.approx(1.0, abs=1e-9)
    assert cf.n_points[0] > 24 * 24 * 0.5


def test_tilted_plane_two_frames():
    rng = np.random.default_rng(2)
    n_world = np.array([0.3, -0.5, 0.8])
    n_world /= np.linalg.norm(n_world)
    kp = np.array([0.2, 0.1, 1.0])  # on the plane n . p = n . kp
    sp_frames = []
    for centre in (kp + 2.0 * n_world + [0.3, 0, 0], kp + 2.5 * n_world - [0, 0.4, 0.2]):
        # camera looking at the keypoint
        z = kp - centre
        z /= np.linalg.norm(z)
        x = np.cross(z, rng.normal(size=3))
        x /= np.linalg.norm(x)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
        T[:3, 3] = centre
        n_cam = T[:3, :3].T @ n_world
        off = n_cam @ (T[:3, :3].T @ (kp - centre))
        sp_frames.append((T, plane_depth(n_cam, off)))
    view = np.mean([T[:3, 3] - kp for T, _ in sp_frames], 0)
    sp = SpherePoints(kp[None], view[None], radius=0.3, grid=24)
    for T, depth in sp_frames:
        sp.add_frame(np.array([0]), depth, frame_normals(depth, CAM), CAM, T)
    cf = sp.finish()
    T_wn = cf.T_world_nerfel[0]
    np.testing.assert_allclose(T_wn[:3, 2], n_world, atol=1e-6)  # the plane's normal, toward the cameras
    o = T_wn[:3, 3]
    assert abs(n_world @ (o - kp)) < 1e-6  # the centre of mass lies on the plane (float32 depth)
    assert np.linalg.norm(o - kp) < 0.05  # and near the keypoint (perspective makes sampling uneven)
    assert not cf.up_fallback[0] and not cf.normal_from_views[0]


def test_surface_seen_from_behind_and_cancelling_normals():
    T = np.eye(4)
    depth = np.full((CAM.height, CAM.width), 2.0)
    kp = np.array([0.0, 0.0, 2.0])
    # a view direction that disagrees with the normals: the normal is flipped toward the cameras
    normals = np.zeros((CAM.height, CAM.width, 3))
    normals[..., 2] = 1.0  # pointing away from the camera
    sp = SpherePoints(kp[None], np.array([[0.0, 0, -1]]), radius=0.3)
    sp.add_frame(np.array([0]), depth, normals, CAM, T)
    np.testing.assert_allclose(sp.finish().T_world_nerfel[0, :3, 2], [0, 0, -1], atol=1e-12)
    # half the normals one way, half the other: no usable mean -> the viewing direction
    normals[:, : CAM.width // 2, 2] = -1.0
    view = np.array([0.6, 0.0, -0.8])
    sp = SpherePoints(kp[None], view[None], radius=0.3)
    sp.add_frame(np.array([0]), depth, normals, CAM, T)
    cf = sp.finish()
    assert cf.normal_from_views[0] and cf.normal_coherence[0] < 1e-3
    np.testing.assert_allclose(cf.T_world_nerfel[0, :3, 2], view, atol=1e-12)


def test_frame_normals_drop_small_steps():
    depth = np.full((CAM.height, CAM.width), 4.0)
    depth[:, 100:] = 3.98  # a 2 cm step (0.5%): depth_to_normals alone would keep it
    n = frame_normals(depth, CAM)
    valid = np.linalg.norm(n, axis=-1) > 0
    assert not valid[:, 99:101].any()  # the two columns whose central differences straddle the step
    assert valid[1:-1, 1:99].all() and valid[1:-1, 101:-1].all()
    np.testing.assert_allclose(n[valid], np.broadcast_to([0, 0, -1.0], n[valid].shape), atol=1e-9)
