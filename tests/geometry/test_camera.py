"""Pinhole projection/unprojection round trips, scaling, cropping, rays, depth helpers."""

import numpy as np
import pytest
import torch

from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.depth import depth_to_normals, depth_to_points
from nerfels.geometry.se3 import random_se3, transform_points

CAM = PinholeCamera(fx=500.0, fy=480.0, cx=319.5, cy=239.5, width=640, height=480)


def test_from_K_round_trip_and_validation():
    K = CAM.K_np()
    assert PinholeCamera.from_K(K, 640, 480) == CAM
    with pytest.raises(ValueError, match="3x3"):
        PinholeCamera.from_K(np.eye(4), 640, 480)
    with pytest.raises(ValueError, match="positive"):
        PinholeCamera(-1, 1, 0, 0, 10, 10)


def test_project_unproject_round_trip():
    g = torch.Generator().manual_seed(0)
    uv = torch.rand(100, 2, dtype=torch.float64, generator=g) * torch.tensor([640.0, 480.0], dtype=torch.float64)
    z = torch.rand(100, dtype=torch.float64, generator=g) * 5 + 0.1
    p = CAM.unproject(uv, z)
    uv2, z2 = CAM.project(p)
    assert torch.allclose(uv2, uv, atol=1e-9) and torch.allclose(z2, z)
    # The principal point projects from the optical axis.
    uv0, _ = CAM.project(torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64))
    assert uv0.tolist() == [319.5, 239.5]


def test_scale_keeps_pixel_areas():
    half = CAM.scale(0.5)
    assert (half.width, half.height) == (320, 240)
    # The centre of the full image (319.5, 239.5) is the centre of the half image (159.5, 119.5).
    assert half.cx == pytest.approx(159.5) and half.cy == pytest.approx(119.5)
    p = torch.tensor([[0.3, -0.2, 2.0]], dtype=torch.float64)
    uv_full, _ = CAM.project(p)
    uv_half, _ = half.project(p)
    assert torch.allclose((uv_full + 0.5) * 0.5 - 0.5, uv_half)


def test_crop_shifts_principal_point():
    c = CAM.crop(100, 50, 64, 64)
    p = torch.tensor([[0.1, 0.05, 1.5]], dtype=torch.float64)
    assert torch.allclose(c.project(p)[0], CAM.project(p)[0] - torch.tensor([100.0, 50.0], dtype=torch.float64))
    assert (c.width, c.height) == (64, 64)


def test_rays_hit_unprojected_points():
    g = torch.Generator().manual_seed(1)
    T_world_cam = random_se3((), generator=g)
    uv = torch.rand(50, 2, dtype=torch.float64, generator=g) * 400
    z = torch.rand(50, dtype=torch.float64, generator=g) + 1
    p_world = transform_points(T_world_cam, CAM.unproject(uv, z))
    o, d = CAM.rays(uv, T_world_cam, normalize=False)
    assert torch.allclose(o + z[:, None] * d, p_world, atol=1e-10)
    o, d = CAM.rays(uv, T_world_cam)
    assert torch.allclose(d.norm(dim=-1), torch.ones(50, dtype=torch.float64))
    t = (p_world - o).norm(dim=-1)
    assert torch.allclose(o + t[:, None] * d, p_world, atol=1e-10)


def test_in_image_edges():
    uv = torch.tensor([[-0.5, -0.5], [639.5, 479.5], [-0.51, 0], [0, 479.6]], dtype=torch.float64)
    assert CAM.in_image(uv).tolist() == [True, True, False, False]


