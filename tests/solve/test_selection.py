"""Grid selection of the patch keypoints: hand-built layouts, the slow reference, errors."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.solve.reference import select_keypoints_reference
from nerfels.solve.selection import SelectionConfig, grid_cells, select_keypoints

W, H = 640, 480  # 8 x 6 cells of 80 x 80 px


def test_hand_built_layout():
    xy = np.array([
        [10.0, 10.0],   # 0 cell (0, 0), score 0.5
        [70.0, 70.0],   # 1 cell (0, 0), score 0.9: wins the cell
        [40.0, 40.0],   # 2 cell (0, 0), score 2.0 but not usable
        [100.0, 10.0],  # 3 cell (1, 0), score 0.7
        [150.0, 70.0],  # 4 cell (1, 0), score 0.7: tie, loses to the lower index 3
        [79.5, 300.0],  # 5 u = 79.5 is the first pixel-area edge of column 1: cell (1, 3), 0.3
        [-0.4, 479.4],  # 6 outer half pixel: cell (0, 5), score 0.8
        [639.4, 0.0],   # 7 cell (7, 0), score 0.95
        [320.0, 240.0], # 8 cell (4, 3), score 0.1
        [330.0, 250.0], # 9 cell (4, 3), score nan: never chosen
    ])
    scores = np.array([0.5, 0.9, 2.0, 0.7, 0.7, 0.3, 0.8, 0.95, 0.1, np.nan])
    usable = np.ones(len(xy), bool)
    usable[2] = False
    cells = grid_cells(xy, W, H, (8, 6))
    np.testing.assert_array_equal(cells[[0, 1, 3, 5, 6, 7, 8]], [0, 0, 1, 25, 40, 7, 28])
    sel = select_keypoints(xy, scores, usable, W, H, SelectionConfig(n_select=6))
    # cell winners 1 (0.9), 3 (0.7), 5 (0.3), 6 (0.8), 7 (0.95), 8 (0.1); best six by score
    np.testing.assert_array_equal(sel, [7, 1, 6, 3, 5, 8])
    np.testing.assert_array_equal(select_keypoints(xy, scores, usable, W, H, SelectionConfig(n_select=3)), [7, 1, 6])
    # one cell for the whole image: the single best usable keypoint
    np.testing.assert_array_equal(select_keypoints(xy, scores, usable, W, H, SelectionConfig(grid=(1, 1))), [7])
    assert select_keypoints(xy, scores, np.zeros(len(xy), bool), W, H).shape == (0,)


def test_tie_in_the_final_ranking_goes_to_the_lower_index():
    xy = np.array([[500.0, 400.0], [10.0, 10.0], [300.0, 200.0]])
    sel = select_keypoints(xy, np.array([1.0, 1.0, 1.0]), np.ones(3, bool), W, H, SelectionConfig(n_select=2))
    np.testing.assert_array_equal(sel, [0, 1])


@pytest.mark.parametrize("seed", range(5))
def test_matches_the_slow_reference(seed):
    rng = np.random.default_rng(seed)
    n = 300
    xy = rng.uniform([-0.5, -0.5], [W - 0.5, H - 0.5], (n, 2))
    scores = np.round(rng.uniform(0, 1, n), 1)  # many ties
    usable = rng.uniform(size=n) < 0.7
    for config in (SelectionConfig(), SelectionConfig(n_select=20, grid=(4, 3)), SelectionConfig(n_select=100)):
        fast = select_keypoints(xy, scores, usable, W, H, config)
        np.testing.assert_array_equal(fast, select_keypoints_reference(xy, scores, usable, W, H, config))
        assert len(set(grid_cells(xy[fast], W, H, config.grid))) == len(fast)  # one per cell
    assert len(select_keypoints(xy, scores, usable, W, H)) == 6


def test_bad_config_and_shapes():
    with pytest.raises(ConfigError, match="n_select"):
        SelectionConfig(n_select=0)
    with pytest.raises(ConfigError, match="grid"):
        SelectionConfig(grid=(8,))
    with pytest.raises(ConfigError, match="grid"):
        SelectionConfig(grid=(0, 6))
    with pytest.raises(ValueError, match="scores"):
        select_keypoints(np.zeros((3, 2)), np.zeros(2), np.ones(3, bool), W, H)
