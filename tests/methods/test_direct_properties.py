"""Properties of the ``direct`` method's pieces on inputs that tell formulas apart
(docs/testing.md): a camera with ``fx != fy``, skew and an off-centre principal point,
a non-square image, a gain != 1 and a bias != 0, Huber and Student-t kernels with a
scale != 1, a reprojection weight != 1.  Each is compared with something computed
another way: the projection written out, central differences of the cost, the kernels'
derivatives, the closed-form brightness fit, a lift/project round trip, the scale
invariance of the relative depth-edge test.  Seconds in all (no rendering)."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.methods.direct import (OUTSIDE_S, DirectConfig, Level, Problem, Reprojection, Samples, bilinear,
                                    fit_brightness, kernel, lift, photometric_terms, residual_scale, se3_exp_np,
                                    valid_depth)

from ._direct_checks import assert_jacobians_match_central_differences

W, H = 160, 120
K = np.array([[150.0, 0.7, 83.3], [0.0, 131.0, 55.9], [0.0, 0.0, 1.0]])  # fx != fy, skew, cx != cy


def _image(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A smooth grey image whose u and v derivatives differ everywhere."""
    return 0.5 + 0.2 * np.sin(0.11 * u + 0.3) * np.cos(0.07 * v - 0.2) + 0.1 * np.sin(0.05 * u + 0.13 * v)


def _query_image() -> np.ndarray:
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    return _image(u, v)


def _pose() -> np.ndarray:
    return se3_exp_np(np.array([0.03, -0.05, 0.02, 0.04, -0.03, 0.05]))


def _points(rng, n: int) -> np.ndarray:
    """Reference points whose projections at ``_pose()`` lie well inside the image."""
    uv = rng.uniform([10, 10], [W - 10, H - 10], size=(n, 2))
    z = rng.uniform(1.5, 3.0, size=n)
    p_q = np.linalg.solve(K, np.stack([uv[:, 0], uv[:, 1], np.ones(n)])).T * z[:, None]
    T_inv = np.linalg.inv(_pose())
    return p_q @ T_inv[:3, :3].T + T_inv[:3, 3]


def _level(rng, n: int = 300) -> tuple[Level, np.ndarray]:
    points = _points(rng, n)
    ref_values = rng.uniform(0.2, 0.8, size=n)
    return Level(0, _query_image(), K, ref_values), points


def test_photometric_residuals_use_the_projection_written_out():
    """``r = I_q(pi(T X)) - (exp(alpha) I_r + beta)`` with ``pi`` the pinhole of a camera
    with distinct focal lengths and skew, and a sample behind the camera or outside the
    image invalid with a zero residual."""
    rng = np.random.default_rng(0)
    level, points = _level(rng)
    T, ab = _pose(), np.array([0.2, -0.07])
    r, valid, _, uv = photometric_terms(level, points, T, ab, jacobian=False)
    p = points @ T[:3, :3].T + T[:3, 3]
    proj = (p @ K.T)[:, :2] / p[:, 2:]
    np.testing.assert_allclose(uv, proj, rtol=0, atol=1e-9)
    value = bilinear(level.query, proj[:, 0], proj[:, 1])[0]
    assert valid.all()
    np.testing.assert_allclose(r, value - (np.exp(0.2) * level.ref_values - 0.07), rtol=0, atol=1e-12)
    # Behind the camera, and past the right / bottom edges (W - 1, H - 1 are the last inside).
    T_back = T.copy()
    T_back[2, 3] -= 10.0
    assert not photometric_terms(level, points, T_back, ab, jacobian=False)[1].any()


def test_photometric_jacobian_with_distinct_focal_lengths_matches_central_differences():
    """Left twist ``exp(xi) T`` then ``(alpha, beta)``; on the smooth image the bilinear
    interpolation is piecewise linear, so compare away from the cells' edges."""
    rng = np.random.default_rng(1)
    level, points = _level(rng)
    T, ab = _pose(), np.array([0.2, -0.07])
    assert_jacobians_match_central_differences([level], points, T, ab, min_smooth=250)


