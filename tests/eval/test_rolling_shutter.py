"""The rolling-shutter model of the ground truth (nerfels.eval.rolling_shutter): a synthetic
trajectory imaged by a rolling-shutter camera with a planted readout time is recovered, a
global-shutter one reads 0, the per-match relative poses against a per-match loop over
gt_check's trajectory re-reading, and tau = 0 reproduces gt_check's floor."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.eval.gt_check import epipolar_floor, se3_exp_np, shifted_trajectory
from nerfels.eval.rolling_shutter import (fit_tau, local_motion, make_pair, rs_floor, rs_relative_poses,
                                          rs_sampson_residuals, se3_exp_batch)
from nerfels.geometry.numpy_ops import invert_pose, relative_pose

K = np.array([[495.0, 0.0, 270.0], [0.0, 495.0, 170.0], [0.0, 0.0, 1.0]])
SIZE = (540, 360)
# HoloLens-like motion: ~3.7 deg and ~7 cm per frame number, with acceleration
A_TW = np.array([0.045, -0.05, 0.02, 0.05, 0.01, -0.05])
B_TW = np.array([-0.002, 0.003, 0.001, 0.002, -0.003, 0.001])
TIMES = np.arange(0.0, 24.0, 2.0)  # samples every second frame number


def _true_pose(t: float) -> np.ndarray:  # T_world_cam(t), a smooth curve
    return se3_exp_np(A_TW * t + B_TW * t * t)


def _rs_image(X: np.ndarray, t_f: float, tau: float, v0: float) -> np.ndarray:  # [N, 3] world -> [N, 2] px
    """Rolling-shutter projection: the row v is exposed at t_f + tau (v - v0) / H; solved per
    point by fixed-point iteration on v (contracting for |tau| below a frame)."""
    v = np.full(len(X), v0)
    for _ in range(60):
        uv = np.empty((len(X), 2))
        for i, (x, vi) in enumerate(zip(X, v)):
            T = invert_pose(_true_pose(t_f + tau * (vi - v0) / SIZE[1]))
            p = T[:3, :3] @ x + T[:3, 3]
            uv[i] = K[0, 0] * p[0] / p[2] + K[0, 2], K[1, 1] * p[1] / p[2] + K[1, 2]
        if np.max(np.abs(uv[:, 1] - v)) < 1e-9:
            break
        v = uv[:, 1]
    return uv


def _scene(rng, tau, noise, pairs=((4.0, 8.0), (10.0, 12.0), (14.0, 20.0), (6.0, 16.0)), n=120):
    poses = np.stack([_true_pose(t) for t in TIMES])
    names = [f"{int(t):05d}" for t in TIMES]
    out = []
    for tr, tq in pairs:
        # points in front of both frames: lifted from the reference's centre pose
        uv = rng.uniform([20, 20], [520, 340], (n, 2))
        z = rng.uniform(1.5, 5.0, n)
        pc = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * z, (uv[:, 1] - K[1, 2]) / K[1, 1] * z, z], 1)
        X = pc @ _true_pose(tr)[:3, :3].T + _true_pose(tr)[:3, 3]
        xr = _rs_image(X, tr, tau, SIZE[1] / 2) + rng.normal(0, noise, (n, 2))
        xq = _rs_image(X, tq, tau, SIZE[1] / 2) + rng.normal(0, noise, (n, 2))
        out.append(make_pair(xr, xq, K, K, TIMES, poses, names, f"{int(tr):05d}", f"{int(tq):05d}", SIZE))
    return out


def test_se3_exp_batch_matches_the_single_exp():
    rng = np.random.default_rng(0)
    xi = np.concatenate([rng.normal(size=(20, 6)) * s for s in (1e-9, 1e-5, 1e-3, 0.5, 2.0)])
    T = se3_exp_batch(xi)
    for x, Tb in zip(xi, T):
        assert np.allclose(Tb, se3_exp_np(x), atol=1e-12)


def test_local_motion_is_shifted_trajectory():
    poses = np.stack([_true_pose(t) for t in TIMES])
    for k in (0, 3, len(TIMES) - 1):
        m = local_motion(TIMES, poses, k)
        for d in (-0.4, 0.13, 0.5):
            ref = shifted_trajectory(TIMES, poses, d)[k]
            assert np.allclose(m.T @ se3_exp_np(m.twist(np.array([d]))[0]), ref, atol=1e-12)
    # second-order exact: the local quadratic against the true curve within a fraction of a frame
    m = local_motion(TIMES, poses, 5)
    for d in (-0.3, 0.3):
        err = np.abs(m.T @ se3_exp_np(m.twist(np.array([d]))[0]) - _true_pose(TIMES[5] + d)).max()
        assert err < 2e-4


def test_per_match_relative_poses_against_a_loop():
    rng = np.random.default_rng(1)
    p = _scene(rng, 0.3, 0.0, pairs=((4.0, 10.0),), n=15)[0]
    poses = np.stack([_true_pose(t) for t in TIMES])
    iref, iq = 2, 5
    tau, v0, off = 0.37, 100.0, 0.02
    Ts = rs_relative_poses(p, tau, v0, off)
    for i in range(len(p.xy_ref)):
        dr = off + tau * (p.xy_ref[i, 1] - v0) / SIZE[1]
        dq = off + tau * (p.xy_query[i, 1] - v0) / SIZE[1]
        ref = relative_pose(shifted_trajectory(TIMES, poses, dr)[iref], shifted_trajectory(TIMES, poses, dq)[iq])
        assert np.allclose(Ts[i], ref, atol=1e-12)
    # tau = 0, offset = 0: every match sees the truth
    assert np.allclose(rs_relative_poses(p, 0.0, v0), p.T_gt[None], atol=1e-14)


def test_exact_rs_matches_have_zero_residual_at_the_planted_tau():
    rng = np.random.default_rng(2)
    for p in _scene(rng, 0.3, 0.0, n=40):
        r = rs_sampson_residuals(p, 0.3, SIZE[1] / 2)
        r0 = rs_sampson_residuals(p, 0.0, SIZE[1] / 2)
        assert np.abs(r).max() < 0.02  # the local quadratic's error only
        assert np.median(np.abs(r0)) > 10 * np.median(np.abs(r))


@pytest.mark.parametrize("tau", [0.3, 0.0])
def test_fit_recovers_planted_tau(tau):
    rng = np.random.default_rng(3)
    pairs = _scene(rng, tau, 0.3)
    fit = fit_tau(pairs, "centre")
    # 0.3 px noise over 480 matches: the formal sigma is ~0.003 frames (seed 3 reads 0.307 and 0.007)
    assert fit.sigma_tau < 0.01
    assert abs(fit.tau - tau) < max(4 * fit.sigma_tau, 0.005)
    assert fit.scale_px == pytest.approx(0.3, rel=0.25)
    # a free reference row (an offset common to all rows fitted too) reads the same tau and no offset
    free = fit_tau(pairs, "free")
    assert abs(free.tau - tau) < max(4 * free.sigma_tau, 0.005)
    assert abs(free.offset) < max(4 * free.sigma_offset, 0.003)


def test_rs_floor_at_zero_tau_is_gt_check_floor_and_planted_tau_is_consistent():
    rng = np.random.default_rng(4)
    pairs = _scene(rng, 0.3, 0.3, pairs=((4.0, 10.0),), n=150)
    p = pairs[0]
    fit0, fl0 = rs_floor(p, 0.0, SIZE[1] / 2)
    fit_ref, fl_ref = epipolar_floor(p.xy_ref, p.xy_query, K, K, p.T_gt, {"gt": p.T_gt})
    assert np.allclose(fit0.T, fit_ref.T, atol=1e-9)
    assert fl0.chi2 == pytest.approx(fl_ref["gt"].chi2, rel=1e-6)
    # global-shutter model of rolling-shutter data: the truth is contradicted; at the planted tau it is not
    _, fl = rs_floor(p, 0.3, SIZE[1] / 2)
    assert fl0.chi2 > 50
    assert fl.chi2 < 20
    assert fl.median_px < 0.5 * fl0.median_px


def _collect_file(path, pairs, rng_pairs):
    """A ``scripts/gt_floor.py collect``-shaped file of the synthetic pairs (the fields gt_rolling reads)."""
    poses = np.stack([_true_pose(t) for t in TIMES])
    rows = {}
    for k, p in enumerate(pairs):
        pre = f"p{k}_"
        rows.update({pre + "xy_ref": p.xy_ref, pre + "xy_query": p.xy_query, pre + "K_ref": K, pre + "K_query": K,
                     pre + "T_gt": p.T_gt, pre + "T_pnp": p.T_gt, pre + "names": np.array([p.ref, p.query])})
    np.savez(path, n=len(pairs), dataset="synthetic", names=np.array([f"{int(t):05d}" for t in TIMES]),
             times=TIMES, poses=poses, **rows)
    return str(path)


def test_gt_rolling_split_recovers_tau_on_held_out_pairs(tmp_path, capsys):
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
    import gt_rolling

    rng = np.random.default_rng(5)
    calib = _collect_file(tmp_path / "c.npz", _scene(rng, 0.3, 0.3, pairs=((2.0, 6.0), (4.0, 8.0), (2.0, 8.0)), n=80), rng)
    held = _collect_file(tmp_path / "h.npz", _scene(rng, 0.3, 0.3, pairs=((10.0, 14.0), (16.0, 20.0)), n=80), rng)
    out = tmp_path / "s.json"
    assert gt_rolling.main(["split", calib, held, "--size", "540,360", "--bootstrap", "0", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["n_calib"] == 3  # no frame shared with the held-out pairs
    centre = d["fits"][0]
    assert centre["mode"] == "centre" and abs(centre["tau"] - 0.3) < max(4 * centre["sigma_tau"], 0.01)
    gs, rs = d["held_out"][0], d["held_out"][1]
    assert gs["tau"] == 0.0 and rs["tau"] == centre["tau"]
    # on the held-out pairs the truth under the fitted tau agrees with the matches; global shutter does not
    assert gs["over_95"] == 2 and rs["over_95"] == 0
    assert rs["median_px"] < 0.5 * gs["median_px"]
    # a shared frame moves a calibration pair out
    shared = _collect_file(tmp_path / "x.npz", _scene(rng, 0.3, 0.3, pairs=((10.0, 12.0), (2.0, 4.0)), n=30), rng)
    assert gt_rolling.main(["split", shared, held, "--size", "540,360", "--bootstrap", "0",
                            "--json", str(out)]) == 0
    assert json.loads(out.read_text())["n_calib"] == 1


def test_gt_rolling_pnp_rows_model_recovers_the_truth(tmp_path, capsys):
    """Exact rolling-shutter data (tau = 0.3): the reprojection optimum with both frames' rows
    modelled (the trajectory's velocities) is the truth; the global-shutter one is not."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
    import gt_rolling

    rng = np.random.default_rng(6)
    tau, v0 = 0.3, SIZE[1] / 2
    poses = np.stack([_true_pose(t) for t in TIMES])
    rows = {}
    for k, (tr, tq) in enumerate(((4.0, 8.0), (10.0, 14.0))):
        uv = rng.uniform([20, 20], [520, 340], (60, 2))
        z = rng.uniform(1.5, 5.0, 60)
        pc = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * z, (uv[:, 1] - K[1, 2]) / K[1, 1] * z, z], 1)
        X = pc @ _true_pose(tr)[:3, :3].T + _true_pose(tr)[:3, 3]
        xr, xq = _rs_image(X, tr, tau, v0), _rs_image(X, tq, tau, v0)
        # the reference depth's points: in the reference camera at each point's own row time
        P = np.stack([(invert_pose(_true_pose(tr + tau * (v - v0) / SIZE[1])) @ np.r_[x, 1.0])[:3]
                      for x, v in zip(X, xr[:, 1])])
        T_gt = relative_pose(_true_pose(tr), _true_pose(tq))
        pre = f"p{k}_"
        rows.update({pre + "xy_ref": xr, pre + "xy_query": xq, pre + "points": P, pre + "K_ref": K, pre + "K_query": K,
                     pre + "T_gt": T_gt, pre + "T_pnp": T_gt, pre + "names": np.array([f"{int(tr):05d}", f"{int(tq):05d}"])})
    path = tmp_path / "p.npz"
    np.savez(path, n=2, dataset="synthetic", names=np.array([f"{int(t):05d}" for t in TIMES]), times=TIMES,
             poses=poses, **rows)
    out = tmp_path / "p.json"
    assert gt_rolling.main(["pnp", str(path), "--tau", "0.3", "--size", "540,360", "--json", str(out)]) == 0
    for r in json.loads(out.read_text()):
        assert r["gs"][1] > 0.03 and r["gs"][0] > 0.005  # global shutter: ~0.05-0.1 deg and ~1 cm off (seed 6)
        assert r["both_known"][1] < 0.01 and r["both_known"][0] < 1e-3  # the model: the truth (local-quadratic error)
        assert r["both_known"][1] < 0.2 * r["gs"][1]
        assert r["both_estimated"][1] < 0.05  # exact data: the velocity is identifiable too


