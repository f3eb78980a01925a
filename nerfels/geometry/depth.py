"""Depth maps to camera-frame points and surface normals.

Depth is z-depth in metres with 0 = invalid (docs/conventions.md).
"""

from __future__ import annotations

import torch
from torch import Tensor

from nerfels.geometry.camera import PinholeCamera


def depth_to_points(depth: Tensor, camera: PinholeCamera) -> tuple[Tensor, Tensor]:
    """Back-project every pixel.

    Args:
        depth: ``[..., H, W]`` z-depth in metres, 0 = invalid.
    Returns:
        points ``[..., H, W, 3]`` in the camera frame (zero where invalid) and the
        validity mask ``[..., H, W]`` (finite and > 0).
    """
    H, W = depth.shape[-2:]
    if (H, W) != (camera.height, camera.width):
        raise ValueError(f"depth is {W}x{H} but the camera is {camera.width}x{camera.height}")
    valid = torch.isfinite(depth) & (depth > 0)
    d = torch.where(valid, depth, torch.zeros_like(depth))
    uv = camera.pixel_grid(dtype=depth.dtype, device=depth.device)
    return camera.unproject(uv, d), valid


def depth_to_normals(depth: Tensor, camera: PinholeCamera, max_rel_jump: float = 0.05) -> tuple[Tensor, Tensor]:
    """Per-pixel unit normals from central differences of the back-projected points.

    ``n = normalize((P[v, u+1] - P[v, u-1]) x (P[v+1, u] - P[v-1, u]))``, flipped to face
    the camera (``n . P < 0``).  A pixel is valid when it and its four neighbours have
    valid depth within ``max_rel_jump`` (relative) of the centre, so normals are not
    taken across depth discontinuities.  Border pixels are invalid.

    Args:
        depth: ``[..., H, W]``.
    Returns:
        normals ``[..., H, W, 3]`` (camera frame, zero where invalid) and mask ``[..., H, W]``.
    """
    P, valid = depth_to_points(depth, camera)
    pad_p = torch.nn.functional.pad(P.movedim(-1, -3), (1, 1, 1, 1)).movedim(-3, -1)  # [..., H+2, W+2, 3]
    pad_d = torch.nn.functional.pad(torch.where(valid, depth, torch.zeros_like(depth)), (1, 1, 1, 1))
    right, left = pad_p[..., 1:-1, 2:, :], pad_p[..., 1:-1, :-2, :]
    down, up = pad_p[..., 2:, 1:-1, :], pad_p[..., :-2, 1:-1, :]
    n = torch.linalg.cross(right - left, down - up, dim=-1)
    norm = torch.linalg.vector_norm(n, dim=-1, keepdim=True)
    n = n / norm.clamp_min(1e-12)
    flip = (n * P).sum(-1, keepdim=True) > 0
    n = torch.where(flip, -n, n)

    d0 = pad_d[..., 1:-1, 1:-1]
    ok = valid & (norm[..., 0] > 0)
    for nb in (pad_d[..., 1:-1, 2:], pad_d[..., 1:-1, :-2], pad_d[..., 2:, 1:-1], pad_d[..., :-2, 1:-1]):
        ok = ok & (nb > 0) & ((nb - d0).abs() <= max_rel_jump * d0)
    return torch.where(ok[..., None], n, torch.zeros_like(n)), ok