def test_depth_to_points_and_normals_on_a_tilted_plane():
    cam = PinholeCamera(100.0, 100.0, 31.5, 23.5, 64, 48)
    # Plane n . X = d with n = normalize([0.3, -0.2, -1]) facing the camera, at distance 2.
    n = np.array([0.3, -0.2, -1.0]); n /= np.linalg.norm(n)
    uv = cam.pixel_grid().numpy()
    rays = np.stack([(uv[..., 0] - cam.cx) / cam.fx, (uv[..., 1] - cam.cy) / cam.fy, np.ones(uv.shape[:2])], -1)
    depth = (-2.0 / (rays @ n))  # z-depth since ray z = 1
    depth[:5, :5] = 0  # an invalid corner
    P, valid = depth_to_points(torch.as_tensor(depth), cam)
    assert not valid[:5, :5].any() and valid[10:, 10:].all()
    assert np.allclose(P.numpy()[valid.numpy()] @ n, -2.0)
    normals, ok = depth_to_normals(torch.as_tensor(depth), cam)
    assert ok[10:-1, 10:-1].all() and not ok[0].any() and not ok[:5, :5].any()
    assert not ok[4, 5] and not ok[5, 4] and ok[5, 5]  # neighbours of invalid pixels
    assert np.allclose(normals.numpy()[ok.numpy()], n, atol=1e-9)


def test_normals_reject_depth_discontinuity():
    cam = PinholeCamera(50.0, 50.0, 15.5, 15.5, 32, 32)
    depth = np.full((32, 32), 2.0)
    depth[:, 16:] = 3.0
    normals, ok = depth_to_normals(torch.as_tensor(depth), cam)
    assert not ok[5:-5, 15].any() and not ok[5:-5, 16].any()
    assert np.allclose(normals.numpy()[5:-5, 5:10], [0, 0, -1])


def test_pixel_centres_against_written_out_values():
    """docs/conventions.md: pixel ``(u, v)`` (column u, row v) has its centre at the integer
    coordinates ``(u, v)`` and covers ``[u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]``.  Every
    expected value is written out by hand, none is derived from ``pixel_grid`` (a grid
    moved by half a pixel would otherwise move its own expectations with it)."""
    cam = PinholeCamera(fx=100.0, fy=80.0, cx=2.0, cy=1.0, width=5, height=3)  # non-square: rows != columns
    grid = cam.pixel_grid()
    assert grid.shape == (3, 5, 2)
    assert grid[0, 0].tolist() == [0.0, 0.0] and grid[0, 4].tolist() == [4.0, 0.0]
    assert grid[2, 0].tolist() == [0.0, 2.0] and grid[2, 4].tolist() == [4.0, 2.0]
    assert grid[1, 3].tolist() == [3.0, 1.0]
    # every centre is inside the image, and so are the outer edges of the corner pixels
    assert cam.in_image(grid).all()
    assert cam.in_image(torch.tensor([[-0.5, -0.5], [4.5, 2.5]], dtype=torch.float64)).all()
    # the pixel at (cx, cy) looks along the optical axis; pixel (0, 0) along (-cx/fx, -cy/fy, 1)
    _, d = cam.rays(grid[1, 2], normalize=False)
    assert d.tolist() == [0.0, 0.0, 1.0]
    _, d = cam.rays(grid[0, 0], normalize=False)
    assert d.tolist() == [-0.02, -0.0125, 1.0]
    # a point 0.05 m right of and 0.025 m below the axis at 2 m projects to (2 + 2.5, 1 + 1)
    uv, z = cam.project(torch.tensor([0.05, 0.025, 2.0], dtype=torch.float64))
    torch.testing.assert_close(uv, torch.tensor([4.5, 2.0], dtype=torch.float64), rtol=0, atol=1e-12)
    assert float(z) == 2.0
    # depth_to_points back-projects the array element [v, u] through the centre (u, v)
    depth = torch.full((3, 5), 2.0, dtype=torch.float64)
    P, valid = depth_to_points(depth, cam)
    assert valid.all()
    expected = {(0, 0): [-0.04, -0.025, 2.0], (0, 4): [0.04, -0.025, 2.0], (2, 1): [-0.02, 0.025, 2.0],
                (1, 2): [0.0, 0.0, 2.0]}
    for (v, u), p in expected.items():
        torch.testing.assert_close(P[v, u], torch.tensor(p, dtype=torch.float64), rtol=0, atol=1e-15)