def test_frame_offsets_recover_planted_timing_errors():
    """Each frame's truth read at t_f + delta_f: matches imaged at the true times, the file's
    poses the trajectory's samples; the per-frame fit over pairs sharing frames finds delta_f."""
    from nerfels.eval.rolling_shutter import fit_frame_offsets

    rng = np.random.default_rng(7)
    delta = {t: d for t, d in zip(TIMES, rng.normal(0, 0.08, len(TIMES)))}
    poses = np.stack([_true_pose(t) for t in TIMES])
    names = [f"{int(t):05d}" for t in TIMES]
    pairs = []
    for tr, tq in ((2.0, 6.0), (4.0, 8.0), (6.0, 10.0), (2.0, 10.0), (4.0, 6.0), (8.0, 2.0)):
        uv = rng.uniform([20, 20], [520, 340], (100, 2))
        z = rng.uniform(1.5, 5.0, 100)
        pc = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * z, (uv[:, 1] - K[1, 2]) / K[1, 1] * z, z], 1)
        Tr, Tq = _true_pose(tr + delta[tr]), _true_pose(tq + delta[tq])  # the cameras' true times
        X = pc @ Tr[:3, :3].T + Tr[:3, 3]
        xr = uv + rng.normal(0, 0.3, uv.shape)
        Pq = (X - Tq[:3, 3]) @ Tq[:3, :3]
        xq = np.stack([K[0, 0] * Pq[:, 0] / Pq[:, 2] + K[0, 2], K[1, 1] * Pq[:, 1] / Pq[:, 2] + K[1, 2]], 1)
        xq = xq + rng.normal(0, 0.3, xq.shape)
        pairs.append(make_pair(xr, xq, K, K, TIMES, poses, names, f"{int(tr):05d}", f"{int(tq):05d}", SIZE))
    offs = fit_frame_offsets(pairs, prior_frames=0.2)
    for name, d in offs.items():
        assert abs(d - delta[float(name)]) < 0.01, (name, d, delta[float(name)])
    # and at the fitted offsets the truth agrees with the matches
    r0 = np.concatenate([rs_sampson_residuals(p, 0.0, 180.0) for p in pairs])
    r1 = np.concatenate([rs_sampson_residuals(p, 0.0, 180.0, offs[p.ref], None, "rows", offs[p.query]) for p in pairs])
    assert np.median(np.abs(r1)) < 0.25 and np.median(np.abs(r0)) > 2 * np.median(np.abs(r1))  # seed 7: 0.19 and 0.52
