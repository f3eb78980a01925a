"""Slow, obvious references of the data package's fast paths, for the tests.

Each function here computes what its fast twin computes one pixel at a time with
python loops and shares no code with it beyond the config and frame types:

* :func:`resample_depth_reference` of :func:`nerfels.data.io.resample_depth` (every
  depth pixel's footprint splatted into a z-buffer);
* :func:`directional_overlap_reference` of :func:`nerfels.data.pairs.directional_overlap`
  (every subsampled pixel moved with homogeneous 4x4 algebra and a general inverse).

Use them in tests only (small images).
"""

from __future__ import annotations

import math

import numpy as np

from nerfels.data.frame import Frame
from nerfels.data.pairs import _MIN_Z, OverlapConfig


def resample_depth_reference(
    depth: np.ndarray,  # [Hd, Wd]
    K_depth: np.ndarray,  # [3, 3]
    K: np.ndarray,  # [3, 3]
    width: int,
    height: int,
) -> np.ndarray:  # [height, width]
    """Slow, obvious version of :func:`~nerfels.data.io.resample_depth`: loop over depth pixels, z-buffer.

    For each valid depth pixel, back-project its centre and footprint corners with
    ``K_depth``, project with ``K`` and write its depth to the covered colour pixels
    (and the one its centre lands on) unless a nearer depth is already there.
    """
    out = np.full((height, width), np.inf, dtype=np.float64)
    Kinv = np.linalg.inv(K_depth)
    for v in range(depth.shape[0]):
        for u in range(depth.shape[1]):
            z = float(depth[v, u])
            if z <= 0:
                continue
            pts = [K @ (Kinv @ np.array([x, y, 1.0]) * z) for x, y in ((u, v), (u - 0.5, v - 0.5), (u + 0.5, v + 0.5))]
            (uc, vc), (u0, v0), (u1, v1) = [(p[0] / p[2], p[1] / p[2]) for p in pts]
            cu, cv = np.floor(uc + 0.5), np.floor(vc + 0.5)
            us = range(int(min(np.ceil(u0), cu)), int(max(np.ceil(u1) - 1, cu)) + 1)
            vs = range(int(min(np.ceil(v0), cv)), int(max(np.ceil(v1) - 1, cv)) + 1)
            for y in vs:
                for x in us:
                    if 0 <= x < width and 0 <= y < height:
                        out[y, x] = min(out[y, x], z)
    out[np.isinf(out)] = 0
    return out.astype(np.float32)



def directional_overlap_reference(frame_a: Frame, frame_b: Frame, config: OverlapConfig = OverlapConfig()) -> float:
    """Slow, per-pixel reference of :func:`~nerfels.data.pairs.directional_overlap`.

    Walks the subsampled pixels of ``a`` one by one with homogeneous 4x4 algebra and a
    general matrix inverse, sharing no code with the fast path.
    """
    depth_a, depth_b = np.asarray(frame_a.depth), np.asarray(frame_b.depth)
    K_a, K_b = np.asarray(frame_a.K, float), np.asarray(frame_b.K, float)
    T_b_world = np.linalg.inv(np.asarray(frame_b.T_world_cam, float))
    H_b, W_b = depth_b.shape
    s = config.pixel_stride
    total = seen = 0
    for v in range(s // 2, depth_a.shape[0], s):
        for u in range(s // 2, depth_a.shape[1], s):
            z = float(depth_a[v, u])
            if not (math.isfinite(z) and z > 0):
                continue
            total += 1
            x_cam = np.array([(u - K_a[0, 2]) / K_a[0, 0] * z, (v - K_a[1, 2]) / K_a[1, 1] * z, z, 1.0])
            xb, yb, zb, _ = T_b_world @ (np.asarray(frame_a.T_world_cam, float) @ x_cam)
            if zb <= _MIN_Z:
                continue
            ub, vb = K_b[0, 0] * xb / zb + K_b[0, 2], K_b[1, 1] * yb / zb + K_b[1, 2]
            if not (-0.5 <= ub < W_b - 0.5 and -0.5 <= vb < H_b - 0.5):
                continue
            if config.depth_check:
                d = float(depth_b[int(math.floor(vb + 0.5)), int(math.floor(ub + 0.5))])
                if not (math.isfinite(d) and d > 0):
                    seen += int(config.missing_depth_counts)
                    continue
                if abs(zb - d) > max(config.abs_tol, config.rel_tol * d):
                    continue
            seen += 1
    return seen / total if total else 0.0


__all__ = ["directional_overlap_reference", "resample_depth_reference"]
