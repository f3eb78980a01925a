"""The ground truth's own floor (nerfels.eval.gt_check): residuals against closed forms, a
planted ground-truth error recovered from the matches, a planted time offset recovered
from a trajectory, and the error-direction statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from nerfels.eval.gt_check import (direction_agreement, epipolar_floor, error_vectors, interpolate_poses,
                                   leave_one_out_share, reprojection_floor, reprojection_residuals,
                                   sampson_residuals, scan_minimum, se3_exp_np, se3_log_np, shifted_trajectory)
from nerfels.geometry.numpy_ops import invert_pose, pose_errors_np, relative_pose
from nerfels.geometry.se3 import se3_exp

K = np.array([[495.0, 0.0, 270.0], [0.0, 495.0, 170.0], [0.0, 0.0, 1.0]])


def _pose(rotvec_deg, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    T[:3, 3] = t
    return T


def _project(T, p):
    q = p @ T[:3, :3].T + T[:3, 3]
    return np.stack([K[0, 0] * q[:, 0] / q[:, 2] + K[0, 2], K[1, 1] * q[:, 1] / q[:, 2] + K[1, 2]], 1)


def _scene(rng, n=400):
    uv = rng.uniform([20, 20], [520, 320], (n, 2))
    z = rng.uniform(1.0, 4.0, n)
    return np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * z, (uv[:, 1] - K[1, 2]) / K[1, 1] * z, z], 1), uv


def test_se3_exp_log_round_trip_and_torch_twin():
    rng = np.random.default_rng(0)
    for scale in (1e-9, 1e-3, 0.5, 2.5):
        xi = rng.normal(size=6) * scale
        T = se3_exp_np(xi)
        assert np.allclose(T, se3_exp(torch.from_numpy(xi)).numpy(), atol=1e-12)
        assert np.allclose(se3_log_np(T), xi, atol=1e-10 * max(1.0, scale))


def test_sampson_zero_on_exact_matches_and_sigma_under_noise():
    rng = np.random.default_rng(1)
    p, uv = _scene(rng, 3000)
    T = _pose([2.0, -5.0, 1.0], [0.12, -0.03, 0.05])
    uq = _project(T, p)
    assert np.abs(sampson_residuals(uv, uq, K, K, T)).max() < 1e-8
    # isotropic noise sigma on all four coordinates: the Sampson distance is the first-order
    # geometric error of one constraint, so its mean square is sigma^2
    s = 0.7
    r = sampson_residuals(uv + rng.normal(0, s, uv.shape), uq + rng.normal(0, s, uq.shape), K, K, T)
    assert np.mean(r ** 2) / s ** 2 == pytest.approx(1.0, abs=0.06)
    # the translation's length does not enter
    T2 = T.copy()
    T2[:3, 3] *= 3.0
    assert np.allclose(sampson_residuals(uv, uq + 1.0, K, K, T), sampson_residuals(uv, uq + 1.0, K, K, T2))


def test_reprojection_residuals_closed_form():
    p = np.array([[0.0, 0.0, 2.0], [0.1, -0.2, 1.0], [0.0, 0.0, -1.0]])
    T = _pose([0, 0, 0], [0.0, 0.0, 0.0])
    r = reprojection_residuals(p, np.array([[270.0, 170.0], [300.0, 70.0], [0.0, 0.0]]), K, T)
    assert np.allclose(r[0], [0, 0]) and np.allclose(r[1], [0.1 * 495 + 270 - 300, -0.2 * 495 + 170 - 70])
    assert np.isnan(r[2]).all()


@pytest.mark.parametrize("axis", [[1.0, 0.0, 0.0], [0.3, 0.9, -0.3]])
def test_planted_ground_truth_error_is_recovered(axis):
    """Matches from the true pose with 0.5 px noise; the "ground truth" carries a planted
    0.3 deg rotation error: both floors find it (within 3 sigma), call it significant
    (chi2 far above its dof), and call the true pose consistent."""
    rng = np.random.default_rng(2)
    p, uv = _scene(rng, 400)
    T_true = _pose([1.0, 6.0, -2.0], [0.15, 0.02, -0.04])
    uq = _project(T_true, p) + rng.normal(0, 0.5, (len(p), 2))
    uv_n = uv + rng.normal(0, 0.5, uv.shape)
    a = np.asarray(axis) / np.linalg.norm(axis)
    T_gt = _pose(0.3 * a, [0, 0, 0]) @ T_true
    fit, fl = epipolar_floor(uv_n, uq, K, K, T_gt, {"gt": T_gt, "true": T_true})
    assert fl["gt"].r_deg == pytest.approx(0.3, abs=3 * fl["gt"].sigma_r_deg + 0.01)
    assert fl["gt"].sigma_r_deg < 0.1 and fl["gt"].chi2 > 50 and fl["gt"].excess_r_deg > 0.2
    assert fl["true"].chi2 < 20 and fl["true"].r_deg < 3 * fl["true"].sigma_r_deg
    assert fl["gt"].delta_cost > 10 * abs(fl["true"].delta_cost)
    # the fit's residual scale: the Sampson distance of 0.5 px noise on both points is 0.5 px
    assert fit.scale_px == pytest.approx(0.5, rel=0.15)
    fit_r, fr = reprojection_floor(p, uq, K, T_gt, {"gt": T_gt, "true": T_true})
    assert fr["gt"].r_deg == pytest.approx(0.3, abs=3 * fr["gt"].sigma_r_deg + 0.01)
    assert fr["gt"].chi2 > 50 and fr["true"].chi2 < 25
    assert fit_r.scale_px == pytest.approx(0.5, rel=0.15)


def test_interpolation_hits_samples_and_constant_screw_motion():
    xi = np.array([0.02, -0.05, 0.1, 0.3, 0.1, -0.2])
    times = np.array([0.0, 2.0, 4.0, 7.0, 9.0])
    T = np.stack([se3_exp_np(t * xi) for t in times])
    assert np.allclose(interpolate_poses(times, T, times), T, atol=1e-12)
    at = np.array([-1.0, 0.5, 3.3, 5.0, 8.9, 10.5])  # inside, across the uneven gap, extrapolated
    assert np.allclose(interpolate_poses(times, T, at), np.stack([se3_exp_np(t * xi) for t in at]), atol=1e-10)
    with pytest.raises(ValueError, match="increasing"):
        interpolate_poses(np.array([0.0, 0.0]), T[:2], at)


def _trajectory(t):  # a smooth trajectory with acceleration (world from camera), t in frames
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.08 * np.sin(0.2 * t), 0.03 * t + 0.0003 * t ** 2,
                                      0.05 * np.cos(0.15 * t)]).as_matrix()
    T[:3, 3] = [np.cos(0.06 * t) * 1.5, 0.1 * np.sin(0.3 * t), np.sin(0.06 * t) * 1.5 + 0.0002 * t ** 2]
    return T


def test_planted_time_offset_is_recovered():
    """Frames at uneven times; the images are taken at t_k + 0.37 but the trajectory file
    holds the poses at t_k.  Scanning the median Sampson residual over the pairs finds 0.37."""
    rng = np.random.default_rng(3)
    times = np.cumsum(np.r_[0, rng.choice([2.0, 2.0, 3.0], 29)])
    delta0 = 0.37
    T_file = np.stack([_trajectory(t) for t in times])  # what the dataset says
    T_cam = np.stack([_trajectory(t + delta0) for t in times])  # where the camera was
    pairs = [(k, k + 3) for k in range(0, len(times) - 3, 2)]
    data = []
    for r, q in pairs:
        p, uv = _scene(rng, 150)
        Tqr = relative_pose(T_cam[r], T_cam[q])
        data.append((uv + rng.normal(0, 0.3, uv.shape), _project(Tqr, p) + rng.normal(0, 0.3, uv.shape)))

    def cost(delta):
        Ts = shifted_trajectory(times, T_file, delta)
        return float(np.median([np.median(np.abs(sampson_residuals(a, b, K, K, relative_pose(Ts[r], Ts[q]))))
                                for (r, q), (a, b) in zip(pairs, data)]))

    best, costs = scan_minimum(np.arange(-1.0, 1.01, 0.1), cost)
    assert best == pytest.approx(delta0, abs=0.06)
    assert costs[10] > 1.5 * costs.min()  # delta = 0 is clearly worse
    # the shifted file reproduces the camera's poses up to the interpolation's own error
    # (second order in the frame gap), far below the planted offset's
    Ts = shifted_trajectory(times, T_file, delta0)
    t_err, r_err = pose_errors_np(Ts[1:-1], T_cam[1:-1])
    t_off, r_off = pose_errors_np(T_file[1:-1], T_cam[1:-1])
    assert r_err.max() < 0.15 * r_off.min() and t_err.max() < 0.3 * t_off.min()
    Tg = shifted_trajectory(times, T_file, delta0, method="geodesic")
    t_g, r_g = pose_errors_np(Tg[1:-1], T_cam[1:-1])
    assert r_err.max() < 0.5 * r_g.max()  # the quadratic re-reading beats the piecewise geodesic
    with pytest.raises(ValueError, match="quadratic"):
        shifted_trajectory(times, T_file, 0.1, method="cubic")


def test_quadratic_rereading_exact_for_constant_screw_and_zero_shift():
    xi = np.array([0.02, -0.05, 0.1, 0.3, 0.1, -0.2])
    times = np.array([0.0, 2.0, 5.0, 7.0, 9.0])
    T = np.stack([se3_exp_np(t * xi) for t in times])
    assert np.allclose(shifted_trajectory(times, T, 0.0), T, atol=1e-12)
    assert np.allclose(shifted_trajectory(times, T, 0.7), np.stack([se3_exp_np((t + 0.7) * xi) for t in times]),
                       atol=1e-10)


def test_scan_minimum_parabola_and_edges():
    best, c = scan_minimum([-1, -0.5, 0, 0.5, 1], lambda x: (x - 0.2) ** 2 + 3)
    assert best == pytest.approx(0.2, abs=1e-12) and c.shape == (5,)
    assert scan_minimum([0, 1, 2], lambda x: -x)[0] == 2.0


def test_error_vectors_and_direction_statistics():
    T_gt = _pose([3.0, -1.0, 2.0], [0.1, 0.2, -0.3])
    T = _pose([0.2, 0.0, 0.1], [0.01, 0.0, 0.0]) @ T_gt
    w, dt = error_vectors(T, T_gt)
    t_err, r_err = pose_errors_np(T, T_gt)
    assert np.linalg.norm(w) == pytest.approx(r_err, rel=1e-9) and np.linalg.norm(dt) == pytest.approx(t_err)
    assert np.allclose(w / np.linalg.norm(w), np.array([0.2, 0.0, 0.1]) / math.hypot(0.2, 0.1))
    assert direction_agreement(w, 2 * w) == pytest.approx(1.0) and direction_agreement(w, -w) == pytest.approx(-1.0)
    assert math.isnan(direction_agreement(w, np.zeros(3)))
    s = leave_one_out_share({"a": np.array([1.0, 0, 0]), "b": np.array([2.0, 0, 0]), "c": np.array([0, 0, 1.0])})
    assert s["c"] == pytest.approx(0.0) and s["a"] == pytest.approx(0.5)  # a along (b + c) / |b + c|
    rng = np.random.default_rng(4)
    shares = [leave_one_out_share({k: rng.normal(size=3) for k in "abcde"})["a"] for _ in range(1000)]
    assert np.mean(shares) == pytest.approx(1 / 3, abs=0.03)  # independent directions in 3D
    assert invert_pose(T_gt).shape == (4, 4)
