"""What a refining method's selected keypoints must be: one per cell of the reference
image's ``8 x 6`` grid (columns across the width, rows down the height), the reference
selection over the method's own PnP stage."""

from __future__ import annotations

import numpy as np

from nerfels.solve.reference import select_keypoints_reference
from nerfels.solve.selection import SelectionConfig


def true_cells(xy: np.ndarray,  # [K, 2] keypoints (u, v)
               width: int, height: int, grid: tuple[int, int] = (8, 6)) -> np.ndarray:
    """``[K, 2]`` (column, row) of each keypoint, written out from docs/conventions.md's
    pixel areas (``u`` spans ``[-0.5, W - 0.5]``): column ``floor((u + 0.5) cols / W)``."""
    cols, rows = grid
    col = np.clip(np.floor((xy[:, 0] + 0.5) * cols / width), 0, cols - 1)
    row = np.clip(np.floor((xy[:, 1] + 0.5) * rows / height), 0, rows - 1)
    return np.stack([col, row], -1).astype(np.int64)


def assert_grid_selection(selected: np.ndarray,  # [K, 2] the method's extras["selected"]
                          xy_ref: np.ndarray,  # [M, 2] the PnP stage's reference keypoints
                          scores: np.ndarray,  # [M]
                          usable: np.ndarray,  # [M] bool
                          width: int, height: int, config: SelectionConfig = SelectionConfig()) -> None:
    """The method selected what the slow reference selects on the true image size, and
    its keypoints lie in distinct cells (a width/height swap fails both on a non-square
    image)."""
    assert width != height, "a square image cannot tell a width/height swap"
    expected = select_keypoints_reference(xy_ref, scores, usable, width, height, config)
    np.testing.assert_array_equal(np.asarray(selected), xy_ref[expected])
    cells = true_cells(np.asarray(selected, np.float64), width, height, config.grid)
    assert len({tuple(c) for c in cells}) == len(cells), cells