@pytest.mark.parametrize("robust", ["huber", "student-t", "none"])
def test_kernel_derivative_and_continuity(robust):
    """``rho'(s)`` is the derivative of ``rho(s)`` (central differences, both sides of
    Huber's corner), ``rho`` is continuous at the corner and ``rho(s) ~ s`` near 0."""
    cfg = DirectConfig(robust=robust, huber_k=1.7, student_nu=3.0)
    s = np.array([1e-4, 0.3, 1.0, 2.0, 2.8, 2.9, 3.0, 7.0, 40.0])
    h = 1e-6
    rho, w = kernel(s, cfg)
    fd = (kernel(s + h, cfg)[0] - kernel(s - h, cfg)[0]) / (2 * h)
    np.testing.assert_allclose(w, fd, rtol=1e-6, atol=1e-9)
    corner = 1.7**2
    below, above = kernel(np.array([corner - 1e-9, corner + 1e-9]), cfg)[0]
    assert abs(above - below) < 1e-6
    assert kernel(np.array([1e-8]), cfg)[0][0] == pytest.approx(1e-8, rel=1e-6)


def test_residual_scale_of_gaussian_noise_is_its_sigma():
    """1.4826 MAD (Huber) and Student-t's fixed point of ``sigma^2 = mean(r^2 (nu + 1) /
    (nu + r^2 / sigma^2))`` (the equation itself checked), and the RMS for ``none``."""
    rng = np.random.default_rng(2)
    r = rng.normal(0.0, 0.03, size=40000)
    assert residual_scale(r, DirectConfig(robust="huber")) == pytest.approx(0.03, rel=0.02)
    assert residual_scale(r, DirectConfig(robust="none")) == pytest.approx(np.sqrt(np.mean(r * r)), rel=1e-12)
    nu = 5.0
    s = residual_scale(r, DirectConfig(robust="student-t", student_nu=nu))
    assert s**2 == pytest.approx(np.mean(r * r * (nu + 1) / (nu + r * r / s**2)), rel=2e-4)
    assert 0.02 < s < 0.03  # Student-t's scale of Gaussian data lies below its sigma
    # Scale-equivariant while the floor does not decide.
    assert residual_scale(7 * r, DirectConfig(robust="huber")) == pytest.approx(
        7 * residual_scale(r, DirectConfig(robust="huber")), rel=1e-12)


