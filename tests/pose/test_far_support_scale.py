"""``far_pose_support`` judges every far pose by one measure, the soft support at the
scale of the pose's own precision (``support_scale``): the candidate it keeps and the
ratio it returns are that measure's, not the RANSAC threshold's.  Three structures tell
the two apart: the pose's own exact matches (its scale is the 0.5 px floor), a far pose
C with 30 exact matches, and a far pose B with 60 matches 1 px noisy -- at the
4 px threshold B explains more, at 0.5 px C does."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.pose.confidence import far_pose_support, soft_support, support_scale

from .test_confidence import SOLVERS, _points_seen_at, _pose
from .test_pnp import H, K, W, project, sample_problem


@pytest.mark.parametrize("solver", SOLVERS)
def test_the_far_pose_and_the_ratio_are_judged_at_the_poses_own_scale(solver):
    rng = np.random.default_rng(31)
    T_a, X_a, xy_a, _ = sample_problem(rng, n=60, noise_px=0.0)
    T_c = _pose(40.0, [0.3, 1.0, -0.2], [0.3, 0.1, 0.2]) @ T_a
    T_b = _pose(25.0, [-0.8, 0.2, 0.5], [-0.2, 0.15, 0.1]) @ T_a
    uv_c = rng.uniform([0, 0], [W - 1, H - 1], (30, 2))
    X_c = _points_seen_at(T_c, uv_c, rng.uniform(1.5, 5.0, 30))
    uv_b = rng.uniform([0, 0], [W - 1, H - 1], (60, 2))
    X_b = _points_seen_at(T_b, uv_b, rng.uniform(1.5, 5.0, 60))
    xy_b = uv_b + rng.normal(0.0, 1.0, (60, 2))
    X, xy = np.concatenate([X_a, X_c, X_b]), np.concatenate([xy_a, uv_c, xy_b])

    def errors(T):
        uv, z = project(T, X)
        return np.where(z > 0, np.linalg.norm(uv - xy, axis=-1), np.inf)

    scale = support_scale(errors(T_a), 4.0)
    assert scale == 0.5
    # the threshold and the scale disagree on which far pose explains more
    assert soft_support(errors(T_b), 4.0) > 1.4 * soft_support(errors(T_c), 4.0)
    assert soft_support(errors(T_c), scale) > 4 * soft_support(errors(T_b), scale)
    ratio, T_far = far_pose_support(T_a, X, xy, K, 4.0, far_deg=10.0, trials=2000, seed=2, solver=solver)
    assert pose_errors_np(T_far, T_c)[1] < 1e-6
    # the ratio is the returned pose's support at the scale over the pose's own, computed here
    assert ratio == pytest.approx(soft_support(errors(T_far), scale) / soft_support(errors(T_a), scale), rel=1e-9)
