"""nerfels.eval.reference_pose against the synthetic room's exact depth and poses."""

import numpy as np
import pytest

from nerfels.data.frame import Frame
from nerfels.eval.gt_check import se3_exp_np
from nerfels.eval.reference_pose import ReferenceConfig, depth_points, refine_reference
from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose


@pytest.fixture(scope="module")
def room_pair():
    from nerfels.data.synth import SynthConfig, build_room, render_frame, room_trajectory

    config = SynthConfig(frames=60, width=320, height=240)
    scene = build_room(config)
    poses, _ = room_trajectory(scene, config)
    frames = []
    for i in (0, 3):
        rgb, depth, _ = render_frame(scene, config.K, poses[i], config.width, config.height)
        frames.append(Frame(f"frame-{i:06d}", rgb, depth, config.K.copy(), poses[i]))
    return frames[0], frames[1], relative_pose(poses[0], poses[3])


CFG = ReferenceConfig()  # the defaults scripts/reference_poses.py runs with


def test_depth_points_back_project_exactly(room_pair):
    ref, _, _ = room_pair
    pts = depth_points(ref, CFG)
    assert len(pts) > 0.8 * ref.width * ref.height  # the room's edges are few
    uvw = pts @ ref.K.T
    uv = uvw[:, :2] / uvw[:, 2:]
    assert np.abs(uv - np.round(uv)).max() < 1e-6  # every point projects back onto its pixel
    z = ref.depth[np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)]
    assert np.allclose(pts[:, 2], z, rtol=0, atol=1e-6)


def test_stays_at_the_exact_truth(room_pair):
    ref, query, T_gt = room_pair
    T, info = refine_reference(ref, query, T_gt, CFG)
    assert info["status"] == "ok", info["message"]
    t_err, r_err = pose_errors_np(T, T_gt)
    assert r_err < 0.01 and t_err < 5e-4, (r_err, t_err)
    assert info["reverse_r_deg"] < 0.01 and info["reverse_t_m"] < 5e-4
    assert info["fitness"] > 0.5


@pytest.mark.parametrize("axis", [1])
def test_recovers_a_planted_error(room_pair, axis):
    ref, query, T_gt = room_pair
    w = np.array([[0.6, 0.8, 0.0], [0.0, 0.6, -0.8]])[axis]
    v = np.array([[0.0, 0.6, -0.8], [0.8, 0.0, 0.6]])[axis]
    T_bad = se3_exp_np(np.r_[np.radians(0.3) * w, 0.01 * v]) @ T_gt
    t0, r0 = pose_errors_np(T_bad, T_gt)
    assert abs(r0 - 0.3) < 1e-9 and t0 > 0.005  # the planted error as stated
    T, info = refine_reference(ref, query, T_bad, CFG)
    t_err, r_err = pose_errors_np(T, T_gt)
    assert info["status"] == "ok"
    assert r_err < 0.02 and t_err < 1e-3, (r_err, t_err)
    assert abs(info["shift_r_deg"] - r0) < 0.02


def test_no_depth_falls_back_to_the_start(room_pair):
    ref, query, T_gt = room_pair
    empty = Frame(query.name, query.rgb, np.zeros_like(query.depth), query.K, query.T_world_cam)
    T, info = refine_reference(ref, empty, T_gt, CFG)
    assert info["status"] == "fallback" and "too few valid depth points" in info["message"]
    assert np.array_equal(T, T_gt) and np.isfinite(T).all()


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="max_distance_m"):
        ReferenceConfig(max_distance_m=(0.05, -1.0))