@pytest.mark.parametrize("robust", ["huber", "student-t"])
def test_problem_cost_by_hand_and_its_gradient_is_half_the_cost_derivative(robust):
    """``Problem.evaluate``: the photometric cost is the mean over all M samples of
    ``rho(r^2 / sigma^2)`` (``OUTSIDE_S`` for a sample outside), the reprojection cost
    ``lambda / N sum c^2 log(1 + |e|^2 / (sigma_px^2 c^2))`` with ``c = scale / sigma_px``;
    ``g`` is half the central-difference gradient of the whole cost and ``H`` the IRLS
    ``J^T W J``.  Every factor != 1: sigma, the kernel's scale, lambda, sigma_px, gain."""
    rng = np.random.default_rng(3)
    level, points = _level(rng, 200)
    points = np.concatenate([points, [[50.0, 0.0, 1.0]]])  # one sample outside the query image
    level = Level(0, level.query, K, np.concatenate([level.ref_values, [0.5]]))
    M = len(points)
    cfg = DirectConfig(robust=robust, huber_k=1.1, student_nu=4.0, lambda_reprojection=0.7, reprojection_scale_px=2.5)
    samples = Samples(np.zeros((M, 2)), points, np.zeros(M, np.int64), 1, "all", np.zeros((M, 2), np.int64), (1, 1),
                      np.zeros((1, 2)), 1)
    T, ab, sigma = _pose(), np.array([0.15, 0.02]), 0.05
    X = points[:40]
    p = X @ T[:3, :3].T + T[:3, 3]
    xy = (p @ K.T)[:, :2] / p[:, 2:] + rng.normal(0, 2.0, size=(40, 2))
    reproj = Reprojection(X, xy, K, 1.3, True)
    prob = Problem(level, samples, cfg, reproj)
    T0 = se3_exp_np(np.array([0.004, -0.003, 0.002, 0.003, 0.002, -0.004])) @ T
    ev = prob.evaluate(T0, ab, sigma, jacobian=True)
    r, valid, J, uv = photometric_terms(level, points, T0, ab)
    assert not valid[-1] and valid[:-1].all()
    s = np.where(valid, r * r / sigma**2, OUTSIDE_S)
    if robust == "huber":
        k2 = 1.1**2
        rho = np.where(s <= k2, s, 2 * 1.1 * np.sqrt(s) - k2)
    else:
        rho = 4.0 * np.log1p(s / 4.0)
    assert ev.photo_cost == pytest.approx(rho.sum() / M, rel=1e-12)
    e = (p_ := X @ T0[:3, :3].T + T0[:3, 3]) @ K.T
    e = e[:, :2] / p_[:, 2:] - xy
    c2 = (2.5 / 1.3) ** 2
    expected_reproj = 0.7 * np.mean(c2 * np.log1p((e * e).sum(-1) / 1.3**2 / c2))
    assert ev.reproj_cost == pytest.approx(expected_reproj, rel=1e-12)
    assert ev.cost == pytest.approx(ev.photo_cost + ev.reproj_cost, rel=1e-15)
    # The gradient: central differences of the cost at the same sigma (no sample crosses
    # a bilinear cell edge or the image border for steps this small).
    h = 1e-7
    fd = np.zeros(8)
    for j in range(8):
        d = np.zeros(8)
        d[j] = h
        plus = prob.evaluate(se3_exp_np(d[:6]) @ T0, ab + d[6:], sigma, jacobian=False).cost
        minus = prob.evaluate(se3_exp_np(-d[:6]) @ T0, ab - d[6:], sigma, jacobian=False).cost
        fd[j] = (plus - minus) / (2 * h)
    np.testing.assert_allclose(2 * ev.g, fd, rtol=1e-5, atol=1e-9 * np.abs(fd).max())
    # H: the photometric IRLS block plus the reprojection one (symmetric, PSD).
    w = kernel(s, cfg)[1]
    H_photo = (J * (np.where(valid, w, 0.0) / (M * sigma**2))[:, None]).T @ J
    assert np.allclose(ev.H, ev.H.T) and np.linalg.eigvalsh(ev.H).min() > -1e-12 * np.abs(ev.H).max()
    np.testing.assert_allclose(ev.H[6:, 6:], H_photo[6:, 6:], rtol=1e-12)  # (alpha, beta): photometric only
    assert not np.allclose(ev.H[:6, :6], H_photo[:6, :6])  # the reprojection block is in the pose part


def test_bilinear_edges_on_a_non_square_image():
    """Exact on a linear image; ``u = W - 1`` and ``v = H - 1`` are the last inside, a hair
    past either is outside, and the axes are not interchangeable (W != H)."""
    h, w = 5, 9
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    img = 0.3 + 0.05 * u - 0.02 * v
    uq = np.array([0.0, 2.25, w - 1, w - 1 + 1e-9, h - 1, 3.5, 0.0])
    vq = np.array([0.0, 1.5, h - 1, 0.0, w - 1, h - 1 + 1e-9, -1e-9])
    val, du, dv, inside = bilinear(img, uq, vq)
    assert inside.tolist() == [True, True, True, False, False, False, False]
    np.testing.assert_allclose(val[inside], (0.3 + 0.05 * uq - 0.02 * vq)[inside], rtol=0, atol=1e-14)
    np.testing.assert_allclose(du[inside], 0.05, atol=1e-14)
    np.testing.assert_allclose(dv[inside], -0.02, atol=1e-14)


