"""The coverage placement of patch centres (``SelectionConfig(strategy="coverage")``,
``nerfels.solve.selection.coverage_centres``): equal to the slow loop reference, spread
by at least the spacing, on strong depth-valid gradient, deterministic, bounded counts."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from nerfels.errors import ConfigError
from nerfels.solve.reference import coverage_centres_reference
from nerfels.solve.selection import (
    SelectionConfig,
    coverage_centres,
    coverage_scores,
    depth_valid,
    grey_image,
)


def scene(seed: int, H: int = 30, W: int = 40, holes: bool = True):
    """A blurred-noise grey image and a depth map with two planes (a depth edge at a
    column), a few holes (0) and a far-away strip."""
    rng = np.random.default_rng(seed)
    grey = gaussian_filter(rng.uniform(0, 1, (H, W)), 1.0)
    depth = np.where(np.arange(W)[None, :] < W // 2, 1.5, 2.5) + 0.01 * rng.uniform(size=(H, W))
    if holes:
        depth[rng.uniform(size=(H, W)) < 0.03] = 0.0
    return grey, depth.astype(np.float32)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("cfg", [
    dict(n_select=5, window=6),
    dict(n_select=12, window=5, min_spacing=4.0, min_valid=0.6),
    dict(n_select=3, window=8, min_valid=0.9, depth_edge=0.2),
    dict(n_select=40, window=3, min_spacing=1.0),
    dict(n_select=20, window=4, min_spacing=2.0, min_gradient=0.08, depth_range=0.003),
    dict(n_select=20, window=5, min_gradient=0.0, depth_range=1.0),
])
def test_equals_the_slow_reference(seed, cfg):
    grey, depth = scene(seed)
    config = SelectionConfig(strategy="coverage", **cfg)
    got = coverage_centres(grey, depth, config)
    want = coverage_centres_reference(grey, depth, config)
    assert len(want) > 0
    np.testing.assert_array_equal(got, want)
    # the caller's minimum depth (a Nerfel's sphere in front of the camera) too
    np.testing.assert_array_equal(coverage_centres(grey, depth, config, min_depth=2.0),
                                  coverage_centres_reference(grey, depth, config, min_depth=2.0))
    # and a mask of where centres may go (its area sets the automatic spacing)
    allowed = np.zeros(grey.shape, bool)
    allowed[5:25, 3:30] = True
    got = coverage_centres(grey, depth, config, allowed=allowed)
    np.testing.assert_array_equal(got, coverage_centres_reference(grey, depth, config, allowed=allowed))
    assert allowed[got[:, 1], got[:, 0]].all()


def test_spread_count_bounds_and_window_inside():
    grey, depth = scene(3, H=120, W=160, holes=False)
    for n in (1, 6, 24, 48):
        config = SelectionConfig(strategy="coverage", n_select=n, window=8)
        c = coverage_centres(grey, depth, config)
        spacing = config.spacing(160 * 120)
        assert spacing == pytest.approx(0.5 * np.sqrt(160 * 120 / n))
        assert 1 <= len(c) <= n
        d = np.sqrt(((c[:, None].astype(float) - c[None].astype(float)) ** 2).sum(-1))
        assert (d[~np.eye(len(c), dtype=bool)] >= spacing).all()  # spread by at least the spacing
        a = 4  # window // 2: the whole window inside the image
        assert (c[:, 0] >= a).all() and (c[:, 0] + 8 - a <= 160).all()
        assert (c[:, 1] >= a).all() and (c[:, 1] + 8 - a <= 120).all()
    # textured everywhere: the 24 centres reach every cell of a 3 x 3 grid over the image
    c = coverage_centres(grey, depth, SelectionConfig(strategy="coverage", n_select=24, window=8))
    assert len(c) == 24
    assert len({(int(u * 3 // 160), int(v * 3 // 120)) for u, v in c}) == 9
    # an explicit spacing too large for the image gives fewer centres than asked, never closer ones
    few = coverage_centres(grey, depth, SelectionConfig(strategy="coverage", n_select=24, window=8, min_spacing=70))
    assert 1 <= len(few) < 24
    d = np.sqrt(((few[:, None].astype(float) - few[None].astype(float)) ** 2).sum(-1))
    assert (d[~np.eye(len(few), dtype=bool)] >= 70).all()


def test_centres_sit_on_strong_gradient_and_the_first_is_the_best():
    """A flat image with three textured squares: every centre's window holds texture, and
    the first centre is the best-scoring candidate of the whole image."""
    H, W = 90, 120
    rng = np.random.default_rng(0)
    grey = np.full((H, W), 0.5)
    squares = [(10, 10), (50, 70), (15, 90)]
    for v0, u0 in squares:
        grey[v0:v0 + 20, u0:u0 + 20] = rng.uniform(0, 1, (20, 20))
    depth = np.full((H, W), 2.0, np.float32)
    config = SelectionConfig(strategy="coverage", n_select=3, window=10)
    c = coverage_centres(grey, depth, config)
    score = coverage_scores(grey, depth, config)
    assert tuple(c[0]) == tuple(np.unravel_index(np.argmax(score), score.shape)[::-1])
    assert len(c) == 3
    for u, v in c:  # one centre per square: each window overlaps its square by at least half
        hit = [sq for sq in squares if abs(v - (sq[0] + 10)) <= 10 and abs(u - (sq[1] + 10)) <= 10]
        assert len(hit) == 1
    assert len({tuple(sq) for u, v in c for sq in squares
                if abs(v - (sq[0] + 10)) <= 10 and abs(u - (sq[1] + 10)) <= 10}) == 3
    # the flat background is no candidate (its gradient is under min_gradient); without the
    # threshold its score is the window's summed squared gradient, zero
    assert score[75, 15] == -np.inf
    assert coverage_scores(grey, depth, SelectionConfig(strategy="coverage", window=10, min_gradient=0))[75, 15] == 0.0


def test_flat_windows_and_windows_across_a_depth_step_are_no_candidates():
    """A window is a candidate only with enough gradient (RMS >= min_gradient) and with all
    its valid depths within depth_range of the centre's (one surface)."""
    H, W = 40, 60
    grey = gaussian_filter(np.random.default_rng(1).uniform(0, 1, (H, W)), 0.7)
    grey[:, :20] = 0.5 + 0.001 * np.arange(20)  # a faint ramp: RMS gradient 0.001
    depth = np.full((H, W), 2.0)
    depth[:, 40:] = 2.0 * (1 + 0.5 * np.arange(20) / 19)  # a slanted surface: 2 m -> 3 m over 20 columns
    cfg = SelectionConfig(strategy="coverage", window=6, min_gradient=0.02, depth_range=0.05)
    s = coverage_scores(grey, depth, cfg)
    assert np.isinf(s[:, :17]).all()  # windows wholly on the faint ramp
    assert np.isfinite(s[10:30, 25:35]).all()  # textured, one depth
    # on the slant (about 2.6% a column) a 6-wide window spans about +-8% of its centre's depth
    assert np.isinf(s[10:30, 44:57]).all()
    assert np.isfinite(coverage_scores(grey, depth, cfg.__class__(**{**cfg.__dict__, "depth_range": 0.2}))[10:30, 44:57]).all()


