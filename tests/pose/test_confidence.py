"""The confidence test after RANSAC (``nerfels.pose.confidence``) on synthetic
correspondences with exact ground truth: a well-supported pose passes with its criteria
values computed independently here; few inliers, inliers clustered in one corner,
matches behind the camera and two equally supported poses fail with the reason naming
the criterion; the geometry helpers against closed forms and scipy."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.pose.confidence import (ConfidenceConfig, PoseConfidence, behind_fraction, convex_hull_area,
                                     describe_confidence, far_pose_support, grid_coverage, measure_confidence,
                                     occupied_cells, rotation_angle_deg, rotation_std_deg, soft_support,
                                     support_scale)
from nerfels.pose.pnp import PnPConfig, estimate_pnp

from .test_pnp import H, K, W, project, sample_problem

SOLVERS = ["poselib", "opencv"]
DEFAULT = ConfidenceConfig()
REAL = ConfidenceConfig(max_ambiguity=0.85)  # the threshold measured on real pairs (docs/results.md §7.4)


def _pose(deg: float, axis, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(deg) * np.asarray(axis, float) / np.linalg.norm(axis)).as_matrix()
    T[:3, 3] = t
    return T


def _points_seen_at(T: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:  # [N, 2], [N] -> [N, 3]
    """Reference-camera points that the query camera ``T`` (``T_query_ref``) sees at pixels
    ``uv`` with depths ``z``."""
    p_query = np.concatenate([uv, np.ones((len(uv), 1))], -1) @ np.linalg.inv(K).T * z[:, None]
    T_inv = np.linalg.inv(T)
    return p_query @ T_inv[:3, :3].T + T_inv[:3, 3]


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_well_supported_pose_passes_with_its_criteria_values(solver):
    rng = np.random.default_rng(11)
    T_gt, X, xy, is_out = sample_problem(rng, n=300, noise_px=0.5, outlier_ratio=0.3)
    res = estimate_pnp(X, xy, K, W, H, PnPConfig(solver=solver))
    assert res.ok, res.reason
    t_err, r_err = pose_errors_np(res.T_query_ref, T_gt)
    assert r_err < 0.2 and t_err < 0.02
    c = res.confidence
    assert isinstance(c, PoseConfidence)
    inl = res.inliers
    assert c.n_inliers == res.n_inliers == inl.sum() and c.n_usable == 300
    assert c.inlier_ratio == pytest.approx(inl.sum() / 300)
    assert 0.68 <= c.inlier_ratio <= 0.72  # the true inliers, and a chance outlier or two
    # Independent computations: scipy's hull, the cells counted by a double loop.
    assert c.hull_fraction == pytest.approx(ConvexHull(xy[inl]).volume / (W * H), rel=1e-12)
    cells = {(int((u + 0.5) // (W / DEFAULT.grid_cols)), int((v + 0.5) // (H / DEFAULT.grid_rows))) for u, v in xy[inl]}
    assert c.cells == len(cells) and c.grid_cells == DEFAULT.grid_cols * DEFAULT.grid_rows == 48
    assert c.coverage == len(cells) / 48
    assert c.behind_fraction == 0.0
    # The second hypothesis only finds chance consensus among the 90 outliers.
    assert c.second_inliers is not None and c.second_inliers < 10 and c.margin > 20
    assert DEFAULT.check(c) == ""


@pytest.mark.parametrize("solver", SOLVERS)
def test_few_inliers_fail_by_name(solver):
    """Exact matches that RANSAC finds, but fewer than ``min_inliers`` among many outliers."""
    rng = np.random.default_rng(12)
    n_true, n_out = DEFAULT.min_inliers - 1, 10
    T_gt, X, xy, _ = sample_problem(rng, n=n_true, noise_px=0.0)
    X_out = rng.uniform([-2, -1.5, 1], [2, 1.5, 6], (n_out, 3))
    xy_out = rng.uniform([0, 0], [W - 1, H - 1], (n_out, 2))
    res = estimate_pnp(np.concatenate([X, X_out]), np.concatenate([xy, xy_out]), K, W, H,
                       PnPConfig(solver=solver, min_inliers=4))
    assert res.status == "failed" and res.T_query_ref is None and not res.inliers.any()
    assert res.reason.startswith(f"low confidence: {n_true} of {n_true + n_out} inliers")
    assert f"needs at least {DEFAULT.min_inliers} inliers (accept_min_inliers)" in res.reason
    # The failed pose still says why, by numbers.
    assert res.confidence.n_inliers == n_true
    # With the test off, the same pose is accepted.
    off = estimate_pnp(np.concatenate([X, X_out]), np.concatenate([xy, xy_out]), K, W, H,
                       PnPConfig(solver=solver, min_inliers=4, accept=ConfidenceConfig(enabled=False)))
    assert off.ok and off.n_inliers == n_true and pose_errors_np(off.T_query_ref, T_gt)[1] < 1e-4


@pytest.mark.parametrize("solver", SOLVERS)
def test_inliers_clustered_in_one_corner_fail_by_name(solver):
    """Many exact inliers, all in a 48 x 40 px corner of the query image."""
    rng = np.random.default_rng(13)
    T_gt = _pose(8.0, [0.3, 1.0, 0.1], [0.2, -0.05, 0.1])
    uv = rng.uniform([2, 2], [50, 42], (150, 2))
    X = _points_seen_at(T_gt, uv, rng.uniform(1.5, 4.0, 150))
    res = estimate_pnp(X, uv, K, W, H, PnPConfig(solver=solver))
    assert res.status == "failed"
    hull = ConvexHull(uv).volume / (W * H)
    assert res.reason.startswith(f"low confidence: 150 of 150 inliers (100%), spread over {hull:.1%} of the "
                                 f"image (1 of 48 grid cells)")
    assert ("needs inliers in at least 4 of the 8x6 grid cells (accept_min_cells), an inlier hull of at least "
            "2% of the image (accept_min_hull_fraction)") in res.reason
    assert "accept_min_inliers" not in res.reason and "accept_min_inlier_ratio" not in res.reason
    assert res.confidence.cells == 1 and res.confidence.hull_fraction == pytest.approx(hull)
    # The same inliers over the whole image pass.
    uv_all = rng.uniform([0, 0], [W - 1, H - 1], (150, 2))
    res = estimate_pnp(_points_seen_at(T_gt, uv_all, rng.uniform(1.5, 4.0, 150)), uv_all, K, W, H,
                       PnPConfig(solver=solver))
    assert res.ok and res.confidence.cells >= 40 and pose_errors_np(res.T_query_ref, T_gt)[1] < 1e-4


@pytest.mark.parametrize("solver", SOLVERS)
def test_matches_behind_the_camera_fail_by_name(solver):
    """A correct pose with good inliers, while most matched points lie behind the query
    camera at that pose (e.g. depth from the wrong side of a mirror): cheirality."""
    rng = np.random.default_rng(14)
    T_gt, X, xy, _ = sample_problem(rng, n=60, noise_px=0.0)
    # 140 points behind the query camera, at pixels where they would be if mirrored.
    uv_b = rng.uniform([0, 0], [W - 1, H - 1], (140, 2))
    X_b = _points_seen_at(T_gt, uv_b, -rng.uniform(1.0, 4.0, 140))
    cfg = PnPConfig(solver=solver)  # the defaults: at most half of the matches behind the camera
    res = estimate_pnp(np.concatenate([X, X_b]), np.concatenate([xy, uv_b]), K, W, H, cfg)
    assert res.status == "failed"
    assert res.confidence.behind_fraction == pytest.approx(0.7)
    assert "70% of the matches behind the camera" in res.reason
    assert "needs at most 50% of the matches behind the camera (accept_max_behind_fraction)" in res.reason
    # Every inlier is in front of the camera (cheirality of each inlier, by construction).
    z = np.concatenate([X, X_b]) @ T_gt[2, :3] + T_gt[2, 3]
    off = estimate_pnp(np.concatenate([X, X_b]), np.concatenate([xy, uv_b]), K, W, H,
                       dataclasses.replace(cfg, accept=ConfidenceConfig(enabled=False)))
    assert off.ok and off.n_inliers == 60 and (z[off.inliers] > 0).all()


@pytest.mark.parametrize("solver", SOLVERS)
def test_two_equally_supported_poses_fail_on_the_margin(solver):
    """Half the matches agree with one pose, half with another 40 degrees away: whichever
    RANSAC returns, the second hypothesis has as many inliers."""
    rng = np.random.default_rng(15)
    T_a, X_a, xy_a, _ = sample_problem(rng, n=80, noise_px=0.0)
    T_b = _pose(40.0, [0.0, 1.0, 0.2], [0.5, 0.0, 0.3]) @ T_a
    uv_b = rng.uniform([0, 0], [W - 1, H - 1], (80, 2))
    X_b = _points_seen_at(T_b, uv_b, rng.uniform(1.5, 5.0, 80))
    cfg = PnPConfig(solver=solver, accept=dataclasses.replace(DEFAULT, min_inlier_ratio=0.0, min_margin=1.5))
    res = estimate_pnp(np.concatenate([X_a, X_b]), np.concatenate([xy_a, uv_b]), K, W, H, cfg)
    assert res.status == "failed"
    assert res.confidence.n_inliers == 80 and res.confidence.second_inliers == 80
    assert res.confidence.margin == pytest.approx(1.0)
    assert "1.0x the second-best pose's 80" in res.reason and "(accept_min_margin)" in res.reason
    # second_iterations=0: no second hypothesis, no margin criterion; the ambiguity alone
    # still fails the pose (the other pose, 40 degrees away, explains as many matches).
    cfg0 = dataclasses.replace(cfg, accept=dataclasses.replace(cfg.accept, second_iterations=0, max_ambiguity=0.85))
    res0 = estimate_pnp(np.concatenate([X_a, X_b]), np.concatenate([xy_a, uv_b]), K, W, H, cfg0)
    assert res0.status == "failed" and res0.confidence.second_inliers is None and res0.confidence.margin == np.inf
    assert res0.confidence.ambiguity == pytest.approx(1.0, abs=0.02)
    assert "(accept_max_ambiguity)" in res0.reason and "accept_min_margin" not in res0.reason
    # Neither criterion: ok.
    cfg00 = dataclasses.replace(cfg0, accept=dataclasses.replace(cfg0.accept, ambiguity_trials=0))
    res00 = estimate_pnp(np.concatenate([X_a, X_b]), np.concatenate([xy_a, uv_b]), K, W, H, cfg00)
    assert res00.ok and res00.confidence.ambiguity is None


def test_each_threshold_names_itself():
    c = PoseConfidence(n_inliers=8, n_usable=24, inlier_ratio=8 / 24, cells=2, grid_cells=48, coverage=2 / 48,
                       hull_fraction=0.04, behind_fraction=0.25, second_inliers=7, margin=8 / 7)
    strict = ConfidenceConfig(min_inliers=9, min_inlier_ratio=0.34, min_cells=3, min_hull_fraction=0.05,
                              max_behind_fraction=0.2, min_margin=1.2)
    reason = strict.check(c)
    assert reason.startswith("low confidence: 8 of 24 inliers (33%), spread over 4.0% of the image (2 of 48 grid "
                             "cells), 25% of the matches behind the camera, 1.1x the second-best pose's 7; needs ")
    assert describe_confidence(c.to_dict()) == c.describe()
    # Thresholds at the values themselves pass (they are inclusive), one criterion at a time.
    loose = ConfidenceConfig(min_inliers=8, min_inlier_ratio=8 / 24, min_cells=2, min_hull_fraction=0.04,
                             max_behind_fraction=0.25, min_margin=8 / 7)
    assert loose.check(c) == ""
    for name in ("min_inliers", "min_inlier_ratio", "min_cells", "min_hull_fraction", "max_behind_fraction",
                 "min_margin"):
        assert f"(accept_{name})" in reason
        at = dataclasses.replace(strict, **{name: getattr(loose, name)})
        assert f"(accept_{name})" not in at.check(c) and at.check(c).count("(accept_") == 5
    assert dataclasses.replace(strict, enabled=False).check(c) == ""


def test_convex_hull_area_against_closed_forms_and_scipy():
    square = np.array([[0, 0], [4, 0], [4, 4], [0, 4], [2, 2], [1, 3], [4, 2]], float)  # interior and edge points
    assert convex_hull_area(square) == 16.0
    assert convex_hull_area(np.array([[0, 0], [3, 0], [0, 2]], float)) == 3.0
    assert convex_hull_area(np.array([[0, 0], [1, 1], [2, 2], [5, 5]], float)) == 0.0  # collinear
    assert convex_hull_area(np.zeros((2, 2))) == 0.0 and convex_hull_area(np.zeros((0, 2))) == 0.0
    assert convex_hull_area(np.tile([[3.0, 4.0]], (10, 1))) == 0.0
    rng = np.random.default_rng(0)
    for _ in range(20):
        pts = rng.normal(size=(rng.integers(3, 200), 2)) * rng.uniform(1, 100, 2)
        assert convex_hull_area(pts) == pytest.approx(ConvexHull(pts).volume, rel=1e-10)


def test_grid_coverage_cell_edges():
    # An image of 8 x 6 pixels with a 4 x 3 grid: each cell is 2 x 2 pixels of area.
    # Pixel u covers [u - 0.5, u + 0.5]: u = 1.49 is in cell 0, u = 1.5 on the edge goes to cell 1.
    assert occupied_cells(np.array([[1.49, 0.0]]), 8, 6, 4, 3) == 1
    assert grid_coverage(np.array([[1.49, 0.0]]), 8, 6, 4, 3) == 1 / 12
    assert grid_coverage(np.array([[1.49, 0.0], [1.5, 0.0]]), 8, 6, 4, 3) == 2 / 12
    every_pixel = np.stack(np.meshgrid(np.arange(8.0), np.arange(6.0)), -1).reshape(-1, 2)
    assert grid_coverage(every_pixel, 8, 6, 4, 3) == 1.0
    # The image's outer edges belong to it; beyond them nothing counts.
    assert grid_coverage(np.array([[-0.5, -0.5], [7.49, 5.49]]), 8, 6, 4, 3) == 2 / 12
    assert grid_coverage(np.array([[-0.6, 0.0], [7.5, 0.0], [0.0, 5.5]]), 8, 6, 4, 3) == 0.0


def test_behind_fraction_is_the_share_with_non_positive_depth():
    T = _pose(180.0, [0, 1, 0], [0, 0, 0])  # turned around: z -> -z
    X = np.array([[0, 0, 2.0], [0.1, 0, 3.0], [0, 0, -1.0], [0, 0.2, 0.0]])
    assert behind_fraction(np.eye(4), X) == 0.5  # z = 0 counts as behind
    assert behind_fraction(T, X) == 0.75
    assert behind_fraction(T, X[:2]) == 1.0 and behind_fraction(np.eye(4), np.zeros((0, 3))) == 0.0


def test_behind_fraction_at_a_general_pose_is_the_transformed_depth_sign():
    """A rotation that is not symmetric (``R != R^T``, unlike a half turn) and a
    translation: the depth is the third row of ``T`` applied to the point, computed here
    by ``transform_points_np``."""
    from nerfels.geometry.numpy_ops import transform_points_np

    T = _pose(70.0, [0.3, 1.0, -0.4], [0.4, -0.2, 1.1])
    assert np.abs(T[:3, :3] - T[:3, :3].T).max() > 0.5
    X = np.random.default_rng(7).normal(size=(400, 3)) * 3.0
    z = transform_points_np(T, X)[:, 2]
    assert 0.2 < np.mean(z <= 0) < 0.8
    assert behind_fraction(T, X) == np.mean(z <= 1e-9)


def test_measure_confidence_without_a_second_hypothesis():
    T_gt, X, xy, _ = sample_problem(np.random.default_rng(3), n=50, noise_px=0.0)
    c = measure_confidence(T_gt, X, xy, np.ones(50, bool), W, H)
    assert c.second_inliers is None and c.margin == np.inf and c.n_inliers == 50 and c.inlier_ratio == 1.0
    assert "second-best" not in c.describe()
    d = c.to_dict()
    assert d["n_inliers"] == 50 and d["second_inliers"] is None and set(d) == {f.name for f in dataclasses.fields(c)}


def test_config_validation():
    for bad in ({"min_inliers": -1}, {"min_inlier_ratio": 1.5}, {"min_cells": 49}, {"grid_cols": 0},
                {"max_behind_fraction": 2.0}, {"min_margin": -1.0}, {"min_hull_fraction": float("nan")},
                {"second_iterations": -5}):
        with pytest.raises(ConfigError, match="ConfidenceConfig." + next(iter(bad))):
            ConfidenceConfig(**bad)
    with pytest.raises(ConfigError, match="PnPConfig.accept"):
        PnPConfig(accept={"min_inliers": 3})


def test_results_json_carries_the_confidence_and_options_reach_the_test(tmp_path):
    """``nerfels eval`` with the real ``pnp`` method on exact ``gt`` matches of a small
    synthetic scene: each record's ``confidence`` holds the criteria of its pose; an
    ``accept_*`` option changes the verdict, and the failed record says why."""
    import json

    from nerfels.data.pairs import PairRecord, write_pairs_csv
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence
    from nerfels.eval.harness import run_evaluation
    from nerfels.methods import MethodContext, get_method

    seq = write_synthetic_sequence(tmp_path / "seq", SynthConfig(frames=3, width=160, height=120), progress=False)
    pairs = tmp_path / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord("frame-000000", "frame-000001", 0.5, 10.0, 0.3)])
    res = run_evaluation(seq, pairs, "pnp", MethodContext(features="gt"), tmp_path / "ok", progress=False)
    rec = json.loads((tmp_path / "ok" / "results.json").read_text())["pairs"][0]
    assert rec == res["pairs"][0] and rec["status"] == "ok" and rec["r_err_deg"] < 1e-5
    c = rec["confidence"]
    assert set(c) == {f.name for f in dataclasses.fields(PoseConfidence)}
    assert c["n_inliers"] == rec["n_inliers"] > 0 and c["inlier_ratio"] == 1.0  # exact matches: all inliers
    assert 0 < c["hull_fraction"] <= 1 and 4 <= c["cells"] <= 48 and c["behind_fraction"] == 0.0

    strict = MethodContext(features="gt", options={"accept_min_inliers": str(c["n_inliers"] + 1)})
    failed = run_evaluation(seq, pairs, "pnp", strict, tmp_path / "strict", progress=False)["pairs"][0]
    assert failed["status"] == "failed" and failed["T_query_ref"] is None
    assert failed["reason"].startswith(f"low confidence: {c['n_inliers']} of {c['n_inliers']} inliers (100%)")
    assert f"needs at least {c['n_inliers'] + 1} inliers (accept_min_inliers)" in failed["reason"]
    assert failed["confidence"] == c
    assert get_method("pnp", MethodContext(options={"accept_enabled": "false"})).pnp_config.accept.enabled is False
    with pytest.raises(ConfigError, match="accept_min_inliers"):
        get_method("pnp", MethodContext(options={"accept_min_inliers": "many"}))
    with pytest.raises(ConfigError, match="accept_min_margin"):  # listed among the valid options
        get_method("pnp", MethodContext(options={"accept_nonsense": 1}))


# --- ambiguity: how well a pose 10 degrees or more away explains the same matches -------

def _planar_patch(rng: np.random.Generator, T: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` reference points on a plane about 3.5 m in front of the camera ``T`` and the
    pixels it sees them at, inside a 150 x 120 px box (a door's wall plate, a chair's
    back): the narrow, planar support of a wide-baseline revisit's matches."""
    uv = rng.uniform([250, 150], [400, 270], (n, 2))
    rays = np.concatenate([uv, np.ones((n, 1))], -1) @ np.linalg.inv(K).T
    z = 3.5 / (rays @ np.array([0.1, 0.0, 1.0]))
    return _points_seen_at(T, uv, z), uv


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_planted_consistent_wrong_match_set_is_rejected_as_ambiguous(solver):
    """Thirty matches that all agree (1.5 px) with a pose 25 degrees off the truth, on a
    small planar patch (repeated structure matched to the wrong copy): RANSAC returns the
    wrong pose with every match an inlier, over 4-7 grid cells and a hull of 4-5 % (the
    spread criteria pass), and only the ambiguity says that a pose 10 degrees or more away
    explains the same matches about as well.  Without the criterion the wrong pose is ok."""
    rng = np.random.default_rng(21)
    T_true = _pose(10.0, [0.0, 1.0, 0.3], [0.1, 0.0, 0.0])
    T_wrong = _pose(25.0, [0.2, 1.0, 0.1], [0.4, 0.0, 0.2]) @ T_true
    X, uv = _planar_patch(rng, T_wrong, 30)
    xy = uv + rng.normal(0.0, 1.5, uv.shape)
    res = estimate_pnp(X, xy, K, W, H, PnPConfig(solver=solver, accept=REAL))
    c = res.confidence
    assert res.status == "failed" and c.n_inliers >= 29 and c.cells >= REAL.min_cells
    assert c.hull_fraction >= REAL.min_hull_fraction and c.margin >= REAL.min_margin
    assert c.ambiguity > REAL.max_ambiguity
    assert f"a pose 10 degrees or more away explains the matches {c.ambiguity:.0%} as well" in res.reason
    assert res.reason.endswith(f"needs no pose 10 degrees or more away explaining the matches more than "
                               f"{REAL.max_ambiguity:.0%} as well (accept_max_ambiguity)")
    # Without the criterion a wrong pose passes as ok: near the planted one (within the
    # 10 degrees the matches cannot resolve), far from the truth.
    cfg = PnPConfig(solver=solver, accept=dataclasses.replace(REAL, ambiguity_trials=0))
    off = estimate_pnp(X, xy, K, W, H, cfg)
    assert off.ok and pose_errors_np(off.T_query_ref, T_wrong)[1] < 10.0
    assert pose_errors_np(off.T_query_ref, T_true)[1] > 15.0


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_correct_pose_of_as_few_matches_spread_in_depth_is_accepted(solver):
    """The same number of matches and noise, spread over the image and 1.5-5 m of depth:
    no far pose comes close, and the correct pose is ok."""
    rng = np.random.default_rng(22)
    T = _pose(25.0, [0.2, 1.0, 0.1], [0.4, 0.0, 0.2])
    uv = rng.uniform([20, 20], [620, 460], (30, 2))
    X = _points_seen_at(T, uv, rng.uniform(1.5, 5.0, 30))
    res = estimate_pnp(X, uv + rng.normal(0.0, 1.5, uv.shape), K, W, H, PnPConfig(solver=solver, accept=REAL))
    assert res.ok, res.reason
    assert res.confidence.ambiguity < 0.5 and pose_errors_np(res.T_query_ref, T)[1] < 1.0


