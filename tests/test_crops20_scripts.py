"""scripts/crops20_poses.py (the learnt frame poses as a pose file) and scripts/crops20_agree.py
(do two sets of per-frame corrections agree), docs/results.md §3.84."""

from __future__ import annotations

import numpy as np
import torch

from nerfels.geometry.se3 import se3_exp
from nerfels.train.frame_poses import FrameCorrections
from tests.helpers import load_script


def test_compose_moves_only_the_corrected_frames_by_their_twist():
    poses = load_script("crops20_poses")
    rng = np.random.default_rng(1)
    T = se3_exp(torch.as_tensor(rng.normal(size=(4, 6)))).numpy()  # the file poses of a, b, c, d
    xi = np.zeros((3, 6))
    xi[0] = [0.01, 0, 0, 0, 0.02, 0]  # 0.573 deg, 2 cm (the centre moves by R_wc v: |v|)
    xi[2] = [0, 0, -0.002, 0.001, 0, 0]
    fc = FrameCorrections(frame_names=("a", "b", "c"), twist=xi, observed=np.array([True, False, True]))
    out, rot, cm = poses.compose(fc, ["a", "b", "c", "d"], T)
    np.testing.assert_allclose(out[0], T[0] @ se3_exp(torch.as_tensor(xi[0])).numpy(), atol=1e-12)
    np.testing.assert_array_equal(out[1], T[1])  # not observed: the file pose
    np.testing.assert_array_equal(out[3], T[3])  # not in the model at all
    np.testing.assert_allclose(np.linalg.norm(out[0][:3, 3] - T[0][:3, 3]) * 100, 2.0, rtol=1e-3)
    np.testing.assert_allclose(rot, [np.degrees(0.01), 0, np.degrees(0.002), 0], rtol=1e-9)
    np.testing.assert_allclose(cm[[1, 3]], 0)
    assert 0.09 < cm[2] < 0.11


def test_agree_reads_the_same_corrections_as_one_and_their_opposite_as_minus_one():
    agree = load_script("crops20_agree")
    rng = np.random.default_rng(2)
    a = {f"f{i}": rng.normal(size=6) * 1e-3 for i in range(30)}
    same = agree.agree(a, {**a, "extra": np.ones(6)})  # a frame only one covers is left out
    assert same["n_frames"] == 30 and same["cos_positive"] == 30
    np.testing.assert_allclose([same["cos_median"], same["corr_rot_pooled"], *same["corr"]], 1.0, atol=1e-12)
    # a common twist added to every frame (the gauge) changes nothing: each set's mean is removed
    shifted = agree.agree(a, {n: x + 0.01 for n, x in a.items()})
    np.testing.assert_allclose(shifted["cos_median"], 1.0, atol=1e-12)
    opp = agree.agree(a, {n: -x for n, x in a.items()})
    np.testing.assert_allclose([opp["cos_median"], opp["corr_rot_pooled"]], -1.0, atol=1e-12)
    assert opp["cos_positive"] == 0
    np.testing.assert_allclose(opp["a_rot_deg"], opp["b_rot_deg"])


def test_vs_truth_errors_read_a_known_rotation_and_offset():
    vs = load_script("crops20_vs_truth")
    rng = np.random.default_rng(3)
    T_ref = se3_exp(torch.as_tensor(rng.normal(size=6))).numpy()  # not the identity: a wrong chart fails
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    D = se3_exp(torch.as_tensor(np.r_[np.radians(0.4) * axis, 0, 0, 0])).numpy()
    T = D @ T_ref
    T[:3, 3] += [0.003, 0, -0.004]  # 0.5 cm beside the rotated translation
    r, t = vs.errors(T, T_ref)
    np.testing.assert_allclose(r, 0.4, rtol=1e-6)
    expected = np.linalg.norm(D[:3, :3] @ T_ref[:3, 3] - T_ref[:3, 3] + [0.003, 0, -0.004]) * 100
    np.testing.assert_allclose(t, expected, rtol=1e-9)
    assert vs.errors(T_ref, T_ref) == (0.0, 0.0)
