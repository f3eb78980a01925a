"""Exact 2D-3D matches for a PnP stage on a synthetic pair with a known pose (shared by the
``dense`` and ``direct`` method tests)."""

from __future__ import annotations

import numpy as np


class TrueMatches:
    """A feature pipeline giving the query projections of a grid of reference pixels with
    depth: exact 2D-3D matches for the PnP stage (``n`` of them; fewer than 6 make PnP fail)."""

    name = "true"
    config = None

    def __init__(self, T_gt: np.ndarray, n: int = 64):
        self.T_gt, self.n = T_gt, n

    def match_pair(self, ref, query, rng):
        from nerfels.features.base import Keypoints, PairMatches
        from nerfels.geometry.numpy_ops import transform_points_np

        side = int(np.ceil(np.sqrt(self.n)))
        u, v = np.meshgrid(np.linspace(20, ref.width - 21, side), np.linspace(20, ref.height - 21, side))
        xy = np.stack([u.ravel(), v.ravel()], -1)[: self.n].round()
        z = ref.depth[xy[:, 1].astype(int), xy[:, 0].astype(int)].astype(np.float64)
        X = np.c_[xy, np.ones(len(xy))] @ np.linalg.inv(ref.K).T * z[:, None]
        p = transform_points_np(self.T_gt, X) @ query.K.T
        xq = p[:, :2] / p[:, 2:]
        kp = lambda a: Keypoints(a, np.ones(len(a), np.float32), np.zeros((len(a), 0), np.float32))  # noqa: E731
        idx = np.arange(len(xy))
        return PairMatches(kp(xy), kp(xq), idx, idx, np.ones(len(xy), np.float32))