@pytest.mark.parametrize("solver", SOLVERS)
def test_ambiguity_is_the_far_poses_soft_support_over_the_poses_own(solver):
    """Exact matches of two poses 40 degrees apart, 60 and 36 of them: measured from the
    first, the far pose found is the second (P3P of its exact triples), and the ambiguity
    is the ratio of the two soft supports computed here from the projection written out."""
    rng = np.random.default_rng(23)
    T_a, X_a, xy_a, _ = sample_problem(rng, n=60, noise_px=0.0)
    T_b = _pose(40.0, [0.3, 1.0, -0.2], [0.3, 0.1, 0.2]) @ T_a
    uv_b = rng.uniform([0, 0], [W - 1, H - 1], (36, 2))
    X_b = _points_seen_at(T_b, uv_b, rng.uniform(1.5, 5.0, 36))
    X, xy = np.concatenate([X_a, X_b]), np.concatenate([xy_a, uv_b])

    def errors(T):
        uv, z = project(T, X)
        return np.where(z > 0, np.linalg.norm(uv - xy, axis=-1), np.inf)

    # Exact matches: T_a's own RMS error is 0, so the support's scale is its floor, 0.5 px.
    scale = support_scale(errors(T_a), 4.0)
    assert scale == 0.5

    def support(T):
        return sum(max(0.0, 1.0 - (v / scale) ** 2) for v in errors(T))

    ratio, T_far = far_pose_support(T_a, X, xy, K, 4.0, far_deg=10.0, trials=400, seed=5, solver=solver)
    assert pose_errors_np(T_far, T_b)[1] < 1e-6 and pose_errors_np(T_far, T_b)[0] < 1e-8
    assert ratio == pytest.approx(support(T_b) / support(T_a), rel=1e-9)
    assert 36 / 61 < ratio < 37 / 60  # each pose's own matches count 1, the others' nearly 0
    # far_deg past the 40 degrees between them: no pose of the problem is that far.
    ratio_far, _ = far_pose_support(T_a, X, xy, K, 4.0, far_deg=60.0, trials=400, seed=5, solver=solver)
    assert ratio_far < 0.1
    # Seeded: the same call, the same answer.
    assert far_pose_support(T_a, X, xy, K, 4.0, trials=400, seed=5, solver=solver)[0] == ratio


