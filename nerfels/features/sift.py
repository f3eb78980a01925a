"""The ``sift`` preset: OpenCV SIFT keypoints + mutual nearest neighbour with a ratio test.

Two presets share this module: ``sift`` (the defaults of ``SiftConfig``, tuned on real
RGB-D pairs, see its docstring) and ``sift-v1`` (``SIFT_V1``: the paper's SIFT with
Lowe's ratio 0.7, this preset's setting before issue #11, kept so old tables reproduce).

Pixel convention.  OpenCV documents pixel centres at integer coordinates, but SIFT's
``KeyPoint.pt`` is a quarter pixel too far right and down: SIFT first doubles the image
with ``INTER_LINEAR`` (whose sample ``x`` of the doubled image lies at ``x / 2 - 0.25``
in the original) and then reports ``pt = x / 2``.  Coarser octaves subsample that
doubled image at even positions, so the offset is the same ``+0.25`` in every octave.
``tests/features/test_sift.py`` measures it on Gaussian blobs at known sub-pixel
centres; ``extract_sift`` subtracts it so that keypoints follow ``docs/conventions.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from nerfels.data.frame import Frame
from nerfels.errors import ConfigError
from nerfels.features.base import Keypoints
from nerfels.features.image import check_resize_max, check_rgb, resize_longest, to_original_pixels
from nerfels.features.matching import RatioTestMatching

# OpenCV SIFT's KeyPoint.pt minus this is the keypoint in pixel-centre coordinates
# (see the module docstring), with the default nOctaveLayers / firstOctave = -1.
OPENCV_SIFT_PT_OFFSET = 0.25


@dataclass(frozen=True)
class SiftConfig:
    """Settings of the ``sift`` preset (``SIFT_V1`` for ``sift-v1``).

    The defaults were chosen by PnP success and accuracy on 40 HoloLens pairs
    (``nerfels pairs ../shared/data/hololens-000 --stride 3 --max-pairs 40 --seed 0``,
    ``nerfels eval ... --method pnp``; solved pairs, median rotation / translation
    error over the 22 pairs every variant solves): ``sift-v1`` (contrast 0.04, ratio
    0.7) 22/40, 0.335 deg / 2.17 cm; contrast 0.01: 25, 0.367 / 1.95; ratio 0.8: 25,
    0.317 / 2.21; RootSIFT: 23, 0.360 / 2.34; mutual off: 23, 0.320 / 2.70; contrast
    0.01 + ratio 0.8: 28, 0.354 / 1.86; contrast 0.01 + ratio 0.8 + RootSIFT (these
    defaults): 29, 0.335 / 1.78 (0.444 deg over its 29; a plain OpenCV pipeline solves
    26 at 0.48 deg).  The failures were pairs with 0-5 matches in all (most over
    35-180 degrees apart): OpenCV's default contrast threshold leaves only 150-1900 of
    the 4096 keypoints on these 540 x 360 images, and ratio 0.7 on top of the mutual
    check kept too few.  Lifting lost fewer (``lift_interpolation=nearest``: 24).

    Attributes:
        max_keypoints: keep at most this many keypoints, the strongest by response.
        ratio: Lowe's ratio threshold (a match needs ``d1 < ratio * d2``).
        mutual: require mutual nearest neighbours (ratio test in both directions).
        resize_max: run SIFT on a copy whose longest side is this many pixels
            (None: the full image); keypoints are returned in original pixels.
        contrast_threshold: OpenCV's ``contrastThreshold`` (its default, 0.04).
        root: RootSIFT descriptors (Arandjelovic & Zisserman, CVPR 2012): each
            descriptor L1-normalised and square-rooted, so that L2 distances between
            them compare the Hellinger kernel of the originals.
    """

    max_keypoints: int = 4096
    ratio: float = 0.8
    mutual: bool = True
    resize_max: int | None = None
    contrast_threshold: float = 0.01
    root: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.max_keypoints, (int, np.integer)) or self.max_keypoints < 1:
            raise ConfigError(f"sift: max_keypoints must be a positive integer, got {self.max_keypoints!r}")
        if not 0.0 < self.ratio <= 1.0:
            raise ConfigError(f"sift: ratio must be in (0, 1], got {self.ratio!r}")
        if not self.contrast_threshold >= 0.0:
            raise ConfigError(f"sift: contrast_threshold must be >= 0, got {self.contrast_threshold!r}")
        check_resize_max(self.resize_max)


SIFT_V1 = SiftConfig(ratio=0.7, contrast_threshold=0.04, root=False)
"""The ``sift-v1`` preset: the ``sift`` preset before issue #11 (the paper's ratio 0.7)."""


def extract_sift(
    rgb: np.ndarray,  # [H, W, 3] uint8
    max_keypoints: int = 4096,
    resize_max: int | None = None,
    contrast_threshold: float = 0.04,
    root: bool = False,
) -> Keypoints:
    """SIFT keypoints of an RGB image, in the original image's pixel-centre coordinates.

    Returns at most ``max_keypoints`` keypoints (strongest response first) with their
    responses as scores and the OpenCV 128-D descriptors (RootSIFT ones with ``root``:
    ``sqrt(d / |d|_1)``, unit L2 norm).
    """
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    small, scale = resize_longest(gray, resize_max)
    sift = cv2.SIFT_create(nfeatures=max_keypoints, contrastThreshold=contrast_threshold)
    kps, desc = sift.detectAndCompute(small, None)
    if not kps:
        return Keypoints(np.zeros((0, 2)), np.zeros(0, np.float32), np.zeros((0, 128), np.float32))
    xy = np.array([k.pt for k in kps], dtype=np.float64) - OPENCV_SIFT_PT_OFFSET
    response = np.array([k.response for k in kps], dtype=np.float32)
    # OpenCV's retainBest keeps every keypoint tied with the last one, so it can return
    # a few more than nfeatures; a stable sort keeps its order among equal responses.
    order = np.argsort(-response, kind="stable")[:max_keypoints]
    desc = np.asarray(desc, dtype=np.float32)[order]  # [N, 128], entries >= 0
    if root:
        desc = np.sqrt(desc / np.maximum(desc.sum(1, keepdims=True), 1e-12))
    return Keypoints(xy=to_original_pixels(xy[order], scale), scores=response[order], descriptors=desc)


class SiftPipeline(RatioTestMatching):
    """OpenCV SIFT + (mutual) nearest neighbour with Lowe's ratio test."""

    def __init__(self, config: SiftConfig = SiftConfig(), name: str = "sift"):
        self.config = config
        self.name = name  # ``sift`` or ``sift-v1``: the match cache keys on it

    def extract(self, frame: Frame) -> Keypoints:
        c = self.config
        return extract_sift(check_rgb(frame), c.max_keypoints, c.resize_max, c.contrast_threshold, c.root)

