"""scripts/oraclegap.py (docs/results.md §3.55): the depth-step mask and the centre check's
residual against hand-made frames with a known answer."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def og():
    return load_script("oraclegap")


@dataclass
class _Frame:
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray


def test_depth_step_mask_marks_both_sides_of_a_step_and_holes(og):
    d = np.full((6, 8), 2.0)
    d[:, 5:] = 3.0  # a 50% step between columns 4 and 5
    d[0, 0] = 0.0  # a hole
    m = og.depth_step_mask(d, rel=0.05)
    assert m[:, 4].all() and m[:, 5].all()
    assert not m[2:, :4].any() and not m[:, 6:].any()
    assert m[0, 0] and m[0, 1] and m[1, 0] and not m[1, 1]
    assert not og.depth_step_mask(np.full((4, 4), 1.0)).any()
    d2 = np.full((4, 6), 2.0)
    d2[:, 3:] = 2.06  # 3% below the 5% threshold
    assert not og.depth_step_mask(d2, rel=0.05).any()


def test_centre_residuals_is_zero_at_the_projection_of_a_pure_shift(og):
    """A fronto-parallel wall at 2 m seen by two cameras 0.02 m apart in x (f = 100 px):
    every point moves by exactly -1 px in the query, the query is the reference shifted
    by that pixel, so the residual is 0 at (0, 0) and equals the image's own half-pixel
    difference at +-0.5 px."""
    rng = np.random.default_rng(0)
    H, W = 20, 30
    K = np.array([[100.0, 0, (W - 1) / 2], [0, 100.0, (H - 1) / 2], [0, 0, 1]])
    big = rng.integers(0, 256, (H, W + 1, 3)).astype(np.uint8)
    ref = _Frame(big[:, :W].copy(), np.full((H, W), 2.0), K)  # ref pixel u shows big[:, u]
    query = _Frame(big[:, 1:].copy(), np.full((H, W), 2.0), K)  # query pixel u shows big[:, u + 1]: ref's u + 1
    T = np.eye(4)
    T[0, 3] = -0.02  # X_q = X_r - 0.02: u_q = u_r - 100 * 0.02 / 2 = u_r - 1
    out = og.centre_residuals(ref, query, T, [(0.0, 0.0), (0.5, 0.0), (0.0, 0.5)])
    # u_q = u_r - 1 within [2, W - 3] (the two end columns land on the bound, in floating point), v within [2, H - 3]
    assert (W - 6) * (H - 4) <= out["n_pixels"] <= (W - 4) * (H - 4)
    assert out["rms"]["+0.00,+0.00"] == pytest.approx(0.0, abs=1e-9)
    # half a pixel off, the sample is the mean of two independent random pixels: far from either
    assert out["rms"]["+0.50,+0.00"] > 20.0 and out["rms"]["+0.00,+0.50"] > 20.0