def test_soft_support_and_rotation_angle_closed_forms():
    assert soft_support(np.array([0.0, 2.0, 4.0, 5.0, np.inf, np.nan]), 4.0) == pytest.approx(1.0 + 0.75)
    # The support's scale: 3x the inliers' RMS error, within [0.5 px, the threshold].
    assert support_scale(np.array([1.0, -1.0, 1.0, 1.0, 10.0, np.inf]), 4.0) == pytest.approx(3.0)
    assert support_scale(np.array([0.6, 0.8]), 4.0) == pytest.approx(3.0 * np.sqrt(0.5))
    assert support_scale(np.full(5, 2.0), 4.0) == 4.0 and support_scale(np.zeros(5), 4.0) == 0.5
    assert support_scale(np.array([9.0, np.inf]), 4.0) == 4.0  # no inlier: the threshold
    R_b = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()  # oblique axes: R != R^T
    R_a = Rotation.from_rotvec(np.radians(33.0) * np.array([2.0, 1.0, -2.0]) / 3.0).as_matrix() @ R_b
    assert rotation_angle_deg(R_a, R_b) == pytest.approx(33.0, abs=1e-9)
    assert rotation_angle_deg(np.stack([R_a, R_b]), R_b) == pytest.approx([33.0, 0.0], abs=1e-6)
    # Left and right perturbations have the same angle; a transposed pair does not in general.
    assert rotation_angle_deg(R_b @ R_a @ R_b.T, R_b @ R_b @ R_b.T) == pytest.approx(33.0, abs=1e-9)


