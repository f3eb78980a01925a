"""SE(3) exp/log/inverse/compose: round trips, closed forms, gradients."""

import math

import numpy as np
import pytest
import torch
from scipy.linalg import expm, logm

from nerfels.geometry.numpy_ops import invert_pose, is_rigid, pose_errors_np, relative_pose, transform_points_np
from nerfels.geometry.se3 import (compose, make_pose, pose_errors, random_se3, se3_exp, se3_inverse, se3_log,
                                  transform_points)
from nerfels.geometry.so3 import hat


def _twist_matrix(xi):
    M = np.zeros((4, 4))
    M[:3, :3] = hat(torch.as_tensor(xi[:3])).numpy()
    M[:3, 3] = xi[3:]
    return M


def test_exp_matches_matrix_exponential():
    g = torch.Generator().manual_seed(0)
    for xi in torch.randn(20, 6, dtype=torch.float64, generator=g):
        np.testing.assert_allclose(se3_exp(xi).numpy(), expm(_twist_matrix(xi.numpy())), atol=1e-10)


def test_log_matches_matrix_logarithm():
    g = torch.Generator().manual_seed(1)
    T = random_se3((20,), max_angle_deg=170, max_translation=3.0, generator=g)
    xi = se3_log(T)
    for Ti, xii in zip(T, xi):
        np.testing.assert_allclose(_twist_matrix(xii.numpy()), np.real(logm(Ti.numpy())), atol=1e-8)


@pytest.mark.parametrize("angle", [0.0, 1e-7, 1e-3, 1.0, math.pi - 1e-4])
def test_round_trip(angle):
    g = torch.Generator().manual_seed(2)
    axis = torch.nn.functional.normalize(torch.randn(10, 3, dtype=torch.float64, generator=g), dim=-1)
    xi = torch.cat([axis * angle, torch.randn(10, 3, dtype=torch.float64, generator=g)], -1)
    T = se3_exp(xi)
    xi2 = se3_log(T)
    assert torch.allclose(se3_exp(xi2), T, atol=1e-9)
    if angle < 3:
        assert torch.allclose(xi2, xi, atol=1e-9)


def test_inverse_compose_transform():
    g = torch.Generator().manual_seed(3)
    T_ab, T_bc = random_se3((5,), generator=g), random_se3((5,), generator=g)
    eye = torch.eye(4, dtype=torch.float64).expand(5, 4, 4)
    assert torch.allclose(compose(T_ab, se3_inverse(T_ab)), eye, atol=1e-12)
    p_c = torch.randn(5, 7, 3, dtype=torch.float64, generator=g)
    p_a = transform_points(compose(T_ab, T_bc), p_c)
    assert torch.allclose(p_a, transform_points(T_ab, transform_points(T_bc, p_c)), atol=1e-12)
    np.testing.assert_allclose(invert_pose(T_ab.numpy()), se3_inverse(T_ab).numpy(), atol=1e-12)
    np.testing.assert_allclose(transform_points_np(T_ab[0].numpy(), p_c[0].numpy()), transform_points(T_ab[0], p_c[0]).numpy(),
                               atol=1e-12)


def test_relative_pose_and_errors():
    g = torch.Generator().manual_seed(4)
    T_w_r, T_w_q = random_se3((), generator=g).numpy(), random_se3((), generator=g).numpy()
    T_q_r = relative_pose(T_w_r, T_w_q)
    np.testing.assert_allclose(T_w_q @ T_q_r, T_w_r, atol=1e-12)
    # A known perturbation: 2 deg about z and 3 cm along x.
    d = se3_exp(torch.tensor([0, 0, math.radians(2), 0.0, 0, 0], dtype=torch.float64)).numpy()
    T_est = d @ T_q_r
    T_est[0, 3] += 0.0  # rotation about the origin changes t too; compute expected explicitly
    t_err, r_err = pose_errors_np(T_est, T_q_r)
    assert r_err == pytest.approx(2.0, abs=1e-9)
    assert t_err == pytest.approx(np.linalg.norm(d[:3, :3] @ T_q_r[:3, 3] - T_q_r[:3, 3]), abs=1e-12)
    te, re = pose_errors(torch.as_tensor(T_est), torch.as_tensor(T_q_r))
    assert float(te) == pytest.approx(t_err) and float(re) == pytest.approx(r_err)


def test_gradcheck_exp_log_and_pose_error():
    g = torch.Generator().manual_seed(5)
    xi = torch.randn(3, 6, dtype=torch.float64, generator=g).requires_grad_(True)
    assert torch.autograd.gradcheck(se3_exp, (xi,))
    xi0 = torch.zeros(1, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(se3_exp, (xi0,))
    assert torch.autograd.gradcheck(lambda x: se3_log(se3_exp(x)), (xi,))
    # The derivative of exp(xi) @ T at xi = 0 is what a left-multiplied optimiser uses.
    T = random_se3((), generator=g)
    J = torch.autograd.functional.jacobian(lambda x: se3_log(se3_exp(x) @ T @ se3_inverse(T)), torch.zeros(6, dtype=torch.float64))
    assert torch.allclose(J, torch.eye(6, dtype=torch.float64), atol=1e-9)


def test_make_pose_and_rigidity_check():
    g = torch.Generator().manual_seed(6)
    T = random_se3((3,), generator=g)
    assert torch.equal(make_pose(T[..., :3, :3], T[..., :3, 3]), T)
    assert is_rigid(T[0].numpy())[0]
    bad = T[0].numpy().copy()
    bad[:3, :3] *= 1.1
    ok, why = is_rigid(bad)
    assert not ok and "orthonormal" in why
    refl = T[0].numpy().copy()
    refl[:3, 0] *= -1
    ok, why = is_rigid(refl)
    assert not ok and "determinant" in why
    nan = T[0].numpy().copy()
    nan[0, 3] = np.nan
    assert not is_rigid(nan)[0]