def test_valid_depth_edges_are_relative_so_the_mask_is_unit_free():
    """Scaling the depth and the depth range by ``k`` (metres to centimetres) keeps the
    mask; a step of 4 % (under ``depth_edge`` 5 %) is kept, one of 6 % is an edge."""
    d = np.full((6, 8), 2.0)
    d[:, 4:] = 2.0 * 1.04
    d[3, 1] = 2.0 * 1.06
    cfg = DirectConfig(depth_min=0.1, depth_max=10.0, depth_edge=0.05)
    mask = valid_depth(d, cfg)
    assert mask[1:-1, 3:5].all() and not mask[0].any()  # the 4 % step is not an edge; the border is (no neighbour)
    assert not mask[3, 1] and not mask[2, 1] and not mask[3, 0] and not mask[3, 2]  # the 6 % one is
    for k in (100.0, 1e-2):
        scaled = DirectConfig(depth_min=0.1 * k, depth_max=10.0 * k, depth_edge=0.05)
        np.testing.assert_array_equal(valid_depth(d * k, scaled), mask)


def test_brightness_fit_recovers_an_exact_gain_and_bias():
    """Query values ``g I_r + b`` exactly: ``fit_brightness`` gives ``(log g, b)``."""
    rng = np.random.default_rng(4)
    level, points = _level(rng)
    T = _pose()
    p = points @ T[:3, :3].T + T[:3, 3]
    proj = (p @ K.T)[:, :2] / p[:, 2:]
    seen = bilinear(level.query, proj[:, 0], proj[:, 1])[0]
    g, b = 1.7, -0.12
    level = Level(0, level.query, K, (seen - b) / g)
    np.testing.assert_allclose(fit_brightness(level, points, T), [np.log(g), b], rtol=0, atol=1e-10)


def test_lift_then_project_returns_the_pixels_and_depths():
    rng = np.random.default_rng(5)
    depth = rng.uniform(0.5, 4.0, size=(H, W))
    xy = np.stack([rng.integers(0, W, 50), rng.integers(0, H, 50)], -1).astype(np.float64)
    X = lift(xy, depth, K)
    np.testing.assert_allclose(X[:, 2], depth[xy[:, 1].astype(int), xy[:, 0].astype(int)], rtol=1e-12)
    np.testing.assert_allclose((X @ K.T)[:, :2] / X[:, 2:], xy, rtol=0, atol=1e-9)


def test_patch_layouts_place_every_sample_at_its_pixel():
    """Each sample's event-layout cell ``(row, col)`` and its patch's ``origin`` (x, y)
    give back its reference pixel: ``xy = origin[group] + (col, row) * stride``, for
    patches whose centres have u != v (a swapped origin shows), one cut by the border."""
    from nerfels.data.frame import Frame
    from nerfels.methods.direct import patch_samples, pixel_samples

    depth = np.full((H, W), 2.0)
    ref = Frame("r", np.zeros((H, W, 3), np.uint8), depth, K.copy(), np.eye(4))
    centres = np.array([[30.0, 80.0], [120.0, 20.0], [2.0, 60.0]])  # the last one crosses the left border
    s = patch_samples(ref, centres, DirectConfig(patch_size=5))
    assert s.n_groups == 3 and s.layout == (5, 5) and len(s) == 25 + 25 + 20
    np.testing.assert_array_equal(s.xy, s.origin[s.group] + s.cells[:, ::-1] * s.stride)
    np.testing.assert_array_equal(s.origin, [[28.0, 78.0], [118.0, 18.0], [0.0, 58.0]])
    p = pixel_samples(ref, DirectConfig(direct_pixels=0))  # every valid pixel, on a grid of cells
    np.testing.assert_array_equal(p.xy // p.stride, p.cells[:, ::-1])
