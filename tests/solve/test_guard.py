"""``JointConfig.guard="terms"``: the refinement is returned only where, at the start, the
photometric term's shift and the keypoints' agree within their covariances (the photometric
one inflated by its patches' scatter, ``solve.calibration``'s ``chi2_terms``).

On the analytic textured plane of ``tests/solve/test_information.py``, with exact planar
patches: the keypoints exact at the truth and the start 0.1-0.3 deg / 7 mm off.  Where the
query image shows the plane at the truth, both terms point back to it and the guard must
accept: the pose returned is the solve's, nearer the truth than the start.  Where the query
image shows it from a pose 0.6 deg / 2 cm away (an error every patch shares: their scatter
cannot see it), the photometric shift points elsewhere than the keypoints' and the guard
must keep the start, unsolved; without the guard, with keypoints of 2 px, the same solve
ends 3x farther from the truth in translation than the start."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry.se3 import pose_errors, se3_exp
from nerfels.solve.calibration import photo_calibration
from nerfels.solve.joint import JointConfig, JointOptimizer
from nerfels.solve.patches import PlanarPatches

from tests.solve.test_information import CAM, H, W, Z0, _T_true, _plane_images, _points

OFF = torch.tensor([0.002, -0.001, 0.004, 0.005, 0.003, -0.004], dtype=torch.float64)
BIAS = torch.tensor([0.006, 0.008, -0.004, 0.015, -0.012, 0.008], dtype=torch.float64)  # the images' own pose error


def _problem(config: JointConfig, image_bias=None, n_patches: int = 20, seed: int = 0, sigma_px: float = 0.5):
    """The plane pair: the reference image with independent noise (the formal model
    holds), the query image rendered at the truth (or at ``exp(image_bias)`` times it),
    30 exact keypoints at the truth, the start ``exp(OFF)`` times the truth."""
    T_true = _T_true()
    T_img = T_true if image_bias is None else se3_exp(image_bias) @ T_true
    ref, query = _plane_images(T_img.numpy())
    ref_true, _ = _plane_images(T_true.numpy())  # the reference image does not move
    rng = np.random.default_rng(seed)
    ref = ref_true + 0.02 * torch.from_numpy(rng.normal(size=(3, H, W)))
    gx, gy = np.meshgrid(np.linspace(20, 140, 5), np.linspace(20, 100, 4))
    xy_ref = np.stack([gx.ravel(), gy.ravel()], 1)[:n_patches]
    patches = PlanarPatches(ref, xy_ref, np.full(len(xy_ref), Z0), CAM, CAM, size=9)
    X, xy = _points(30, 5)
    T0 = se3_exp(OFF) @ T_true
    return JointOptimizer(T0, X, xy, CAM, query, patches, config, sigma_px=sigma_px), T0, T_true


def _err(T, T_true) -> tuple[float, float]:
    t, r = pose_errors(torch.as_tensor(T, dtype=torch.float64), T_true)
    return float(r), float(t)


def test_unbiased_terms_are_accepted():
    prob, T0, T_true = _problem(JointConfig.preset("fast", guard="terms"))
    res = prob.result()
    g = res.info["guard"]
    assert g["accepted"] and g["tested"] and g["reason"] == "" and res.message == ""
    # the test is calibration's own chi2_terms at the start, under the 95% point of chi2_6
    assert g["chi2_terms"] == pytest.approx(photo_calibration(prob, T0).chi2_terms, rel=1e-9)
    assert 0.0 <= g["chi2_terms"] < 12.59 and g["threshold"] == 12.59
    # the solve's pose, the same as without the guard, much nearer the truth than the start
    plain = _problem(JointConfig.preset("fast"))[0].result()
    assert np.abs(res.T_query_ref - plain.T_query_ref).max() < 1e-12 and res.iterations == plain.iterations > 0
    r0, t0 = _err(T0, T_true)
    r1, t1 = _err(res.T_query_ref, T_true)
    assert r1 < 0.1 * r0 and t1 < 0.1 * t0
    assert "guard" not in plain.info


def test_a_bias_every_patch_shares_keeps_the_start():
    prob, T0, T_true = _problem(JointConfig.preset("fast", guard="terms"), image_bias=BIAS, sigma_px=2.0)
    res = prob.result()
    g = res.info["guard"]
    assert g["tested"] and not g["accepted"] and g["chi2_terms"] > 4 * 12.59
    assert res.status == "ok" and res.message.startswith("kept the start: the photometric and reprojection terms "
                                                         "disagree")
    assert np.array_equal(res.T_query_ref, T0.numpy()) and res.iterations == 0  # unsolved
    # the patches' own scatter does not see the shared error: they read consistent
    assert photo_calibration(prob, T0).k_chi2 < 2.0
    # without the guard the same solve is pulled away from the truth: 3x the start's
    # translation error (0.72 -> 2.3 cm; the rotation 0.26 -> 0.17 deg)
    plain = _problem(JointConfig.preset("fast"), image_bias=BIAS, sigma_px=2.0)[0].result()
    r0, t0 = _err(T0, T_true)
    r1, t1 = _err(plain.T_query_ref, T_true)
    assert t1 > 2.5 * t0
    # a looser threshold than the disagreement accepts the same solve
    loose = _problem(JointConfig.preset("fast", guard="terms", guard_chi2=10 * g["chi2_terms"]), image_bias=BIAS,
                     sigma_px=2.0)[0]
    assert np.abs(loose.result().T_query_ref - plain.T_query_ref).max() < 1e-12


def test_the_calibrated_weighting_reuses_its_start_estimate():
    cfg = JointConfig.preset("fast", photo_weight="chi2", guard="terms")
    prob, T0, _ = _problem(cfg, image_bias=BIAS)
    res = prob.result()
    assert res.info["guard"]["chi2_terms"] == res.info["photo_calibration"][0]["chi2_terms"]
    assert not res.info["guard"]["accepted"] and np.array_equal(res.T_query_ref, T0.numpy())
    assert len(res.info["photo_calibration"]) == 1  # no second pass after a refusal


def test_nothing_to_test_keeps_the_start():
    prob, T0, _ = _problem(JointConfig.preset("fast", guard="terms"), n_patches=1)
    res = prob.result()
    assert not res.info["guard"]["tested"] and not res.info["guard"]["accepted"]
    assert "nothing to test" in res.message and np.array_equal(res.T_query_ref, T0.numpy())


def test_config_checks():
    with pytest.raises(ConfigError, match="guard"):
        JointConfig(guard="terms")  # weighting=paper
    with pytest.raises(ConfigError, match="guard"):
        JointConfig.preset("fast", guard="terms", reprojection=False)
    with pytest.raises(ConfigError, match="guard"):
        JointConfig.preset("fast", guard="always")
    with pytest.raises(ConfigError, match="guard_chi2"):
        JointConfig.preset("fast", guard="terms", guard_chi2=0.0)
    assert JointConfig.preset("fast").guard == "none" and JointConfig().guard == "none"
