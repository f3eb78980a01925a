"""The readers on the real sequences in ../shared/data (skipped when that folder is absent)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerfels.cli import main as cli_main
from nerfels.data import detect_format, open_sequence
from nerfels.data.io import RIGID_TOL
from nerfels.geometry.numpy_ops import is_rigid

EXPECTED = {
    # folder: (format, frames, width, height, fx, fy, cx, cy)
    "7scenes-redkitchen": ("7scenes", 500, 640, 480, 585.0, 585.0, 320.0, 240.0),
    "hololens-000": ("hololens", 187, 540, 360, 495.568, 495.482, 269.503, 169.194),
}


@pytest.mark.parametrize("folder", sorted(EXPECTED))
def test_real_sequence_counts_resolution_K_and_rigid_poses(shared_data, folder):
    fmt, frames, width, height, fx, fy, cx, cy = EXPECTED[folder]
    root = shared_data / folder
    assert detect_format(root) == fmt
    seq = open_sequence(root)
    assert (seq.format, len(seq), seq.width, seq.height) == (fmt, frames, width, height)
    np.testing.assert_allclose(seq.K, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], atol=1e-3)
    assert all(is_rigid(T, RIGID_TOL)[0] for T in seq.poses)
    assert np.isfinite(seq.poses).all()

    for i in (0, len(seq) - 1):
        f = seq[i]
        assert f.rgb.shape == (height, width, 3) and f.rgb.dtype == np.uint8
        assert f.depth.shape == (height, width) and f.depth.dtype == np.float32
        valid = f.depth[f.depth > 0]
        assert valid.size > 0.3 * f.depth.size
        assert 0.2 < valid.min() and valid.max() < 10.0  # indoor scenes, metres
        np.testing.assert_array_equal(f.T_world_cam, seq.poses[i])


def test_real_7scenes_with_separate_colour_intrinsics(shared_data):
    """The 525 colour focal length against 585 depth: depth shrinks into the centre of the view."""
    K = np.array([[525.0, 0, 320], [0, 525.0, 240], [0, 0, 1]])
    seq = open_sequence(shared_data / "7scenes-redkitchen", K=K, max_frames=3)
    assert len(seq) == 3
    np.testing.assert_array_equal(seq.K_depth[0], [585.0, 0, 320])
    d = seq[0].depth
    assert d.shape == (480, 640)
    # Columns beyond 320 +- 320 * 525 / 585 ~ 33 px from each side see nothing of the depth camera.
    assert (d[:, :30] == 0).all() and (d[:, -30:] == 0).all()
    assert (d[:, 40:-40] > 0).mean() > 0.7


@pytest.mark.parametrize("folder", sorted(EXPECTED))
def test_real_sequence_cli_info_json(shared_data, folder, capsys):
    fmt, frames, width, height, fx, *_ = EXPECTED[folder]
    assert cli_main(["info", str(shared_data / folder), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["format"], info["frames"], info["width"], info["height"]) == (fmt, frames, width, height)
    assert info["K"][0][0] == pytest.approx(fx, abs=1e-3)
    assert 0.2 < info["depth_min_m"] < info["depth_max_m"] < 10.0
    assert info["depth_frames_sampled"] == 20
    # README: the HoloLens camera moves about 30 m over the original sequence.
    assert info["trajectory_m"] > (20.0 if folder == "hololens-000" else 2.0)
