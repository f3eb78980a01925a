"""Patch models: bilinear sampling, the planar warp vs explicit homographies and
cv2.warpPerspective, float64 gradients vs finite differences, masks, the colour footprint."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.se3 import se3_exp
from nerfels.render.crops import bilinear
from nerfels.solve.patches import ColourPatches, PlanarPatches, image_tensor, sample_bilinear
from nerfels.train.validate import plane_homography

from .conftest import texture


def _smooth_image(width: int = 160, height: int = 120) -> np.ndarray:
    """``[H, W, 3]`` float in [0, 1]: a blurred photograph crop (smooth at the pixel scale)."""
    tex = texture()[100 : 100 + height, 150 : 150 + width] / 255.0
    return np.ascontiguousarray(tex)


def test_sample_bilinear_matches_numpy_reference_and_pixel_centres():
    img = _smooth_image()
    t = image_tensor(img)
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [159, 119], (500, 2))
    got, inside = sample_bilinear(t, torch.from_numpy(uv))
    ref, _ = bilinear(img, uv)
    np.testing.assert_allclose(got.numpy(), ref, atol=1e-12)
    assert inside.all()
    # integer coordinates are pixel centres
    got, _ = sample_bilinear(t, torch.tensor([[3.0, 7.0], [159.0, 119.0]], dtype=torch.float64))
    np.testing.assert_allclose(got.numpy(), img[[7, 119], [3, 159]], atol=1e-12)
    _, inside = sample_bilinear(t, torch.tensor([[-0.01, 5.0], [159.01, 5.0], [5.0, 119.0]], dtype=torch.float64))
    assert inside.tolist() == [False, False, True]
    # uint8 input is scaled to [0, 1]
    assert float(image_tensor(np.full((4, 4, 3), 255, np.uint8)).max()) == 1.0


def _plane_setup(width=160, height=120):
    K = np.array([[130.0, 0, 79.5], [0, 130.0, 59.5], [0, 0, 1]])
    cam = PinholeCamera.from_K(K, width, height)
    T = np.eye(4)
    c, s = np.cos(np.radians(6)), np.sin(np.radians(6))
    T[:3, :3] = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ np.array([[1, 0, 0], [0, np.cos(0.05), -np.sin(0.05)],
                                                                         [0, np.sin(0.05), np.cos(0.05)]])
    T[:3, 3] = [0.15, -0.03, -0.2]
    return K, cam, T


def test_planar_uv_is_the_plane_homography_of_the_patch_grid():
    K, cam, T = _plane_setup()
    xy = np.array([[60.3, 50.7], [100.0, 70.2]])
    z = np.array([2.0, 3.5])
    model = PlanarPatches(image_tensor(_smooth_image()), xy, z, cam, cam, size=8)
    pred = model.predict(torch.from_numpy(T))
    assert pred.uv.shape == (2, 64, 2) and pred.colour.shape == (2, 64, 3) and pred.mask.shape == (2, 64)
    grid = model.ref_uv.numpy()  # [2, 64, 2]
    # centred on the keypoint with 1 px spacing: offsets -3.5 .. 3.5
    np.testing.assert_allclose(grid.mean(1), xy, atol=1e-12)
    np.testing.assert_allclose(grid[0, 1] - grid[0, 0], [1.0, 0.0])
    for p in range(2):
        Hm = plane_homography(K, K, T, np.array([0.0, 0.0, 1.0]), z[p])
        expected = cv2.perspectiveTransform(grid[p][None], Hm)[0]
        np.testing.assert_allclose(pred.uv[p].numpy(), expected, atol=1e-9)


def test_planar_warp_matches_cv2_warp_perspective():
    """A query image made by cv2.warpPerspective of the reference with the plane's
    homography: the planar prediction agrees with it at the true pose (up to the two
    bilinear resamplings), and not at a wrong pose."""
    K, cam, T = _plane_setup()
    ref = _smooth_image().astype(np.float32)
    z = 2.5
    Hm = plane_homography(K, K, T, np.array([0.0, 0.0, 1.0]), z)
    query = cv2.warpPerspective(ref, Hm, (160, 120), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    xy = np.array([[50.0, 40.0], [90.0, 60.0], [110.0, 80.0]])
    model = PlanarPatches(image_tensor(ref), xy, np.full(3, z), cam, cam, size=16)
    q = image_tensor(query)

    def error(T_):
        pred = model.predict(torch.from_numpy(T_))
        obs, inside = sample_bilinear(q, pred.uv)
        m = pred.mask & inside
        return float((pred.colour - obs).abs()[m].mean()), int(m.sum())

    err, n = error(T)
    assert n == 3 * 256
    assert err < 4e-3  # colours in [0, 1]
    wrong = se3_exp(torch.tensor([0.0, 0.01, 0.0, 0.02, 0.0, 0.0], dtype=torch.float64)).numpy() @ T
    assert error(wrong)[0] > 5 * err


def test_planar_residual_gradient_matches_finite_differences():
    K, cam, T = _plane_setup()
    ref = image_tensor(_smooth_image())
    query = image_tensor(np.ascontiguousarray(texture()[150:270, 170:330] / 255.0))
    model = PlanarPatches(ref, np.array([[60.3, 50.7], [100.0, 70.2]]), np.array([2.0, 3.5]), cam, cam, size=4)
    T0 = torch.from_numpy(T)
    mask = model.predict(T0).mask

    def residual(xi):
        pred = model.predict(se3_exp(xi) @ T0)
        obs, _ = sample_bilinear(query, pred.uv)
        return (pred.colour - obs)[mask]

    xi = torch.tensor([1e-3, -2e-3, 5e-4, 1e-3, 2e-3, -1e-3], dtype=torch.float64, requires_grad=True)
    # Small steps: a bilinear sample crossing a pixel edge has a kink the difference would see.
    assert torch.autograd.gradcheck(residual, (xi,), eps=1e-8, atol=1e-5, rtol=1e-4)
    J = torch.autograd.functional.jacobian(residual, xi)
    assert float(J.abs().max()) > 1e-2  # the check is not vacuous


def test_planar_masks_outside_and_behind():
    K, cam, _ = _plane_setup()
    xy = np.array([[2.0, 60.0], [80.0, 60.0]])  # the first patch leaves the reference image
    model = PlanarPatches(image_tensor(_smooth_image()), xy, np.array([2.0, 2.0]), cam, cam, size=8)
    pred = model.predict(torch.eye(4, dtype=torch.float64))
    assert pred.mask[1].all()
    m0 = pred.mask[0].reshape(8, 8)
    assert not m0[:, :2].any() and m0[:, 2:].all()  # columns u = -1.5, -0.5 are outside [0, W-1]
    # shift the query 1 m to the right: the left patch moves outside the query image
    T = np.eye(4)
    T[0, 3] = -1.0
    assert not model.predict(torch.from_numpy(T)).mask[0].any()
    T = np.eye(4)
    T[2, 3] = -5.0  # the planes end up behind the query camera
    assert not model.predict(torch.from_numpy(T)).mask.any()


def test_colour_footprint_offsets_and_gradient():
    K, cam, T = _plane_setup()
    img = image_tensor(_smooth_image())
    xy = np.array([[60.0, 50.0], [100.5, 70.25]])
    z = np.array([2.0, 3.0])
    X = np.c_[xy, np.ones(2)] @ np.linalg.inv(K).T * z[:, None]
    model = ColourPatches(img, xy, X, cam, footprint_radius=1)
    assert model.patch_shape == (3, 3)
    np.testing.assert_allclose(model.ref_colour[0, 4].numpy(), _smooth_image()[50, 60], atol=1e-12)  # centre
    np.testing.assert_allclose(model.ref_colour[0, 0].numpy(), _smooth_image()[49, 59], atol=1e-12)  # (-1, -1)
    pred = model.predict(torch.from_numpy(T))
    proj = X @ T[:3, :3].T + T[:3, 3]
    proj = proj[:, :2] / proj[:, 2:] * 130.0 + [79.5, 59.5]
    np.testing.assert_allclose(pred.uv[:, 4].numpy(), proj, atol=1e-10)
    np.testing.assert_allclose((pred.uv[:, 8] - pred.uv[:, 4]).numpy(), [[1.0, 1.0]] * 2, atol=1e-12)
    # single-pixel colour (the paper's literal baseline) and a pose gradient through the query sampling
    single = ColourPatches(img, xy, X, cam, footprint_radius=0)
    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    pred = single.predict(se3_exp(xi) @ torch.from_numpy(T))
    obs, _ = sample_bilinear(img, pred.uv)
    ((pred.colour - obs) ** 2).sum().backward()
    assert pred.uv.shape == (2, 1, 2) and float(xi.grad.abs().max()) > 0


def test_bad_arguments_are_named():
    _, cam, _ = _plane_setup()
    img = image_tensor(_smooth_image())
    with pytest.raises(ConfigError, match="size"):
        PlanarPatches(img, np.zeros((1, 2)), np.ones(1), cam, cam, size=0)
    with pytest.raises(ConfigError, match="footprint_radius"):
        ColourPatches(img, np.zeros((1, 2)), np.ones((1, 3)), cam, footprint_radius=-1)
    with pytest.raises(ValueError, match="depth_ref"):
        PlanarPatches(img, np.zeros((2, 2)), np.ones(3), cam, cam)
    with pytest.raises(ValueError, match="> 0"):
        PlanarPatches(img, np.zeros((1, 2)), np.zeros(1), cam, cam)
    with pytest.raises(ValueError, match="points_ref"):
        ColourPatches(img, np.zeros((2, 2)), np.ones((2, 2)), cam)
    with pytest.raises(ValueError, match="H, W"):
        image_tensor(np.zeros((4, 4)))
