"""nerfels.eval.pseudo_gt: per-frame corrections of a trajectory from other pairs' depth-free
matches recover planted per-frame pose errors, read zero where there are none, and leave
the evaluated pairs out of the graph."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nerfels.eval.gt_check import se3_exp_np
from nerfels.eval.pseudo_gt import (Edge, corrected_poses, edge_jacobian, edge_residuals, neighbour_graph, relative,
                                    irls_weight, rho, solve_reselecting)
from nerfels.geometry.numpy_ops import invert_pose, pose_errors_np

K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
W, H = 320, 240


def _trajectory(n: int, rng: np.random.Generator) -> np.ndarray:
    """Cameras about 8 cm apart, looking along +z, turning slowly, on a curve (a straight
    line would leave each camera's position along it unseen by the epipolar geometry)."""
    T = []
    for i in range(n):
        Ti = se3_exp_np(np.concatenate([np.radians([0.3 * rng.standard_normal(), 1.5 * i, 0.3 * rng.standard_normal()]),
                                        [0.0, 0.0, 0.0]]))
        Ti[:3, 3] = [0.08 * i, 0.04 * math.sin(1.1 * i), 0.02 * i + 0.04 * math.cos(0.7 * i)]
        T.append(Ti)
    return np.stack(T)


def _edges(T_true: np.ndarray, pairs, rng, noise_px: float, outliers: float = 0.0) -> list[Edge]:
    pts = np.column_stack([rng.uniform(-3, 4, 1500), rng.uniform(-2, 2, 1500), rng.uniform(3, 7, 1500)])
    out = []
    for i, j in pairs:
        xy = []
        for f in (i, j):
            p = (np.column_stack([pts, np.ones(len(pts))]) @ invert_pose(T_true[f]).T)[:, :3]
            uv = p[:, :2] / p[:, 2:3] * K[0, 0] + K[:2, 2]
            xy.append((uv, p[:, 2] > 0.1))
        (a, va), (b, vb) = xy
        vis = va & vb & (a[:, 0] >= 0) & (a[:, 0] < W) & (a[:, 1] >= 0) & (a[:, 1] < H) & \
            (b[:, 0] >= 0) & (b[:, 0] < W) & (b[:, 1] >= 0) & (b[:, 1] < H)
        a = a[vis][:250] + noise_px * rng.standard_normal((min(250, vis.sum()), 2))
        b = b[vis][:250] + noise_px * rng.standard_normal((min(250, vis.sum()), 2))
        n_out = int(outliers * len(a))
        b[:n_out] = rng.uniform([0, 0], [W, H], (n_out, 2))  # wrong matches
        out.append(Edge(i, j, a, b, K, K))
    return out


def _plant(T_true, rng, r_deg, t_m):
    xi = np.column_stack([np.radians(r_deg) * rng.standard_normal((len(T_true), 3)) / math.sqrt(3),
                          t_m * rng.standard_normal((len(T_true), 3)) / math.sqrt(3)])
    # the file's pose carries the error: T_file exp(xi) = T_true
    return np.stack([T @ invert_pose(se3_exp_np(x)) for T, x in zip(T_true, xi)]), xi


def _dir_deg(a, b):
    c = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def _relative_errors(T_est, T_true, pairs):
    rot, tdir = [], []
    for i, j in pairs:
        A, B = relative(T_est, i, j), relative(T_true, i, j)
        rot.append(pose_errors_np(A, B)[1])
        tdir.append(_dir_deg(A[:3, 3], B[:3, 3]))
    return np.array(rot), np.array(tdir)


N = 10
EVALUATED = [(1, 4), (5, 8)]  # the left-out pairs: their relative pose is judged, their matches never read
GRAPH = [(i, j) for i in range(N) for j in range(i + 1, min(N, i + 4)) if (i, j) not in EVALUATED]


def _held_out_chi2(T_est, T_true, pairs, seed):
    """The depth-free test of gt_check on fresh matches of ``pairs`` (never seen by the solve)."""
    from nerfels.eval.gt_check import epipolar_floor

    out = []
    for e in _edges(T_true, pairs, np.random.default_rng(seed), 0.3):
        T = relative(T_est, e.i_ref, e.i_query)
        _, fl = epipolar_floor(e.xy_ref, e.xy_query, K, K, relative(T_true, e.i_ref, e.i_query), {"T": T})
        out.append(fl["T"].chi2)
    return np.array(out)


@pytest.mark.parametrize("seed", [0, 3])
def test_corrections_recover_planted_per_frame_errors(seed):
    # planted 0.4 deg / 1 cm per frame; matches exact + 0.3 px noise on both images.  (Gross
    # outliers are left to the edges' RANSAC, as the real edges' PnP inliers: a random match
    # near an epipole has a tiny Sampson distance at any nearby pose and pulls hard.)
    rng = np.random.default_rng(seed)
    T_true = _trajectory(N, rng)
    T_file, _ = _plant(T_true, rng, r_deg=0.4, t_m=0.01)
    sol, kept = solve_reselecting(T_file, _edges(T_true, GRAPH, rng, 0.3), inlier_px=3.0, max_matches=None)
    assert sol.status.startswith("converged")
    before_r, before_t = _relative_errors(T_file, T_true, EVALUATED + GRAPH)
    after_r, after_t = _relative_errors(sol.T_world_cam, T_true, EVALUATED + GRAPH)
    # the relative rotations: median 0.46-0.53 deg off before, measured 0.04 / max 0.14 after
    # (a single pair's formal sigma here is 0.07-0.11 deg); translation directions 3.9-4.0 deg -> 0.6-0.8
    assert np.median(before_r) > 0.35 and np.median(before_t) > 3.0
    assert np.median(after_r) < 0.1 and after_r.max() < 0.3, after_r
    assert np.median(after_t) < 2.0, after_t
    # the left-out evaluated pairs, judged by fresh matches as the real reference is: the file's
    # truth is rejected by far, the corrected reference reads about its 5 dof
    chi_file = _held_out_chi2(T_file, T_true, EVALUATED, 5)
    chi_ref = _held_out_chi2(sol.T_world_cam, T_true, EVALUATED, 5)
    assert chi_file.min() > 300, chi_file
    assert chi_ref.max() < 40, chi_ref  # measured 1.6-7.6 (the file's truth: 870-3500)
    assert sol.median_px_end < 0.3 < sol.median_px_start


def test_zero_planted_errors_read_zero():
    rng = np.random.default_rng(100)
    T_true = _trajectory(N, rng)
    sol, _ = solve_reselecting(T_true, _edges(T_true, GRAPH, rng, 0.3), inlier_px=3.0, max_matches=None)
    rot = np.degrees(np.linalg.norm(sol.xi[:, :3], axis=1))
    tr = np.linalg.norm(sol.xi[:, 3:], axis=1)
    # the noise's own level (0.3 px at f = 300 over ~250 matches an edge): measured max 0.07 deg / 5 mm
    assert rot.max() < 0.2 and np.median(rot) < 0.08, rot
    assert tr.max() < 0.01, tr
    r, _ = _relative_errors(sol.T_world_cam, T_true, EVALUATED + GRAPH)
    assert r.max() < 0.2 and np.median(r) < 0.08
    # measured 15 and 25: the corrections carry the edges' noise, about one pair's own sigma
    assert _held_out_chi2(sol.T_world_cam, T_true, EVALUATED, 6).max() < 40


def test_edge_jacobian_matches_finite_differences_of_the_whole_cost():
    rng = np.random.default_rng(7)
    T_true = _trajectory(4, rng)
    e = _edges(T_true, [(0, 2)], rng, 0.3)[0]
    xi = 1e-3 * rng.standard_normal((2, 6))
    r, J = edge_jacobian(e, T_true[0], T_true[2], xi[0], xi[1])
    x0 = xi.ravel()
    for k in range(12):
        h = 1e-5
        xp, xm = x0.copy(), x0.copy()
        xp[k] += h
        xm[k] -= h
        fp = edge_residuals(e, T_true[0] @ se3_exp_np(xp[:6]), T_true[2] @ se3_exp_np(xp[6:]))
        fm = edge_residuals(e, T_true[0] @ se3_exp_np(xm[:6]), T_true[2] @ se3_exp_np(xm[6:]))
        assert np.allclose(J[:, k], (fp - fm) / (2 * h), rtol=1e-4, atol=1e-3 * np.abs(J[:, k]).max())
    # a rotation about the reference camera moves the residuals (it is observed), the gradient
    # of the cost through the assembled normal equations is J^T r
    assert np.abs(J[:, :3]).max() > 100


def test_corrections_are_right_multiplied_in_the_camera_frame():
    rng = np.random.default_rng(2)
    T = _trajectory(3, rng)
    xi = np.array([[0.01, 0, 0, 0, 0, 0.1]] * 3)
    Tc = corrected_poses(T, xi)
    for a, b in zip(T, Tc):
        # the camera centre moves 10 cm along its own optical axis; the rotation is about its own centre
        assert np.allclose(b[:3, 3] - a[:3, 3], a[:3, :3] @ (se3_exp_np(xi[0])[:3, 3]), atol=1e-12)
        assert np.allclose(a[:3, :3].T @ b[:3, :3], se3_exp_np(xi[0])[:3, :3], atol=1e-12)


def test_losses_and_their_weights():
    z = np.linspace(-20, 20, 4001)
    assert np.allclose(rho(z), np.sqrt(1 + z * z) - 1)
    assert np.allclose(rho(z, "cauchy"), 0.5 * np.log1p(z * z)) and np.allclose(rho(z, "linear"), 0.5 * z * z)
    h = 1e-6
    for loss in ("soft_l1", "cauchy", "linear"):  # the IRLS weight is rho'(z) / z
        d = (rho(z + h, loss) - rho(z - h, loss)) / (2 * h)
        nz = np.abs(z) > 1e-3
        assert np.allclose(irls_weight(z, loss)[nz], d[nz] / z[nz], rtol=1e-6)


def test_neighbour_graph_leaves_the_evaluated_pairs_out():
    names = [f"{i:05d}" for i in range(0, 40, 2)]
    ev = [("00004", "00008"), ("00010", "00030"), ("00012", "00014")]
    edges = neighbour_graph(names, ev, ring=1, seq_hops=2)
    es = set(edges)
    for r, q in ev:
        assert (r, q) not in es and (q, r) not in es
    # nodes: each evaluated frame and its sampled neighbours
    nodes = {f for e in edges for f in e}
    assert {"00002", "00006", "00008", "00010", "00028", "00030", "00032"} <= nodes
    assert "00020" not in nodes
    # cross edges tie the far pair's two frames through the other's neighbours
    assert {("00010", "00028"), ("00010", "00032"), ("00008", "00030"), ("00012", "00030")} <= es
    assert all(names.index(r) < names.index(q) for r, q in edges)
    with pytest.raises(ValueError, match="00099"):
        neighbour_graph(names, [("00004", "00099")])