def test_the_ambiguity_threshold_names_itself_and_is_inclusive():
    c = PoseConfidence(n_inliers=30, n_usable=30, inlier_ratio=1.0, cells=6, grid_cells=48, coverage=6 / 48,
                       hull_fraction=0.05, behind_fraction=0.0, second_inliers=0, margin=30.0, ambiguity=0.9)
    assert ConfidenceConfig(max_ambiguity=0.9).check(c) == ""
    reason = ConfidenceConfig(max_ambiguity=0.85, ambiguity_deg=12.0).check(c)
    assert reason.count("(accept_") == 1 and reason.endswith(
        "needs no pose 12 degrees or more away explaining the matches more than 85% as well (accept_max_ambiguity)")
    assert "a pose 10 degrees or more away explains the matches 90% as well" in reason  # c's own far angle
    assert describe_confidence(c.to_dict()) == c.describe()
    old = {k: v for k, v in c.to_dict().items() if k not in ("ambiguity", "ambiguity_deg")}  # a record from before
    assert "explains" not in describe_confidence(old)
    for bad in ({"max_ambiguity": -0.1}, {"ambiguity_deg": 0.0}, {"ambiguity_deg": 200.0}, {"ambiguity_trials": -1},
                {"ambiguity_trials": 10**6}):
        with pytest.raises(ConfigError, match="ConfidenceConfig." + next(iter(bad))):
            ConfidenceConfig(**bad)
    # ambiguity_trials=0: not measured, not checked.
    T_gt, X, xy, _ = sample_problem(np.random.default_rng(4), n=50, noise_px=0.0)
    res = estimate_pnp(X, xy, K, W, H, PnPConfig(accept=ConfidenceConfig(ambiguity_trials=0, max_ambiguity=0.0)))
    assert res.ok and res.confidence.ambiguity is None


