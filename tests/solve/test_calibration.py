"""``nerfels.solve.calibration``: the photometric term's variance inflation from its patches' scatter.

Linear Gaussian patches, where everything is known: each patch's residuals are
``e = J_p delta + sigma_true n`` with the formal model assuming ``sigma = 1``, so the true
covariance of every patch's shift is ``sigma_true^2`` times its formal one and both
estimators must recover ``sigma_true^2`` (and 1 for consistent patches; the chi-square
statistic then follows its law).  A common offset of every patch (the start's own error,
to first order) changes neither.  Then the real photometric term: exact planar patches on
an analytic plane whose reference image carries independent noise (consistent: the
formal model holds, since the Jacobian is the noise-free query's) or noise constant over
3x3 pixel blocks (each independent value counted up to 9 times: inflated), and the
weighting ``JointConfig.photo_weight`` built on it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import stats

from nerfels.errors import ConfigError
from nerfels.geometry.se3 import se3_exp
from nerfels.solve.calibration import K_MAX, PhotoCalibration, patch_consistency, photo_calibration, terms_inflation
from nerfels.solve.joint import JointConfig, JointOptimizer
from nerfels.solve.patches import PlanarPatches

from tests.solve.test_information import CAM, H, W, Z0, _T_true, _plane_images, _points


def _linear(rng, P: int = 8, S: int = 60, sigma: float = 1.0, delta=None, rank: int = 6):
    """``(shifts [P, 6], fishers [P, 6, 6])`` of linear patches with noise ``sigma`` (formal 1);
    ``rank`` < 6: each patch sees only that many random directions (a colour footprint: 2)."""
    delta = np.zeros(6) if delta is None else np.asarray(delta, np.float64)
    shifts, fishers = [], []
    for _ in range(P):
        J = rng.normal(size=(S, 6)) if rank == 6 else rng.normal(size=(S, rank)) @ rng.normal(size=(rank, 6))
        J = J * rng.uniform(0.2, 2.0, size=6)
        e = J @ delta + sigma * rng.normal(size=S)
        F = J.T @ J
        shifts.append(-np.linalg.pinv(F) @ (J.T @ e))
        fishers.append(F)
    return np.array(shifts), np.array(fishers)


@pytest.mark.parametrize("sigma", [1.0, 3.0])
def test_linear_patches_recover_the_true_variance_ratio(sigma):
    rng = np.random.default_rng(0)
    cals = [patch_consistency(*_linear(rng, sigma=sigma)) for _ in range(60)]
    assert all(c.tested and c.n_patches == 8 and c.dof == 8 * 6 - 6 for c in cals)
    k_chi2 = np.mean([c.k_chi2 for c in cals])
    k_sw = np.mean([c.k_sandwich for c in cals])
    assert k_chi2 == pytest.approx(sigma**2, rel=0.06)
    assert k_sw == pytest.approx(sigma**2, rel=0.12)
    infl = np.mean([c.inflation("chi2") for c in cals])
    if sigma == 1.0:  # consistent: floored at 1, barely above it on average
        assert 1.0 <= infl < 1.15
    else:
        assert infl == pytest.approx(9.0, rel=0.06)


def test_consistent_patches_follow_the_chi_square_law():
    rng = np.random.default_rng(1)
    cals = [patch_consistency(*_linear(rng, P=5, S=40)) for _ in range(300)]
    dof = cals[0].dof
    assert dof == 24
    p = stats.chi2.sf([c.chi2 for c in cals], dof)
    # p-values of a statistic that follows its law are uniform
    assert stats.kstest(p, "uniform").pvalue > 0.01
    assert 0.02 < np.mean(p < 0.05) < 0.09


def test_rank_two_patches_like_colour_footprints():
    rng = np.random.default_rng(2)
    cals = [patch_consistency(*_linear(rng, P=6, S=30, sigma=2.0, rank=2)) for _ in range(80)]
    assert all(c.dof == 6 * 2 - 6 for c in cals)
    assert np.mean([c.k_chi2 for c in cals]) == pytest.approx(4.0, rel=0.12)


def test_a_common_offset_of_every_patch_changes_nothing():
    """The start's own error moves every patch's shift alike (first order): the
    inflation is the same, the combined shift moves by the offset."""
    delta = np.array([0.01, -0.02, 0.03, 0.5, -0.2, 0.1])
    a = patch_consistency(*_linear(np.random.default_rng(3), sigma=2.0))
    b = patch_consistency(*_linear(np.random.default_rng(3), sigma=2.0, delta=delta))
    assert b.chi2 == pytest.approx(a.chi2, rel=1e-8)
    assert b.k_sandwich == pytest.approx(a.k_sandwich, rel=1e-8)
    np.testing.assert_allclose(b.shift, a.shift - delta, atol=1e-9)


def test_nothing_to_test_is_no_inflation():
    s, F = _linear(np.random.default_rng(4), P=1)
    one = patch_consistency(s, F)
    assert not one.tested and one.inflation() == 1.0 and one.inflation("sandwich") == 1.0
    empty = patch_consistency(np.zeros((0, 6)), np.zeros((0, 6, 6)))
    assert empty.n_patches == 0 and not empty.tested and empty.inflation() == 1.0
    # a patch without samples (zero fisher) is left out
    s2, F2 = _linear(np.random.default_rng(4), P=3)
    F2[1] = 0.0
    assert patch_consistency(s2, F2).n_patches == 2
    with pytest.raises(ValueError, match="rule"):
        one.inflation("nope")
    with pytest.raises(ValueError, match="shifts"):
        patch_consistency(np.zeros((2, 5)), np.zeros((2, 6, 6)))


# -- the real photometric term -------------------------------------------------------


def _problem(noise: str, config: JointConfig, start=None, seed: int = 0):
    T_true = _T_true()
    ref, query = _plane_images(T_true.numpy())
    rng = np.random.default_rng(seed)
    if noise == "white":
        n = rng.normal(size=(3, H, W))
    else:  # constant over 3x3 pixel blocks
        n = np.repeat(np.repeat(rng.normal(size=(3, H // 3 + 1, W // 3 + 1)), 3, 1), 3, 2)[:, :H, :W]
    gx, gy = np.meshgrid(np.linspace(20, 140, 5), np.linspace(20, 100, 4))
    xy_ref = np.stack([gx.ravel(), gy.ravel()], 1)
    patches = PlanarPatches(ref + 0.02 * torch.from_numpy(n), xy_ref, np.full(len(xy_ref), Z0), CAM, CAM, size=9)
    X, xy = _points(30, 5)
    T0 = T_true if start is None else start
    return JointOptimizer(T0, X, xy, CAM, query, patches, config, sigma_px=0.5), T_true


OFF = torch.tensor([0.002, -0.001, 0.001, 0.005, 0.003, -0.004], dtype=torch.float64)


def test_the_photometric_term_of_consistent_and_of_correlated_patches():
    cfg = JointConfig.preset("fast")
    white, T_true = _problem("white", cfg)
    c = photo_calibration(white, T_true)
    assert c.n_patches == 20 and c.dof > 100 and c.n_samples > 0 and c.n_keypoints == 30
    assert 0.7 < c.k_chi2 < 1.6 and 0.7 < c.k_sandwich < 1.8  # the formal model holds
    block, _ = _problem("block", cfg)
    b = photo_calibration(block, T_true)
    assert 4.5 < b.k_chi2 < 10.0 and 4.5 < b.k_sandwich < 12.0  # up to 9 samples share a value
    # from a start off by 0.1-0.3 deg / 7 mm the estimate is the same to about 10%
    T_off = se3_exp(OFF) @ T_true
    for prob, at_truth in ((white, c), (block, b)):
        assert photo_calibration(prob, T_off).k_chi2 == pytest.approx(at_truth.k_chi2, rel=0.12)


def test_the_calibrated_weighting():
    mean, T_true = _problem("block", JointConfig.preset("fast"))
    cal, _ = _problem("block", JointConfig.preset("fast", photo_weight="chi2"))
    k = cal.photo_inflation
    c = photo_calibration(mean, T_true)
    assert k == pytest.approx(c.inflation("chi2"), rel=1e-9) and k > 4
    # the photometric block: lambda / (N sigma^2 k) per sample, against the mean's lambda / (n sigma^2)
    b_mean, b_cal = mean.term_blocks(T_true)["photometric"], cal.term_blocks(T_true)["photometric"]
    sigma = cal.sigma_photo
    assert b_cal.weight == pytest.approx(1.0 / (30 * sigma**2 * k), rel=1e-12)
    assert b_mean.weight == pytest.approx(1.0 / (c.n_samples * sigma**2), rel=1e-12)
    res = cal.result()
    log = res.info["photo_calibration"]
    assert [e["at"] for e in log] == ["start", "first solve"] and log[0]["inflation"] == pytest.approx(k)
    assert log[0]["weight_vs_mean"] == pytest.approx(c.n_samples / (30 * k), rel=1e-9)
    one, _ = _problem("block", JointConfig.preset("fast", photo_weight="chi2", photo_weight_passes=1))
    assert [e["at"] for e in one.result().info["photo_calibration"]] == ["start"]
    # the default objective is unchanged: no calibration, the same block
    assert "photo_calibration" not in mean.result().info


def test_the_second_pass_after_a_start_far_off():
    """Started 3 deg / 14 cm off, the colour scale measured at the start is inflated by the
    misalignment, and the inflation relative to it deflated: consistent patches read 0.55
    (floored to 1), 3x3-correlated ones 3.1 against the 6.6 they read at the solve's end.
    What the weight uses, ``sigma_photo^2 k``, does not depend on the scale where ``k >= 1``:
    the correlated patches' weight moves by under 10% and the run ends as it was; the
    consistent ones' moves with the scale (the floor), and the run goes on with the scales
    and the inflation of the first solve's end."""
    far = se3_exp(torch.tensor([0.04, -0.03, 0.02, 0.10, 0.08, -0.06], dtype=torch.float64)) @ _T_true()
    prob, _ = _problem("white", JointConfig.preset("fast", photo_weight="chi2"), start=far)
    res = prob.result()
    first, second = res.info["photo_calibration"]
    assert first["sigma_photo"] > 1.3 * second["sigma_photo"] and first["k_chi2"] < 0.8
    assert second["used"] and 0.7 < second["k_chi2"] < 1.6
    assert prob.photo_inflation == pytest.approx(second["inflation"])
    assert prob.sigma_photo == pytest.approx(second["sigma_photo"])
    assert second["step"] > 0 and res.iterations > second["step"]
    prob, _ = _problem("block", JointConfig.preset("fast", photo_weight="chi2"), start=far)
    first, second = prob.result().info["photo_calibration"]
    assert first["k_chi2"] < 0.6 * second["k_chi2"]
    w = [e["sigma_photo"] ** 2 * e["inflation"] for e in (first, second)]
    assert w[1] == pytest.approx(w[0], rel=0.1) and not second["used"]
    assert prob.photo_inflation == pytest.approx(first["inflation"])


