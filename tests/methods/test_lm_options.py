"""``--option solver=lm`` / ``weighting=noise`` for the refining methods: declared and
coerced with the other JointConfig options, and under ``weighting=noise`` the
reprojection term is the PnP stage's own objective."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.methods import MethodContext, get_method
from nerfels.methods.stages import GivenMatcher

from ..solve.conftest import make_wall_pair
from .test_refine_methods import WallMatches


@pytest.fixture(scope="module")
def wall():
    return make_wall_pair()


def test_options_are_parsed_into_the_joint_config():
    m = get_method("planar", MethodContext(features="gt", options={
        "solver": "lm", "weighting": "noise", "affine_brightness": "true", "robust_photo": "huber",
        "lm_damping": "1e-4"}))
    j = m.joint
    assert (j.solver, j.weighting, j.affine_brightness, j.robust_photo, j.lm_damping) == ("lm", "noise", True,
                                                                                        "huber", 1e-4)
    assert get_method("colour", MethodContext(features="gt", options={"preset": "noise"})).joint.solver == "lm"
    with pytest.raises(ConfigError, match="solver"):
        get_method("planar", MethodContext(features="gt", options={"solver": "newton"}))
    with pytest.raises(ConfigError, match="affine_brightness"):
        get_method("planar", MethodContext(features="gt", options={"affine_brightness": "maybe"}))


def test_noise_weighting_with_no_photometric_weight_returns_the_pnp_pose(wall):
    """lambda_photo=0 under weighting=noise: the method's refinement is PnP's own final
    objective (poselib's Cauchy over its RANSAC inliers), so the pose does not move; with
    the paper's summed squares over the final inliers it does."""
    opts = {"solver": "lm", "weighting": "noise", "lambda_photo": 0, "ransac_px": 12}
    matcher = GivenMatcher(WallMatches(wall, n=40, noise_px=2.0))
    method = get_method("planar", MethodContext(features="gt", options=opts, matcher=matcher))
    res = method.estimate(wall.ref, wall.query)
    assert res.status == "ok" and res.extras["refine"]["solver"] == "lm"
    t, r = pose_errors_np(res.T_query_ref, res.T_query_ref_init)
    assert t < 1e-6 and np.deg2rad(r) < 1e-6, (t, r)
    paper = get_method("planar", MethodContext(features="gt", options={**opts, "weighting": "paper"}, matcher=matcher))
    moved = paper.estimate(wall.ref, wall.query)
    assert pose_errors_np(moved.T_query_ref, moved.T_query_ref_init)[0] > 1e-5
