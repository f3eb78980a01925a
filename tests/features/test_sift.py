"""The ``sift`` preset: keypoint positions against blobs at known sub-pixel centres (the
OpenCV quarter-pixel offset), resizing back to original pixels, and matches under a
known homography."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.features import get_features
from nerfels.features.sift import OPENCV_SIFT_PT_OFFSET, SiftConfig, SiftPipeline, extract_sift


def blob_image(width: int, height: int, sigma: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Bright Gaussian blobs at random sub-pixel centres ``[N, 2]`` on a dark background.

    Intensities are evaluated at pixel centres (integer coordinates), the convention
    under test.
    """
    rng = np.random.default_rng(seed)
    step = int(8 * sigma) + 8
    grid = [(u, v) for v in range(step, height - step + 1, step) for u in range(step, width - step + 1, step)]
    centres = np.array(grid, dtype=np.float64) + rng.uniform(-0.5, 0.5, size=(len(grid), 2))
    vv, uu = np.mgrid[0:height, 0:width].astype(np.float64)
    img = np.full((height, width), 40.0)
    for u, v in centres:
        img += 180.0 * np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * sigma**2))
    gray = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return np.repeat(gray[..., None], 3, axis=2), centres


def offsets_to_nearest_centre(xy: np.ndarray, centres: np.ndarray) -> np.ndarray:
    d = xy[:, None, :] - centres[None]
    nearest = np.argmin((d**2).sum(-1), axis=1)
    off = xy - centres[nearest]
    return off[np.linalg.norm(off, axis=1) < 2.0]


@pytest.mark.parametrize("sigma", [2.0, 4.0])
def test_keypoints_sit_on_blob_centres_in_pixel_centre_convention(sigma):
    rgb, centres = blob_image(320, 240, sigma)
    kp = extract_sift(rgb)
    off = offsets_to_nearest_centre(kp.xy, centres)
    assert len(off) >= 0.9 * len(centres)
    # Without the correction OpenCV's pt is +0.25 px off in both axes.
    np.testing.assert_allclose(np.median(off, axis=0), 0.0, atol=0.04)
    np.testing.assert_allclose(np.median(off + OPENCV_SIFT_PT_OFFSET, axis=0), 0.25, atol=0.04)


def test_resized_extraction_returns_original_pixel_coordinates(frame_of):
    # Blobs of sigma 6 at 640x480, found on a 320x240 copy (sigma 3 there).
    rgb, centres = blob_image(640, 480, 6.0, seed=1)
    kp = SiftPipeline(SiftConfig(resize_max=320)).extract(frame_of(rgb))
    off = offsets_to_nearest_centre(kp.xy, centres)
    assert len(off) >= 0.9 * len(centres)
    # u = (u_small + 0.5) / s - 0.5; forgetting the half pixels would show as 0.5 px
    np.testing.assert_allclose(np.median(off, axis=0), 0.0, atol=0.08)
    assert kp.xy[:, 0].max() > 500  # really in original pixels


def test_matches_are_consistent_with_a_known_homography(homography_pair):
    m = get_features("sift").match_pair(homography_pair.ref, homography_pair.query, np.random.default_rng(0))
    err = homography_pair.errors(m)
    assert len(m) >= 150  # 265 measured at 320x240
    assert np.mean(err < 3.0) > 0.95  # 0.992 measured
    assert np.median(err) < 0.4  # 0.14 px measured
    # mutual: each keypoint used at most once
    assert len(np.unique(m.idx_ref)) == len(m) and len(np.unique(m.idx_query)) == len(m)


def test_keypoint_budget_order_and_types(homography_pair_of):
    pair = homography_pair_of(640, 480)
    kp = get_features("sift", max_keypoints=300).extract(pair.ref)
    assert len(kp) == 300
    assert np.all(np.diff(kp.scores) <= 0)  # strongest first
    assert kp.xy.dtype == np.float64 and kp.scores.dtype == np.float32 and kp.descriptors.shape == (300, 128)
    assert np.all((kp.xy >= -0.5) & (kp.xy <= np.array([640, 480]) - 0.5))


