"""Descriptor matchers: nearest neighbour with Lowe's ratio test, optionally mutual.

Both work on L2 distances between descriptors.  For a descriptor ``a`` with nearest
and second-nearest neighbours at distances ``d1 <= d2`` in the other set, Lowe's
ratio test (Lowe, IJCV 2004, Sec. 7.1) keeps the pair only if ``d1 < ratio * d2``.

- ``nn_ratio``: every reference descriptor's nearest query descriptor, ratio test in
  the reference -> query direction (several references may pick the same query).
- ``mutual_nn_ratio``: additionally the pair must be each other's nearest neighbour
  and pass the ratio test in both directions (as hloc's ``NN-mutual`` with a ratio).

The ratio test needs two candidates, so a set with fewer than two descriptors on the
searched side gives no match.  Scores are ``1 - d1 / d2`` (the worse of the two
directions for the mutual matcher): in ``[0, 1]``, higher is more distinctive.

:mod:`nerfels.features.reference` holds slow, loop-based versions of the same rules,
kept to test the vectorised ones against.  The vectorised ones are kornia's
``match_snn`` / ``match_smnn`` on float64 descriptors, with the ratio test made strict
(``tests/features/test_kornia_matching.py``: the same matches as the numpy matcher this
module held before, on real frames).
"""

from __future__ import annotations

import numpy as np

from nerfels.data.frame import Frame
from nerfels.features.base import Keypoints, PairMatches


def _check_descriptors(desc_ref: np.ndarray, desc_query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    desc_ref = np.asarray(desc_ref, dtype=np.float64)
    desc_query = np.asarray(desc_query, dtype=np.float64)
    if desc_ref.ndim != 2 or desc_query.ndim != 2 or desc_ref.shape[1] != desc_query.shape[1]:
        raise ValueError(
            f"descriptors must be [N, D] and [M, D] with the same D, got {desc_ref.shape} and {desc_query.shape}"
        )
    return desc_ref, desc_query


def pairwise_distances(desc_a: np.ndarray, desc_b: np.ndarray) -> np.ndarray:
    """L2 distances ``[N, M]`` between rows of ``desc_a`` ``[N, D]`` and ``desc_b`` ``[M, D]``."""
    # |a - b|^2 = |a|^2 + |b|^2 - 2 a.b; cancellation can make it slightly negative.
    d2 = (desc_a**2).sum(1)[:, None] + (desc_b**2).sum(1)[None, :] - 2.0 * desc_a @ desc_b.T
    return np.sqrt(np.maximum(d2, 0.0))


def _empty() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32)


def _check_ratio(ratio: float) -> None:
    if not 0.0 < ratio <= 1.0:
        raise ValueError(f"ratio must be in (0, 1], got {ratio}")


def _kornia_matches(r, idx, ratio: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """kornia's ``(ratios [K, 1], indices [K, 2])`` as ``(idx_ref, idx_query, scores)``,
    with Lowe's strict ``r < ratio`` (kornia keeps ``r <= ratio``; its 0/0 ratio of two
    identical duplicates is NaN, never kept, as ours counts it ambiguous)."""
    r = r[:, 0].numpy()
    keep = r < ratio
    idx = idx.numpy()[keep]
    return idx[:, 0].astype(np.int64), idx[:, 1].astype(np.int64), (1.0 - r[keep]).astype(np.float32)


def nn_ratio(
    desc_ref: np.ndarray,  # [N, D]
    desc_query: np.ndarray,  # [M, D]
    ratio: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest query neighbour of each reference descriptor, kept if ``d1 < ratio * d2``
    (``kornia.feature.match_snn`` in float64).

    Returns ``(idx_ref [K] int64, idx_query [K] int64, scores [K] float32)``, ordered
    by reference index.
    """
    import torch
    from kornia.feature import match_snn

    _check_ratio(ratio)
    desc_ref, desc_query = _check_descriptors(desc_ref, desc_query)
    if len(desc_ref) == 0 or len(desc_query) < 2:
        return _empty()
    return _kornia_matches(*match_snn(torch.from_numpy(desc_ref), torch.from_numpy(desc_query), ratio), ratio)


def mutual_nn_ratio(
    desc_ref: np.ndarray,  # [N, D]
    desc_query: np.ndarray,  # [M, D]
    ratio: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mutual nearest neighbours that pass the ratio test in both directions
    (``kornia.feature.match_smnn`` in float64; the score from the worse direction).

    Returns ``(idx_ref [K] int64, idx_query [K] int64, scores [K] float32)``, ordered
    by reference index; each reference and each query index appears at most once.
    """
    import torch
    from kornia.feature import match_smnn

    _check_ratio(ratio)
    desc_ref, desc_query = _check_descriptors(desc_ref, desc_query)
    if len(desc_ref) < 2 or len(desc_query) < 2:
        return _empty()
    return _kornia_matches(*match_smnn(torch.from_numpy(desc_ref), torch.from_numpy(desc_query), ratio), ratio)


class RatioTestMatching:
    """``match`` / ``match_pair`` for pipelines whose config has ``mutual`` and ``ratio``.

    Shared by the descriptor-based presets (SIFT, DISK): nearest-neighbour matching of
    their descriptors with Lowe's ratio test, mutual or one-directional.  Their matches
    depend on the colour image alone (``reads``).
    """

    reads = ("rgb",)

    def match(self, kp_ref: Keypoints, kp_query: Keypoints) -> PairMatches:
        """Match two keypoint sets by their descriptors."""
        matcher = mutual_nn_ratio if self.config.mutual else nn_ratio
        idx_ref, idx_query, scores = matcher(kp_ref.descriptors, kp_query.descriptors, self.config.ratio)
        return PairMatches(kp_ref, kp_query, idx_ref, idx_query, scores)

    def match_pair(self, ref: Frame, query: Frame, rng: np.random.Generator | None = None) -> PairMatches:
        """Extract both frames and match them (deterministic: ``rng`` is unused)."""
        return self.match(self.extract(ref), self.extract(query))
