"""Slow, obvious references of the eval package's fast paths, for the tests.

Each function here computes what its fast twin computes another, slower way and
shares no code with it:

* :func:`pose_auc_reference` of :func:`nerfels.eval.metrics.pose_auc` (the cumulative
  error curve sampled densely and integrated numerically instead of in closed form).

Use them in tests only.
"""

from __future__ import annotations

import numpy as np


def pose_auc_reference(errors: np.ndarray, threshold: float, samples: int = 200_001) -> float:
    """Slow reference for :func:`~nerfels.eval.metrics.pose_auc` at one threshold: the same piecewise-linear curve,
    sampled densely on ``[0, t]`` and integrated numerically."""
    n = errors.size
    e_sorted = np.sort(errors[errors < threshold])
    xp = np.concatenate([[0.0], e_sorted])
    fp = np.concatenate([[0.0], np.arange(1, e_sorted.size + 1) / n])
    x = np.linspace(0.0, threshold, samples)
    # np.interp holds the last value flat past xp[-1], exactly the tail of the curve.
    y = np.interp(x, xp, fp)
    return float(np.trapezoid(y, x) / threshold)


__all__ = ["pose_auc_reference"]
