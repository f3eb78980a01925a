"""Slow, obvious references of the solve package's fast paths, for the tests.

Each function here computes what its fast twin computes with python loops and shares
no code with it beyond the config type:

* :func:`select_keypoints_reference` of :func:`nerfels.solve.selection.select_keypoints`
  (the grid cell of each keypoint, the best per cell, the best ``n_select`` of those).

(``nerfels.solve.splat.splat_reference`` stays beside ``splat``: it is the dense path
that ``splat`` itself takes when a patch has no more points than neighbours, not a
test-only twin.)

Use them in tests only.
"""

from __future__ import annotations

import numpy as np

from nerfels.solve.selection import SelectionConfig


def select_keypoints_reference(xy, scores, usable, width, height, config=SelectionConfig()) -> np.ndarray:
    """Slow loop version of :func:`~nerfels.solve.selection.select_keypoints`: one keypoint
    at a time into a dict of cell winners, then a sort."""
    cols, rows = config.grid
    best: dict[tuple[int, int], int] = {}
    for i, ((u, v), s, ok) in enumerate(zip(np.asarray(xy, float), np.asarray(scores, float), usable)):
        if not (ok and np.isfinite(s) and np.isfinite(u) and np.isfinite(v)):
            continue
        c = (min(max(int(np.floor((u + 0.5) * cols / width)), 0), cols - 1),
             min(max(int(np.floor((v + 0.5) * rows / height)), 0), rows - 1))
        if c not in best or s > scores[best[c]]:  # strict: the earlier index keeps a tie
            best[c] = i
    ranked = sorted(best.values(), key=lambda i: (-float(scores[i]), i))
    return np.array(ranked[: config.n_select], np.int64)


__all__ = ["select_keypoints_reference"]
