"""Lift reference keypoints to 3D points in the reference camera using its depth map.

A keypoint ``(u, v)`` (pixel centres at integers, ``docs/conventions.md``) with depth
``z`` (the z coordinate in metres) becomes the reference-camera point

    X = z * K^-1 [u, v, 1]^T .

Depth is sampled one of two ways (``LiftConfig.interpolation``):

- ``"nearest"``: the depth of the pixel whose centre is nearest, ``depth[round(v),
  round(u)]``.  The depth range of the 3x3 pixels around it (valid ones only; the
  window is clipped at the image border) must stay within the relative tolerance.
- ``"bilinear"``: bilinear interpolation between the four pixel centres around
  ``(u, v)``.  All four must be valid and their depth range within the tolerance;
  otherwise the keypoint is rejected rather than mixing foreground with background
  or with the 0 of a missing measurement.

The tolerance test is ``max(d) - min(d) > max_relative_range * z``, where ``z`` is
the sampled depth: at a depth edge the interpolated value is a point in mid-air
belonging to neither surface, and even the nearest value is unreliable there
(depth sensors smear edges over a pixel or two), so such keypoints are dropped.

:func:`nerfels.pose.reference.lift_keypoints_reference` is the per-keypoint loop that
:func:`lift_keypoints` must equal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nerfels.errors import ConfigError

# Per-keypoint outcome codes of ``LiftedPoints.status``.
LIFT_OK = 0
LIFT_OUTSIDE = 1  # the sampling neighbourhood leaves the image
LIFT_INVALID_DEPTH = 2  # a needed depth sample is 0 / nan / inf / negative
LIFT_DISCONTINUOUS = 3  # the neighbourhood's depth range exceeds the tolerance
LIFT_STATUS_NAMES = ("ok", "outside_image", "invalid_depth", "depth_discontinuity")


@dataclass(frozen=True)
class LiftConfig:
    """How reference depth is sampled at keypoints.

    Attributes:
        interpolation: ``"bilinear"`` (2x2 neighbourhood, all four valid) or
            ``"nearest"`` (nearest pixel, 3x3 neighbourhood for the edge test).
        max_relative_range: reject a keypoint when its neighbourhood's depth range
            exceeds this fraction of its depth (0.05 = 5 %: at 2 m a 10 cm step).
        min_depth: depths at or below this (metres) count as invalid.
        max_depth: depths above this (metres) count as invalid (``inf``: no limit).
    """

    interpolation: str = "bilinear"
    max_relative_range: float = 0.05
    min_depth: float = 1e-3
    max_depth: float = float("inf")

    def __post_init__(self) -> None:
        if self.interpolation not in ("bilinear", "nearest"):
            raise ConfigError(
                f"LiftConfig.interpolation must be 'bilinear' or 'nearest', got {self.interpolation!r}"
            )
        if not self.max_relative_range > 0:
            raise ConfigError(f"LiftConfig.max_relative_range must be > 0, got {self.max_relative_range!r}")
        if not (0 <= self.min_depth < self.max_depth):
            raise ConfigError(
                f"LiftConfig needs 0 <= min_depth < max_depth, got min_depth={self.min_depth!r}, "
                f"max_depth={self.max_depth!r}"
            )


@dataclass(frozen=True, eq=False)
class LiftedPoints:
    """Keypoints lifted to 3D.

    Attributes:
        points: reference-camera points ``[M, 3]`` float64; rows where ``valid`` is
            False are 0 (never NaN) and must not be used.
        depth: the sampled depth ``[M]`` (metres; 0 where not valid).
        status: per-keypoint outcome ``[M]`` uint8, one of the ``LIFT_*`` codes.
    """

    points: np.ndarray  # [M, 3]
    depth: np.ndarray  # [M]
    status: np.ndarray  # [M] uint8

    @property
    def valid(self) -> np.ndarray:  # [M] bool
        return self.status == LIFT_OK

    @property
    def n_valid(self) -> int:
        return int(np.count_nonzero(self.valid))

    def counts(self) -> dict[str, int]:
        """Number of keypoints per outcome, by name (``{"ok": .., "invalid_depth": ..}``)."""
        return {name: int(np.count_nonzero(self.status == code)) for code, name in enumerate(LIFT_STATUS_NAMES)}


def _valid_depth(d: np.ndarray, config: LiftConfig) -> np.ndarray:
    """Boolean mask of usable depth values (finite and inside [min_depth, max_depth])."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(d) & (d > config.min_depth) & (d <= config.max_depth)


