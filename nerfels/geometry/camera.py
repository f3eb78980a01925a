"""Pinhole camera: projection, unprojection, scaling, cropping and ray generation.

Pixel centres sit at integer coordinates and ``u`` is the column (docs/conventions.md):
``u = fx x / z + cx``, ``v = fy y / z + cy``.  All methods are batched over leading
dimensions and differentiable with respect to their tensor inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics of an undistorted pinhole camera and its image size in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if not (self.width > 0 and self.height > 0):
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")

    @staticmethod
    def from_K(K, width: int, height: int) -> "PinholeCamera":
        """From a 3x3 intrinsics matrix (numpy or torch); skew must be zero."""
        K = np.asarray(K.detach().cpu() if isinstance(K, Tensor) else K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must be 3x3, got shape {K.shape}")
        if abs(K[0, 1]) > 1e-9 or np.abs(K[2] - [0, 0, 1]).max() > 1e-9 or abs(K[1, 0]) > 1e-9:
            raise ValueError(f"K must be [[fx,0,cx],[0,fy,cy],[0,0,1]], got {K.tolist()}")
        return PinholeCamera(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))

    def K(self, dtype=torch.float64, device=None) -> Tensor:
        """The 3x3 intrinsics matrix as a tensor."""
        return torch.tensor([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=dtype, device=device)

    def K_np(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)

    def project(self, p: Tensor, eps: float = 1e-9) -> tuple[Tensor, Tensor]:
        """Project camera-frame points.

        Args:
            p: ``[..., 3]`` points in this camera's frame.
        Returns:
            ``uv [..., 2]`` pixel coordinates and ``z [...]`` depths.  Points with
            ``z <= eps`` get a clamped denominator (finite but meaningless ``uv``):
            callers mask them with ``z > 0``.
        """
        z = p[..., 2]
        zs = torch.where(z.abs() > eps, z, torch.full_like(z, eps))
        u = self.fx * p[..., 0] / zs + self.cx
        v = self.fy * p[..., 1] / zs + self.cy
        return torch.stack([u, v], -1), z

    def unproject(self, uv: Tensor, depth: Tensor) -> Tensor:
        """Back-project pixels ``uv [..., 2]`` at z-depths ``depth [...]`` -> ``[..., 3]``."""
        x = (uv[..., 0] - self.cx) / self.fx * depth
        y = (uv[..., 1] - self.cy) / self.fy * depth
        return torch.stack([x, y, depth], -1)

    def in_image(self, uv: Tensor, margin: float = 0.0) -> Tensor:
        """Whether ``uv [..., 2]`` lies inside the image area (pixel edges at -0.5 and W-0.5)."""
        lo = -0.5 + margin
        return (uv[..., 0] >= lo) & (uv[..., 1] >= lo) & (uv[..., 0] <= self.width - 0.5 - margin) & (
            uv[..., 1] <= self.height - 0.5 - margin)

    def scale(self, s: float) -> "PinholeCamera":
        """Camera of the image resized by ``s`` (pixel areas scale, centres move with them)."""
        return PinholeCamera(self.fx * s, self.fy * s, s * (self.cx + 0.5) - 0.5, s * (self.cy + 0.5) - 0.5,
                             int(round(self.width * s)), int(round(self.height * s)))

    def crop(self, u0: int, v0: int, width: int, height: int) -> "PinholeCamera":
        """Camera of the crop whose top-left pixel is ``(u0, v0)`` (may lie outside the image)."""
        return PinholeCamera(self.fx, self.fy, self.cx - u0, self.cy - v0, int(width), int(height))

    def pixel_grid(self, dtype=torch.float64, device=None) -> Tensor:
        """All pixel centres ``[H, W, 2]`` as (u, v)."""
        v, u = torch.meshgrid(torch.arange(self.height, dtype=dtype, device=device),
                              torch.arange(self.width, dtype=dtype, device=device), indexing="ij")
        return torch.stack([u, v], -1)

    def rays(self, uv: Tensor, T_world_cam: Tensor | None = None, normalize: bool = True) -> tuple[Tensor, Tensor]:
        """Rays through arbitrary pixels.

        Args:
            uv: ``[..., 2]`` pixel coordinates.
            T_world_cam: optional ``[..., 4, 4]`` pose broadcastable with ``uv[..., 0]``'s
                batch *before* the pixel dimension, i.e. ``uv [..., N, 2]`` with
                ``T [..., 4, 4]``; None gives rays in the camera frame.
            normalize: unit directions if True, else ``z = 1`` directions (so that
                ``o + t d`` has z-depth ``t`` in the camera frame).
        Returns:
            origins ``[..., 3]`` and directions ``[..., 3]``.
        """
        d = torch.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy,
                         torch.ones_like(uv[..., 0])], -1)
        if normalize:
            d = d / torch.linalg.vector_norm(d, dim=-1, keepdim=True)
        if T_world_cam is None:
            return torch.zeros_like(d), d
        R, t = T_world_cam[..., :3, :3], T_world_cam[..., :3, 3]
        d = d @ R.transpose(-1, -2)
        o = t[..., None, :].expand_as(d)
        return o, d
