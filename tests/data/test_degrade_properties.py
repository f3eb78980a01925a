"""``nerfels.data.degrade``, session 12's planted-bug campaign (docs/testing.md, "Session 12"):
depth quantised to the *nearest* step, a depth step judged relative to the *nearer* depth
(at the threshold, from either side, in any unit), and the closed trajectory's sub-frame
poses past its last frame (blur and rolling shutter at the last frame read them), and a
negative rolling-shutter readout rendered like a positive one."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from nerfels.data import degrade as D


def test_depth_is_quantised_to_the_nearest_step():
    """A noiseless ramp of depths across many steps: every output lies on the grid and within
    half a step of its input, and the errors average to ~0 (a floor would average -q/2)."""
    q = 0.004
    ramp = 1.0 + np.linspace(0.0, 0.2, 4000).reshape(40, 100)  # 50 steps, not aligned to the grid
    out = D.degrade_depth(ramp, D.DegradeConfig(depth_quant_m=q), 0)
    err = out - ramp
    assert np.abs(out / q - np.round(out / q)).max() < 1e-9
    assert np.abs(err).max() <= q / 2 + 1e-12
    assert abs(err.mean()) < q / 20, err.mean()
    # one value by hand: 2.0031 m on 4 mm steps is 2.004 (the nearest), not 2.000
    assert D.degrade_depth(np.full((2, 2), 2.0031), D.DegradeConfig(depth_quant_m=q), 0) == pytest.approx(
        np.full((2, 2), 2.004), abs=1e-12)


@pytest.mark.parametrize("unit", [1.0, 100.0])
@pytest.mark.parametrize("near_first", [True, False])
@pytest.mark.parametrize("across", ["columns", "rows"])
def test_a_depth_step_is_relative_to_the_nearer_depth(unit, near_first, across):
    """Depths 1.0 and 1.052 (rel 0.05): the difference 0.052 exceeds 5% of the nearer (0.050)
    but not of the farther (0.0526), so it is a step: the two columns (rows) beside the
    boundary, both of them, and nothing else.  1.0 and 1.049 is no step.  The same in
    centimetres, the nearer side first or second, the boundary between columns or rows."""
    for far, is_step in ((1.052, True), (1.049, False)):
        d = np.full((6, 8), 1.0 if near_first else far) * unit
        d[:, 4:] = (far if near_first else 1.0) * unit
        want = np.zeros(d.shape, bool)
        if is_step:
            want[:, 3:5] = True
        if across == "rows":
            d, want = d.T.copy(), want.T.copy()
        step = D.depth_steps(d, 0.05)
        assert np.array_equal(step, want), (far, step.astype(int))


def _closed_trajectory():
    """Three poses about oblique axes with translations; frame 3 is frame 0 again."""
    poses = []
    for i, (rv, t) in enumerate((([0.1, -0.2, 0.05], [0.0, 0.1, 0.2]), ([0.3, 0.1, -0.1], [0.2, -0.1, 0.4]),
                                 ([-0.2, 0.25, 0.2], [-0.1, 0.3, 0.1]))):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(rv).as_matrix()
        T[:3, 3] = t
        poses.append(T)
    return np.stack(poses)


@pytest.mark.parametrize("a", [0.25, 0.5, 0.8])
def test_sub_frame_poses_past_the_last_frame_wrap_to_frame_zero(a):
    """Between the last frame (2) and frame 0 of a closed 3-frame trajectory: the rotation is
    scipy's slerp of the two, the pose lies on the geodesic (``a`` of the way then ``1 - a``
    more reaches frame 0), and time ``2 + a`` is time ``a - 1``."""
    poses = _closed_trajectory()
    T = D.pose_at(poses, 2 + a)
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([poses[2][:3, :3], poses[0][:3, :3]])))
    assert np.abs(T[:3, :3] - slerp([a]).as_matrix()[0]).max() < 1e-12
    np.testing.assert_allclose(D.pose_at(poses, a - 1), T, rtol=0, atol=1e-12)
    rest = np.linalg.solve(T, poses[0])  # what remains to frame 0: (1 - a) / a of the step taken
    step = np.linalg.solve(poses[2], T)
    from nerfels.geometry.numpy_ops import se3_log_np

    np.testing.assert_allclose(se3_log_np(rest), (1 - a) / a * se3_log_np(step), rtol=0, atol=1e-12)
    assert np.abs(T - poses[2]).max() > 1e-3  # it moved


def test_a_negative_readout_is_rendered_bottom_row_first(tmp_path):
    """``rs_tau < 0`` (bottom row first) is a rolling shutter as much as a positive one: the
    written frame is the render with that readout (row 0 exposed ``|tau| / 2`` frames late),
    not the clean image."""
    import cv2

    from nerfels.data.synth import SynthConfig, build_room, room_trajectory, write_synthetic_sequence

    sc = SynthConfig(seed=3, frames=4, width=40, height=30)
    clean = write_synthetic_sequence(tmp_path / "room", sc, progress=False, workers=1)
    tau = -0.3
    assert D.DegradeConfig(rs_tau=tau).renders
    out = D.write_degraded_sequence(clean, tmp_path / "rs", D.DegradeConfig(rs_tau=tau), progress=False)
    scene = build_room(sc)
    poses, _ = room_trajectory(scene, sc)
    want = D.render_colour(scene, sc.K, poses, 2, sc.width, sc.height, rs_tau=tau)
    late = D.render_colour(scene, sc.K, np.stack([D.pose_at(poses, 2 - tau / 2)] * 2), 0, sc.width, sc.height)
    assert np.abs(want[0] - late[0]).max() < 1e-12  # row 0 at time 2 + |tau| / 2
    got = cv2.cvtColor(cv2.imread(str(out / "frame-000002.color.png"), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert np.array_equal(got, np.round(want * 255).astype(np.uint8))
    sharp = cv2.imread(str(clean / "frame-000002.color.png"), cv2.IMREAD_COLOR)
    assert not np.array_equal(cv2.cvtColor(sharp, cv2.COLOR_BGR2RGB), got)