def test_the_far_poses_refinement_converges_quadratically_on_exact_matches():
    """One Gauss-Newton step of ``_refine`` (the far pose's refinement, left perturbation
    ``exp(xi) T``) from a start 1 degree and 3 cm off, on exact matches: the error falls by
    orders of magnitude (a step whose update mismatches its Jacobian, e.g. the
    translation not rotated with the increment, leaves errors of first order)."""
    from nerfels.pose.confidence import _refine

    T_gt, X, xy, _ = sample_problem(np.random.default_rng(24), n=80, noise_px=0.0)
    T0 = _pose(1.0, [0.4, -1.0, 0.7], [0.03, -0.02, 0.01]) @ T_gt
    t0, r0 = pose_errors_np(T0, T_gt)
    R1, t1 = _refine(T0[:3, :3], T0[:3, 3], X, xy, K, 2.0, iterations=1)
    T1 = np.eye(4)
    T1[:3, :3], T1[:3, 3] = R1, t1
    t_err, r_err = pose_errors_np(T1, T_gt)
    assert r_err < 1e-2 * r0 and t_err < 1e-2 * t0
    R9, t9 = _refine(T0[:3, :3], T0[:3, 3], X, xy, K, 2.0, iterations=10)
    T9 = np.eye(4)
    T9[:3, :3], T9[:3, 3] = R9, t9
    assert pose_errors_np(T9, T_gt)[1] < 1e-7 and pose_errors_np(T9, T_gt)[0] < 1e-9


