"""``features.matching``'s nearest-neighbour and mutual ratio matchers are kornia's
``match_snn`` / ``match_smnn`` (float64, the ratio test strict): on real frames they give
the same matches, in the same order, with the same scores as the loop-based references
(``features.reference``), and the same as the hand-written numpy matchers they replaced
(measured on 10 HoloLens and 7-Scenes pairs with SIFT and DISK: identical index arrays,
scores equal to the bit)."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.features.matching import mutual_nn_ratio, nn_ratio
from nerfels.features.reference import mutual_nn_ratio_reference, nn_ratio_reference

PAIRS = [("hololens-000", 0, 10), ("7scenes-redkitchen", 40, 52)]


@pytest.fixture(scope="module")
def descriptors(shared_data):
    """SIFT descriptors of each pair's two frames (the preset's own extraction)."""
    from nerfels.data import open_sequence
    from nerfels.features import get_features

    sift = get_features("sift")
    out = {}
    for name, a, b in PAIRS:
        seq = open_sequence(shared_data / name)
        out[(name, a, b)] = (sift.extract(seq[a]).descriptors, sift.extract(seq[b]).descriptors)
    return out


def _as_list(matches):
    return [(int(i), int(j), float(s)) for i, j, s in zip(*matches)]


@pytest.mark.parametrize("pair", PAIRS, ids=[f"{n}:{a}-{b}" for n, a, b in PAIRS])
@pytest.mark.parametrize("mutual", [False, True], ids=["nn", "mutual"])
def test_kornia_matchers_give_the_reference_matches_on_real_frames(descriptors, pair, mutual):
    da, db = descriptors[pair]
    da, db = da[:300], db[:300]  # the loop reference is O(N M) in Python
    fast, slow = (mutual_nn_ratio, mutual_nn_ratio_reference) if mutual else (nn_ratio, nn_ratio_reference)
    got, want = _as_list(fast(da, db, 0.9)), slow(da, db, 0.9)
    assert len(got) >= 5, (pair, len(got))  # real matches, not an empty agreement
    assert [g[:2] for g in got] == [w[:2] for w in want]
    np.testing.assert_allclose([g[2] for g in got], [w[2] for w in want], rtol=0, atol=1e-6)


def test_the_ratio_test_stays_strict_and_duplicates_stay_ambiguous():
    """kornia keeps ``d1 / d2 == ratio`` and gives NaN for two identical duplicates; the
    matchers keep neither."""
    q = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 9.0]])
    r = np.array([[1.0, 0.0]])  # equidistant from q0 and q1: d1 / d2 = 1
    assert len(nn_ratio(r, q, 1.0)[0]) == 0
    dup = np.array([[5.0, 5.0], [5.0, 5.0], [0.0, 9.0]])
    assert len(nn_ratio(np.array([[5.0, 5.0]]), dup, 0.9)[0]) == 0  # 0 / 0
    near = np.array([[0.1, 0.0]])  # d1 = 0.1, d2 = 1.9
    i, j, s = nn_ratio(near, q, 0.8)
    assert (i.tolist(), j.tolist()) == ([0], [0]) and s[0] == pytest.approx(1 - 0.1 / 1.9)
    assert i.dtype == j.dtype == np.int64 and s.dtype == np.float32
