"""The ``dense`` method (Open3D's hybrid RGB-D odometry from the PnP pose): the transform
convention and recovery of a known pose on a synthetic room with exact depth, the method
end to end with observers and failures, and its options."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("open3d", reason="the dense method needs the 'dense' extra (open3d-cpu)")

from nerfels.data.frame import Frame  # noqa: E402
from nerfels.errors import ConfigError  # noqa: E402
from nerfels.geometry.numpy_ops import invert_pose, pose_errors_np, relative_pose  # noqa: E402
from nerfels.methods import MethodContext, available_methods, get_method  # noqa: E402
from nerfels.methods.dense import DenseConfig, refine_dense  # noqa: E402
from nerfels.methods.stages import GivenMatcher  # noqa: E402
from nerfels.solve.events import Recorder, StageEnd, StageStart, StepState  # noqa: E402
from nerfels.solve.joint import perturb_pose  # noqa: E402

from ._matches import TrueMatches  # noqa: E402


@pytest.fixture(scope="module")
def room_pair() -> tuple[Frame, Frame, np.ndarray]:
    """Frames 0 and 1 of the 60-frame synthetic room at 320 x 240 (exact float depth, 1.6-4.3 m;
    the query is 6.8 cm and 5.4 degrees from the reference) and the true ``T_query_ref``."""
    from nerfels.data.synth import SynthConfig, build_room, render_frame, room_trajectory

    config = SynthConfig(frames=60, width=320, height=240)
    scene = build_room(config)
    poses, _ = room_trajectory(scene, config)
    frames = []
    for i in (0, 1):
        rgb, depth, _ = render_frame(scene, config.K, poses[i], config.width, config.height)
        frames.append(Frame(f"frame-{i:06d}", rgb, depth, config.K.copy(), poses[i]))
    return frames[0], frames[1], relative_pose(poses[0], poses[1])


# The room reaches 4.3 m: Open3D's default 4 m would drop its far wall.
ROOM = DenseConfig(depth_max=6.0)


def test_registered_and_open3d_defaults():
    assert "dense" in available_methods()
    assert DenseConfig() == DenseConfig(depth_max=4.0, depth_min=0.0, depth_diff_max=0.03, iterations=(20, 10, 5))
    import open3d as o3d

    default = o3d.pipelines.odometry.OdometryOption()
    assert (default.depth_max, default.depth_min, default.depth_diff_max) == (4.0, 0.0, 0.03)
    assert list(default.iteration_number_per_pyramid_level) == [20, 10, 5]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_the_true_pose_from_a_perturbed_start(room_pair, seed):
    ref, query, T_gt = room_pair
    T0 = perturb_pose(T_gt, 0.02, 1.0, seed)  # 2 cm, 1 degree off
    res = refine_dense(ref, query, T0, ROOM)
    assert res.status == "ok", res.message
    t_err, r_err = pose_errors_np(res.T_query_ref, T_gt)
    # measured: 0.5-0.9 mm, 0.012-0.027 degrees over seeds 0-2
    assert t_err < 2e-3 and r_err < 0.05
    assert res.loss_final["total"] < 0.5 * res.loss_initial["total"]
    assert res.loss_final["n_correspondences"] > 0.5 * ref.width * ref.height
    # Open3D's result is T_target_source = T_query_ref: starting from the inverse
    # convention ends far away (measured 15-30 cm), so the test tells the two apart.
    wrong = refine_dense(ref, query, invert_pose(T0), ROOM)
    assert pose_errors_np(wrong.T_query_ref, T_gt)[0] > 0.05


def test_depth_max_truncates_and_too_little_depth_falls_back(room_pair):
    ref, query, T_gt = room_pair
    T0 = perturb_pose(T_gt, 0.02, 1.0, 0)
    # Only depths below 1 m count: the room has none.  Below 2 m a corner of 43 pixels
    # is left, from which Open3D drifted 2.9 m and 84 degrees.  Open3D reports success
    # both times (0.20); the singular information matrix makes both keep the start.
    for depth_max, n_start in ((1.0, 0), (2.0, 43)):
        res = refine_dense(ref, query, T0, DenseConfig(depth_max=depth_max))
        assert res.status == "fallback" and "information matrix is singular" in res.message
        np.testing.assert_array_equal(res.T_query_ref, T0)
        assert res.loss_initial["n_correspondences"] == n_start
    # The default 4 m keeps most of the room: it still converges.
    ok = refine_dense(ref, query, T0, DenseConfig())
    assert ok.status == "ok" and pose_errors_np(ok.T_query_ref, T_gt)[0] < 5e-3


def test_method_refines_the_perturbed_pnp_start_and_reports_the_stage(room_pair):
    ref, query, T_gt = room_pair
    method = get_method("dense", MethodContext(features="gt", options={
        "init_perturb_m": "0.02", "init_perturb_deg": "1", "depth_max": "6", "iterations": "20,10,5"},
        matcher=GivenMatcher(TrueMatches(T_gt))))  # the PnP stage inside the perturbing one matches with it
    rec = Recorder()
    res = method.estimate(ref, query, observers=[rec])
    assert res.status == "ok", res.reason
    assert pose_errors_np(res.T_query_ref_init, T_gt) == pytest.approx((0.02, 1.0), abs=1e-4)  # PnP is exact
    t_err, r_err = pose_errors_np(res.T_query_ref, T_gt)
    assert t_err < 2e-3 and r_err < 0.05
    assert set(res.seconds) == {"features", "pnp", "dense"} and res.n_inliers >= 60  # 63: one on a depth edge
    ex = res.extras
    assert ex["dense"]["status"] == "ok" and ex["dense_config"]["depth_max"] == 6.0
    assert ex["init_perturbation"]["translation_m"] == 0.02 and np.asarray(ex["information"]).shape == (6, 6)
    assert ex["loss_final"]["total"] < ex["loss_initial"]["total"]
    kinds = [type(e) for e in rec.events]
    assert kinds == [StageStart, StepState, StepState, StageEnd]
    assert [s.step for s in rec.steps("dense")] == [0, 35]
    np.testing.assert_array_equal(rec.events[1].T_query_ref, res.T_query_ref_init)
    np.testing.assert_array_equal(rec.events[-1].T_query_ref, res.T_query_ref)
    assert rec.history("dense", "total")[-1] == pytest.approx(ex["loss_final"]["total"])


def test_failures_are_failed_pairs(room_pair):
    ref, query, T_gt = room_pair
    method = get_method("dense", MethodContext(features="gt", matcher=GivenMatcher(TrueMatches(T_gt, n=3))))
    res = method.estimate(ref, query)
    assert res.status == "failed" and "too few matches" in res.reason and "dense" not in res.seconds
    method = get_method("dense", MethodContext(features="gt", matcher=GivenMatcher(TrueMatches(T_gt))))
    other = dataclasses.replace(query, K=query.K * np.array([[1.01], [1.01], [1]]))
    res = method.estimate(ref, other)
    assert res.status == "failed" and "different image sizes or intrinsics" in res.reason


def test_colour_term_alone_recovers_the_pose_and_differs_from_the_hybrid(room_pair):
    """``term=colour`` runs Open3D's photometric Jacobian alone: on exact data it still finds
    the true pose from 2 cm / 1 degree off, by a different path than the hybrid term."""
    ref, query, T_gt = room_pair
    T0 = perturb_pose(T_gt, 0.02, 1.0, 0)
    colour = refine_dense(ref, query, T0, dataclasses.replace(ROOM, term="colour"))
    hybrid = refine_dense(ref, query, T0, ROOM)
    assert colour.status == "ok", colour.message
    t_err, r_err = pose_errors_np(colour.T_query_ref, T_gt)
    assert t_err < 5e-3 and r_err < 0.1, (t_err, r_err)
    assert not np.allclose(colour.T_query_ref, hybrid.T_query_ref, atol=1e-9)


def test_options_are_parsed_and_checked():
    m = get_method("dense", MethodContext(features="gt", options={
        "depth_max": "3.5", "depth_diff_max": "0.05", "iterations": "10x5", "ransac_px": "6"}))
    assert m.config == DenseConfig(depth_max=3.5, depth_diff_max=0.05, iterations=(10, 5))
    assert m.pnp.pnp_config.ransac_px == 6.0
    with pytest.raises(ConfigError, match="dense option 'iterations'"):
        get_method("dense", MethodContext(features="gt", options={"iterations": "20,ten"}))
    with pytest.raises(ConfigError, match="DenseConfig.depth_max must be finite and > depth_min"):
        get_method("dense", MethodContext(features="gt", options={"depth_max": "0"}))
    with pytest.raises(ConfigError, match="DenseConfig.iterations"):
        DenseConfig(iterations=(0, 0))
    assert get_method("dense", MethodContext(features="gt", options={"term": "colour"})).config.term == "colour"
    with pytest.raises(ConfigError, match="DenseConfig.term must be one of hybrid, colour"):
        get_method("dense", MethodContext(features="gt", options={"term": "depth"}))
    with pytest.raises(ConfigError, match="or one of the dense method's own options: depth_max"):
        get_method("dense", MethodContext(features="gt", options={"lambda_photo": 1}))


def test_missing_open3d_is_a_one_line_config_error(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "open3d", None)  # what an install without the extra sees
    with pytest.raises(ConfigError, match=r"the dense method needs Open3D.*pip install -e '\.\[dense\]'"):
        get_method("dense", MethodContext(features="gt"))
