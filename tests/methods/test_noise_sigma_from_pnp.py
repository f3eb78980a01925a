"""Issue 11, convergence basin: under ``weighting=noise`` the reprojection noise scale
``sigma_px`` is measured at PnP's own solution over its refined inliers
(``refine_from_pnp``), not at the refinement's start, so a perturbed start does not turn
the perturbation into "keypoint noise" that drowns the keypoints."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.methods import MethodContext, get_method
from nerfels.methods.stages import GivenMatcher
from nerfels.solve.joint import JointConfig, refine_pose, reprojection_sigma

from ..solve.conftest import make_wall_pair, one_torch_thread  # noqa: F401 (fixture)
from .test_refine_methods import WallMatches


@pytest.fixture(scope="module")
def wall():
    return make_wall_pair()


def _planar(wall, options, initial_pose=None):
    """The ``planar`` method on the wall pair (40 matches, 1 px keypoint noise)."""
    return get_method("planar", MethodContext(features="gt", options=options, initial_pose=initial_pose,
                                              matcher=GivenMatcher(WallMatches(wall, n=40, noise_px=1.0))))


def test_sigma_px_is_measured_at_the_pnp_pose_whatever_the_start(wall, one_torch_thread):
    fast = {"preset": "noise", "iters": 2}
    base = _planar(wall, fast)
    res0 = base.estimate(wall.ref, wall.query)
    assert res0.status == "ok", res0.reason
    sigma0 = res0.extras["refine"]["sigma_px"]
    assert res0.extras["refine"]["sigma_px_source"] == "given"

    # At the unperturbed start it is exactly today's estimate at the start: refine_pose
    # without a given sigma_px, over the same matches, kernel and pose.
    st = base.pnp.solve(wall.ref, wall.query)
    used = np.flatnonzero(st.lifted.valid)[st.pnp.refine_inliers]
    cam = PinholeCamera.from_K(wall.query.K, wall.query.width, wall.query.height)
    direct = refine_pose(st.pnp.T_query_ref, st.lifted.points[used], st.matches.xy_query[used], cam,
                         config=JointConfig.preset("noise", iters=0))
    assert direct.info["sigma_px_source"] == "start"
    assert direct.info["sigma_px"] == sigma0
    assert 0.5 < sigma0 < 2.0  # about the 1 px keypoint noise

    # Perturbed by 0.3 m / 5 deg, or started at a given pose (nested over a perturbation
    # too): the same sigma_px, bit for bit.
    moved = _planar(wall, {**fast, "init_perturb_m": 0.3, "init_perturb_deg": 5.0})
    res1 = moved.estimate(wall.ref, wall.query)
    assert res1.status == "ok", res1.reason
    t, r = pose_errors_np(res1.T_query_ref_init, res0.T_query_ref_init)
    assert abs(t - 0.3) < 1e-9 and abs(r - 5.0) < 1e-6, (t, r)  # the start really moved
    assert res1.extras["refine"]["sigma_px"] == sigma0
    T_far = res1.T_query_ref_init
    for options in (fast, {**fast, "init_perturb_m": 0.1, "init_perturb_deg": 2.0}):
        res2 = _planar(wall, options, initial_pose=T_far).estimate(wall.ref, wall.query)
        np.testing.assert_array_equal(res2.T_query_ref_init, T_far)
        assert res2.extras["refine"]["sigma_px"] == sigma0

    # What the start would have given: the perturbation, 34 px here (why the basin failed).
    at_start = reprojection_sigma(T_far, st.lifted.points[used], st.matches.xy_query[used], cam,
                                  JointConfig().sigma_px_min)
    assert at_start > 10 * sigma0, (at_start, sigma0)


@pytest.mark.parametrize("move_m, move_deg, t_max, r_max", [
    # measured: 1.88 cm / 0.353 deg (start 7.9 cm / 2.21 deg; sigma_px at the start,
    # before this fix: 0.09 cm / 0.018 deg, sigma_px 14.4 px)
    (0.1, 2.0, 0.025, 0.45),
    # measured: 2.40 cm / 0.450 deg (start 27.8 cm / 5.18 deg); before: diverged to
    # 354 cm / 67.2 deg (sigma_px 33.9 px)
    (0.3, 5.0, 0.03, 0.55),
])
def test_joint_planar_lm_noise_returns_from_a_perturbed_pnp_start(wall, one_torch_thread, move_m, move_deg,
                                                                  t_max, r_max):
    res = _planar(wall, {"preset": "noise", "init_perturb_m": move_m,
                         "init_perturb_deg": move_deg}).estimate(wall.ref, wall.query)
    assert res.status == "ok", res.reason
    t0, r0 = pose_errors_np(res.T_query_ref_init, wall.T_gt)
    t, r = pose_errors_np(res.T_query_ref, wall.T_gt)
    assert t0 > 0.07 and r0 > 1.9, (t0, r0)
    assert t < t_max and r < r_max, (t, r)  # within 5 cm / 1 deg: in the basin


def test_a_given_sigma_px_must_be_a_positive_number(wall):
    cam = PinholeCamera.from_K(wall.query.K, wall.query.width, wall.query.height)
    X = np.array([[0.0, 0.0, 2.0], [0.1, 0.0, 2.0], [0.0, 0.1, 2.0], [0.1, 0.1, 2.1]])
    xy = np.full((4, 2), 100.0)  # any keypoints: the argument is checked first
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="sigma_px"):
            refine_pose(np.eye(4), X, xy, cam, config=JointConfig.preset("noise"), sigma_px=bad)
