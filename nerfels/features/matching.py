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
kept to test the vectorised ones against.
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


def _two_nearest(dist: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row of ``dist`` ``[N, M]`` (M >= 2): index of the nearest column, d1 and d2."""
    nearest = np.argmin(dist, axis=1)  # [N]
    rows = np.arange(dist.shape[0])
    d1 = dist[rows, nearest]
    d2 = np.partition(dist, 1, axis=1)[:, 1]  # second smallest (equal to d1 on a tie)
    return nearest, d1, d2


def _ratio(d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """``d1 / d2`` with the 0/0 of two identical duplicates counted as ambiguous (1)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        r = d1 / d2
    return np.where(d2 > 0, r, 1.0)


def _empty() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32)


def _check_ratio(ratio: float) -> None:
    if not 0.0 < ratio <= 1.0:
        raise ValueError(f"ratio must be in (0, 1], got {ratio}")


def nn_ratio(
    desc_ref: np.ndarray,  # [N, D]
    desc_query: np.ndarray,  # [M, D]
    ratio: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest query neighbour of each reference descriptor, kept if ``d1 < ratio * d2``.

    Returns ``(idx_ref [K] int64, idx_query [K] int64, scores [K] float32)``, ordered
    by reference index.
    """
    _check_ratio(ratio)
    desc_ref, desc_query = _check_descriptors(desc_ref, desc_query)
    if len(desc_ref) == 0 or len(desc_query) < 2:
        return _empty()
    nearest, d1, d2 = _two_nearest(pairwise_distances(desc_ref, desc_query))
    r = _ratio(d1, d2)
    keep = r < ratio
    idx_ref = np.flatnonzero(keep).astype(np.int64)
    return idx_ref, nearest[keep].astype(np.int64), (1.0 - r[keep]).astype(np.float32)


def mutual_nn_ratio(
    desc_ref: np.ndarray,  # [N, D]
    desc_query: np.ndarray,  # [M, D]
    ratio: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mutual nearest neighbours that pass the ratio test in both directions.

    Returns ``(idx_ref [K] int64, idx_query [K] int64, scores [K] float32)``, ordered
    by reference index; each reference and each query index appears at most once.
    """
    _check_ratio(ratio)
    desc_ref, desc_query = _check_descriptors(desc_ref, desc_query)
    if len(desc_ref) < 2 or len(desc_query) < 2:
        return _empty()
    dist = pairwise_distances(desc_ref, desc_query)  # [N, M]
    nn_rq, d1_rq, d2_rq = _two_nearest(dist)
    nn_qr, d1_qr, d2_qr = _two_nearest(dist.T)
    r_rq = _ratio(d1_rq, d2_rq)  # [N]
    r_qr = _ratio(d1_qr, d2_qr)  # [M]
    mutual = nn_qr[nn_rq] == np.arange(len(desc_ref))
    r_both = np.maximum(r_rq, r_qr[nn_rq])
    keep = mutual & (r_both < ratio)
    idx_ref = np.flatnonzero(keep).astype(np.int64)
    return idx_ref, nn_rq[keep].astype(np.int64), (1.0 - r_both[keep]).astype(np.float32)


class RatioTestMatching:
    """``match`` / ``match_pair`` for pipelines whose config has ``mutual`` and ``ratio``.

    Shared by the descriptor-based presets (SIFT, DISK): nearest-neighbour matching of
    their descriptors with Lowe's ratio test, mutual or one-directional.
    """

    def match(self, kp_ref: Keypoints, kp_query: Keypoints) -> PairMatches:
        """Match two keypoint sets by their descriptors."""
        matcher = mutual_nn_ratio if self.config.mutual else nn_ratio
        idx_ref, idx_query, scores = matcher(kp_ref.descriptors, kp_query.descriptors, self.config.ratio)
        return PairMatches(kp_ref, kp_query, idx_ref, idx_query, scores)

    def match_pair(self, ref: Frame, query: Frame, rng: np.random.Generator | None = None) -> PairMatches:
        """Extract both frames and match them (deterministic: ``rng`` is unused)."""
        return self.match(self.extract(ref), self.extract(query))
