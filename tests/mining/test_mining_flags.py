"""Every threshold a mining error names is settable from `nerfels mine` and `nerfels
train`, and the error says what the sequence offers (issue 24's dead end)."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.cli import build_parser
from nerfels.cli._mining import mining_config_from_args
from nerfels.errors import ConfigError
from nerfels.mining.mine import no_selection_message
from nerfels.mining.tracks import TrackSelection


@pytest.mark.parametrize("command", ["mine", "train"])
def test_mining_thresholds_from_the_command_line(command):
    args = build_parser().parse_args([command, "seq", "--out", "x", "--min-view-angle", "3", "--t-f", "2",
                                      "--crop-size", "48", "--max-nerfels", "0", "--min-spacing", "0.05"])
    cfg = mining_config_from_args(args)
    assert cfg.min_view_angle_deg == 3.0 and cfg.selection.min_view_angle_deg == 3.0
    assert cfg.t_f == 2 and cfg.target_fraction is None and cfg.crop_size == 48
    assert cfg.max_nerfels is None and cfg.min_spacing == 0.05
    both = build_parser().parse_args([command, "seq", "--out", "x", "--t-f", "2", "--target-fraction", "0.1"])
    with pytest.raises(ConfigError, match="either --t-f or --target-fraction"):
        mining_config_from_args(both)


def test_no_selection_message_names_the_widest_angle_and_the_flags():
    n_frames = np.array([1, 2, 3, 5, 5])
    angle = np.array([0.0, 9.0, 4.5, 2.25, 7.5])
    sel = TrackSelection(tracks=np.zeros(0, int), t_f=3, n_keypoints_3d=4, n_candidates=0, n_spaced=0,
                         view_angle_deg=angle)
    msg = no_selection_message("seq", n_frames, sel, 10.0, 50)
    assert "\n" not in msg
    # tracks seen in more than t_f = 3 frames: angles 2.25 and 7.5 -> 7.5; over all 3D keypoints: 9.0
    assert "seen in more than t_f = 3 frames is 7.5 degrees" in msg and "over all 3D keypoints 9.0 degrees" in msg
    assert "longest track has 5 frames" in msg and "--min-view-angle" in msg and "--t-f" in msg
