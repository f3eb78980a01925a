"""scripts/frame_pose_truth.py on planted data: corrections that are exactly the truth's error
read as such (the disagreement gone, the angle 0, the scale 1), and PnP at the corrected truth
reads 0 against it."""

from __future__ import annotations

import numpy as np
import torch

from nerfels.eval.frame_corrections import corrected_relative_pose
from nerfels.geometry.se3 import random_se3
from nerfels.train.frame_poses import FrameCorrections

from tests.helpers import load_script


def _script():
    return load_script("frame_pose_truth")


def test_corrections_equal_to_the_truths_error_are_read_as_such():
    mod = _script()
    g = np.random.default_rng(0)
    names = [f"{k:05d}" for k in range(8)]
    xi = np.zeros((8, 6))
    xi[:, :3] = np.radians(0.3) * g.standard_normal((8, 3))
    xi[:, 3:] = 0.01 * g.standard_normal((8, 3))
    observed = np.ones(8, bool)
    observed[7] = False  # a frame without training crops: its pairs are left out
    fc = FrameCorrections(frame_names=tuple(names), twist=xi, observed=observed)
    torch.manual_seed(0)
    pairs = []
    for r, q in [(0, 1), (1, 3), (2, 5), (4, 6), (0, 6), (3, 4), (6, 7)]:
        T = random_se3(max_angle_deg=10.0, max_translation=0.5).numpy()
        Tc = corrected_relative_pose(T, xi[r], xi[q])  # the matches see the corrected truth exactly
        pairs.append({"ref": names[r], "query": names[q], "T_truth": T.tolist(), "T_epipolar": Tc.tolist(),
                      "T_reprojection": Tc.tolist()})
    out = mod.analyse(fc, {"pairs": pairs})
    assert out["n_pairs"] == 6
    e = out["epipolar"]
    assert e["median_disagreement_after_deg"] < 1e-9 and e["median_disagreement_before_deg"] > 0.1
    assert e["median_angle_between_deg"] < 1e-6 and abs(e["scale"] - 1) < 1e-9 and e["after_smaller"] == 6
    assert e["median_t_dir_after_deg"] < 1e-6
    # corrections of the opposite sign read the opposite way
    flipped = mod.analyse(FrameCorrections(frame_names=tuple(names), twist=-xi, observed=observed), {"pairs": pairs})
    assert flipped["epipolar"]["median_angle_between_deg"] > 170 and flipped["epipolar"]["scale"] < -0.9
