"""Crop geometry and resampling against brute force and an independent torch reference."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from nerfels.geometry import PinholeCamera
from nerfels.render.crops import (bilinear, box_pyramid, crop_intrinsics, crop_to_frame_pixels, extract_crops,
                                  nearest, sphere_bounds)

CAM = PinholeCamera(480.0, 470.0, 161.3, 118.7, 320, 240)


def grid_sample_reference(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """torch grid_sample (align_corners=False: pixel centres at integers) with border padding."""
    H, W = image.shape[:2]
    img = torch.from_numpy(np.asarray(image, np.float64)).permute(2, 0, 1)[None]
    g = torch.from_numpy(np.stack([(uv[..., 0] + 0.5) / W * 2 - 1, (uv[..., 1] + 0.5) / H * 2 - 1], -1)).reshape(1, -1, 1, 2)
    out = F.grid_sample(img, g, mode="bilinear", padding_mode="border", align_corners=False)
    return out[0, :, :, 0].T.reshape(uv.shape[:-1] + (image.shape[2],)).numpy()


def test_sphere_bounds_contain_the_projected_sphere_tightly():
    rng = np.random.default_rng(0)
    centres = np.stack([rng.uniform(-1.5, 1.5, 20), rng.uniform(-1, 1, 20), rng.uniform(1.0, 4.0, 20)], 1)
    radius = 0.3
    uv_c, half, ok = sphere_bounds(centres, radius, CAM)
    assert ok.all()
    # dense sampling of the sphere surface
    d = rng.normal(size=(200_000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for c, uc, h in zip(centres, uv_c, half):
        p = c + radius * d
        uv = np.stack([CAM.fx * p[:, 0] / p[:, 2] + CAM.cx, CAM.fy * p[:, 1] / p[:, 2] + CAM.cy], 1)
        np.testing.assert_allclose(uc, [CAM.fx * c[0] / c[2] + CAM.cx, CAM.fy * c[1] / c[2] + CAM.cy], atol=1e-9)
        extent = np.abs(uv - uc).max()
        assert extent <= h + 1e-9
        assert extent >= h * (1 - 2e-3)  # tight: the extreme is attained up to the sampling density


def test_sphere_bounds_reject_spheres_reaching_behind_the_camera():
    _, half, ok = sphere_bounds(np.array([[0, 0, 0.3], [0, 0, -2.0], [0, 0, 0.36], [0, 0, 0.4]]), 0.3, CAM)
    np.testing.assert_array_equal(ok, [False, False, True, True])
    assert np.isnan(half[0]) and np.isnan(half[1])


def test_crop_intrinsics_equal_pinhole_crop_then_scale():
    # a window whose top-left pixel and size are integers: [u_c - h, u_c + h] = [84.5, 116.5]
    uv_c, half, size = np.array([[100.5, 60.5]]), np.array([16.0]), 24
    got = crop_intrinsics(CAM, uv_c, half, size)[0]
    ref = CAM.crop(85, 45, 32, 32).scale(size / 32)
    np.testing.assert_allclose(got, [ref.fx, ref.fy, ref.cx, ref.cy], atol=1e-12)
    # the crop centre is the window centre; the crop edges are the window edges
    uv = crop_to_frame_pixels(got[None], CAM, size)[0]
    np.testing.assert_allclose(uv[0, 0], [84.5 + 0.5 * 32 / size, 44.5 + 0.5 * 32 / size], atol=1e-12)
    np.testing.assert_allclose(uv[size // 2 - 1: size // 2 + 1, size // 2 - 1: size // 2 + 1].mean((0, 1)), [100.5, 60.5],
                               atol=1e-12)


def test_bilinear_and_nearest_exact_on_ramps():
    H, W = 7, 9
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    img = np.stack([2.0 * u + 3.0 * v + 1, -u + 0.5 * v], -1)
    rng = np.random.default_rng(1)
    uv = rng.uniform([-1, -1], [W, H], (500, 2))
    got, inside = bilinear(img, uv)
    want_inside = (uv[:, 0] >= -0.5) & (uv[:, 0] <= W - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= H - 0.5)
    np.testing.assert_array_equal(inside, want_inside)
    uc, vc = np.clip(uv[:, 0], 0, W - 1), np.clip(uv[:, 1], 0, H - 1)  # edge value in the outer half pixel
    want = np.stack([2 * uc + 3 * vc + 1, -uc + 0.5 * vc], -1) * want_inside[:, None]
    np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_allclose(got[inside], grid_sample_reference(img, uv[inside]), atol=1e-12)
    z, ok = nearest(img[..., 0], uv)
    iu, iv = np.floor(uv[:, 0] + 0.5).astype(int), np.floor(uv[:, 1] + 0.5).astype(int)
    np.testing.assert_array_equal(ok, (iu >= 0) & (iu < W) & (iv >= 0) & (iv < H))
    np.testing.assert_allclose(z[ok], 2.0 * iu[ok] + 3.0 * iv[ok] + 1)


def test_box_pyramid_levels_follow_camera_scale():
    H, W = 37, 50  # odd height: the last row is dropped before averaging
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    pyr = box_pyramid(np.stack([u, v], -1).astype(np.float64), 3)
    assert [p.shape[:2] for p in pyr] == [(37, 50), (18, 25), (9, 12), (4, 6)]
    for L, p in enumerate(pyr):
        # the value of level pixel (j, i) is the frame coordinate of its centre: (u + 0.5) 2^L - 0.5
        vl, ul = np.meshgrid(np.arange(p.shape[0]), np.arange(p.shape[1]), indexing="ij")
        np.testing.assert_allclose(p[..., 0], (ul + 0.5) * 2**L - 0.5, atol=1e-5)
        np.testing.assert_allclose(p[..., 1], (vl + 0.5) * 2**L - 0.5, atol=1e-5)
        s = CAM.scale(2.0**-L)
        assert s.cx == pytest.approx((CAM.cx + 0.5) / 2**L - 0.5)


def _plane_frame(rng):
    """A textured image, a depth map of a tilted plane and a few Nerfel frames on it."""
    H, W = CAM.height, CAM.width
    rgb = (rng.random((H, W, 3)) * 255).astype(np.uint8)
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    # plane n . p = 2 with n tilted; depth z = 2 / (n . ray(u, v)) for ray z = 1
    n = np.array([0.2, -0.1, 1.0])
    ray = np.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, np.ones_like(u, dtype=float)], -1)
    depth = (2.0 / (ray @ n)).astype(np.float32)
    depth[:20, :30] = 0  # a hole
    T_world_cam = np.eye(4)
    T_world_cam[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0] * [1, 1, 1]
    if np.linalg.det(T_world_cam[:3, :3]) < 0:
        T_world_cam[:3, 0] *= -1
    T_world_cam[:3, 3] = rng.normal(size=3)
    # Nerfel origins on the plane at a few pixels (one near the border, one behind the camera)
    px = np.array([[160.0, 120.0], [40.0, 200.0], [300.5, 10.2]])
    z = np.array([depth[int(p[1]), int(p[0])] for p in px])
    o_cam = np.concatenate([np.stack([(px[:, 0] - CAM.cx) / CAM.fx * z, (px[:, 1] - CAM.cy) / CAM.fy * z, z], 1),
                            [[0, 0, -1.0]]])
    T_wn = np.stack([np.eye(4)] * 4)
    for i, o in enumerate(o_cam):
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        R[:, 0] *= np.sign(np.linalg.det(R))
        T_wn[i, :3, :3] = R
        T_wn[i, :3, 3] = T_world_cam[:3, :3] @ o + T_world_cam[:3, 3]
    return rgb, depth, T_world_cam, T_wn


@pytest.mark.parametrize("antialias", [False, True])
def test_extract_crops_geometry_and_values(antialias):
    rng = np.random.default_rng(2)
    rgb, depth, T_wc, T_wn = _plane_frame(rng)
    S, r = 24, 0.3
    c = extract_crops(rgb, depth, CAM, T_wc, T_wn, r, S, antialias=antialias)
    np.testing.assert_array_equal(c.ok, [True, True, True, False])
    assert not c.rgb[3].any() and not c.mask[3].any()
    ok = np.flatnonzero(c.ok)
    # the pose: T_nerfel_cam = inv(T_world_nerfel) @ T_world_cam
    np.testing.assert_allclose(c.T_nerfel_cam, np.linalg.inv(T_wn) @ T_wc, atol=1e-12)
    for i in ok:
        fx, fy, cx, cy = c.K_crop[i]
        # the Nerfel origin projects to the crop centre
        o = np.linalg.inv(c.T_nerfel_cam[i]) @ [0, 0, 0, 1.0]
        np.testing.assert_allclose([fx * o[0] / o[2] + cx, fy * o[1] / o[2] + cy], [(S - 1) / 2] * 2, atol=1e-9)
        # the whole sphere is inside the crop and touches its border
        d = rng.normal(size=(20000, 3))
        p = o[:3] + r * d / np.linalg.norm(d, axis=1, keepdims=True)
        uv = np.stack([fx * p[:, 0] / p[:, 2] + cx, fy * p[:, 1] / p[:, 2] + cy], 1)
        assert uv.min() >= -0.5 - 1e-9 and uv.max() <= S - 0.5 + 1e-9
        assert min(uv.min(), S - 1 - uv.max()) < -0.45

    # RGB: the frame sampled (bilinear) along the crop's rays, from the pyramid level chosen
    uv = crop_to_frame_pixels(c.K_crop[ok], CAM, S)
    img = torch.from_numpy(rgb.astype(np.float64)).permute(2, 0, 1)[None]
    for k, i in enumerate(ok):
        L = int(c.level[i])
        step = CAM.fx / c.K_crop[i, 0]
        assert L == (int(np.floor(np.log2(step))) if antialias else 0)
        level = F.avg_pool2d(img, 2**L) if L else img  # 2^L x 2^L box averages == L halvings
        lvl = level[0].permute(1, 2, 0).numpy()
        uv_l = (uv[k] + 0.5) / 2**L - 0.5
        inside = (uv[k, ..., 0] >= -0.5) & (uv[k, ..., 0] <= CAM.width - 0.5) & (uv[k, ..., 1] >= -0.5) & (
            uv[k, ..., 1] <= CAM.height - 0.5)
        want = np.clip(np.round(grid_sample_reference(lvl, uv_l)), 0, 255) * inside[..., None]
        assert np.abs(c.rgb[i].astype(float) - want).max() <= 1  # rounding of float32 vs float64 halves
        assert np.mean(c.rgb[i].astype(float) != want) < 0.01
        # depth: nearest frame pixel; mask: back-projection inside the sphere (brute force)
        iu, iv = np.floor(uv[k, ..., 0] + 0.5).astype(int), np.floor(uv[k, ..., 1] + 0.5).astype(int)
        valid = (iu >= 0) & (iu < CAM.width) & (iv >= 0) & (iv < CAM.height)
        zd = np.where(valid, depth[np.clip(iv, 0, CAM.height - 1), np.clip(iu, 0, CAM.width - 1)], 0)
        np.testing.assert_array_equal(c.depth[i], zd)
        fx, fy, cx, cy = c.K_crop[i]
        for (a, b) in [(3, 5), (S // 2, S // 2), (S - 1, 0), (10, 17)]:
            if zd[a, b] > 0:
                p_cam = np.array([(b - cx) / fx * zd[a, b], (a - cy) / fy * zd[a, b], zd[a, b], 1.0])
                assert c.mask[i, a, b] == (np.linalg.norm((c.T_nerfel_cam[i] @ p_cam)[:3]) <= r)
            else:
                assert not c.mask[i, a, b]
    assert c.mask[ok[0]].mean() > 0.3  # the plane through the centre fills much of the crop
    assert (c.depth[ok[2]] == 0).mean() > 0.2  # border crop: part of it lies outside the frame


def test_bilinear_edge_rules_share_one_interpolation_and_match_the_torch_sampler():
    """``edge="centres"`` (the planar prediction, ``planar_warp``) is torch's ``grid_sample``
    sampler of the refinement (``solve.patches.sample_bilinear``) inside, 0 outside;
    ``edge="half"`` (crops) gives the same values where both are inside, the edge value
    in the outer half pixel, and refuses non-finite positions."""
    import torch

    from nerfels.solve.patches import sample_bilinear

    rng = np.random.default_rng(3)
    H, W = 7, 11  # not square: a swapped u / v shows
    img = rng.random((H, W, 3))
    uv = np.concatenate([rng.uniform(-1.0, [W, H], (400, 2)),
                         [[0, 0], [W - 1, H - 1], [-0.5, 3], [W - 0.5, 2], [3, -0.25], [np.nan, 2], [2, np.inf]]])
    c, inside_c = bilinear(img, uv, edge="centres")
    want, want_inside = sample_bilinear(torch.from_numpy(img).permute(2, 0, 1), torch.from_numpy(uv))
    finite = np.isfinite(uv).all(-1)
    np.testing.assert_array_equal(inside_c[finite], want_inside.numpy()[finite])
    assert not inside_c[~finite].any()
    np.testing.assert_allclose(c[inside_c], want.numpy()[inside_c], rtol=0, atol=1e-12)
    assert (c[~inside_c] == 0).all()
    h, inside_h = bilinear(img, uv)
    assert (inside_h >= inside_c).all() and inside_h[-5:-2].all() and not inside_h[-2:].any()
    np.testing.assert_array_equal(h[inside_c], c[inside_c])
    np.testing.assert_array_equal(h[-5], img[3, 0])  # u = -0.5: the edge column
    np.testing.assert_allclose(h[-4], img[2, W - 1], atol=1e-15)
    with pytest.raises(ValueError, match="edge"):
        bilinear(img, uv, edge="wrap")
