"""Nearest-neighbour matchers on synthetic descriptors with known answers, and against
the loop-based reference implementations."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.features.matching import mutual_nn_ratio, nn_ratio, pairwise_distances
from nerfels.features.reference import mutual_nn_ratio_reference, nn_ratio_reference


def _pairs(idx_ref, idx_query) -> set[tuple[int, int]]:
    return set(zip(idx_ref.tolist(), idx_query.tolist()))


def test_pairwise_distances_match_direct_formula():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(7, 5)), rng.normal(size=(4, 5))
    direct = np.linalg.norm(a[:, None] - b[None], axis=-1)
    np.testing.assert_allclose(pairwise_distances(a, b), direct, atol=1e-12)
    # identical rows: exactly zero, never NaN from a slightly negative square
    assert np.all(pairwise_distances(a, a).diagonal() >= 0)
    np.testing.assert_allclose(pairwise_distances(a, a).diagonal(), 0, atol=1e-7)


def test_permuted_noisy_copies_are_recovered_exactly():
    rng = np.random.default_rng(1)
    query = rng.normal(size=(60, 32))
    perm = rng.permutation(60)
    ref = query[perm] + 0.01 * rng.normal(size=(60, 32))  # ref i is query perm[i]
    for matcher in (mutual_nn_ratio, nn_ratio):
        idx_ref, idx_query, scores = matcher(ref, query, 0.7)
        assert _pairs(idx_ref, idx_query) == {(i, int(perm[i])) for i in range(60)}
        assert idx_ref.dtype == np.int64 and idx_query.dtype == np.int64 and scores.dtype == np.float32
        assert np.all((scores > 0.9) & (scores <= 1.0))  # d1 is tiny against d2


def test_ratio_threshold_is_lowe_d1_over_d2():
    # One reference descriptor, query candidates at distances 1.0 and 1.2: ratio 0.8333.
    ref = np.array([[0.0, 0.0], [50.0, 50.0]])
    query = np.array([[1.0, 0.0], [0.0, -1.2], [50.0, 50.0], [60.0, 60.0]])
    for ratio, expected in ((0.8, {(1, 2)}), (0.85, {(0, 0), (1, 2)})):
        idx_ref, idx_query, scores = nn_ratio(ref, query, ratio)
        assert _pairs(idx_ref, idx_query) == expected
    idx_ref, _, scores = nn_ratio(ref, query, 0.85)
    np.testing.assert_allclose(scores[idx_ref == 0], 1 - 1.0 / 1.2, rtol=1e-6)


def test_equidistant_candidates_are_always_rejected():
    ref = np.array([[0.0, 0.0], [10.0, 10.0]])
    query = np.array([[1.0, 0.0], [-1.0, 0.0], [10.0, 10.5]])  # ref 0 is halfway between two
    for matcher in (nn_ratio, mutual_nn_ratio):
        idx_ref, _, _ = matcher(ref, query, 1.0)
        assert 0 not in idx_ref.tolist()


def test_mutual_keeps_only_the_closer_of_two_references_sharing_a_query():
    query = np.array([[0.0, 0.0], [100.0, 0.0]])
    ref = np.array([[1.0, 0.0], [2.0, 0.0]])  # both nearest to query 0; ref 0 is closer
    assert _pairs(*nn_ratio(ref, query, 0.7)[:2]) == {(0, 0), (1, 0)}
    assert _pairs(*mutual_nn_ratio(ref, query, 0.7)[:2]) == {(0, 0)}


def test_mutual_applies_the_ratio_test_in_the_query_direction_too():
    # ref 0 <-> query 0 are mutual NNs and ref 0 is unambiguous (query 1 is far), but
    # query 0 has a second reference almost as close: rejected from that side.
    query = np.array([[0.0, 0.0], [100.0, 0.0]])
    ref = np.array([[1.0, 0.0], [-1.1, 0.0], [100.0, 1.0]])
    idx_ref, idx_query, _ = mutual_nn_ratio(ref, query, 0.7)
    assert _pairs(idx_ref, idx_query) == {(2, 1)}
    assert (0, 0) in _pairs(*nn_ratio(ref, query, 0.7)[:2])


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("ratio", [0.7, 0.9])
def test_vectorised_matchers_equal_loop_references(seed, ratio):
    rng = np.random.default_rng(seed)
    n, m, d = rng.integers(2, 40), rng.integers(2, 40), int(rng.integers(2, 8))
    query = rng.normal(size=(m, d))
    ref = np.concatenate([query[rng.integers(0, m, n // 2)] + 0.05 * rng.normal(size=(n // 2, d)),
                          rng.normal(size=(n - n // 2, d))])
    ref[0] = ref[-1] if n > 2 else ref[0]  # a duplicated reference descriptor
    for fast, slow in ((nn_ratio, nn_ratio_reference), (mutual_nn_ratio, mutual_nn_ratio_reference)):
        idx_ref, idx_query, scores = fast(ref, query, ratio)
        expected = slow(ref, query, ratio)
        assert list(zip(idx_ref.tolist(), idx_query.tolist())) == [(i, j) for i, j, _ in expected]
        np.testing.assert_allclose(scores, [s for _, _, s in expected], atol=1e-6)


def test_mutual_matches_are_one_to_one_on_random_data():
    rng = np.random.default_rng(5)
    idx_ref, idx_query, _ = mutual_nn_ratio(rng.normal(size=(300, 4)), rng.normal(size=(250, 4)), 0.95)
    assert len(idx_ref) > 10
    assert len(set(idx_ref.tolist())) == len(idx_ref) and len(set(idx_query.tolist())) == len(idx_query)


def test_too_few_descriptors_give_no_matches():
    one, many = np.zeros((1, 8)), np.random.default_rng(0).normal(size=(5, 8))
    assert len(nn_ratio(many, one, 0.9)[0]) == 0  # no second neighbour to compare against
    assert len(nn_ratio(np.zeros((0, 8)), many, 0.9)[0]) == 0
    assert len(mutual_nn_ratio(one, many, 0.9)[0]) == 0
    assert len(mutual_nn_ratio(many, np.zeros((0, 8)), 0.9)[0]) == 0


def test_bad_input_is_rejected_with_the_shapes():
    with pytest.raises(ValueError, match=r"\(3, 4\) and \(3, 5\)"):
        nn_ratio(np.zeros((3, 4)), np.zeros((3, 5)), 0.7)
    with pytest.raises(ValueError, match="ratio"):
        mutual_nn_ratio(np.zeros((3, 4)), np.zeros((3, 4)), 1.5)