def test_config_checks():
    with pytest.raises(ConfigError, match="photo_weight"):
        JointConfig(photo_weight="chi2")  # weighting=paper
    with pytest.raises(ConfigError, match="photo_weight"):
        JointConfig.preset("fast", photo_weight="huber")
    with pytest.raises(ConfigError, match="photo_weight_passes"):
        JointConfig.preset("fast", photo_weight="chi2", photo_weight_passes=3)
    assert JointConfig.preset("paper") == JointConfig()


def test_against_the_keypoints():
    """``chi2+terms``: two unbiased terms agree within their covariances (no raise
    beyond the start value most of the time, the 6-dof law); a photometric bias the
    covariances do not allow raises the inflation to exactly where they would."""
    rng = np.random.default_rng(7)
    A = rng.normal(size=(6, 6))
    F, F_r = A @ A.T + 0.5 * np.eye(6), 4.0 * np.eye(6)
    C, C_r = np.linalg.inv(F), np.linalg.inv(F_r)
    L, L_r = np.linalg.cholesky(C), np.linalg.cholesky(C_r)
    raised = 0
    for _ in range(400):
        c2, k = terms_inflation(L @ rng.normal(size=6), F, L_r @ rng.normal(size=6), F_r, 1.0)
        raised += k > 1.0
        assert (k > 1.0) == (c2 > 6.0)
    assert abs(raised / 400 - stats.chi2.sf(6.0, 6)) < 0.06  # P(chi2_6 > 6) = 0.42
    bias = np.array([0.0, 0.0, 0.0, 3.0, -2.0, 1.0])
    c2, k = terms_inflation(bias, F, np.zeros(6), F_r, 2.0)
    d = bias
    assert c2 == pytest.approx(d @ np.linalg.inv(2.0 * C + C_r) @ d) and c2 > 6
    assert d @ np.linalg.inv(k * C + C_r) @ d == pytest.approx(6.0, rel=1e-6)
    # a pull of 4 keypoint sigmas per axis: charged to the photometric term, whose
    # covariance then exceeds the keypoints' by far
    k_big = terms_inflation(np.full(6, 2.0), F, np.zeros(6), F_r, 1.0)[1]
    assert np.trace(k_big * C) > 10 * np.trace(C_r) and k_big < K_MAX
    cal = PhotoCalibration(8, 42, 84.0, 2.0, 2.5, np.zeros(6), np.eye(6), np.eye(6), True, k_terms=30.0)
    assert cal.inflation("chi2") == 2.0 and cal.inflation("chi2+terms") == 30.0
