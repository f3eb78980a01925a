"""Calibrating the camera against the truth (nerfels.eval.gt_calibrate): synthetic pairs
imaged through a camera with a planted focal length, principal point, radial distortion
and hand-eye extrinsic, 0.3 px noise on every keypoint, the trajectory's poses known; the
fit recovers what was planted, the distortion's inverse round-trips, and a camera with
nothing planted reads the file's."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nerfels.eval.gt_calibrate import (CalibPair, CameraModel, camera_relative_pose, distort, evaluate_camera,
                                       fit_camera, pair_residuals, undistort)
from nerfels.geometry.numpy_ops import invert_pose

W, H = 540, 360
K_FILE = np.array([[495.0, 0.0, 270.0], [0.0, 495.0, 170.0], [0.0, 0.0, 1.0]])


def _pose(rotvec_deg, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    T[:3, 3] = t
    return T


def _pairs(cam: CameraModel, seed: int, n_pairs: int = 14, n: int = 200, noise: float = 0.3) -> list[CalibPair]:
    """Pairs imaged through ``cam``: observed keypoints uniform over the reference image,
    lifted at 1.5-5 m, moved by the *camera's* relative pose ``X T_traj X^-1``, projected
    and distorted; the pair keeps the trajectory's ``T_traj`` (what a dataset's file holds)."""
    rng = np.random.default_rng(seed)
    out = []
    K = cam.K
    for i in range(n_pairs):
        T_traj = _pose(rng.normal(0, 6.0, 3), rng.normal(0, 0.15, 3))
        T_cam = camera_relative_pose(T_traj, cam.X)
        obs = rng.uniform([2, 2], [W - 2, H - 2], (3 * n, 2))
        ideal = undistort(obs, cam)
        z = rng.uniform(1.5, 5.0, len(obs))
        P = np.stack([(ideal[:, 0] - K[0, 2]) / K[0, 0], (ideal[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(obs))], 1) * z[:, None]
        Q = P @ T_cam[:3, :3].T + T_cam[:3, 3]
        ok = Q[:, 2] > 0.2
        q = np.stack([K[0, 0] * Q[:, 0] / Q[:, 2] + K[0, 2], K[1, 1] * Q[:, 1] / Q[:, 2] + K[1, 2]], 1)
        qo = distort(q, cam)
        ok &= (qo[:, 0] > 0) & (qo[:, 0] < W) & (qo[:, 1] > 0) & (qo[:, 1] < H)
        sel = np.flatnonzero(ok)[:n]
        assert len(sel) > 80
        xr = obs[sel] + rng.normal(0, noise, (len(sel), 2))
        xq = qo[sel] + rng.normal(0, noise, (len(sel), 2))
        out.append(CalibPair(xr, xq, T_traj, f"r{i}", f"q{i}"))
    return out


def test_distortion_round_trips_and_matches_closed_form():
    cam = CameraModel(495.0, 493.0, 271.0, 168.0, k1=-0.12, k2=0.05)
    rng = np.random.default_rng(0)
    xy = rng.uniform([0, 0], [W, H], (2000, 2))
    back = distort(undistort(xy, cam), cam)
    assert np.abs(back - xy).max() < 1e-9
    assert np.abs(undistort(distort(xy, cam), cam) - xy).max() < 1e-9
    # the closed form at one point: normalised (0.4, -0.2), r^2 = 0.2
    ideal = np.array([[495.0 * 0.4 + 271.0, 493.0 * -0.2 + 168.0]])
    s = 1 - 0.12 * 0.2 + 0.05 * 0.04
    assert np.allclose(distort(ideal, cam), [[495.0 * 0.4 * s + 271.0, 493.0 * -0.2 * s + 168.0]], atol=1e-12)
    # no distortion: the identity, and the image centre is fixed under any distortion
    assert np.array_equal(undistort(xy, CameraModel.from_K(K_FILE)), xy)
    assert np.allclose(undistort(np.array([[271.0, 168.0]]), cam), [[271.0, 168.0]], atol=1e-12)


def test_camera_relative_pose_conjugates_and_identity_extrinsic_is_neutral():
    X = _pose([0.5, -1.0, 2.0], [0.02, -0.01, 0.03])
    T = _pose([3.0, 10.0, -4.0], [0.2, 0.05, -0.1])
    Tc = camera_relative_pose(T, X)
    # a camera at X from the body: the camera's motion between two body poses
    Tw_r, Tw_q = _pose([1, 2, 3], [0.1, 0.2, 0.3]), None
    Tw_q = Tw_r @ invert_pose(T)  # T = T_q^-1 T_r  (T_query_ref)
    Cw_r, Cw_q = Tw_r @ invert_pose(X), Tw_q @ invert_pose(X)
    assert np.allclose(Tc, invert_pose(Cw_q) @ Cw_r, atol=1e-12)
    assert np.allclose(camera_relative_pose(T, np.eye(4)), T, atol=1e-15)


def test_nothing_planted_reads_the_file_camera():
    cam = CameraModel.from_K(K_FILE)
    pairs = _pairs(cam, seed=1)
    r = np.concatenate([pair_residuals(p, cam) for p in pairs])
    assert np.median(np.abs(r)) < 0.3  # noise only (0.3 px on every coordinate)
    fit = fit_camera(pairs, cam, ["f", "c", "k", "xr"])
    s = fit.sigmas()
    v, v0 = fit.camera.values(), cam.values()
    for n in fit.names:
        assert abs(v[n] - v0[n]) < 3.5 * s[n], (n, v[n], v0[n], s[n])
    assert abs(v["fx"] - 495.0) < 0.5 and abs(v["cx"] - 270.0) < 0.5 and abs(v["k1"]) < 0.01
    # the principal point and X's rotation about x / y are nearly degenerate (module docstring),
    # so together each is loose: 0.15 deg of rotation, and the two strongly anti-correlated
    assert math.degrees(np.linalg.norm([v["xr_x"], v["xr_y"], v["xr_z"]])) < 0.15
    i, j = fit.names.index("cx"), fit.names.index("xr_y")
    assert abs(fit.correlation[i, j]) > 0.8
    _, summ = evaluate_camera(pairs, fit.camera)
    assert summ["chi2"] < 12 and summ["over_95"] <= 3


@pytest.mark.parametrize("groups,planted,tol", [
    (["f"], dict(fx=488.0, fy=491.0), dict(fx=0.6, fy=0.6)),
    (["c"], dict(cx=276.0, cy=163.0), dict(cx=0.6, cy=0.6)),
    (["k"], dict(k1=-0.08, k2=0.06), dict(k1=0.004, k2=0.012)),
    (["xr"], dict(xr_x=math.radians(0.4), xr_y=math.radians(-0.3), xr_z=math.radians(0.5)),
     dict(xr_x=math.radians(0.05), xr_y=math.radians(0.05), xr_z=math.radians(0.05))),
    (["xr", "xt"], dict(xr_x=math.radians(0.4), xr_z=math.radians(0.5), xt_x=0.03, xt_y=-0.02, xt_z=0.05),
     dict(xr_x=math.radians(0.08), xr_y=math.radians(0.08), xr_z=math.radians(0.08), xt_x=0.01, xt_y=0.01, xt_z=0.01)),
    (["f", "c", "k"], dict(fx=488.0, fy=491.0, cx=276.0, cy=163.0, k1=-0.08, k2=0.06),
     dict(fx=1.0, fy=1.0, cx=1.0, cy=1.0, k1=0.006, k2=0.02)),
])
def test_planted_camera_is_recovered(groups, planted, tol):
    file_cam = CameraModel.from_K(K_FILE)
    true_cam = file_cam.with_values(**planted)
    pairs = _pairs(true_cam, seed=7)
    before = np.median(np.abs(np.concatenate([pair_residuals(p, file_cam) for p in pairs])))
    fit = fit_camera(pairs, file_cam, groups)
    v, s, t = fit.camera.values(), fit.sigmas(), true_cam.values()
    for n in fit.names:
        assert abs(v[n] - t[n]) < tol[n], (n, v[n], t[n], s[n])
        assert abs(v[n] - t[n]) < 4.0 * s[n] + 1e-12, (n, v[n], t[n], s[n])  # the formal sigma is honest
    after = np.median(np.abs(np.concatenate([pair_residuals(p, fit.camera) for p in pairs])))
    assert after < 0.3 < before
    # a held-out set through the fitted camera: the truth consistent with the matches again
    held = _pairs(true_cam, seed=8, n_pairs=8)
    _, s_file = evaluate_camera(held, file_cam)
    _, s_fit = evaluate_camera(held, fit.camera)
    assert s_fit["chi2"] < 12 and s_fit["chi2"] < 0.5 * s_file["chi2"]


def test_fit_with_no_group_reports_the_base_camera():
    cam = CameraModel.from_K(K_FILE)
    pairs = _pairs(cam, seed=3, n_pairs=3)
    fit = fit_camera(pairs, cam, [])
    assert fit.names == [] and fit.camera is cam and fit.n == sum(len(p.xy_ref) for p in pairs)
    with pytest.raises(ValueError, match="unknown parameter group"):
        fit_camera(pairs, cam, ["zoom"])


def test_per_frame_errors_of_the_truth_are_found_and_predict_held_out_pairs():
    """A trajectory whose every pose carries its own error (0.4 deg, 4 mm): the matches are made
    with the true poses, the file holds the erroneous ones.  Corrections fitted on some pairs
    bring the other pairs' truth back within the matches' noise; a global camera cannot."""
    from nerfels.eval.gt_calibrate import corrected_relative_pose, evaluate_pair, fit_frame_corrections
    from nerfels.geometry.numpy_ops import relative_pose

    rng = np.random.default_rng(4)
    cam = CameraModel.from_K(K_FILE)
    n_frames = 10
    true = [_pose(rng.normal(0, 3.0, 3) + [0, 4.0 * i, 0], [0.04 * i, 0.01 * rng.normal(), 0.02 * i])
            for i in range(n_frames)]  # T_world_cam, moving along x and turning about y
    err = [_pose(rng.normal(0, 0.4, 3), rng.normal(0, 0.004, 3)) for _ in range(n_frames)]
    filed = [T @ E for T, E in zip(true, err)]
    pairs = []
    for i in range(n_frames):
        for j in range(i + 1, min(n_frames, i + 4)):
            T_true = relative_pose(true[i], true[j])
            # image the pair with the true relative pose (the construction of _pairs, no distortion)
            rr = np.random.default_rng(i * 31 + j)
            obs = rr.uniform([2, 2], [W - 2, H - 2], (400, 2))
            z = rr.uniform(1.5, 5.0, len(obs))
            P = np.stack([(obs[:, 0] - 270.0) / 495.0, (obs[:, 1] - 170.0) / 495.0, np.ones(len(obs))], 1) * z[:, None]
            Q = P @ T_true[:3, :3].T + T_true[:3, 3]
            q = np.stack([495.0 * Q[:, 0] / Q[:, 2] + 270.0, 495.0 * Q[:, 1] / Q[:, 2] + 170.0], 1)
            ok = (Q[:, 2] > 0.2) & (q[:, 0] > 0) & (q[:, 0] < W) & (q[:, 1] > 0) & (q[:, 1] < H)
            sel = np.flatnonzero(ok)[:80]
            assert len(sel) > 60
            pairs.append(CalibPair(obs[sel] + rr.normal(0, 0.3, (len(sel), 2)), q[sel] + rr.normal(0, 0.3, (len(sel), 2)),
                                   relative_pose(filed[i], filed[j]), f"f{i}", f"f{j}"))
    before = [evaluate_pair(p, cam) for p in pairs]
    assert np.median([f.chi2 for f in before]) > 50
    held = [p for k, p in enumerate(pairs) if k % 4 == 1]
    fit_set = [p for k, p in enumerate(pairs) if k % 4 != 1]
    ff = fit_frame_corrections(fit_set, cam, prior_r_deg=1.0, prior_t_m=0.02)
    after = [evaluate_pair(ff.corrected(p), cam) for p in held]
    # (a held-out pair's chi2 also carries the fitted corrections' own noise: above 5, far under before)
    assert np.median([f.chi2 for f in after]) < 25
    # the corrected relative poses are the true ones (the gauge cancels in a relative pose)
    for p in held:
        i, j = int(p.ref[1:]), int(p.query[1:])
        T = ff.corrected(p).T_traj
        assert pose_errors_deg(T, relative_pose(true[i], true[j])) < 0.1
    # a global camera (focal, principal point, extrinsic rotation) does not absorb per-frame errors
    g = fit_camera(fit_set, cam, ["f", "c", "xr"])
    assert np.median([evaluate_pair(p, g.camera).chi2 for p in held]) > 30
    assert np.allclose(corrected_relative_pose(np.eye(4), np.zeros(6), np.zeros(6)), np.eye(4))


def pose_errors_deg(A, B) -> float:
    return math.degrees(np.linalg.norm(Rotation.from_matrix(A[:3, :3] @ B[:3, :3].T).as_rotvec()))


def _focal_frames(scales, seed: int = 7, n: int = 300, noise: float = 0.3):
    """Frames along a path, each imaged with its own focal ``scales[i] * 495`` (the principal point
    fixed), poses exact, ``noise`` px on every keypoint; each frame paired with the next three."""
    from nerfels.geometry.numpy_ops import relative_pose

    rng = np.random.default_rng(seed)
    nf = len(scales)
    true = [_pose(rng.normal(0, 3.0, 3) + [0, 4.0 * i, 0], [0.04 * i, 0.01 * rng.normal(), 0.02 * i]) for i in range(nf)]
    pairs = []
    for i in range(nf):
        for j in range(i + 1, min(nf, i + 4)):
            T = relative_pose(true[i], true[j])
            fi, fj = 495.0 * scales[i], 495.0 * scales[j]
            rr = np.random.default_rng(seed * 1000 + i * 31 + j)
            obs = rr.uniform([2, 2], [W - 2, H - 2], (3 * n, 2))
            z = rr.uniform(1.5, 5.0, len(obs))
            P = np.stack([(obs[:, 0] - 270.0) / fi, (obs[:, 1] - 170.0) / fi, np.ones(len(obs))], 1) * z[:, None]
            Q = P @ T[:3, :3].T + T[:3, 3]
            q = np.stack([fj * Q[:, 0] / Q[:, 2] + 270.0, fj * Q[:, 1] / Q[:, 2] + 170.0], 1)
            ok = (Q[:, 2] > 0.2) & (q[:, 0] > 0) & (q[:, 0] < W) & (q[:, 1] > 0) & (q[:, 1] < H)
            sel = np.flatnonzero(ok)[:n]
            assert len(sel) > 80
            pairs.append(CalibPair(obs[sel] + rr.normal(0, noise, (len(sel), 2)),
                                   q[sel] + rr.normal(0, noise, (len(sel), 2)), T, f"f{i}", f"f{j}"))
    return pairs


def test_per_frame_focal_scales_are_recovered_and_predict_held_out_pairs():
    """Each frame imaged with its own focal length (+-0.5%, autofocus), the truth exact: per-frame
    scales fitted on three quarters of the pairs are the planted ones, and bring the other pairs'
    chi2 from far over the matches' noise to about 5; with nothing planted every scale reads 1."""
    from nerfels.eval.gt_calibrate import evaluate_pair, fit_frame_focal, rescale_keypoints

    rng = np.random.default_rng(11)
    planted = 1.0 + rng.choice([-1.0, 1.0], 12) * rng.uniform(0.003, 0.006, 12)
    pairs = _focal_frames(planted)
    cam = CameraModel.from_K(K_FILE)
    held = [p for k, p in enumerate(pairs) if k % 4 == 1]
    fit_set = [p for k, p in enumerate(pairs) if k % 4 != 1]
    before = np.median([evaluate_pair(p, cam).chi2 for p in held])
    assert before > 40
    ff = fit_frame_focal(fit_set, cam, prior_s=0.02)
    err = np.array([ff.scale[f"f{i}"] - planted[i] for i in range(len(planted))])
    assert np.max(np.abs(err)) < 7e-4  # 0.07%, against planted deviations of 0.3-0.6%
    fitted = np.array([ff.scale[f"f{i}"] for i in range(len(planted))])
    assert np.corrcoef(fitted - 1.0, planted - 1.0)[0, 1] > 0.97
    # without noise the scales are exact (what is left above is the matches' noise)
    fz = fit_frame_focal(_focal_frames(planted, noise=0.0), cam, prior_s=0.02)
    assert np.max(np.abs([fz.scale[f"f{i}"] - planted[i] for i in range(len(planted))])) < 5e-5
    after = np.median([evaluate_pair(ff.corrected(p), ff.camera).chi2 for p in held])
    assert after < 8.0
    # a pose correction beside it predicts the held-out pairs too (its 84 more parameters' noise
    # raises their chi2); its scales are not read: with the poses free they drift along the chain
    # (0.5-2% here), a scale and a frame's translation being nearly one mode at these baselines
    fp = fit_frame_focal(fit_set, cam, prior_s=0.02, pose=True)
    assert np.median([evaluate_pair(fp.corrected(p), fp.camera).chi2 for p in held]) < 15.0
    # with a global focal length too, the common part goes to it: the relative scales are the planted ones
    fg = fit_frame_focal(fit_set, cam, prior_s=0.02, global_focal=True)
    rel = np.array([fg.scale[f"f{i}"] for i in range(len(planted))]) * fg.camera.fx / 495.0
    assert abs(np.mean([fg.scale[f"f{i}"] for i in range(len(planted))]) - 1.0) < 1e-6  # the gauge
    assert np.max(np.abs(rel - planted)) < 1e-3
    # nothing planted: every scale is 1 within the noise, and the held-out pairs stay as they were
    flat = _focal_frames(np.ones(12))
    f0 = fit_frame_focal([p for k, p in enumerate(flat) if k % 4 != 1], cam)
    assert np.max(np.abs(np.array(list(f0.scale.values())) - 1.0)) < 7e-4
    h0 = [p for k, p in enumerate(flat) if k % 4 == 1]
    assert np.median([evaluate_pair(f0.corrected(p), cam).chi2 for p in h0]) < 8.0
    # the rescaling is the pinhole's: a pixel of K_f = diag(s, s, 1) K read through K
    xy = np.array([[270.0 + 49.5, 170.0 - 99.0]])
    assert np.allclose(rescale_keypoints(xy, 1.1, cam), [[270.0 + 45.0, 170.0 - 90.0]])


