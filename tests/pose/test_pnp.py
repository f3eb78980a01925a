"""PnP + RANSAC against sampled ground truth, degenerate inputs and solver failures."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import nerfels.pose.pnp as pnp_mod
from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.pose.pnp import PnPConfig, estimate_pnp, reprojection_errors

W, H = 640, 480
# Deliberately off-centre and anisotropic so a half-pixel or fx/fy mix-up would show.
K = np.array([[525.0, 0.0, 319.5], [0.0, 520.0, 241.25], [0.0, 0.0, 1.0]])
SOLVERS = ["poselib", "opencv"]


def project(T: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``[M, 2]`` of reference points ``X [M, 3]`` in the camera ``T [4, 4]``, and z."""
    p = X @ T[:3, :3].T + T[:3, 3]
    uv = p @ K.T
    return uv[:, :2] / uv[:, 2:], p[:, 2]


def sample_problem(
    rng: np.random.Generator, n: int = 200, noise_px: float = 1.0, outlier_ratio: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A random pose and ``n`` matches visible in both cameras.

    Returns ``(T_query_ref [4, 4], X_ref [n, 3], xy_query [n, 2], is_outlier [n])``.
    Points are sampled inside the reference frustum at 1-6 m; the query camera is the
    reference moved by up to 0.6 m and rotated by up to 25 degrees; only points in
    front of and inside the query image are kept.
    """
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) / np.sqrt(3) * np.radians(rng.uniform(5, 25))).as_matrix()
    T[:3, 3] = rng.uniform(-0.6, 0.6, 3)
    X = np.zeros((0, 3))
    while len(X) < n:
        uv = rng.uniform([0, 0], [W - 1, H - 1], (4 * n, 2))
        z = rng.uniform(1.0, 6.0, 4 * n)
        cand = np.concatenate([uv, np.ones((4 * n, 1))], -1) @ np.linalg.inv(K).T * z[:, None]
        xy, zq = project(T, cand)
        keep = (zq > 0.5) & (xy[:, 0] >= 0) & (xy[:, 0] <= W - 1) & (xy[:, 1] >= 0) & (xy[:, 1] <= H - 1)
        X = np.concatenate([X, cand[keep]])[:n]
    xy, _ = project(T, X)
    xy = xy + rng.normal(0, noise_px, xy.shape)
    is_out = np.zeros(n, bool)
    is_out[rng.permutation(n)[: int(round(outlier_ratio * n))]] = True
    xy[is_out] = rng.uniform([0, 0], [W - 1, H - 1], (int(is_out.sum()), 2))
    return T, X, xy, is_out


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("outlier_ratio", [0.3, 0.6])
def test_sampled_ground_truth(solver, outlier_ratio):
    """30 random problems, 1 px noise: median rotation error < 0.2 deg, inliers found."""
    rng = np.random.default_rng(42)
    r_errs, t_errs, recall, false_pos = [], [], [], []
    for trial in range(30):
        T_gt, X, xy, is_out = sample_problem(rng, outlier_ratio=outlier_ratio)
        res = estimate_pnp(X, xy, K, W, H, PnPConfig(solver=solver, seed=trial))
        assert res.status == "ok", res.reason
        assert res.solver == solver
        assert res.T_query_ref.shape == (4, 4) and np.all(np.isfinite(res.T_query_ref))
        t_err, r_err = pose_errors_np(res.T_query_ref, T_gt)
        r_errs.append(r_err)
        t_errs.append(t_err)
        assert res.inliers.shape == (len(X),) and res.inliers.dtype == bool
        assert res.n_inliers == res.inliers.sum() and res.n_matches == len(X)
        recall.append(res.inliers[~is_out].mean())
        false_pos.append(res.inliers[is_out].mean())
    assert np.median(r_errs) < 0.2, r_errs
    assert np.max(r_errs) < 1.0, r_errs
    assert np.median(t_errs) < 0.02, t_errs
    # 4 px threshold at 1 px noise keeps ~99.97 % of true inliers (Rayleigh tail exp(-8)).
    assert np.mean(recall) > 0.99
    # A random point lands within 4 px of its projection with probability ~ pi 16 / (640 480).
    assert np.mean(false_pos) < 0.01


@pytest.mark.parametrize("solver", SOLVERS)
def test_exact_projection_recovers_pose(solver):
    """Noise-free projections with K's pixel-centre convention give the pose to ~1e-6.

    This pins both solvers' pixel convention to ours: a half-pixel shift in ``cx``
    would leave ~1e-3 rad of rotation/translation error at these depths.
    """
    rng = np.random.default_rng(7)
    for _ in range(5):
        T_gt, X, xy, _ = sample_problem(rng, n=60, noise_px=0.0)
        res = estimate_pnp(X, xy, K, W, H, PnPConfig(solver=solver))
        assert res.status == "ok", res.reason
        np.testing.assert_allclose(res.T_query_ref, T_gt, atol=1e-6)
        assert res.n_inliers == 60
        assert reprojection_errors(res.T_query_ref, X, xy, K).max() < 1e-4


def test_poselib_pinhole_projection_matches_K():
    """poselib's PINHOLE model is u = fx x / z + cx: no half-pixel offset (docs/conventions.md)."""
    import poselib

    cam = poselib.Camera("PINHOLE", [K[0, 0], K[1, 1], K[0, 2], K[1, 2]], W, H)
    X = np.array([[0.0, 0.0, 1.0], [0.3, -0.2, 2.0]])
    uv = K @ X.T
    projected = np.asarray(cam.project(X[:, :2] / X[:, 2:]))  # takes normalised (x/z, y/z)
    np.testing.assert_allclose(projected, (uv[:2] / uv[2]).T, atol=1e-12)
    np.testing.assert_allclose(projected[0], [K[0, 2], K[1, 2]], atol=1e-12)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("seed", [11, 2**31, 2**32 - 1])  # any crc32 value is a valid seed
def test_fixed_seed_is_deterministic(solver, seed):
    T_gt, X, xy, _ = sample_problem(np.random.default_rng(3), outlier_ratio=0.6)
    a = estimate_pnp(X, xy, K, W, H, PnPConfig(solver=solver, seed=seed))
    b = estimate_pnp(X, xy, K, W, H, PnPConfig(solver=solver, seed=seed))
    assert a.ok, a.reason
    np.testing.assert_array_equal(a.T_query_ref, b.T_query_ref)
    np.testing.assert_array_equal(a.inliers, b.inliers)


def test_refinement_off_still_accurate_and_refinement_helps():
    """Without LM the RANSAC model is worse than with it (poselib: 'refine=False')."""
    rng = np.random.default_rng(5)
    errs = {True: [], False: []}
    for trial in range(10):
        T_gt, X, xy, _ = sample_problem(rng, noise_px=1.0, outlier_ratio=0.3)
        for refine in (True, False):
            res = estimate_pnp(X, xy, K, W, H, PnPConfig(refine=refine, seed=trial))
            assert res.ok
            errs[refine].append(pose_errors_np(res.T_query_ref, T_gt)[1])
    assert np.median(errs[False]) < 0.5
    assert np.median(errs[True]) <= np.median(errs[False])


@pytest.mark.parametrize("solver", SOLVERS)
def test_too_few_matches_fail(solver):
    T_gt, X, xy, _ = sample_problem(np.random.default_rng(0), n=5, noise_px=0.0)
    res = estimate_pnp(X, xy, K, W, H, PnPConfig(solver=solver))
    assert res.status == "failed" and res.T_query_ref is None
    assert "too few matches: 5 usable of 5" in res.reason
    assert res.inliers.shape == (5,) and not res.inliers.any() and res.n_inliers == 0
    empty = estimate_pnp(np.zeros((0, 3)), np.zeros((0, 2)), K, W, H, PnPConfig(solver=solver))
    assert empty.status == "failed" and "too few matches" in empty.reason


def test_non_finite_rows_are_excluded():
    T_gt, X, xy, _ = sample_problem(np.random.default_rng(1), n=50, noise_px=0.0)
    X[:3] = np.nan
    xy[3:5] = np.inf
    res = estimate_pnp(X, xy, K, W, H)
    assert res.ok and res.n_matches == 50 and res.n_inliers == 45
    assert not res.inliers[:5].any() and res.inliers[5:].all()
    np.testing.assert_allclose(res.T_query_ref, T_gt, atol=1e-6)
    # Only 5 finite rows left: too few.
    X[10:] = np.nan
    res = estimate_pnp(X, xy, K, W, H)
    assert res.status == "failed" and "5 usable of 50" in res.reason


@pytest.mark.parametrize("solver", SOLVERS)
def test_degenerate_configurations_fail(solver):
    rng = np.random.default_rng(2)
    T_gt = np.eye(4)
    T_gt[:3, 3] = [0.2, 0.0, 0.1]
    # All 3D points on one line.
    s = rng.uniform(-1, 1, 40)[:, None]
    X_line = np.array([0.0, 0.0, 3.0]) + s * np.array([1.0, 0.5, 0.2])
    xy_line, _ = project(T_gt, X_line)
    res = estimate_pnp(X_line, xy_line, K, W, H, PnPConfig(solver=solver))
    assert res.status == "failed" and "degenerate" in res.reason
    # Collinear 2D points too (a line through the camera centre) are degenerate.
    res = estimate_pnp(X_line, np.stack([np.linspace(10, 600, 40), np.full(40, 100.0)], -1), K, W, H)
    assert res.status == "failed" and "query keypoints span too small an area" in res.reason
    # All 2D points inside a 1-pixel area.
    X = rng.uniform([-1, -1, 2], [1, 1, 4], (40, 3))
    xy_tiny = np.array([300.0, 200.0]) + rng.uniform(0, 1, (40, 2))
    res = estimate_pnp(X, xy_tiny, K, W, H, PnPConfig(solver=solver))
    assert res.status == "failed" and "query keypoints span too small an area" in res.reason
    # All 3D points the same point.
    res = estimate_pnp(np.tile([0.1, 0.2, 3.0], (40, 1)), rng.uniform(0, 400, (40, 2)), K, W, H)
    assert res.status == "failed" and "collinear or coincident" in res.reason


@pytest.mark.parametrize("solver", SOLVERS)
def test_pure_outliers_fail_with_too_few_inliers(solver):
    rng = np.random.default_rng(4)
    X = rng.uniform([-1, -1, 2], [1, 1, 4], (80, 3))
    xy = rng.uniform([0, 0], [W - 1, H - 1], (80, 2))
    res = estimate_pnp(X, xy, K, W, H, PnPConfig(solver=solver, min_inliers=20))
    assert res.status == "failed" and res.T_query_ref is None
    assert "too few inliers" in res.reason and "min_inliers=20" in res.reason
    assert not res.inliers.any()


def test_solver_exception_and_bad_output_become_failures(monkeypatch):
    T_gt, X, xy, _ = sample_problem(np.random.default_rng(6), n=40, noise_px=0.0)

    def boom(*args, **kwargs):
        raise RuntimeError("internal solver error")

    monkeypatch.setattr(pnp_mod, "_solve_poselib", boom)
    res = estimate_pnp(X, xy, K, W, H)
    assert res.status == "failed" and res.T_query_ref is None
    assert res.reason == "poselib solver failed: RuntimeError: internal solver error"

    monkeypatch.setattr(pnp_mod, "_solve_poselib", lambda *a, **k: (np.full((4, 4), np.nan), 3))
    res = estimate_pnp(X, xy, K, W, H)
    assert res.status == "failed" and "invalid pose" in res.reason and "nan" in res.reason

    skewed = T_gt.copy()
    skewed[:3, :3] *= 1.1
    monkeypatch.setattr(pnp_mod, "_solve_poselib", lambda *a, **k: (skewed, 3))
    res = estimate_pnp(X, xy, K, W, H)
    assert res.status == "failed" and "not orthonormal" in res.reason


def test_falls_back_to_opencv_without_poselib(monkeypatch):
    monkeypatch.setattr(pnp_mod, "HAVE_POSELIB", False)
    T_gt, X, xy, _ = sample_problem(np.random.default_rng(8), n=60, noise_px=0.0)
    config = PnPConfig(solver="poselib")
    assert config.effective_solver == "opencv"
    res = estimate_pnp(X, xy, K, W, H, config)
    assert res.ok and res.solver == "opencv"
    np.testing.assert_allclose(res.T_query_ref, T_gt, atol=1e-6)


def test_reprojection_errors_behind_camera_is_inf():
    T = np.eye(4)
    X = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, -2.0], [0.2, 0.1, 1.0]])
    xy = np.array([[319.5, 241.25], [319.5, 241.25], [319.5 + 105.0 + 3.0, 241.25 + 52.0 + 4.0]])
    np.testing.assert_allclose(reprojection_errors(T, X, xy, K), [0.0, np.inf, 5.0])


def test_config_validation():
    with pytest.raises(ConfigError, match="solver"):
        PnPConfig(solver="ransac")
    with pytest.raises(ConfigError, match="ransac_px"):
        PnPConfig(ransac_px=0)
    with pytest.raises(ConfigError, match="confidence"):
        PnPConfig(confidence=1.0)
    with pytest.raises(ConfigError, match="min_matches"):
        PnPConfig(min_matches=3)
    with pytest.raises(ValueError, match=r"xy_query must have shape \[4, 2\]"):
        estimate_pnp(np.zeros((4, 3)), np.zeros((3, 2)), K, W, H)