@pytest.mark.parametrize("angle, far", [(10.5, True), (9.5, False)])
def test_far_means_at_least_far_deg_of_rotation(angle, far):
    """Exact matches of two poses ``angle`` degrees apart (60 and 40 of them): the second is
    the far pose at ``far_deg`` = 10 when 10.5 degrees away, and is not one at 9.5."""
    rng = np.random.default_rng(25)
    T_a, X_a, xy_a, _ = sample_problem(rng, n=60, noise_px=0.0)
    T_b = _pose(angle, [0.3, 1.0, -0.2], [0.0, 0.0, 0.0]) @ T_a
    uv_b = rng.uniform([0, 0], [W - 1, H - 1], (40, 2))
    X_b = _points_seen_at(T_b, uv_b, rng.uniform(1.5, 5.0, 40))
    X, xy = np.concatenate([X_a, X_b]), np.concatenate([xy_a, uv_b])
    ratio, T_far = far_pose_support(T_a, X, xy, K, 4.0, far_deg=10.0, trials=400, seed=6)
    if far:
        assert pose_errors_np(T_far, T_b)[1] < 1e-6 and ratio > 39 / 61
    else:
        assert T_far is None or rotation_angle_deg(T_far[:3, :3], T_a[:3, :3]) >= 10.0
        assert ratio < 0.5