def test_the_focal_fits_prior_is_quadratic_at_18_sigma():
    """``fit_frame_focal``'s prior is a Gaussian, as ``frame_corrections``': its rows are outside
    the soft_l1 of the data (``data_only_soft_l1``), so a prior deviation of 18 sigmas costs
    18^2 / 2 = 162 (through soft_l1 it would cost sqrt(1 + 18^2) - 1 = 17.0).  The loss's values
    and derivatives by hand and by finite differences; then a frame's truth rotated 2 deg about
    the optical axis against a 0.07 deg prior: the fit's correction sits about 18 sigmas out, its
    cost is the objective (data soft_l1, prior quadratic) evaluated independently here at the
    fitted scales and corrections, and that objective's own minimiser (BFGS from the fit) lowers it
    by no more than its tolerance."""
    from dataclasses import replace

    from scipy.optimize import minimize

    from nerfels.eval.gt_calibrate import corrected_relative_pose, data_only_soft_l1, fit_frame_focal
    from nerfels.eval.gt_check import sampson_residuals, se3_exp_np

    loss = data_only_soft_l1(2)
    z = np.array([18.0 ** 2, 0.3, 18.0 ** 2, 0.3])  # two data rows, two prior rows
    rho = loss(z)
    np.testing.assert_allclose(0.5 * rho[0], [math.sqrt(325.0) - 1.0, math.sqrt(1.3) - 1.0, 162.0, 0.15], rtol=1e-12)
    h = 1e-6
    np.testing.assert_allclose(rho[1], (loss(z + h)[0] - loss(z - h)[0]) / (2 * h), rtol=1e-6)
    np.testing.assert_allclose(rho[2], (loss(z + h)[1] - loss(z - h)[1]) / (2 * h), rtol=1e-5, atol=1e-12)

    cam = CameraModel.from_K(K_FILE)
    names = [f"f{i}" for i in range(4)]
    zero, planted = np.zeros(6), np.array([0.0, 0.0, math.radians(2.0), 0.0, 0.0, 0.0])
    pairs = [replace(p, T_traj=corrected_relative_pose(p.T_traj, planted if p.ref == "f1" else zero,
                                                        planted if p.query == "f1" else zero))
             for p in _focal_frames([1.0] * 4, n=150)]
    prior_s, prior_r_deg, prior_t_m = 0.02, 0.07, 0.02
    fit = fit_frame_focal(pairs, cam, prior_s=prior_s, pose=True, prior_r_deg=prior_r_deg, prior_t_m=prior_t_m)
    sigma = np.array([prior_s] + [math.radians(prior_r_deg)] * 3 + [prior_t_m] * 3)
    x_fit = np.concatenate([[fit.scale[n] - 1.0, *fit.xi[n]] for n in names])
    k = x_fit.reshape(4, 7)[1, 3] / sigma[3]
    assert 16.0 < abs(k) < 20.0, k  # the regime where quadratic and soft_l1 part: 128-200 against 16-19

    def objective(x, prior_loss=lambda u: 0.5 * u ** 2):
        P = x.reshape(4, 7)
        data = 0.0
        for p in pairs:
            i, j = names.index(p.ref), names.index(p.query)
            K_r, K_q = cam.K.copy(), cam.K.copy()
            K_r[:2, :2] *= 1.0 + P[i, 0]
            K_q[:2, :2] *= 1.0 + P[j, 0]
            T = invert_pose(se3_exp_np(P[j, 1:])) @ p.T_traj @ se3_exp_np(P[i, 1:])
            r = sampson_residuals(p.xy_ref, p.xy_query, K_r, K_q, T)
            data += float(np.sum(np.sqrt(1.0 + r ** 2) - 1.0))
        return data + float(np.sum(prior_loss(P / sigma)))

    assert fit.cost == pytest.approx(objective(x_fit), rel=1e-9)
    # with the prior through soft_l1 the same parameters would cost 140 less
    assert objective(x_fit) - objective(x_fit, lambda u: np.sqrt(1.0 + u ** 2) - 1.0) > 120.0
    best = minimize(objective, x_fit, method="BFGS", options={"gtol": 1e-6, "maxiter": 200})
    assert objective(x_fit) - best.fun < 1e-4 * objective(x_fit)
    assert np.max(np.abs((best.x - x_fit).reshape(4, 7) / sigma)) < 0.05  # the same minimum, within 0.05 sigma


