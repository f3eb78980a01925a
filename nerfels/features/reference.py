"""Slow, obvious references of the features package's fast paths, for the tests.

Each function here computes what its fast twin computes with python loops and shares
no code with it beyond the input check:

* :func:`nn_ratio_reference` of :func:`nerfels.features.matching.nn_ratio` and
  :func:`mutual_nn_ratio_reference` of :func:`nerfels.features.matching.mutual_nn_ratio`
  (each descriptor's two nearest neighbours found by a loop over the other set).

Use them in tests only (a few hundred descriptors).
"""

from __future__ import annotations

import numpy as np

from nerfels.features.matching import _check_descriptors


def _nearest_two_loop(d: np.ndarray, i: int, others: np.ndarray) -> tuple[int, float, float]:
    """Index and distance of the nearest row of ``others`` to ``d[i]``, and the second distance."""
    best, d1, d2 = -1, np.inf, np.inf
    for j in range(len(others)):
        dj = float(np.sqrt(((d[i] - others[j]) ** 2).sum()))
        if dj < d1:
            best, d1, d2 = j, dj, d1
        elif dj < d2:
            d2 = dj
    return best, d1, d2



def nn_ratio_reference(desc_ref: np.ndarray, desc_query: np.ndarray, ratio: float):
    """Loop-based :func:`~nerfels.features.matching.nn_ratio`: ``[(i_ref, i_query, score)]``."""
    desc_ref, desc_query = _check_descriptors(desc_ref, desc_query)
    out = []
    if len(desc_query) >= 2:
        for i in range(len(desc_ref)):
            j, d1, d2 = _nearest_two_loop(desc_ref, i, desc_query)
            r = d1 / d2 if d2 > 0 else 1.0
            if r < ratio:
                out.append((i, j, 1.0 - r))
    return out



def mutual_nn_ratio_reference(desc_ref: np.ndarray, desc_query: np.ndarray, ratio: float):
    """Loop-based :func:`~nerfels.features.matching.mutual_nn_ratio`: ``[(i_ref, i_query, score)]``."""
    desc_ref, desc_query = _check_descriptors(desc_ref, desc_query)
    out = []
    if len(desc_ref) >= 2 and len(desc_query) >= 2:
        for i in range(len(desc_ref)):
            j, d1, d2 = _nearest_two_loop(desc_ref, i, desc_query)
            i_back, e1, e2 = _nearest_two_loop(desc_query, j, desc_ref)
            r = max(d1 / d2 if d2 > 0 else 1.0, e1 / e2 if e2 > 0 else 1.0)
            if i_back == i and r < ratio:
                out.append((i, j, 1.0 - r))
    return out


__all__ = ["mutual_nn_ratio_reference", "nn_ratio_reference"]