# --- session 8: only far optima (and a wide basin's rim) compete; one threshold at any resolution ---

def _scene_at_two_resolutions(seed: int, n: int = 60, depth=(2.5, 3.5), noise_px: float = 1.5):
    """One scene (``n`` points at ``depth`` m over the whole image) seen by the 640 x 480
    camera ``K`` and by the same camera at a quarter of its resolution (160 x 120, pixel
    centres mapped by ``(u + 0.5) / 4 - 0.5``), both with ``noise_px`` of keypoint noise:
    ``[(K, xy, W, H)]`` for each, the points and the true pose."""
    rng = np.random.default_rng(seed)
    T = _pose(17.3, [0.15, 1.0, -0.07], [0.3, 0.0, 0.1])
    K_lo = np.diag([0.25, 0.25, 1.0]) @ K
    K_lo[0, 2], K_lo[1, 2] = (K[0, 2] + 0.5) / 4 - 0.5, (K[1, 2] + 0.5) / 4 - 0.5
    uv = rng.uniform([20, 20], [620, 460], (n, 2))
    X = _points_seen_at(T, uv, rng.uniform(*depth, n))
    noise = rng.normal(0.0, noise_px, (n, 2))
    return [(K, uv + noise, W, H), (K_lo, (uv + 0.5) / 4 - 0.5 + noise, W // 4, H // 4)], X, T


def test_the_rim_of_a_narrow_basin_is_no_competitor_at_any_resolution(monkeypatch):
    """The same scene and pixel noise at 640 x 480 and 160 x 120: the best pose 10 degrees
    away on the rim of the returned pose's basin explains the matches more than twice as
    well at the low resolution (the 4 px kernel is 4x wider in angle there), so the
    session-7 criterion (every far pose competes: ``WIDE_BASIN_SIGMAS`` infinite) reads
    more there; that pose climbs back when descended, so the criterion reads the same at
    both, and both poses are ok under the default threshold."""
    from nerfels.pose import confidence

    (hi, lo), X, T = _scene_at_two_resolutions(0)
    readings = {}
    for K_, xy, w, h in (hi, lo):
        res = estimate_pnp(X, xy, K_, w, h, PnPConfig())
        assert res.ok, res.reason
        assert res.confidence.ambiguity == far_pose_support(res.T_query_ref, X, xy, K_, 4.0, seed=0)[0]
        with monkeypatch.context() as m:
            m.setattr(confidence, "WIDE_BASIN_SIGMAS", np.inf)
            rim = far_pose_support(res.T_query_ref, X, xy, K_, 4.0, seed=0)[0]
        readings[w] = (res.confidence.ambiguity, rim, confidence.rotation_std_deg(res.T_query_ref, X, xy, K_, 4.0))
    (new_hi, rim_hi, std_hi), (new_lo, rim_lo, std_lo) = readings[W], readings[W // 4]
    assert rim_lo > 2 * rim_hi and rim_lo > 0.5  # the rim's support: a property of the kernel's angle
    assert new_hi < 0.3 and new_lo < 0.3  # no far optimum at either resolution
    assert 3 * std_lo < 10.0 and 3 * std_hi < 10.0  # narrow basins: 10 degrees is ruled out by the noise


def test_descend_converges_on_exact_matches_and_a_rim_start_climbs_back():
    """``_descend`` (the batched Gauss-Newton of the far hypotheses): from 1 and 2 degrees
    off on exact matches it ends at the truth (to 1e-7 deg), each start as it would alone
    (and a start with fewer than 4 matches within the threshold stays where it is);
    on noisy matches at 160 x 120 a start 10.5 degrees off, its inliers still most of the
    matches, climbs back to within 1 degree of the returned pose."""
    from nerfels.pose.confidence import _descend

    T_gt, X, xy, _ = sample_problem(np.random.default_rng(26), n=80, noise_px=0.0)
    starts = [_pose(1.0, [0.4, -1.0, 0.7], [0.03, -0.02, 0.01]) @ T_gt,
              _pose(2.0, [1.0, 0.2, -0.3], [-0.05, 0.04, 0.02]) @ T_gt]
    # a 20 px threshold: at 640 x 480 a 1 degree turn moves the matches ~9 px
    R, t = _descend(np.stack([S[:3, :3] for S in starts]), np.stack([S[:3, 3] for S in starts]), X, xy, K, 20.0)
    for k, S in enumerate(starts):
        T_k = np.eye(4)
        T_k[:3, :3], T_k[:3, 3] = R[k], t[k]
        t_err, r_err = pose_errors_np(T_k, T_gt)
        assert r_err < 1e-7 and t_err < 1e-9
        R1, t1 = _descend(S[None, :3, :3], S[None, :3, 3], X, xy, K, 20.0)
        np.testing.assert_allclose(R1[0], R[k], atol=1e-12)
        np.testing.assert_allclose(t1[0], t[k], atol=1e-12)
    R4, t4 = _descend(starts[0][None, :3, :3], starts[0][None, :3, 3], X, xy, K, 0.5)
    assert (R4[0] == starts[0][:3, :3]).all() and (t4[0] == starts[0][:3, 3]).all()
    # A rim start at a quarter resolution: rotated 10.5 degrees about the scene's centre.
    (_, (K_lo, xy_lo, w, h)), X2, _ = _scene_at_two_resolutions(0)
    res = estimate_pnp(X2, xy_lo, K_lo, w, h, PnPConfig())
    T_ret = res.T_query_ref
    c = (X2 @ T_ret[:3, :3].T + T_ret[:3, 3]).mean(0)  # the scene's centre in the query camera
    turn = _pose(10.5, [0.0, 1.0, 0.1], [0.0, 0.0, 0.0])
    turn[:3, 3] = c - turn[:3, :3] @ c  # about that centre: it stays in view
    T0 = turn @ T_ret
    assert rotation_angle_deg(T0[:3, :3], T_ret[:3, :3]) == pytest.approx(10.5)
    R0, t0 = _descend(T0[None, :3, :3], T0[None, :3, 3], X2, xy_lo, K_lo, 4.0)
    assert rotation_angle_deg(R0[0], T_ret[:3, :3]) < 1.0


def test_rotation_std_matches_the_scatter_of_repeated_noisy_solves():
    """``rotation_std_deg`` against Monte Carlo: 300 draws of 1 px noise on one problem,
    each solved by least squares from the truth; the standard deviation of the rotation
    errors along their worst axis agrees with the mean prediction within 15 %; the
    prediction scales with the noise and is inf with fewer than 4 inliers."""
    from nerfels.pose.confidence import _refine

    rng = np.random.default_rng(27)
    T_gt, X, xy0, _ = sample_problem(rng, n=40, noise_px=0.0)
    errs, predicted = [], []
    for _ in range(300):
        xy = xy0 + rng.normal(0.0, 1.0, xy0.shape)
        R, t = _refine(T_gt[:3, :3], T_gt[:3, 3], X, xy, K, 1e6, iterations=6)  # Cauchy at 1e6 px: least squares
        errs.append(Rotation.from_matrix(R @ T_gt[:3, :3].T).as_rotvec())
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        predicted.append(rotation_std_deg(T, X, xy, K, 4.0))
    worst = np.degrees(np.sqrt(np.linalg.eigvalsh(np.cov(np.array(errs).T))[-1]))
    assert np.mean(predicted) == pytest.approx(worst, rel=0.15)
    xy = xy0 + rng.normal(0.0, 1.0, xy0.shape)
    assert rotation_std_deg(T_gt, X, xy0 + 2 * (xy - xy0), K, 10.0) == pytest.approx(
        2 * rotation_std_deg(T_gt, X, xy, K, 10.0), rel=1e-9)
    assert rotation_std_deg(T_gt, X[:3], xy[:3], K, 4.0) == np.inf