def _focal_pose_frames(a, seed: int = 7, n: int = 300, noise: float = 0.3, err_deg: float = 0.4, err_m: float = 0.004):
    """As :func:`_focal_frames` with fx and fy of frame ``i`` times ``1 + a[i]`` (``a [F, 2]``)
    apart, and the filed trajectory carrying a pose error per frame (``err_deg``, ``err_m``, the
    size of §3.38's HoloLens corrections): the matches are made with the true poses and focal
    lengths, the pairs hold the filed relative poses."""
    from nerfels.geometry.numpy_ops import relative_pose

    rng = np.random.default_rng(seed)
    nf = len(a)
    true = [_pose(rng.normal(0, 3.0, 3) + [0, 4.0 * i, 0], [0.04 * i, 0.01 * rng.normal(), 0.02 * i]) for i in range(nf)]
    filed = [T @ _pose(rng.normal(0, err_deg / math.sqrt(3), 3), rng.normal(0, err_m / math.sqrt(3), 3)) for T in true]
    pairs = []
    for i in range(nf):
        for j in range(i + 1, min(nf, i + 4)):
            T = relative_pose(true[i], true[j])
            (fxi, fyi), (fxj, fyj) = 495.0 * (1.0 + a[i]), 495.0 * (1.0 + a[j])
            rr = np.random.default_rng(seed * 1000 + i * 31 + j)
            obs = rr.uniform([2, 2], [W - 2, H - 2], (3 * n, 2))
            z = rr.uniform(1.5, 5.0, len(obs))
            P = np.stack([(obs[:, 0] - 270.0) / fxi, (obs[:, 1] - 170.0) / fyi, np.ones(len(obs))], 1) * z[:, None]
            Q = P @ T[:3, :3].T + T[:3, 3]
            q = np.stack([fxj * Q[:, 0] / Q[:, 2] + 270.0, fyj * Q[:, 1] / Q[:, 2] + 170.0], 1)
            ok = (Q[:, 2] > 0.2) & (q[:, 0] > 0) & (q[:, 0] < W) & (q[:, 1] > 0) & (q[:, 1] < H)
            sel = np.flatnonzero(ok)[:n]
            assert len(sel) > 80
            pairs.append(CalibPair(obs[sel] + rr.normal(0, noise, (len(sel), 2)),
                                   q[sel] + rr.normal(0, noise, (len(sel), 2)), relative_pose(filed[i], filed[j]),
                                   f"f{i}", f"f{j}"))
    return pairs


