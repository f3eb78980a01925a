"""Image preparation: downscaling and the pixel-centre mapping back to original pixels."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.features.image import check_resize_max, resize_longest, to_original_pixels


def _blob(width: int, height: int, u0: float, v0: float, sigma: float) -> np.ndarray:
    vv, uu = np.mgrid[0:height, 0:width].astype(np.float64)  # pixel centres at integers
    return np.exp(-((uu - u0) ** 2 + (vv - v0) ** 2) / (2 * sigma**2)).astype(np.float32)


def _centroid(img: np.ndarray) -> np.ndarray:
    vv, uu = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    return np.array([(uu * img).sum(), (vv * img).sum()]) / img.sum()


@pytest.mark.parametrize("size, resize_max", [((640, 480), 320), ((540, 360), 256), ((300, 500), 160)])
def test_blob_centroid_in_the_small_image_maps_back_to_its_centre(size, resize_max):
    w, h = size
    u0, v0 = 0.37 * w + 0.3, 0.61 * h - 0.2
    small, scale = resize_longest(_blob(w, h, u0, v0, sigma=8.0), resize_max)
    assert max(small.shape) == resize_max
    np.testing.assert_allclose(scale, [small.shape[1] / w, small.shape[0] / h])
    # A naive u_small / s would be off by 0.5 (1/s - 1) px: 0.5 px at s = 1/2.
    np.testing.assert_allclose(to_original_pixels(_centroid(small)[None], scale)[0], [u0, v0], atol=0.02)


def test_mapping_formula_and_identity():
    scale = np.array([0.5, 0.25])
    # The image's outer edges -0.5 and W_small - 0.5 map to -0.5 and W - 0.5.
    edges = to_original_pixels([[-0.5, -0.5], [319.5, 119.5]], scale)
    np.testing.assert_allclose(edges, [[-0.5, -0.5], [639.5, 479.5]])
    np.testing.assert_allclose(to_original_pixels([[0.0, 0.0]], scale), [[0.5, 1.5]])
    img = np.zeros((48, 64, 3), np.uint8)
    same, s = resize_longest(img, 64)
    assert same is img and np.all(s == 1)  # never upsampled, no copy
    assert resize_longest(img, None)[0] is img


def test_bad_resize_max_is_named():
    for bad in (8, 0, 100.5, "320"):
        with pytest.raises(ConfigError, match="resize_max"):
            check_resize_max(bad)
    check_resize_max(None)
    check_resize_max(320)
