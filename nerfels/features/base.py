"""The contract every feature preset implements: a reference/query pair in, matches out.

A preset wraps an extractor (image -> keypoints, scores, descriptors) and a matcher
(two keypoint sets -> index pairs).  The ``gt`` preset needs depth and poses, so the
pair-level entry point takes whole frames; image-only presets ignore the rest.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from nerfels.data.frame import Frame


@dataclass(frozen=True, eq=False)
class Keypoints:
    """Keypoints of one image.

    Attributes:
        xy: pixel coordinates ``[N, 2]`` float64 (u, v; pixel centres at integers).
        scores: detection scores ``[N]`` float32 (higher is better).
        descriptors: ``[N, D]`` float32, or ``[N, 0]`` for presets without descriptors.
    """

    xy: np.ndarray  # [N, 2]
    scores: np.ndarray  # [N]
    descriptors: np.ndarray  # [N, D]

    def __len__(self) -> int:
        return int(self.xy.shape[0])


@dataclass(frozen=True, eq=False)
class PairMatches:
    """Matches between a reference and a query image.

    ``idx_ref[i]`` in ``kp_ref`` matches ``idx_query[i]`` in ``kp_query``; ``scores`` is
    the matcher's confidence per match (higher is better).
    """

    kp_ref: Keypoints
    kp_query: Keypoints
    idx_ref: np.ndarray  # [M] int64
    idx_query: np.ndarray  # [M] int64
    scores: np.ndarray  # [M] float32

    def __len__(self) -> int:
        return int(self.idx_ref.shape[0])

    @property
    def xy_ref(self) -> np.ndarray:  # [M, 2]
        return self.kp_ref.xy[self.idx_ref]

    @property
    def xy_query(self) -> np.ndarray:  # [M, 2]
        return self.kp_query.xy[self.idx_query]


# The frame fields a preset's matches may depend on (``FeaturePipeline.reads``).
FRAME_FIELDS = ("rgb", "depth", "K", "T_world_cam")


class FeaturePipeline(Protocol):
    """A named feature preset (``sift``, ``disk``, ``aliked+lightglue``, ``gt``).

    ``reads`` (optional): the ``FRAME_FIELDS`` its matches depend on, beside the frame's
    name and size: ``("rgb",)`` for the detectors, all of them for ``gt``; the memo of
    matches (``nerfels.methods.memo.PnPMemo``) keys on exactly those, and on all of them
    for a pipeline that does not say.
    """

    name: str

    def extract(self, frame: Frame) -> Keypoints:
        """Keypoints of one frame's image."""
        ...

    def match_pair(self, ref: Frame, query: Frame, rng: np.random.Generator) -> PairMatches:
        """Extract (or reuse) keypoints in both frames and match them.

        ``rng`` drives any randomness (the ``gt`` preset's keypoint noise), so a pair's
        result depends only on the pipeline's config and the seed it is given.
        """
        ...
