"""nerfels.eval.frame_corrections: the one per-frame correction solve of gt_calibrate and
pseudo_gt reaches the minimum of its stated objective (data soft_l1, the prior quadratic), found
independently by a quasi-Newton minimiser of the scalar cost; its Jacobian against finite
differences; rotation-only; the extrinsic; bad arguments."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import minimize

from nerfels.eval.frame_corrections import (PairTerm, corrected_relative_pose, prior_sigma, rho, solve_frame_corrections,
                                            term_jacobian, term_residuals)
from nerfels.eval.gt_check import sampson_residuals, se3_exp_np
from nerfels.geometry.numpy_ops import invert_pose

K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
W, H = 320, 240


def _problem(n_frames=4, seed=0, err_deg=0.4, err_m=0.01, noise=0.3, X=None):
    """Frames on a curve looking along +z; each pair of frames up to two apart holds the exact
    projections of shared points (+ ``noise`` px), its ``T_query_ref`` read off a trajectory
    whose every pose carries a planted error."""
    rng = np.random.default_rng(seed)
    T = []
    for i in range(n_frames):
        Ti = se3_exp_np(np.r_[np.radians([0.5 * rng.standard_normal(), 2.0 * i, 0.5 * rng.standard_normal()]), 0, 0, 0])
        Ti[:3, 3] = [0.1 * i, 0.05 * math.sin(1.1 * i), 0.03 * i + 0.05 * math.cos(0.7 * i)]
        T.append(Ti)
    pts = np.column_stack([rng.uniform(-3, 4, 600), rng.uniform(-2, 2, 600), rng.uniform(3, 7, 600)])
    filed = [Ti @ invert_pose(se3_exp_np(np.r_[np.radians(err_deg) * rng.standard_normal(3) / math.sqrt(3),
                                                err_m * rng.standard_normal(3) / math.sqrt(3)])) for Ti in T]
    terms = []
    for i in range(n_frames):
        for j in range(i + 1, min(n_frames, i + 3)):
            uv = []
            for f in (i, j):
                p = (np.column_stack([pts, np.ones(len(pts))]) @ invert_pose(T[f]).T)[:, :3]
                uv.append(p[:, :2] / p[:, 2:3] * K[0, 0] + K[:2, 2])
            a, b = uv
            vis = np.all((a >= 0) & (a < [W, H]) & (b >= 0) & (b < [W, H]), axis=1)
            a = a[vis][:80] + noise * rng.standard_normal((min(80, vis.sum()), 2))
            b = b[vis][:80] + noise * rng.standard_normal((min(80, vis.sum()), 2))
            terms.append(PairTerm(i, j, a, b, K, K, invert_pose(filed[j]) @ filed[i], X))
    return terms


def _objective(terms, xi, sigma, dof=6):
    """The stated objective, written out here: soft_l1 on every Sampson residual, the prior
    quadratic ``|xi / sigma|^2 / 2`` on the frames the terms read."""
    c = 0.0
    for t in terms:
        Tc = corrected_relative_pose(t.T_query_ref, xi[t.i_ref], xi[t.i_query])
        if t.X is not None:
            Tc = t.X @ Tc @ invert_pose(t.X)
        r = sampson_residuals(t.xy_ref, t.xy_query, t.K_ref, t.K_query, Tc)
        c += float(np.sum(np.sqrt(1.0 + r * r) - 1.0))
    used = sorted({t.i_ref for t in terms} | {t.i_query for t in terms})
    return c + 0.5 * float(np.sum((xi[used, :dof] / sigma[:dof]) ** 2))


def _independent_minimum(terms, n_frames, sigma, dof=6):
    """BFGS on the scalar objective in prior units (``u = xi / sigma``), from zero."""
    def f(u):
        xi = np.zeros((n_frames, 6))
        xi[:, :dof] = u.reshape(-1, dof) * sigma[:dof]
        return _objective(terms, xi, sigma, dof)

    res = minimize(f, np.zeros(n_frames * dof), method="BFGS", options={"gtol": 1e-7, "maxiter": 2000})
    xi = np.zeros((n_frames, 6))
    xi[:, :dof] = res.x.reshape(-1, dof) * sigma[:dof]
    return xi, res.fun


@pytest.mark.parametrize("dof", [6, 3])
def test_the_solve_reaches_the_minimum_of_its_stated_objective(dof):
    terms = _problem()
    sigma = prior_sigma(1.0, 0.05)
    fs = solve_frame_corrections(4, terms, sigma, dof=dof)
    assert fs.converged and fs.used == [0, 1, 2, 3]
    # its reported cost is the objective written out independently, at zero and at the end
    assert fs.cost_start == pytest.approx(_objective(terms, np.zeros((4, 6)), sigma, dof), rel=1e-12)
    assert fs.cost_end == pytest.approx(_objective(terms, fs.xi, sigma, dof), rel=1e-12)
    assert fs.cost_end < 0.5 * fs.cost_start
    xi_ref, c_ref = _independent_minimum(terms, 4, sigma, dof)
    # the same minimum: the cost no higher than BFGS's (measured 6e-10 / 4e-10 lower, of 17.2 /
    # 19.3), the same point (measured 1.5e-5 deg, 3e-7 m apart; the corrections are ~0.2 deg, 6 mm)
    assert fs.cost_end <= c_ref + 1e-9 * c_ref
    assert np.degrees(np.abs(fs.xi[:, :3] - xi_ref[:, :3]).max()) < 1e-4
    assert np.abs(fs.xi[:, 3:] - xi_ref[:, 3:]).max() < (5e-6 if dof == 6 else 1e-15)
    if dof == 3:
        assert not fs.xi[:, 3:].any()  # rotation only: no translation
    residuals = np.concatenate([term_residuals(t, fs.xi[t.i_ref], fs.xi[t.i_query]) for t in terms])
    np.testing.assert_allclose(fs.residuals_end, residuals, rtol=0, atol=1e-12)


def test_the_prior_is_quadratic_however_far_the_data_pull():
    """A prior far tighter than the planted error (0.05 deg, 2 mm against 2 deg / 5 cm): the
    data pull every correction many sigmas out, where a prior row through soft_l1 would cost
    linearly.  The solution is stationary for the quadratic prior (the objective's gradient,
    by central differences, vanishes) and the reported cost holds the prior as |xi/sigma|^2/2."""
    terms = _problem(err_deg=2.0, err_m=0.05, noise=0.0)
    sigma = prior_sigma(0.05, 0.002)
    fs = solve_frame_corrections(4, terms, sigma, max_iter=300)
    assert fs.converged
    u = fs.xi / sigma
    assert np.abs(u).max() > 10  # measured 18 sigmas out: the regime where soft_l1 and a quadratic differ
    prior = 0.5 * float(np.sum(u ** 2))
    data = float(np.sum(rho(fs.residuals_end)))
    assert fs.cost_end == pytest.approx(data + prior, rel=1e-12)
    g = np.zeros((4, 6))
    for f in range(4):
        for k in range(6):
            e = np.zeros((4, 6))
            e[f, k] = 1e-4 * sigma[k]  # a step of 1e-4 sigma
            g[f, k] = (_objective(terms, fs.xi + e, sigma) - _objective(terms, fs.xi - e, sigma)) / (2e-4)
    # the gradient in prior units against the prior's own pull at the solution (|u|, up to ~100)
    assert np.abs(g).max() < 1e-3 * np.abs(u).max(), (np.abs(g).max(), np.abs(u).max())


def test_term_jacobian_matches_finite_differences_and_reads_the_extrinsic():
    X = se3_exp_np(np.array([0.01, -0.02, 0.005, 0.03, 0.0, -0.01]))
    t = _problem(X=X)[0]
    rng = np.random.default_rng(3)
    xi_r, xi_q = 1e-3 * rng.standard_normal(6), 1e-3 * rng.standard_normal(6)
    # the camera reads X T X^-1 of the corrected trajectory pose
    Tc = X @ corrected_relative_pose(t.T_query_ref, xi_r, xi_q) @ invert_pose(X)
    np.testing.assert_allclose(term_residuals(t, xi_r, xi_q),
                               sampson_residuals(t.xy_ref, t.xy_query, K, K, Tc), rtol=0, atol=1e-9)
    for dof in (6, 3):
        r, J = term_jacobian(t, xi_r, xi_q, dof)
        assert J.shape == (len(r), 2 * dof)
        cols = [k for k in range(12) if k % 6 < dof]
        for c, k in enumerate(cols):
            x = np.r_[xi_r, xi_q]
            e = np.zeros(12)
            e[k] = 1e-5
            fd = (term_residuals(t, *np.split(x + e, 2)) - term_residuals(t, *np.split(x - e, 2))) / 2e-5
            np.testing.assert_allclose(J[:, c], fd, rtol=1e-4, atol=1e-4 * np.abs(J[:, c]).max())
    assert np.abs(J[:, :3]).max() > 100  # a rotation of either frame moves the residuals


def test_bad_arguments_are_one_line_errors():
    terms = _problem()
    s = prior_sigma(1.0, 0.05)
    with pytest.raises(ValueError, match="no pair terms"):
        solve_frame_corrections(4, [], s)
    with pytest.raises(ValueError, match="loss must be one of"):
        solve_frame_corrections(4, terms, s, loss="huber")
    with pytest.raises(ValueError, match="dof must be 3"):
        solve_frame_corrections(4, terms, s, dof=4)
    with pytest.raises(ValueError, match="sigma must hold 6 positive"):
        solve_frame_corrections(4, terms, np.array([1.0, 1.0, 0.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="reads frames 1, 3 of 3"):
        solve_frame_corrections(3, terms, s)


@pytest.mark.parametrize("field", ["xy_query", "T_query_ref"])
def test_a_non_finite_term_is_refused_by_name(field):
    """A NaN in a term would make every cost NaN, so no step is ever accepted: the solve used to
    end there and call it converged at zero corrections.  It is refused up front instead."""
    terms = _problem()
    bad = np.array(getattr(terms[1], field), np.float64)
    bad.flat[3] = np.nan
    terms[1] = dataclasses.replace(terms[1], **{field: bad})
    with pytest.raises(ValueError, match=rf"term 1 \(frames {terms[1].i_ref}, {terms[1].i_query}\) holds a "
                                         rf"non-finite {field}"):
        solve_frame_corrections(4, terms, prior_sigma(1.0, 0.05))


# ---------------------------------------------------------------- per-frame focal length (§3.66)
def _objective_focal(terms, xi, a, sigma, sigma_focal, nf, dof=6):
    """The focal solve's objective written out here: each frame's K with fx, fy times ``1 + a``
    (the principal point kept), soft_l1 on the Sampson residuals, the prior quadratic on the
    pose corrections and on the ``nf`` focal parameters of every frame the terms read."""
    c = 0.0
    for t in terms:
        Tc = corrected_relative_pose(t.T_query_ref, xi[t.i_ref], xi[t.i_query])
        Kr, Kq = np.array(t.K_ref, float), np.array(t.K_query, float)
        Kr[0, 0] *= 1 + a[t.i_ref, 0]
        Kr[1, 1] *= 1 + a[t.i_ref, 1]
        Kq[0, 0] *= 1 + a[t.i_query, 0]
        Kq[1, 1] *= 1 + a[t.i_query, 1]
        r = sampson_residuals(t.xy_ref, t.xy_query, Kr, Kq, Tc)
        c += float(np.sum(np.sqrt(1.0 + r * r) - 1.0))
    used = sorted({t.i_ref for t in terms} | {t.i_query for t in terms})
    return (c + 0.5 * float(np.sum((xi[used, :dof] / sigma[:dof]) ** 2))
            + 0.5 * float(np.sum((a[used, :nf] / sigma_focal) ** 2)))


def test_focal_none_is_the_rigid_solve_bit_for_bit():
    """``focal="none"`` (the default) is the rigid solve: every output identical, no focal field;
    and a focal term held by a prior a million times tighter than the data can move it gives the
    rigid corrections back (the focal path's pose part is the rigid one)."""
    terms = _problem()
    s = prior_sigma(1.0, 0.05)
    a, b = solve_frame_corrections(4, terms, s), solve_frame_corrections(4, terms, s, focal="none", sigma_focal=0.5)
    assert a.focal is None and b.focal is None
    for f in ("xi", "residuals_start", "residuals_end"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    assert (a.cost_start, a.cost_end, a.iterations, a.status) == (b.cost_start, b.cost_end, b.iterations, b.status)
    held = solve_frame_corrections(4, terms, s, focal="xy", sigma_focal=1e-9)
    assert held.converged and np.abs(held.focal).max() < 1e-8
    assert np.degrees(np.abs(held.xi[:, :3] - a.xi[:, :3]).max()) < 1e-6
    assert np.abs(held.xi[:, 3:] - a.xi[:, 3:]).max() < 1e-8


@pytest.mark.parametrize("nf,dof", [(1, 6), (2, 6), (2, 3)])
def test_focal_jacobian_matches_finite_differences(nf, dof):
    """The focal Jacobian's columns ``[xi_ref, a_ref, xi_query, a_query]`` against central
    differences of the residual at another step; its pose columns are :func:`term_jacobian`'s at
    zero focal scales; and a focal scale really moves the residuals (px per unit scale: ~ the
    keypoints' distance from the principal point)."""
    from nerfels.eval.frame_corrections import term_jacobian_focal

    t = _problem()[1]
    rng = np.random.default_rng(5)
    xi_r, xi_q = 1e-3 * rng.standard_normal(6), 1e-3 * rng.standard_normal(6)
    a_r, a_q = 4e-3 * rng.standard_normal(nf), 4e-3 * rng.standard_normal(nf)
    r, J = term_jacobian_focal(t, xi_r, xi_q, a_r, a_q, dof, nf)
    d = dof + nf
    assert J.shape == (len(r), 2 * d)
    ex = (lambda v: np.r_[v[0], v[0]]) if nf == 1 else (lambda v: v)

    def res(x):
        xr, xq = xi_r.copy(), xi_q.copy()
        xr[:dof], xq[:dof] = x[:dof], x[d:d + dof]
        return term_residuals(t, xr, xq, ex(x[dof:d]), ex(x[d + dof:]))

    x0 = np.r_[xi_r[:dof], a_r, xi_q[:dof], a_q]
    np.testing.assert_allclose(r, res(x0), rtol=0, atol=1e-12)
    for k in range(2 * d):
        e = np.zeros(2 * d)
        e[k] = 3e-5
        fd = (res(x0 + e) - res(x0 - e)) / 6e-5
        np.testing.assert_allclose(J[:, k], fd, rtol=1e-4, atol=1e-4 * np.abs(J[:, k]).max())
    for k in (dof, 2 * d - 1):  # a focal column of each frame: tens of px per unit scale
        assert np.abs(J[:, k]).max() > 10
    _, J0 = term_jacobian_focal(t, xi_r, xi_q, np.zeros(nf), np.zeros(nf), dof, nf)
    _, Jp = term_jacobian(t, xi_r, xi_q, dof)
    np.testing.assert_allclose(np.c_[J0[:, :dof], J0[:, d:d + dof]], Jp, rtol=0, atol=1e-9 * np.abs(Jp).max())


@pytest.mark.parametrize("focal,nf", [("scale", 1), ("xy", 2)])
def test_the_focal_solve_reaches_the_minimum_of_its_stated_objective(focal, nf):
    """The focal solve's reported costs are its objective written out independently, and BFGS on
    that objective (pose and focal parameters in prior units) finds no lower point."""
    terms = _problem()
    sigma, sf = prior_sigma(1.0, 0.05), 0.01
    fs = solve_frame_corrections(4, terms, sigma, focal=focal, sigma_focal=sf)
    assert fs.converged and fs.focal.shape == (4, 2)
    if nf == 1:
        assert np.array_equal(fs.focal[:, 0], fs.focal[:, 1])
    assert fs.cost_start == pytest.approx(_objective_focal(terms, np.zeros((4, 6)), np.zeros((4, 2)), sigma, sf, nf),
                                          rel=1e-12)
    assert fs.cost_end == pytest.approx(_objective_focal(terms, fs.xi, fs.focal, sigma, sf, nf), rel=1e-12)

    def f(u):
        u = u.reshape(4, 6 + nf)
        a = u[:, 6:] * sf
        return _objective_focal(terms, u[:, :6] * sigma, a if nf == 2 else np.repeat(a, 2, 1), sigma, sf, nf)

    res = minimize(f, np.zeros(4 * (6 + nf)), method="BFGS", options={"gtol": 1e-7, "maxiter": 3000})
    u = res.x.reshape(4, 6 + nf)
    assert fs.cost_end <= res.fun + 1e-9 * res.fun
    assert np.degrees(np.abs(fs.xi[:, :3] - u[:, :3] * sigma[:3]).max()) < 1e-4
    assert np.abs(fs.focal[:, :nf] - u[:, 6:] * sf).max() < 1e-5  # 0.001% (the scales here: ~0.1%)


def test_bad_focal_arguments_are_one_line_errors():
    terms = _problem()
    s = prior_sigma(1.0, 0.05)
    with pytest.raises(ValueError, match="focal must be one of none, scale, xy, got 'zoom'"):
        solve_frame_corrections(4, terms, s, focal="zoom")
    with pytest.raises(ValueError, match="sigma_focal must be a positive number"):
        solve_frame_corrections(4, terms, s, focal="scale", sigma_focal=0.0)
