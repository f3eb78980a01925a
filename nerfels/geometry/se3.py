"""SE(3) on 4x4 homogeneous matrices, batched over leading dimensions.

Twists are ``xi = [omega, v]`` (rotation first), ``[..., 6]``; updates are
left-multiplied, ``T <- se3_exp(xi) @ T`` (docs/conventions.md).  With
``W = [omega]_x`` and ``theta = |omega|``:

    exp(xi) = [[R, V v], [0, 1]],   R = I + A W + B W^2,   V = I + B W + C W^2
    A = sin t / t,  B = (1 - cos t) / t^2,  C = (t - sin t) / t^3

and ``V^-1 = I - W / 2 + D W^2`` with ``D = (1 - A / (2 B)) / t^2`` (Barfoot, "State
Estimation for Robotics", 2017, sec. 7.1.5).  Taylor series near ``t = 0``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from nerfels.geometry.so3 import _SMALL_THETA2, _exp_coefficients, hat, random_rotation, rotation_angle, so3_log


def _check_pose(T: Tensor, name: str = "T") -> None:
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must have shape [..., 4, 4], got {tuple(T.shape)}")


def make_pose(R: Tensor, t: Tensor) -> Tensor:
    """Assemble ``[..., 4, 4]`` from ``R [..., 3, 3]`` and ``t [..., 3]``."""
    batch = torch.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    top = torch.cat([R.expand(*batch, 3, 3), t.expand(*batch, 3)[..., None]], dim=-1)
    bottom = torch.zeros(*batch, 1, 4, dtype=R.dtype, device=R.device)
    bottom[..., 0, 3] = 1
    return torch.cat([top, bottom], dim=-2)


def se3_exp(xi: Tensor) -> Tensor:
    """SE(3) exponential of twists ``xi [..., 6] = [omega, v]`` -> ``[..., 4, 4]``."""
    if xi.shape[-1] != 6:
        raise ValueError(f"twist must have shape [..., 6], got {tuple(xi.shape)}")
    omega, v = xi[..., :3], xi[..., 3:]
    theta2 = (omega * omega).sum(-1)[..., None, None]
    A, B, C = _exp_coefficients(theta2)
    W = hat(omega)
    W2 = W @ W
    eye = torch.eye(3, dtype=xi.dtype, device=xi.device)
    R = eye + A * W + B * W2
    V = eye + B * W + C * W2
    t = (V @ v[..., None])[..., 0]
    # Build without in-place writes so autograd sees a clean graph.
    top = torch.cat([R, t[..., None]], dim=-1)  # [..., 3, 4]
    bottom = torch.zeros(*xi.shape[:-1], 1, 4, dtype=xi.dtype, device=xi.device)
    bottom[..., 0, 3] = 1
    return torch.cat([top, bottom], dim=-2)


def se3_log(T: Tensor) -> Tensor:
    """SE(3) logarithm ``[..., 4, 4]`` -> twists ``[..., 6] = [omega, v]``."""
    _check_pose(T)
    R, t = T[..., :3, :3], T[..., :3, 3]
    omega = so3_log(R)
    theta2 = (omega * omega).sum(-1)[..., None, None]
    A, B, _ = _exp_coefficients(theta2)
    small = theta2 < _SMALL_THETA2
    t2 = torch.where(small, torch.ones_like(theta2), theta2)
    D = torch.where(small, 1 / 12 + theta2 / 720 + theta2**2 / 30240, (1 - A / (2 * B)) / t2)
    W = hat(omega)
    eye = torch.eye(3, dtype=T.dtype, device=T.device)
    V_inv = eye - W / 2 + D * (W @ W)
    v = (V_inv @ t[..., None])[..., 0]
    return torch.cat([omega, v], dim=-1)


def se3_inverse(T: Tensor) -> Tensor:
    """Rigid inverse ``[R^T, -R^T t]`` of ``T [..., 4, 4]`` (no general matrix inverse)."""
    _check_pose(T)
    Rt = T[..., :3, :3].transpose(-1, -2)
    t = -(Rt @ T[..., :3, 3:4])
    top = torch.cat([Rt, t], dim=-1)
    return torch.cat([top, T[..., 3:4, :]], dim=-2)


def compose(*Ts: Tensor) -> Tensor:
    """``compose(T_a_b, T_b_c, ...) == T_a_b @ T_b_c @ ...`` with broadcasting."""
    out = Ts[0]
    for T in Ts[1:]:
        out = out @ T
    return out


def transform_points(T: Tensor, p: Tensor) -> Tensor:
    """Apply ``T_a_b [..., 4, 4]`` to points ``p_b [..., N, 3]`` -> ``p_a [..., N, 3]``."""
    _check_pose(T)
    R, t = T[..., :3, :3], T[..., :3, 3]
    return p @ R.transpose(-1, -2) + t[..., None, :]


def rotate_vectors(T: Tensor, d: Tensor) -> Tensor:
    """Apply only the rotation of ``T [..., 4, 4]`` to directions ``d [..., N, 3]``."""
    return d @ T[..., :3, :3].transpose(-1, -2)


def random_se3(shape: tuple[int, ...] = (), max_angle_deg: float | None = None, max_translation: float = 1.0,
               generator: torch.Generator | None = None, dtype=torch.float64) -> Tensor:
    """Random rigid transforms ``[*shape, 4, 4]``.

    Rotation: Haar-uniform when ``max_angle_deg`` is None, else uniform axis with angle
    uniform in ``[0, max_angle_deg]``.  Translation: uniform in the ball of radius
    ``max_translation`` (metres).
    """
    max_angle = None if max_angle_deg is None else math.radians(max_angle_deg)
    R = random_rotation(shape, max_angle, generator=generator, dtype=dtype)
    d = torch.randn(*shape, 3, generator=generator, dtype=dtype)
    d = d / torch.linalg.vector_norm(d, dim=-1, keepdim=True)
    r = torch.rand(*shape, 1, generator=generator, dtype=dtype) ** (1 / 3) * max_translation
    return make_pose(R, d * r)


def pose_errors(T_est: Tensor, T_gt: Tensor) -> tuple[Tensor, Tensor]:
    """Translation error (same unit as t) and rotation error (degrees) ``[...]`` each.

    ``t_err = |t_est - t_gt|`` and ``r_err = angle(R_est^T R_gt)`` (docs/conventions.md).
    """
    _check_pose(T_est, "T_est")
    _check_pose(T_gt, "T_gt")
    t_err = torch.linalg.vector_norm(T_est[..., :3, 3] - T_gt[..., :3, 3], dim=-1)
    dR = T_est[..., :3, :3].transpose(-1, -2) @ T_gt[..., :3, :3]
    return t_err, torch.rad2deg(rotation_angle(dR))
