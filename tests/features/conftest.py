"""Shared fixtures of the feature tests: a textured image pair related by a known homography."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pytest
import skimage.data

from nerfels.data.frame import Frame
from nerfels.features.base import PairMatches


def image_frame(rgb: np.ndarray, name: str = "image") -> Frame:
    """A Frame around an RGB image (depth and pose are unused by image-only presets)."""
    h, w = rgb.shape[:2]
    return Frame(name, np.ascontiguousarray(rgb), np.zeros((h, w), np.float32), np.eye(3), np.eye(4))


@dataclass(frozen=True)
class HomographyPair:
    ref: Frame
    query: Frame
    H: np.ndarray  # [3, 3] query pixel = H @ ref pixel (pixel centres at integers)

    def errors(self, m: PairMatches) -> np.ndarray:
        """Distance ``[M]`` between each query keypoint and its reference keypoint mapped by H."""
        p = np.c_[m.xy_ref, np.ones(len(m))] @ self.H.T
        return np.linalg.norm(p[:, :2] / p[:, 2:] - m.xy_query, axis=1)


def astronaut(width: int = 320, height: int = 240) -> np.ndarray:
    """skimage's astronaut, downscaled and cropped to ``width x height`` (4:3)."""
    img = skimage.data.astronaut()  # 512 x 512
    img = cv2.resize(img, (width, width), interpolation=cv2.INTER_AREA)
    top = (width - height) // 2
    return np.ascontiguousarray(img[top : top + height])


def make_homography_pair(width: int = 320, height: int = 240) -> HomographyPair:
    """The astronaut and a perspective warp of it (rotation, shear, mild perspective)."""
    s = width / 320  # the same warp at any resolution
    H = np.array([[0.9, 0.08, 12.0 * s], [-0.06, 0.95, 8.0 * s], [1e-4 / s, -1.5e-4 / s, 1.0]])
    img = astronaut(width, height)
    # cv2.warpPerspective maps dst(x) = src(H^-1 x) with pixel centres at integers, so
    # a point u of the reference is at H u in the warped image.
    warped = cv2.warpPerspective(img, H, (width, height), flags=cv2.INTER_LINEAR)
    return HomographyPair(image_frame(img, "astronaut"), image_frame(warped, "astronaut-warped"), H)


@pytest.fixture(scope="session")
def homography_pair() -> HomographyPair:
    return make_homography_pair()


@pytest.fixture(scope="session")
def frame_of():
    """``image_frame`` as a fixture (test modules cannot import conftest under importlib mode)."""
    return image_frame


@pytest.fixture(scope="session")
def homography_pair_of():
    """``make_homography_pair(width, height)`` as a fixture."""
    return make_homography_pair
