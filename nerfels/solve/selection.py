"""Choose the few keypoints that carry a photometric patch (paper, "Hyperparameters").

The paper limits the Nerfels per reference image to 6 and picks them as ORB-SLAM
spreads its keypoints: an ``8 x 6`` grid (columns x rows) over the reference image,
the highest-scoring usable keypoint in each cell, then the best ``n_select`` of those
cell winners by score.  Usable means a PnP inlier with valid depth.

Cells: keypoint ``(u, v)`` (pixel centres at integers, the image spanning
``[-0.5, W - 0.5]``) falls in column ``floor((u + 0.5) * cols / W)`` and row
``floor((v + 0.5) * rows / H)``, clipped into the grid.  Ties (equal scores) go to the
lower keypoint index, in the cells and in the final ranking, so the selection is a
pure function of its inputs.

:func:`nerfels.solve.reference.select_keypoints_reference` is the loop that
:func:`select_keypoints` must equal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nerfels.errors import ConfigError


@dataclass(frozen=True)
class SelectionConfig:
    """Attributes:
        n_select: patches kept per reference image (paper: 6).
        grid: ``(columns, rows)`` of the grid over the reference image (paper: 8 x 6).
        drop_matches: indices of matches never selected (the viewer's "drop this Nerfel
            and re-run": the next best keypoint of its cell, if any, takes its place);
            default none.
    """

    n_select: int = 6
    grid: tuple[int, int] = (8, 6)
    drop_matches: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not (isinstance(self.n_select, (int, np.integer)) and self.n_select >= 1):
            raise ConfigError(f"SelectionConfig.n_select must be an integer >= 1, got {self.n_select!r}")
        g = tuple(self.grid)
        if len(g) != 2 or not all(isinstance(x, (int, np.integer)) and x >= 1 for x in g):
            raise ConfigError(f"SelectionConfig.grid must be (columns, rows) of integers >= 1, got {self.grid!r}")
        object.__setattr__(self, "grid", (int(g[0]), int(g[1])))
        d = tuple(self.drop_matches)
        if not all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) and x >= 0 for x in d):
            raise ConfigError(f"SelectionConfig.drop_matches must be match indices >= 0, got {self.drop_matches!r}")
        object.__setattr__(self, "drop_matches", tuple(sorted({int(x) for x in d})))

    def usable_of(self, usable: np.ndarray) -> np.ndarray:  # [M] bool -> [M] bool
        """``usable`` without the dropped matches (``drop_matches``; indices past ``M`` drop nothing)."""
        out = np.asarray(usable, bool).copy()
        idx = [i for i in self.drop_matches if i < len(out)]
        out[idx] = False
        return out


def grid_cells(xy: np.ndarray,  # [M, 2]
               width: int, height: int, grid: tuple[int, int]) -> np.ndarray:
    """Flat cell index ``row * cols + col`` ``[M]`` int64 of each keypoint."""
    cols, rows = grid
    col = np.clip(np.floor((xy[:, 0] + 0.5) * cols / width), 0, cols - 1).astype(np.int64)
    row = np.clip(np.floor((xy[:, 1] + 0.5) * rows / height), 0, rows - 1).astype(np.int64)
    return row * cols + col


def select_keypoints(
    xy: np.ndarray,  # [M, 2] reference keypoints (u, v)
    scores: np.ndarray,  # [M] higher is better
    usable: np.ndarray,  # [M] bool: PnP inlier with valid depth
    width: int,
    height: int,
    config: SelectionConfig = SelectionConfig(),
) -> np.ndarray:
    """Indices ``[K]`` (``K <= n_select``) into the keypoints, best score first.

    At most one keypoint per grid cell; fewer than ``n_select`` when fewer cells hold
    a usable keypoint.  Non-finite scores or positions make a keypoint unusable.
    """
    xy = np.asarray(xy, dtype=np.float64)
    scores = np.asarray(scores, dtype=np.float64)
    usable = np.asarray(usable, dtype=bool)
    M = len(xy)
    if xy.shape != (M, 2) or scores.shape != (M,) or usable.shape != (M,):
        raise ValueError(
            f"select_keypoints: need xy [M, 2], scores [M], usable [M]; got {xy.shape}, {scores.shape}, {usable.shape}"
        )
    ok = usable & np.isfinite(scores) & np.isfinite(xy).all(-1)
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return np.zeros(0, np.int64)
    cells = grid_cells(xy[idx], width, height, config.grid)
    # One stable sort by (cell, -score, index): the first row of each cell is its winner.
    order = np.lexsort((idx, -scores[idx], cells))
    first = np.ones(len(order), bool)
    first[1:] = cells[order][1:] != cells[order][:-1]
    winners = idx[order[first]]
    ranked = winners[np.lexsort((winners, -scores[winners]))]
    return ranked[: config.n_select].astype(np.int64)
