"""Slow, obvious references of the pose package's fast paths, for the tests.

Each function here computes what its fast twin computes, one element at a time with
python loops, and shares no code with it beyond the config and result types:

* :func:`lift_keypoints_reference` of :func:`nerfels.pose.lift.lift_keypoints` (depth
  sampled per keypoint, the 3x3 edge window walked pixel by pixel).

Use it in tests only (a few hundred keypoints).
"""

from __future__ import annotations

import numpy as np

from nerfels.pose.lift import (LIFT_DISCONTINUOUS, LIFT_INVALID_DEPTH, LIFT_OUTSIDE, LiftConfig,
                               LiftedPoints)


def lift_keypoints_reference(
    xy: np.ndarray,  # [M, 2]
    depth: np.ndarray,  # [H, W]
    K: np.ndarray,  # [3, 3]
    config: LiftConfig = LiftConfig(),
) -> LiftedPoints:
    """Slow, per-keypoint loop version of :func:`~nerfels.pose.lift.lift_keypoints`: the same
    rules written out one keypoint and one pixel at a time."""
    xy = np.asarray(xy, dtype=np.float64)
    H, W = depth.shape
    Kinv = np.linalg.inv(np.asarray(K, dtype=np.float64))
    points = np.zeros((len(xy), 3))
    zs = np.zeros(len(xy))
    status = np.zeros(len(xy), np.uint8)

    def ok(d: float) -> bool:
        return bool(np.isfinite(d) and config.min_depth < d <= config.max_depth)

    for i, (u, v) in enumerate(xy):
        if config.interpolation == "bilinear":
            if not (np.isfinite(u) and np.isfinite(v) and 0 <= u <= W - 1 and 0 <= v <= H - 1):
                status[i] = LIFT_OUTSIDE
                continue
            u0, v0 = min(int(np.floor(u)), W - 2), min(int(np.floor(v)), H - 2)
            a, b = u - u0, v - v0
            ds = [float(depth[v0 + dv, u0 + du]) for dv in (0, 1) for du in (0, 1)]
            ws = [(1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b]
            if not all(ok(d) for d in ds):
                status[i] = LIFT_INVALID_DEPTH
                continue
            z = sum(w * d for w, d in zip(ws, ds))
            spread = max(ds) - min(ds)
        else:
            if not (np.isfinite(u) and np.isfinite(v) and -0.5 <= u < W - 0.5 and -0.5 <= v < H - 0.5):
                status[i] = LIFT_OUTSIDE
                continue
            ui, vi = int(np.floor(u + 0.5)), int(np.floor(v + 0.5))
            z = float(depth[vi, ui])
            if not ok(z):
                status[i] = LIFT_INVALID_DEPTH
                continue
            win = [
                float(depth[y, x])
                for y in range(max(vi - 1, 0), min(vi + 2, H))
                for x in range(max(ui - 1, 0), min(ui + 2, W))
            ]
            win = [d for d in win if ok(d)]
            spread = max(win) - min(win)
        if spread > config.max_relative_range * z:
            status[i] = LIFT_DISCONTINUOUS
            continue
        zs[i] = z
        points[i] = z * (Kinv @ np.array([u, v, 1.0]))
    return LiftedPoints(points=points, depth=zs, status=status)


__all__ = ["lift_keypoints_reference"]
