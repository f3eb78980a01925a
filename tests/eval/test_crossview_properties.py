"""The cross-view metric's bookkeeping and its splat comparator (nerfels.eval.crossview)
on a hand-built mined set: crops of a textured plane through each Nerfel's origin,
rendered analytically (exact depth) from cameras at known angles, with ``fx != fy``.

- ``bin_of`` at and just past every bin edge (``(lo, hi]``, 0 in the first bin);
- ``held_out_pairs`` against the enumeration written out by hand: which crops are
  sources and targets under ``held-out`` and ``any``, the angles, the per-bin cap;
- ``splat_prediction`` into a *different* view reproduces that view's own rendering
  (a splat into its own view cannot tell ``T_b_a`` from its inverse).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from nerfels.eval.crossview import BIN_EDGES_DEG, BINS, bin_of, held_out_pairs, splat_prediction

S = 32
RADIUS = 0.3
K = np.array([52.0, 44.0, 15.9, 15.2])  # fx != fy, cx != cy


def _look_at(c: np.ndarray) -> np.ndarray:
    """``T_nerfel_cam [4, 4]``: a camera at ``c`` looking at the Nerfel origin."""
    z = -c / np.linalg.norm(c)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], -1)
    T[:3, 3] = c
    return T


def _texture(p: np.ndarray) -> np.ndarray:  # [..., 3] nerfel-frame points on z = 0 -> colours
    x, y = p[..., 0], p[..., 1]
    return np.stack([0.5 + 0.35 * np.sin(31 * x + 1) * np.cos(23 * y), 0.5 + 0.3 * np.cos(27 * x - 14 * y),
                     0.45 + 0.3 * np.sin(25 * y - 2)], -1)


def _render(T_nerfel_cam: np.ndarray):
    """``(rgb [S, S, 3] uint8, depth [S, S], mask [S, S])`` of the plane z = 0 in the sphere."""
    v, u = np.mgrid[0:S, 0:S].astype(np.float64)
    d_cam = np.stack([(u - K[2]) / K[0], (v - K[3]) / K[1], np.ones_like(u)], -1)
    R, c = T_nerfel_cam[:3, :3], T_nerfel_cam[:3, 3]
    d = d_cam @ R.T
    s = -c[2] / d[..., 2]  # ray parameter = camera z-depth (z = 1 directions)
    p = c + s[..., None] * d
    mask = (s > 0) & ((p**2).sum(-1) <= RADIUS**2)
    rgb = np.round(255 * np.clip(_texture(p), 0, 1)).astype(np.uint8)
    return rgb, np.where(mask, s, 0.0).astype(np.float32), mask


TILT = 20.0  # every view turned this far off the plane's normal: no view is a mirror image of another
# per Nerfel: the viewing angles (degrees, about y then x, around the Nerfel origin), whether
# the crop is held out, and a sideways shift of the camera (metres, its own x and y axes)
VIEWS = {0: [(0.0, 0.0, True), (4.0, 0.0, True), (0.0, 8.0, False), (15.0, 0.0, True), (-30.0, 0.0, False),
             (0.0, 50.0, True)],
         1: [(0.0, 0.0, False), (10.0, 0.0, True), (-10.0, 0.0, True), (0.0, 25.0, True)],
         2: [(0.0, 0.0, True), (3.0, 3.0, False)],
         3: [(0.0, 0.0, True), (0.0, 0.0, True, (0.08, 0.03)), (-6.0, 2.0, True, (-0.05, 0.04))]}


@pytest.fixture(scope="module")
def mined():
    rows = []
    for n, views in VIEWS.items():
        for ay, ax, val, *shift in views:
            a, b = math.radians(ay + TILT), math.radians(ax)
            c = 0.9 * np.array([math.sin(a) * math.cos(b), math.sin(b), math.cos(a) * math.cos(b)])
            T = _look_at(c)
            if shift:
                T[:3, 3] += T[:3, :3] @ np.array([*shift[0], 0.0])
            rows.append((n, val, T, *_render(T)))
    n, val, T, rgb, depth, mask = (np.array(x) for x in zip(*rows))
    return SimpleNamespace(crop_size=S, radius=RADIUS, nerfel_index=n, is_val=val, T_nerfel_cam=T, rgb=rgb,
                           depth=depth, mask=mask, K_crop=np.tile(K, (len(n), 1)))


def test_bin_of_at_the_edges():
    assert BIN_EDGES_DEG[0] == 0.0 and BIN_EDGES_DEG[-1] == 180.0 and len(BIN_EDGES_DEG) == len(BINS) + 1
    for i, label in enumerate(BINS):  # the labels name the edges
        lo = label.split("-")[0].rstrip("+")
        assert float(lo) == BIN_EDGES_DEG[i]
    cases = {0.0: 0, 1e-9: 0, 5.0: 0, 5.0001: 1, 10.0: 1, 10.0001: 2, 20.0: 2, 20.0001: 3, 40.0: 3, 40.0001: 4,
             90.0: 4, 180.0: 4}
    for angle, expected in cases.items():
        assert bin_of(angle) == expected, angle
    for i in range(len(BINS)):  # every bin's upper edge belongs to it, the next number to the next
        hi = BIN_EDGES_DEG[i + 1]
        assert bin_of(hi) == i and bin_of(float(np.nextafter(BIN_EDGES_DEG[i], 181.0))) == i


def _angle(mined, a: int, b: int) -> float:
    ca, cb = mined.T_nerfel_cam[a][:3, 3], mined.T_nerfel_cam[b][:3, 3]
    return math.degrees(math.acos(np.clip(ca @ cb / np.linalg.norm(ca) / np.linalg.norm(cb), -1, 1)))


def _by_hand(mined, targets: str) -> dict[tuple[int, int], float]:
    out = {}
    for a in range(len(mined.is_val)):
        for b in range(len(mined.is_val)):
            same = mined.nerfel_index[a] == mined.nerfel_index[b]
            if a != b and same and mined.is_val[a] and (targets == "any" or mined.is_val[b]):
                out[(a, b)] = _angle(mined, a, b)
    return out


@pytest.mark.parametrize("targets", ["held-out", "any"])
def test_held_out_pairs_are_the_enumeration_by_hand(mined, targets):
    expected = _by_hand(mined, targets)
    pairs = held_out_pairs(mined, per_bin=1000, targets=targets)
    assert {(a, b) for a, b, _ in pairs} == set(expected) and len(pairs) == len(expected)
    for a, b, ang in pairs:
        assert ang == pytest.approx(expected[(a, b)], abs=1e-9)
        assert mined.is_val[a] and mined.nerfel_index[a] == mined.nerfel_index[b]
        if targets == "held-out":
            assert mined.is_val[b]  # never a training crop as the target
    assert [p[2] for p in pairs] == sorted(p[2] for p in pairs)
    if targets == "any":
        assert any(not mined.is_val[b] for _, b, _ in pairs)
    bins = np.bincount([bin_of(p[2]) for p in pairs], minlength=len(BINS))
    assert (bins > 0).sum() >= 4  # the hand-built views reach most bins


def test_held_out_pairs_cap_each_bin_with_a_seeded_subset(mined):
    full = held_out_pairs(mined, per_bin=1000, targets="any")
    counts = np.bincount([bin_of(p[2]) for p in full], minlength=len(BINS))
    assert counts.max() > 2
    draws = []
    for seed in range(4):
        few = held_out_pairs(mined, per_bin=2, seed=seed, targets="any")
        draws.append(set(few))
        assert set(few) <= set(full)
        got = np.bincount([bin_of(p[2]) for p in few], minlength=len(BINS))
        np.testing.assert_array_equal(got, np.minimum(counts, 2))
        assert few == held_out_pairs(mined, per_bin=2, seed=seed, targets="any")
    assert len({frozenset(d) for d in draws}) > 1  # a seeded draw, not the first pairs of each bin


def _psnr(x, target, mask) -> float:
    return -10 * math.log10(float(((x - target) ** 2)[mask].mean()))


def test_splat_into_another_view_reproduces_that_view(mined):
    """Crop A's exact points splatted into crop B (a shifted and turned camera) look like
    B's own rendering; splatted through the inverse transform they do not.  (Between
    two cameras looking at the Nerfel origin from either side the inverse is nearly as
    good: the test uses cameras that do not all look at it.)"""
    rows = np.flatnonzero(mined.nerfel_index == 3)
    for i, j in ((0, 1), (1, 0), (1, 2), (2, 0)):
        a, b = rows[i], rows[j]
        target = mined.rgb[b] / 255.0
        inner = mined.mask[b].copy()  # away from the sphere's rim, where coverage is partial
        inner[[0, -1], :] = inner[:, [0, -1]] = False
        pred = splat_prediction(mined, a, b, 0.0)
        covered = np.abs(splat_prediction(mined, a, b, 1.0) - pred).max(-1) < 0.25  # alpha > 0.75: A sees them
        assert (covered & inner).sum() > 0.5 * inner.sum()
        inner &= covered
        good = _psnr(pred, target, inner)
        assert good > 22.0, (a, b, good)
        # a mined set whose B pose makes T_b_a the inverse of the true one
        T_b_a = np.linalg.inv(mined.T_nerfel_cam[b]) @ mined.T_nerfel_cam[a]
        inverted = SimpleNamespace(**{**vars(mined), "T_nerfel_cam": mined.T_nerfel_cam.copy()})
        inverted.T_nerfel_cam[b] = mined.T_nerfel_cam[a] @ T_b_a
        bad = _psnr(splat_prediction(inverted, a, b, 0.0), target, inner)
        assert bad < good - 10.0, (a, b, good, bad)
