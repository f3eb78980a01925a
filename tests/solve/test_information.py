"""``nerfels.solve.information``: each term's gradient, Hessian, shift and covariance.

Checked in float64 against independent computations: gradients and Gauss-Newton
Hessians against central differences of the solver's own block costs (where the
residuals vanish the GN Hessian is the Hessian); the per-patch figures add up to the
photometric term's; closed forms: from a pose moved by a known small twist the
reprojection term's shift is that twist back (to second order), the shift at the truth
of exact data is zero, and the reprojection covariance is the Monte-Carlo covariance of
the least-squares pose under known Gaussian pixel noise; the translation, rotation and
camera-centre standard deviations are the covariance pushed through the difference
Jacobians of ``t`` and ``c = -R^T t``; a rank-deficient matrix gets a generalised
inverse, its rank, and infinite deviations along what it does not see."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.se3 import se3_exp, se3_inverse, se3_log
from nerfels.solve.information import (cost_slices, pose_information, pseudo_inverse, term_costs,
                                       twist_coordinates)
from nerfels.solve.joint import JointConfig, JointOptimizer
from nerfels.solve.patches import PlanarPatches

W, H = 160, 120
CAM = PinholeCamera(fx=150.0, fy=140.0, cx=79.5, cy=60.5, width=W, height=H)
Z0 = 2.0  # the textured plane z = Z0 in the reference camera


def _T_true() -> torch.Tensor:
    return se3_exp(torch.tensor([0.03, -0.05, 0.02, 0.08, -0.03, 0.05], dtype=torch.float64))


def _texture(X: np.ndarray, Y: np.ndarray) -> np.ndarray:  # [..., 3] smooth colours in [0, 1]
    return np.stack([0.5 + 0.3 * np.sin(3.1 * X + 1.3 * Y), 0.5 + 0.3 * np.cos(2.3 * Y - 1.7 * X),
                     0.5 + 0.2 * np.sin(2.0 * X) * np.cos(2.9 * Y)], -1)


def _plane_images(T_qr: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """``[3, H, W]`` reference and query images of the textured plane, analytically."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    x, y = (u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy
    ref = _texture(x * Z0, y * Z0)
    # query ray p_q = lam [x, y, 1]; in the reference p_r = R^T (p_q - t); z_r = Z0
    R, t = T_qr[:3, :3], T_qr[:3, 3]
    d = np.stack([x, y, np.ones_like(x)], -1) @ R  # rows R^T [x, y, 1]
    o = -(R.T @ t)
    lam = (Z0 - o[2]) / d[..., 2]
    p = o + lam[..., None] * d
    query = _texture(p[..., 0], p[..., 1])
    to = lambda a: torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1)))  # noqa: E731
    return to(ref), to(query)