def _bilinear_depth(u: np.ndarray, v: np.ndarray,  # [M] pixel coordinates
                    depth: np.ndarray,  # [H, W]
                    config: LiftConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(inside, z, ok, range)`` ``[M]``: bilinear depth from the four centres around
    ``(u, v)``, usable when all four are, and their depth range."""
    H, W = depth.shape
    # The four centres around (u, v) exist iff 0 <= u <= W-1 and 0 <= v <= H-1.
    inside = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    # Clamp the top-left corner so that u == W-1 uses the cell [W-2, W-1] with weight 1
    # on its right column; clip only keeps the outside rows' indices in range.
    u0 = np.clip(np.floor(np.where(inside, u, 0)), 0, max(W - 2, 0)).astype(np.int64)
    v0 = np.clip(np.floor(np.where(inside, v, 0)), 0, max(H - 2, 0)).astype(np.int64)
    u1 = np.minimum(u0 + 1, W - 1)
    v1 = np.minimum(v0 + 1, H - 1)
    au = np.where(inside, u - u0, 0.0)  # weight of the right column
    av = np.where(inside, v - v0, 0.0)  # weight of the bottom row
    d4 = np.stack([depth[v0, u0], depth[v0, u1], depth[v1, u0], depth[v1, u1]], -1).astype(np.float64)  # [M, 4]
    w4 = np.stack([(1 - au) * (1 - av), au * (1 - av), (1 - au) * av, au * av], -1)  # [M, 4]
    ok = _valid_depth(d4, config).all(-1)
    d4 = np.where(np.isfinite(d4), d4, 0.0)
    return inside, (w4 * d4).sum(-1), ok, d4.max(-1) - d4.min(-1)


def _nearest_depth(u: np.ndarray, v: np.ndarray,  # [M] pixel coordinates
                   depth: np.ndarray,  # [H, W]
                   config: LiftConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(inside, z, ok, range)`` ``[M]``: the nearest pixel's depth, and the depth range
    of the valid pixels of its 3x3 window."""
    H, W = depth.shape
    # The image covers [-0.5, W-0.5) x [-0.5, H-0.5) (pixel centres at integers).
    inside = np.isfinite(u) & np.isfinite(v) & (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5)
    ui = np.clip(np.floor(np.where(inside, u, 0) + 0.5), 0, W - 1).astype(np.int64)
    vi = np.clip(np.floor(np.where(inside, v, 0) + 0.5), 0, H - 1).astype(np.int64)
    z = depth[vi, ui].astype(np.float64)
    ok = _valid_depth(z, config)
    z = np.where(ok, z, 0.0)
    # 3x3 window clipped at the border: clipping repeats the centre row/column, which
    # leaves the range unchanged.  Invalid neighbours are ignored (holes are common
    # in sensor depth and say nothing about the surface at the centre pixel).
    offs = np.array([-1, 0, 1])
    uu = np.clip(ui[:, None, None] + offs[None, None, :], 0, W - 1)  # [M, 1, 3]
    vv = np.clip(vi[:, None, None] + offs[None, :, None], 0, H - 1)  # [M, 3, 1]
    win = depth[vv, uu].reshape(len(u), 9).astype(np.float64)  # [M, 9]
    win_ok = _valid_depth(win, config)
    hi = np.where(win_ok, win, -np.inf).max(-1)
    lo = np.where(win_ok, win, np.inf).min(-1)
    return inside, z, ok, np.where(ok, hi - lo, 0.0)


def _depth_at(xy: np.ndarray,  # [M, 2]
              depth: np.ndarray,  # [H, W]
              config: LiftConfig) -> tuple[np.ndarray, np.ndarray]:
    """Depth at ``xy`` (``config.interpolation``) and the status code per keypoint: outside
    the image, invalid depth, or a depth range above ``max_relative_range`` of it
    (a depth edge)."""
    sample = _bilinear_depth if config.interpolation == "bilinear" else _nearest_depth
    inside, z, ok, rng = sample(xy[:, 0], xy[:, 1], depth, config)
    status = np.full(len(xy), LIFT_OK, np.uint8)
    status[~inside] = LIFT_OUTSIDE
    status[inside & ~ok] = LIFT_INVALID_DEPTH
    status[(status == LIFT_OK) & (rng > config.max_relative_range * z)] = LIFT_DISCONTINUOUS
    return z, status


def lift_keypoints(
    xy: np.ndarray,  # [M, 2] pixel coordinates (u, v)
    depth: np.ndarray,  # [H, W] metres, 0 = invalid
    K: np.ndarray,  # [3, 3]
    config: LiftConfig = LiftConfig(),
) -> LiftedPoints:
    """Back-project keypoints ``xy [M, 2]`` with ``depth [H, W]`` and intrinsics ``K [3, 3]``.

    Returns ``LiftedPoints`` with ``points [M, 3]`` in the camera of ``depth``; rows
    that could not be lifted (outside the image, invalid depth, depth edge) are
    marked in ``status`` and hold zeros.
    """
    xy = np.asarray(xy, dtype=np.float64)
    depth = np.asarray(depth)
    K = np.asarray(K, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"lift_keypoints: xy must have shape [M, 2], got {xy.shape}")
    if depth.ndim != 2 or min(depth.shape) < 2:
        raise ValueError(f"lift_keypoints: depth must have shape [H, W] with H, W >= 2, got {depth.shape}")
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] == 0 or K[1, 1] == 0:
        raise ValueError(f"lift_keypoints: K must be a finite 3x3 matrix with non-zero focal lengths, got {K}")
    z, status = _depth_at(xy, depth, config)
    valid = status == LIFT_OK
    z = np.where(valid, z, 0.0)
    # Invert K on the homogeneous pixel; skew (K[0, 1]) is handled by the general solve.
    pix = np.concatenate([np.where(valid[:, None], xy, 0.0), np.ones((len(xy), 1))], -1)  # [M, 3]
    rays = np.linalg.solve(K, pix.T).T  # [M, 3], z component 1
    points = rays * z[:, None]
    return LiftedPoints(points=points, depth=z, status=status)