@pytest.mark.parametrize("focal", ["scale", "xy"])
def test_per_frame_focal_beside_the_pose_correction_is_recovered_and_predicts_held_out_pairs(focal):
    """§3.66: twelve frames each imaged with its own focal length (fx, fy +-0.3-0.7%: one scale,
    or fx and fy apart) AND carrying its own pose error (0.4 deg, 4 mm); 0.3 px noise.  The rigid
    correction with each frame's focal freed (``fit_frame_corrections(focal=...)``, the shared
    Gauss-Newton solve, a 1% prior), fitted on three quarters of the pairs, reads the planted
    scales (measured: within 0.31% / 0.51% (xy's fx), Pearson 0.99 / 0.96) and brings the other
    pairs' median chi2 to about the matches' noise (measured 9.6 / 13.1), where the rigid
    correction alone, absorbing the focal changes as pose, leaves 23 / 227.  With nothing planted
    but the pose errors every scale reads 1 within 0.13% and the held-out chi2 stays the rigid
    fit's (8.4 / 8.8 against 7.5)."""
    from nerfels.eval.gt_calibrate import evaluate_pair, fit_frame_corrections

    rng = np.random.default_rng(11)
    planted = rng.choice([-1.0, 1.0], (12, 2)) * rng.uniform(0.003, 0.007, (12, 2))
    if focal == "scale":
        planted[:, 1] = planted[:, 0]
    cam = CameraModel.from_K(K_FILE)
    names = [f"f{i}" for i in range(12)]
    for a, nothing in ((planted, False), (np.zeros((12, 2)), True)):
        pairs = _focal_pose_frames(a)
        held = [p for k, p in enumerate(pairs) if k % 4 == 1]
        fit_set = [p for k, p in enumerate(pairs) if k % 4 != 1]
        assert np.median([evaluate_pair(p, cam).chi2 for p in held]) > 1000
        rigid = fit_frame_corrections(fit_set, cam)
        assert rigid.focal is None and rigid.camera is None
        ff = fit_frame_corrections(fit_set, cam, focal=focal, prior_focal=0.01)
        assert ff.status.startswith("converged") and ff.camera is cam
        fitted = np.array([ff.focal[n] for n in names])
        chi_rigid = np.median([evaluate_pair(rigid.corrected(p), cam).chi2 for p in held])
        chi_focal = np.median([evaluate_pair(ff.corrected(p), ff.camera).chi2 for p in held])
        if nothing:
            assert np.abs(fitted).max() < 2e-3  # measured 0.13%: 1 within the noise
            assert chi_focal < 12.0 and chi_rigid < 10.0  # measured 8.4 / 8.8 and 7.5
            continue
        if focal == "scale":
            assert np.array_equal(fitted[:, 0], fitted[:, 1])
        for k in range(2 if focal == "xy" else 1):
            assert np.abs(fitted[:, k] - a[:, k]).max() < (6e-3 if focal == "xy" else 4e-3)
            assert np.corrcoef(fitted[:, k], a[:, k])[0, 1] > 0.93
        assert chi_focal < 16.0  # measured 9.6 (scale), 13.1 (xy)
        assert chi_rigid > 1.7 * chi_focal  # measured 23 against 9.6; 227 against 13.1
    # the rescaling of a held-out pair's keypoints is the pinhole's, fx and fy apart
    from nerfels.eval.gt_calibrate import rescale_keypoints_xy

    xy = np.array([[270.0 + 49.5, 170.0 - 99.0]])
    assert np.allclose(rescale_keypoints_xy(xy, np.array([0.1, 0.0]), cam), [[270.0 + 45.0, 170.0 - 99.0]])