def test_textureless_image_gives_empty_keypoints_and_no_matches(frame_of):
    flat = frame_of(np.full((64, 64, 3), 128, np.uint8))
    p = get_features("sift")
    kp = p.extract(flat)
    assert kp.xy.shape == (0, 2) and kp.descriptors.shape == (0, 128)
    assert len(p.match_pair(flat, flat)) == 0


def test_bad_options_and_inputs_are_named(frame_of):
    with pytest.raises(ConfigError, match="ratio"):
        get_features("sift", ratio=0.0)
    with pytest.raises(ConfigError, match="max_keypoints"):
        get_features("sift", max_keypoints=0)
    with pytest.raises(ConfigError, match="resize_max"):
        get_features("sift", resize_max=8)
    with pytest.raises(ConfigError, match="no option nfeatures; its options are max_keypoints"):
        get_features("sift", nfeatures=10)
    with pytest.raises(ConfigError, match="unknown feature preset 'orb'"):
        get_features("orb")
    bad = frame_of(np.zeros((32, 32, 3), np.float32), name="frame-7")
    with pytest.raises(ValueError, match="frame 'frame-7': rgb must be a uint8"):
        get_features("sift").extract(bad)


def test_command_line_strings_reach_the_preset_typed():
    """``--option features_<name>=VALUE`` arrives as a string; the pnp stage types it like
    the preset's field (it used to reach SiftConfig as a str: a TypeError, or a truthy
    'false')."""
    from nerfels.methods import MethodContext, get_method

    opts = {"features_ratio": "0.8", "features_mutual": "false", "features_max_keypoints": "1000",
            "features_contrast_threshold": "0.01"}
    config = get_method("pnp", MethodContext(features="sift", options=opts)).pipeline.config
    assert (config.ratio, config.mutual, config.max_keypoints, config.contrast_threshold) == (0.8, False, 1000, 0.01)
    assert type(config.max_keypoints) is int
    with pytest.raises(ConfigError, match="pnp option 'features_ratio': expected a number, got 'abc'"):
        get_method("pnp", MethodContext(features="sift", options={"features_ratio": "abc"}))


def test_rootsift_is_the_square_root_of_the_l1_normalised_descriptor(homography_pair):
    raw = extract_sift(homography_pair.ref.rgb)
    root = extract_sift(homography_pair.ref.rgb, root=True)
    np.testing.assert_array_equal(root.xy, raw.xy)  # same keypoints, only descriptors change
    expected = np.sqrt(raw.descriptors / raw.descriptors.sum(1, keepdims=True))
    np.testing.assert_allclose(root.descriptors, expected, rtol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(root.descriptors, axis=1), 1.0, atol=1e-5)
    # |sqrt(a) - sqrt(b)|^2 = 2 - 2 * Hellinger(a, b) for L1-normalised a, b
    a, b = raw.descriptors[:2] / raw.descriptors[:2].sum(1, keepdims=True)
    assert np.sum((root.descriptors[0] - root.descriptors[1]) ** 2) == pytest.approx(2 - 2 * np.sum(np.sqrt(a * b)),
                                                                                      rel=1e-5)
    m = SiftPipeline(SiftConfig(root=True)).match_pair(homography_pair.ref, homography_pair.query)
    err = homography_pair.errors(m)
    assert len(m) >= 150 and np.mean(err < 3.0) > 0.95


def test_sift_v1_keeps_the_old_setting():
    from nerfels.features.sift import SIFT_V1

    old = get_features("sift-v1")
    assert old.name == "sift-v1" and old.config == SIFT_V1
    assert (SIFT_V1.ratio, SIFT_V1.contrast_threshold, SIFT_V1.root, SIFT_V1.mutual) == (0.7, 0.04, False, True)
    new = get_features("sift")
    assert new.name == "sift" and (new.config.ratio, new.config.contrast_threshold, new.config.root) == (0.8, 0.01, True)
    assert get_features("sift-v1", ratio=0.75).config.ratio == 0.75  # options still override
