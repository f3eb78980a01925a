"""``JointConfig.robust_photo="student-t"``: the ``direct`` method's robust kernel and noise
scale ported to the joint photometric term (docs/results.md §3.31).

Checked against references: the scale estimate is ``methods.direct.residual_scale``'s for
scalar residuals and recovers a known multivariate-t scale; the photometric block's gradient
is the float64 central difference of its cost; started at the exact truth of an analytic
slanted plane (tests/solve/test_patch_bias.py's scene) LM does not move; outliers planted in
one patch's query pixels move the least-squares term and not this one."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.geometry.se3 import se3_exp
from nerfels.solve.joint import JointConfig, JointOptimizer
from nerfels.solve.lm import student_sigma
from nerfels.solve.patches import PlanarPatches

from .test_patch_bias import CAM, _scene, _T_true

XY = np.array([[40, 30], [80, 30], [120, 30], [40, 90], [80, 90], [120, 90]], np.float64)


def test_student_sigma_is_directs_scale_and_recovers_a_known_scale():
    from nerfels.methods.direct import DirectConfig, residual_scale

    rng = np.random.default_rng(0)
    r = 0.03 * rng.standard_t(5, size=4000)
    want = residual_scale(r, DirectConfig(robust="student-t", student_nu=5.0, sigma_min=1e-3))
    # the same fixed point, to its stopping tolerance (torch's median of an even count is the
    # lower middle value, numpy's the mean of both: the starts differ by ~1e-6)
    assert student_sigma(torch.from_numpy(r[:, None]), 5.0, 1e-3) == pytest.approx(want, rel=1e-6)
    # the 3-variate t of scale 0.02 (a Gaussian vector over a shared chi-square), 20000 draws
    z = rng.normal(size=(20000, 3)) * 0.02 / np.sqrt(rng.chisquare(5, size=(20000, 1)) / 5)
    assert student_sigma(torch.from_numpy(z), 5.0, 1e-4) == pytest.approx(0.02, rel=0.03)
    assert student_sigma(torch.zeros(0, 3), 5.0, 0.005) == 0.005


def _problem(query: torch.Tensor, T0: torch.Tensor, **options) -> JointOptimizer:
    ref, _, depth = _scene()
    z = depth[XY[:, 1].astype(int), XY[:, 0].astype(int)]
    patches = PlanarPatches(ref, XY, z, CAM, CAM, size=15, plane="depth", ref_depth=depth)
    cfg = JointConfig.preset("noise", reprojection=False, **options)
    X = CAM.unproject(torch.from_numpy(XY), torch.from_numpy(z)).numpy()
    T = _T_true().numpy()
    xy_q = CAM.project(torch.from_numpy(X @ T[:3, :3].T + T[:3, 3]))[0].numpy()
    return JointOptimizer(T0, X, xy_q, CAM, query, patches, cfg, sigma_px=0.5)


def test_gradient_matches_central_differences():
    _, query, _ = _scene()
    T = se3_exp(torch.tensor([0.004, -0.003, 0.002, 0.01, -0.006, 0.008], dtype=torch.float64)) @ _T_true()
    problem = _problem(query, T, robust_photo="student-t")
    block = problem.term_blocks(T)["photometric"]
    assert block.robust == "cauchy" and block.scale == pytest.approx(math.sqrt(5.0) * problem.sigma_photo)
    _, g = block.normal_equations()
    h = 1e-6
    fd = np.zeros(6)
    for j in range(6):
        d = torch.zeros(6, dtype=torch.float64)
        d[j] = h
        plus = problem.term_blocks(se3_exp(d) @ T, jacobian=False)["photometric"].cost()
        minus = problem.term_blocks(se3_exp(-d) @ T, jacobian=False)["photometric"].cost()
        fd[j] = float(plus - minus) / (2 * h)
    # (bilinear cells: the cost is piecewise smooth, so central differences agree to ~1e-6 of the gradient)
    np.testing.assert_allclose(2 * g.numpy(), fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())


def _drift(query: torch.Tensor, T0: torch.Tensor, **options) -> tuple[float, float, JointOptimizer]:
    problem = _problem(query, T0, **options)
    while problem.step():
        pass
    res = problem.result()
    t, r = pose_errors_np(res.T_query_ref, _T_true().numpy())
    return r, t, res


def test_the_truth_does_not_move_and_a_perturbed_start_returns():
    _, query, _ = _scene()
    r, t, res = _drift(query, _T_true(), robust_photo="student-t")
    assert res.status == "ok" and r < 0.02 and t < 1e-3, (r, t)
    T0 = se3_exp(torch.tensor([0.01, -0.01, 0.005, 0.02, 0.01, -0.015], dtype=torch.float64)) @ _T_true()
    r, t, res = _drift(query, T0, robust_photo="student-t")
    assert res.status == "ok" and r < 0.02 and t < 1e-3, (r, t)
    assert res.info["sigma_photo_updates"] >= 1  # re-estimated at the linearisation points


def test_outliers_in_one_patch_are_ignored():
    """Half of patch 0's query pixels replaced by a bright random texture (a specular
    highlight, an occluder): least squares follows it, the Student-t term does not."""
    _, query, _ = _scene()
    uv = _problem(query, _T_true()).patch_model.predict(_T_true()).uv[0]  # [S, 2] patch 0 at the truth
    u0, v0 = uv.min(0).values.floor().long().tolist()
    u1, v1 = uv.max(0).values.ceil().long().tolist()
    spoilt = query.clone()
    rng = torch.Generator().manual_seed(0)
    um = (u0 + u1) // 2
    spoilt[:, v0:v1 + 1, u0:um + 1] = 0.7 + 0.3 * torch.rand(3, v1 - v0 + 1, um - u0 + 1, generator=rng,
                                                            dtype=torch.float64)
    r_ls, t_ls, _ = _drift(spoilt, _T_true())
    r_st, t_st, res = _drift(spoilt, _T_true(), robust_photo="student-t")
    assert res.status == "ok"
    assert r_st < 0.05 and t_st < 2e-3, (r_st, t_st)
    assert r_ls > 3 * r_st and t_ls > 3 * t_st, (r_ls, t_ls, r_st, t_st)


def test_options():
    with pytest.raises(ConfigError, match="weighting=noise"):
        JointConfig(robust_photo="student-t")
    with pytest.raises(ConfigError, match="photo_student_nu"):
        JointConfig.preset("noise", robust_photo="student-t", photo_student_nu=0.0)
    with pytest.raises(ConfigError, match="robust_photo"):
        JointConfig(robust_photo="tukey")
    assert JointConfig.preset("fast", robust_photo="student-t").photo_student_nu == 5.0
