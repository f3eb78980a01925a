"""SO(3) exp/log: round trips, scipy agreement, small angles and angles near pi."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from nerfels.geometry.so3 import hat, random_rotation, rotation_angle, so3_exp, so3_log, vee


def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


def test_hat_vee_cross():
    a, b = torch.randn(5, 3, dtype=torch.float64, generator=_gen()), torch.randn(5, 3, dtype=torch.float64, generator=_gen(1))
    assert torch.allclose((hat(a) @ b[..., None])[..., 0], torch.linalg.cross(a, b))
    assert torch.equal(vee(hat(a)), a)


def test_exp_matches_scipy():
    w = torch.randn(100, 3, dtype=torch.float64, generator=_gen()) * 1.5
    R = so3_exp(w)
    R_ref = Rotation.from_rotvec(w.numpy()).as_matrix()
    np.testing.assert_allclose(R.numpy(), R_ref, atol=1e-12)


def test_log_matches_scipy_uniform_rotations():
    R = random_rotation((500,), generator=_gen(2))
    w = so3_log(R)
    w_ref = Rotation.from_matrix(R.numpy()).as_rotvec()
    np.testing.assert_allclose(w.numpy(), w_ref, atol=1e-9)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-7, 1e-4, 0.3, 2.0, math.pi - 1e-2, math.pi - 1e-5, math.pi - 1e-8])
def test_round_trip_across_angles(angle):
    axis = torch.nn.functional.normalize(torch.randn(20, 3, dtype=torch.float64, generator=_gen(3)), dim=-1)
    w = axis * angle
    w2 = so3_log(so3_exp(w))
    # Near pi the axis sign is determined only up to the precision of sin(theta).
    tol = 1e-10 if angle < 3.0 else 1e-6
    assert torch.allclose(w2, w, atol=tol), (w2 - w).abs().max()
    assert torch.allclose(rotation_angle(so3_exp(w)), torch.full((20,), angle, dtype=torch.float64), atol=max(tol, 1e-12))


def test_log_exactly_pi():
    for axis in torch.eye(3, dtype=torch.float64):
        R = so3_exp(axis * math.pi)
        w = so3_log(R)
        assert torch.allclose(w.abs(), (axis * math.pi).abs(), atol=1e-7)
        assert torch.allclose(so3_exp(w), R, atol=1e-10)


@pytest.mark.parametrize("angle", [0.0, 1e-7, 0.5, math.pi - 1e-3])
def test_gradients_finite(angle):
    axis = torch.nn.functional.normalize(torch.tensor([0.3, -0.5, 0.8], dtype=torch.float64), dim=0)
    w = (axis * angle).requires_grad_(True)
    R = so3_exp(w)
    (R * torch.arange(9, dtype=torch.float64).reshape(3, 3)).sum().backward()
    assert torch.isfinite(w.grad).all()
    R0 = so3_exp((axis * angle)).requires_grad_(True)
    so3_log(R0).sum().backward()
    assert torch.isfinite(R0.grad).all()


def test_gradcheck_exp_and_log():
    w = torch.randn(4, 3, dtype=torch.float64, generator=_gen(4)).requires_grad_(True)
    assert torch.autograd.gradcheck(so3_exp, (w,))
    w_small = (torch.randn(3, 3, dtype=torch.float64, generator=_gen(5)) * 1e-5).requires_grad_(True)
    assert torch.autograd.gradcheck(so3_exp, (w_small,))
    # log composed with exp is the identity: its Jacobian must be I, including near 0.
    for scale in (1e-6, 0.7, 2.5):
        w = torch.nn.functional.normalize(torch.randn(3, dtype=torch.float64, generator=_gen(6)), dim=0) * scale
        J = torch.autograd.functional.jacobian(lambda x: so3_log(so3_exp(x)), w)
        assert torch.allclose(J, torch.eye(3, dtype=torch.float64), atol=1e-6), (scale, J)
    w = torch.randn(2, 3, dtype=torch.float64, generator=_gen(7)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: so3_log(so3_exp(x)), (w,))


def test_random_rotation_max_angle_and_orthonormal():
    R = random_rotation((200,), max_angle=math.radians(10), generator=_gen(8))
    assert (torch.rad2deg(rotation_angle(R)) <= 10 + 1e-9).all()
    eye = torch.eye(3, dtype=torch.float64)
    assert torch.allclose(R.transpose(-1, -2) @ R, eye.expand(200, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(R), torch.ones(200, dtype=torch.float64))


def test_batched_leading_dims():
    w = torch.randn(2, 3, 4, 3, dtype=torch.float64, generator=_gen(9))
    R = so3_exp(w)
    assert R.shape == (2, 3, 4, 3, 3)
    inside = w.norm(dim=-1) < math.pi  # beyond pi the log wraps to the equivalent short rotation
    assert torch.allclose(so3_log(R)[inside], w[inside], atol=1e-10)
    assert torch.allclose(so3_exp(so3_log(R)), R, atol=1e-10)
