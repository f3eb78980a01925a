"""SO(3): hat/vee, exponential and logarithm, batched over leading dimensions.

Rotation vectors ``omega [..., 3]`` have angle ``theta = |omega|`` and axis
``omega / theta``.  Both maps switch to Taylor expansions near ``theta = 0`` and the
logarithm uses the symmetric part of ``R`` near ``theta = pi``, so values *and*
gradients stay finite everywhere (see Sola et al., "A micro Lie theory", 2018).
"""

from __future__ import annotations

import torch
from torch import Tensor

# Below this squared angle the closed forms lose precision; use Taylor series instead.
_SMALL_THETA2 = 1e-6
# Above this angle (cos < -0.99, ~171.9 deg) sin(theta) is too small to divide by.
_NEAR_PI_COS = -0.99


def hat(omega: Tensor) -> Tensor:
    """Skew-symmetric matrix ``[omega]_x`` with ``hat(a) @ b == cross(a, b)``.

    Args:
        omega: ``[..., 3]``.
    Returns:
        ``[..., 3, 3]``.
    """
    x, y, z = omega.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*omega.shape[:-1], 3, 3)


def vee(W: Tensor) -> Tensor:
    """Inverse of :func:`hat` for skew-symmetric ``W [..., 3, 3]`` -> ``[..., 3]``."""
    return torch.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], dim=-1)


def _exp_coefficients(theta2: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``A = sin t / t``, ``B = (1 - cos t) / t^2``, ``C = (t - sin t) / t^3`` of ``t^2``.

    Taylor series below ``_SMALL_THETA2`` (error O(t^6), far below float64 eps there);
    the closed forms are evaluated on a safe dummy value in that region so their
    gradients never produce NaN through ``torch.where``.
    """
    small = theta2 < _SMALL_THETA2
    t2 = torch.where(small, torch.ones_like(theta2), theta2)
    t = t2.sqrt()
    A = torch.where(small, 1 - theta2 / 6 + theta2**2 / 120, torch.sin(t) / t)
    B = torch.where(small, 0.5 - theta2 / 24 + theta2**2 / 720, (1 - torch.cos(t)) / t2)
    C = torch.where(small, 1 / 6 - theta2 / 120 + theta2**2 / 5040, (t - torch.sin(t)) / (t2 * t))
    return A, B, C


def so3_exp(omega: Tensor) -> Tensor:
    """Rodrigues' formula ``R = I + A [w]_x + B [w]_x^2``.

    Args:
        omega: rotation vectors ``[..., 3]``.
    Returns:
        rotation matrices ``[..., 3, 3]``.
    """
    theta2 = (omega * omega).sum(-1)[..., None, None]
    A, B, _ = _exp_coefficients(theta2)
    W = hat(omega)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device)
    return eye + A * W + B * (W @ W)


def so3_log(R: Tensor) -> Tensor:
    """Rotation vector of ``R [..., 3, 3]`` -> ``[..., 3]``, angle in ``[0, pi]``.

    ``theta = atan2(|s|, c)`` with ``s = vee(R - R^T) / 2 = sin(theta) n`` and
    ``c = (tr R - 1) / 2``: better conditioned than ``arccos(c)`` near 0 and pi.
    Three regimes:
      * small angles: ``omega = s (1 + theta^2 / 6)`` (Taylor of ``theta / sin theta``);
      * generic: ``omega = theta / |s| * s``;
      * near pi: the axis from the symmetric part ``(R + R^T)/2 - c I = (1 - c) n n^T``
        (column of the largest diagonal entry), signed to agree with ``s``.
    """
    s = vee(R - R.transpose(-1, -2)) / 2
    c = ((R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]) - 1) / 2
    s2 = (s * s).sum(-1)
    # |s| is small both near 0 and near pi: only the c > 0 side is the small-angle case.
    small = (s2 < _SMALL_THETA2) & (c > 0)
    near_pi = c < _NEAR_PI_COS
    generic = ~(small | near_pi)

    s_norm = torch.where(small | near_pi, torch.ones_like(s2), s2).sqrt()
    theta = torch.atan2(s_norm, c)

    # Generic branch (dummy-safe where not used).
    scale_generic = theta / s_norm
    # Small-angle branch: theta ~ |s|, theta/sin(theta) ~ 1 + |s|^2/6.
    scale_small = 1 + s2 / 6

    # Near-pi branch.
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    one_minus_c = torch.where(near_pi, 1 - c, torch.ones_like(c))
    Bsym = (R + R.transpose(-1, -2)) / 2 - c[..., None, None] * eye  # (1-c) n n^T
    diag = torch.diagonal(Bsym, dim1=-2, dim2=-1)  # [..., 3]
    k = diag.argmax(-1, keepdim=True)  # [..., 1]
    col = torch.gather(Bsym, -1, k[..., None, :].expand(*Bsym.shape[:-1], 1)).squeeze(-1)  # [..., 3]
    dkk = torch.gather(diag, -1, k).squeeze(-1)
    dkk = torch.where(near_pi, dkk.clamp_min(1e-12), torch.ones_like(dkk))
    n = col / (dkk * one_minus_c).sqrt()[..., None]
    sign = torch.where((n * s).sum(-1) < 0, -torch.ones_like(c), torch.ones_like(c))
    # Near pi, atan2(|s|, c) is still accurate for theta itself; clamp |s|^2 away from 0
    # so the square root's gradient stays finite at exactly pi.
    theta_pi = torch.atan2(s2.clamp_min(1e-30).sqrt(), c)
    omega_pi = (sign * theta_pi)[..., None] * n

    omega = torch.where(
        small[..., None], s * scale_small[..., None],
        torch.where(generic[..., None], s * scale_generic[..., None], omega_pi),
    )
    return omega


def rotation_angle(R: Tensor) -> Tensor:
    """Geodesic angle of ``R [..., 3, 3]`` in radians, ``[...]``, in ``[0, pi]``."""
    s = vee(R - R.transpose(-1, -2)) / 2
    c = ((R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]) - 1) / 2
    return torch.atan2(torch.linalg.vector_norm(s, dim=-1), c)


def random_rotation(shape: tuple[int, ...] = (), max_angle: float | None = None,
                    generator: torch.Generator | None = None, dtype=torch.float64) -> Tensor:
    """Random rotations ``[*shape, 3, 3]``.

    Uniform on SO(3) (Haar, via normalised Gaussian quaternions) when ``max_angle`` is
    None, else a uniform random axis with angle uniform in ``[0, max_angle]`` radians.
    """
    if max_angle is None:
        q = torch.randn(*shape, 4, generator=generator, dtype=dtype)
        q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
        w = q[..., :1]
        # Use the quaternion's angle-axis: theta = 2 atan2(|v|, w).
        v = q[..., 1:]
        vn = torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp_min(1e-12)
        theta = 2 * torch.atan2(vn, w)
        return so3_exp(v / vn * theta)
    axis = torch.randn(*shape, 3, generator=generator, dtype=dtype)
    axis = axis / torch.linalg.vector_norm(axis, dim=-1, keepdim=True)
    angle = torch.rand(*shape, 1, generator=generator, dtype=dtype) * max_angle
    return so3_exp(axis * angle)