def _points(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` reference points in front of the camera and their exact query projections at the truth."""
    rng = np.random.default_rng(seed)
    uv = rng.uniform([10, 10], [W - 10, H - 10], size=(n, 2))
    z = rng.uniform(1.0, 4.0, size=n)
    X = CAM.unproject(torch.from_numpy(uv), torch.from_numpy(z)).numpy()
    p = X @ _T_true().numpy()[:3, :3].T + _T_true().numpy()[:3, 3]
    xy = CAM.project(torch.from_numpy(p))[0].numpy()
    return X, xy


def _fd(problem, T, name: str, h: float = 1e-6, hessian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Central-difference gradient [6] and Hessian [6, 6] of term ``name``'s cost at ``T``."""
    def c(xi):
        return term_costs(problem, se3_exp(torch.from_numpy(xi)) @ T)[name]

    e = np.eye(6)
    g = np.array([(c(h * e[j]) - c(-h * e[j])) / (2 * h) for j in range(6)])
    if not hessian:
        return g, None
    hh = 1e-4
    Hs = np.zeros((6, 6))
    for i in range(6):
        for j in range(6):
            Hs[i, j] = (c(hh * (e[i] + e[j])) - c(hh * (e[i] - e[j])) - c(hh * (e[j] - e[i]))
                        + c(-hh * (e[i] + e[j]))) / (4 * hh * hh)
    return g, Hs


def test_reprojection_gradient_hessian_and_shift_closed_form():
    X, xy = _points(40, 0)
    T_true = _T_true()
    problem = JointOptimizer(T_true, X, xy, CAM, None, None, JointConfig.preset("noise"), sigma_px=0.5)
    at_truth = pose_information(problem, T_true)
    rep = at_truth.terms["reprojection"]
    assert np.abs(rep.gradient).max() < 1e-9 and np.abs(rep.shift).max() < 1e-9 and rep.rank == 6
    g, Hs = _fd(problem, T_true, "reprojection")
    np.testing.assert_allclose(rep.hessian, Hs, rtol=1e-4, atol=1e-6 * np.abs(Hs).max())  # r = 0: GN is exact
    # from a pose moved by a small twist the shift is that twist back, to second order
    delta = np.array([2e-4, -1e-4, 3e-4, 1e-3, 5e-4, -8e-4])
    T = se3_exp(torch.from_numpy(-delta)) @ T_true
    info = pose_information(problem, T).terms["reprojection"]
    np.testing.assert_allclose(info.shift, delta, rtol=0, atol=2e-3 * np.abs(delta).max())
    t_err = float(torch.linalg.norm(T[:3, 3] - T_true[:3, 3]))
    assert info.shift_t_m == pytest.approx(t_err, rel=1e-2)
    assert info.shift_r_deg == pytest.approx(math.degrees(np.linalg.norm(delta[:3])), rel=1e-2)
    g, _ = _fd(problem, T, "reprojection", hessian=False)
    np.testing.assert_allclose(info.gradient, g, rtol=1e-6, atol=1e-9 * np.abs(g).max())
    # the joint objective is the reprojection term alone here
    np.testing.assert_allclose(pose_information(problem, T).terms["joint"].shift, info.shift, atol=1e-15)


def test_robust_kernel_gradient_is_the_cost_derivative():
    """With a Cauchy kernel and outliers the IRLS gradient is still dC/dxi."""
    X, xy = _points(30, 1)
    xy = xy + np.random.default_rng(2).normal(0, 3.0, xy.shape)
    cfg = JointConfig.preset("noise", robust="cauchy", robust_scale_px=2.0)
    problem = JointOptimizer(_T_true(), X, xy, CAM, None, None, cfg, sigma_px=1.0)
    info = pose_information(problem, _T_true()).terms["reprojection"]
    g, _ = _fd(problem, _T_true(), "reprojection", hessian=False)
    np.testing.assert_allclose(info.gradient, g, rtol=1e-5, atol=1e-8 * np.abs(g).max())
    assert np.abs(info.gradient).max() > 1e-3  # noisy keypoints: not at the minimum


def test_reprojection_covariance_is_the_monte_carlo_covariance():
    """sigma^2 (J^T J)^-1 against 400 least-squares poses under 0.5 px Gaussian noise, solved
    independently (OpenCV's iterative PnP from the truth)."""
    import cv2

    X, xy = _points(25, 3)
    sigma = 0.5
    T_true = _T_true()
    info = pose_information(JointOptimizer(T_true, X, xy, CAM, None, None, JointConfig.preset("noise"),
                                           sigma_px=sigma), T_true)
    rep = info.terms["reprojection"]
    rng = np.random.default_rng(4)
    K = np.array([[CAM.fx, 0, CAM.cx], [0, CAM.fy, CAM.cy], [0, 0, 1]])
    r0, t0 = cv2.Rodrigues(T_true.numpy()[:3, :3])[0], T_true.numpy()[:3, 3:].copy()
    twists = []
    for _ in range(400):
        noisy = xy + rng.normal(0, sigma, xy.shape)
        ok, r, t = cv2.solvePnP(X, noisy, K, None, r0.copy(), t0.copy(), useExtrinsicGuess=True,
                                flags=cv2.SOLVEPNP_ITERATIVE)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = cv2.Rodrigues(r)[0], t[:, 0]
        twists.append(se3_log(torch.from_numpy(T) @ se3_inverse(T_true)).numpy())
    emp = np.cov(np.array(twists).T)
    std_emp, std_pred = np.sqrt(np.diag(emp)), np.sqrt(np.diag(rep.covariance))
    np.testing.assert_allclose(std_emp, std_pred, rtol=0.15)  # 300 draws: std's own error ~4%
    assert rep.sigma_r_deg == pytest.approx(np.degrees(std_pred[:3]), rel=1e-12)
    # translation of T and the camera centre: the covariance through their difference Jacobians
    def t_of(xi):
        return (se3_exp(torch.from_numpy(xi)) @ T_true)[:3, 3].numpy()

    def c_of(xi):
        T = (se3_exp(torch.from_numpy(xi)) @ T_true).numpy()
        return -T[:3, :3].T @ T[:3, 3]

    h, e = 1e-7, np.eye(6)
    Jt = np.stack([(t_of(h * e[j]) - t_of(-h * e[j])) / (2 * h) for j in range(6)], 1)
    Jc = np.stack([(c_of(h * e[j]) - c_of(-h * e[j])) / (2 * h) for j in range(6)], 1)
    np.testing.assert_allclose(rep.sigma_t_m, np.sqrt(np.diag(Jt @ rep.covariance @ Jt.T)), rtol=1e-5)
    np.testing.assert_allclose(rep.centre_cov_m2, Jc @ rep.covariance @ Jc.T, rtol=1e-5,
                               atol=1e-6 * np.abs(rep.centre_cov_m2).max())


def _planar_problem(reprojection: bool = True, affine: bool = False):
    T_true = _T_true()
    ref, query = _plane_images(T_true.numpy())
    xy_ref = np.array([[40, 30], [80, 30], [120, 30], [40, 90], [80, 90], [120, 90]], np.float64)
    patches = PlanarPatches(ref, xy_ref, np.full(6, Z0), CAM, CAM, size=9)
    X, xy = _points(30, 5)
    cfg = JointConfig.preset("noise", reprojection=reprojection, affine_brightness=affine)
    return JointOptimizer(T_true, X, xy, CAM, query, patches, cfg, sigma_px=0.5), T_true


def test_photometric_term_patches_and_fd():
    problem, T_true = _planar_problem()
    info = pose_information(problem, T_true)
    pho = info.terms["photometric"]
    assert info.in_cost == ("reprojection", "photometric") and len(info.patches) == 6
    # exact planar patches on the analytic plane: only the query's bilinear resampling errs
    assert pho.shift_t_m < 2e-3 and pho.shift_r_deg < 0.05
    # the patches add up to the term
    np.testing.assert_allclose(sum(p.gradient for p in info.patches), pho.gradient, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(sum(p.hessian for p in info.patches), pho.hessian, rtol=1e-10)
    np.testing.assert_allclose(sum(p.fisher for p in info.patches), pho.fisher, rtol=1e-10)
    # away from the truth: the gradient is the derivative of the solver's cost
    T = se3_exp(torch.tensor([0.004, -0.003, 0.002, 0.01, 0.008, -0.006], dtype=torch.float64)) @ T_true
    at = pose_information(problem, T)
    g, _ = _fd(problem, T, "photometric", hessian=False)
    np.testing.assert_allclose(at.terms["photometric"].gradient, g, rtol=1e-4, atol=1e-4 * np.abs(g).max())
    # the photometric term alone pulls back towards the truth
    back = twist_coordinates(se3_exp(torch.from_numpy(at.terms["photometric"].shift)) @ T, T_true)
    before = twist_coordinates(T, T_true)
    assert np.linalg.norm(back[3:]) < 0.2 * np.linalg.norm(before[3:])
    # joint: both terms, informations added
    np.testing.assert_allclose(at.terms["joint"].fisher, at.terms["photometric"].fisher
                               + at.terms["reprojection"].fisher, rtol=1e-12)


def test_photometric_only_keeps_the_reprojection_figures_out_of_the_joint():
    problem, T_true = _planar_problem(reprojection=False, affine=True)
    info = pose_information(problem, T_true)
    assert info.in_cost == ("photometric",) and "reprojection" in info.terms
    np.testing.assert_allclose(info.terms["joint"].hessian, info.terms["photometric"].hessian, rtol=1e-12)
    T = se3_exp(torch.tensor([0.003, 0.002, -0.001, -0.01, 0.005, 0.004], dtype=torch.float64)) @ T_true
    g, _ = _fd(problem, T, "photometric", hessian=False)  # the affine brightness is solved at every evaluation
    got = pose_information(problem, T, patches=False).terms["photometric"].gradient
    # the solver treats gain and bias as constants in its Jacobian (their envelope derivative is zero)
    np.testing.assert_allclose(got, g, rtol=1e-3, atol=1e-3 * np.abs(g).max())


def test_cost_slices_are_minimal_at_the_truth():
    problem, T_true = _planar_problem()
    offs_t, offs_r = np.linspace(-0.02, 0.02, 9), np.linspace(-1.0, 1.0, 9)
    sl = cost_slices(problem, T_true, offs_t, offs_r)
    assert set(sl) == {"reprojection", "photometric", "total"} and sl["total"].shape == (6, 9)
    for term in sl:
        assert (np.argmin(sl[term], axis=1) == 4).all(), term
    np.testing.assert_allclose(sl["total"], sl["reprojection"] + sl["photometric"], rtol=1e-12)
    assert sl["reprojection"][:, 4] == pytest.approx(0.0, abs=1e-18)
    xi = np.array([0.5, -0.2, 0.1, 0.01, 0.02, -0.03])
    T = se3_exp(torch.from_numpy(np.concatenate([np.radians(xi[:3]), xi[3:]]))) @ T_true
    np.testing.assert_allclose(twist_coordinates(T, T_true), xi, atol=1e-12)


def test_pseudo_inverse_of_a_rank_deficient_matrix_in_mixed_units():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(2, 6)) * np.array([1e3, 1e3, 1e3, 1, 1, 1])  # rad columns and m columns
    A = J.T @ J
    A_plus, null, rank = pseudo_inverse(A)
    assert rank == 2 and null.shape == (6, 4)
    np.testing.assert_allclose(A @ A_plus @ A, A, rtol=1e-7, atol=1e-9 * np.abs(A).max())
    np.testing.assert_allclose(A @ null, 0, atol=1e-6 * np.abs(A).max())
    from nerfels.solve.information import term_information

    info = term_information(torch.eye(4, dtype=torch.float64), np.zeros(6), A, A, 1.0, 0.0, 2)
    assert info.rank == 2 and np.isinf(info.sigma_t_m).all() and np.isinf(info.sigma_r_deg).all()
    full = term_information(torch.eye(4, dtype=torch.float64), np.ones(6), np.eye(6), np.eye(6), 1.0, 0.0, 6)
    np.testing.assert_allclose(full.shift, -np.ones(6)) and np.testing.assert_allclose(full.sigma_t_m, 1.0)