def test_depth_validity_holes_edges_and_minimum():
    grey, depth = scene(4, H=80, W=100, holes=False)
    depth[20:40, 10:30] = 0.0  # a hole
    depth[:, 60:] = 0.05  # below depth_min: invalid
    config = SelectionConfig(strategy="coverage", n_select=40, window=8, min_spacing=3, min_valid=0.9)
    c = coverage_centres(grey, depth, config)
    valid = depth_valid(depth, config.depth_min, config.depth_edge)
    assert not valid[20:40, 10:30].any() and not valid[:, 60:].any()
    assert not valid[:, 49].any() and not valid[:, 50].any()  # the depth edge at column 50 (1.5 m | 2.5 m)
    assert len(c) > 5
    for u, v in c:
        win = valid[v - 4:v + 4, u - 4:u + 4]
        assert valid[v, u] and win.mean() >= 0.9
        assert depth[v, u] >= config.depth_min
    assert (c[:, 0] < 60).all()
    # a minimum depth above the near plane leaves only the far plane (columns 50..59)
    far = coverage_centres(grey, depth, config, min_depth=2.0)
    assert len(far) > 0 and (depth[far[:, 1], far[:, 0]] > 2.0).all()
    # no valid depth at all: no centre
    assert coverage_centres(grey, np.zeros_like(depth), config).shape == (0, 2)
    # a window larger than the image: no centre
    assert coverage_centres(grey, depth, SelectionConfig(strategy="coverage", window=200)).shape == (0, 2)


def test_deterministic_and_a_pure_function():
    grey, depth = scene(5, H=60, W=80)
    config = SelectionConfig(strategy="coverage", n_select=10, window=6)
    a = coverage_centres(grey, depth, config)
    b = coverage_centres(grey.copy(), depth.copy(), config)
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.int64 and a.shape == (10, 2)
    # equal scores everywhere (a periodic stripe pattern): ties go to the lower pixel index
    stripes = np.tile(np.array([0.0, 1.0]), (60, 40))
    flat = np.full((60, 80), 2.0, np.float32)
    c = coverage_centres(stripes, flat, SelectionConfig(strategy="coverage", n_select=4, window=6))
    np.testing.assert_array_equal(c, coverage_centres_reference(stripes, flat, SelectionConfig(
        strategy="coverage", n_select=4, window=6)))
    assert tuple(c[0]) == (3, 3)  # the first candidate in raster order


def test_grey_image_of_uint8_and_float():
    rgb = np.random.default_rng(0).integers(0, 256, (4, 5, 3)).astype(np.uint8)
    g = grey_image(rgb)
    np.testing.assert_allclose(g, (rgb / 255.0) @ np.array([0.299, 0.587, 0.114]))
    np.testing.assert_allclose(grey_image(rgb / 255.0), g)


@pytest.mark.parametrize("kw, field", [
    (dict(strategy="grid"), "strategy"), (dict(window=0), "window"), (dict(window=2.5), "window"),
    (dict(min_valid=1.5), "min_valid"), (dict(min_spacing=-1), "min_spacing"),
    (dict(min_spacing=float("nan")), "min_spacing"), (dict(depth_edge=0), "depth_edge"),
])
def test_bad_config_is_one_line(kw, field):
    with pytest.raises(ConfigError, match=f"SelectionConfig.{field}"):
        SelectionConfig(**kw)
