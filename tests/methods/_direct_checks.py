"""A check shared by the ``direct`` method's tests: its analytic Jacobians against float64
central differences."""

from __future__ import annotations

import numpy as np

from nerfels.methods.direct import photometric_terms, se3_exp_np


def assert_jacobians_match_central_differences(levels, points: np.ndarray, T: np.ndarray, ab: np.ndarray,
                                               min_smooth: int, h: float = 1e-6) -> list:
    """On every pyramid level, ``photometric_terms``' Jacobian in the 6 twist and 2 brightness
    parameters equals central differences of its residuals within 1e-6 of each column's scale,
    on the samples away from the bilinear cells' edges (at least ``min_smooth`` of them), and is
    zero on the invalid samples.  Returns each level's ``(level, residuals, valid, uv)``."""
    out = []
    for lv in levels:
        r, valid, J, uv = photometric_terms(lv, points, T, ab)
        frac = np.abs(uv - np.round(uv))
        ok = valid & (frac > 1e-3).all(-1)  # away from the cells' edges, where the interpolation is smooth
        assert ok.sum() > min_smooth
        fd = np.zeros((len(r), 8))
        for j in range(8):
            d = np.zeros(8)
            d[j] = h
            plus = photometric_terms(lv, points, se3_exp_np(d[:6]) @ T, ab + d[6:], jacobian=False)[0]
            minus = photometric_terms(lv, points, se3_exp_np(-d[:6]) @ T, ab - d[6:], jacobian=False)[0]
            fd[:, j] = (plus - minus) / (2 * h)
        scale = np.abs(fd[ok]).max(0)  # per column
        assert (np.abs(J[ok] - fd[ok]).max(0) <= 1e-6 * scale + 1e-9).all()
        assert (J[~valid] == 0).all()
        out.append((lv, r, valid, uv))
    return out
