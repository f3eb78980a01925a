"""nerfels.eval.frame_corrections, session 12's planted-bug campaign (docs/testing.md,
"Session 12"): every robust loss against scipy's ``least_squares`` cost of the same residuals,
its IRLS weight against central differences of the loss (``rho'(z) / z``), the solve under
the redescending Cauchy loss stationary for its stated objective, and the prior's sigmas in
radians."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from nerfels.eval.frame_corrections import (LOSSES, PairTerm, corrected_relative_pose, irls_weight, prior_sigma, rho,
                                            solve_frame_corrections)
from nerfels.eval.gt_check import sampson_residuals, se3_exp_np
from nerfels.geometry.numpy_ops import invert_pose

Z = np.array([-6.0, -2.5, -1.0, -0.3, 0.05, 0.4, 1.0, 1.7, 3.0, 8.0])


@pytest.mark.parametrize("loss", LOSSES)
def test_each_loss_is_scipys_cost_of_the_same_residuals(loss):
    """scipy's ``least_squares`` reports ``cost = 1/2 sum rho_scipy(f^2)``; the module's
    ``rho(z)`` is stated as scipy's forms, so ``sum rho(z)`` is that cost (f_scale 1)."""
    res = least_squares(lambda x: Z * (1.0 + 0.0 * x[0]), x0=[0.0], loss=loss, f_scale=1.0, max_nfev=1)
    assert float(np.sum(rho(Z, loss))) == pytest.approx(res.cost, rel=1e-12)
    # and elementwise, each z alone
    for z in Z:
        r1 = least_squares(lambda x, z=z: np.array([z]) * (1.0 + 0.0 * x[0]), x0=[0.0], loss=loss, max_nfev=1)
        assert float(rho(np.array([z]), loss)[0]) == pytest.approx(r1.cost, rel=1e-12)


@pytest.mark.parametrize("loss", LOSSES)
def test_irls_weight_is_the_loss_derivative_over_z(loss):
    h = 1e-6
    d = (rho(Z + h, loss) - rho(Z - h, loss)) / (2 * h)
    np.testing.assert_allclose(irls_weight(Z, loss), d / Z, rtol=1e-7, atol=0)


def test_prior_sigma_is_in_radians_and_metres():
    s = prior_sigma(2.0, 0.05)
    np.testing.assert_array_equal(s, [math.pi / 90] * 3 + [0.05] * 3)


def _problem(seed=1):
    """Three frames along x looking along +z, the points' exact projections with a few
    gross outliers (where soft_l1 and Cauchy differ most), a planted error on each pose."""
    rng = np.random.default_rng(seed)
    K = np.array([[280.0, 0, 150], [0, 300.0, 110], [0, 0, 1]])
    T = []
    for i in range(3):
        Ti = se3_exp_np(np.r_[np.radians([0.3 * i, 1.5 * i, -0.2 * i]), 0, 0, 0])
        Ti[:3, 3] = [0.12 * i, 0.02 * i, 0.03 * i]
        T.append(Ti)
    pts = np.column_stack([rng.uniform(-2, 2, 300), rng.uniform(-1.5, 1.5, 300), rng.uniform(3, 6, 300)])
    filed = [Ti @ invert_pose(se3_exp_np(np.r_[np.radians(0.3) * rng.standard_normal(3),
                                                0.006 * rng.standard_normal(3)])) for Ti in T]
    terms = []
    for i, j in ((0, 1), (1, 2), (0, 2)):
        uv = []
        for f in (i, j):
            p = (np.column_stack([pts, np.ones(len(pts))]) @ invert_pose(T[f]).T)[:, :3]
            uv.append((p @ K.T)[:, :2] / p[:, 2:3])
        a, b = uv[0][:60] + 0.3 * rng.standard_normal((60, 2)), uv[1][:60] + 0.3 * rng.standard_normal((60, 2))
        b[:6] += rng.uniform(-15, 15, (6, 2))  # gross outliers
        terms.append(PairTerm(i, j, a, b, K, K, invert_pose(filed[j]) @ filed[i]))
    return terms


def _cauchy_objective(terms, xi, sigma, scale):
    """The stated objective under Cauchy, written out: ``log(1 + (s / scale)^2) / 2`` per
    residual plus the quadratic prior."""
    c = 0.0
    for t in terms:
        r = sampson_residuals(t.xy_ref, t.xy_query, t.K_ref, t.K_query,
                              corrected_relative_pose(t.T_query_ref, xi[t.i_ref], xi[t.i_query]))
        c += float(np.sum(0.5 * np.log1p((r / scale) ** 2)))
    return c + 0.5 * float(np.sum((xi / sigma) ** 2))


def test_the_cauchy_solve_is_stationary_for_its_stated_objective():
    terms = _problem()
    sigma, scale = prior_sigma(0.5, 0.02), 0.7
    fs = solve_frame_corrections(3, terms, sigma, scale_px=scale, loss="cauchy", max_iter=200)
    assert fs.converged
    assert fs.cost_end == pytest.approx(_cauchy_objective(terms, fs.xi, sigma, scale), rel=1e-12)
    assert fs.cost_start == pytest.approx(_cauchy_objective(terms, np.zeros((3, 6)), sigma, scale), rel=1e-12)
    assert fs.cost_end < 0.7 * fs.cost_start
    # the objective's gradient in prior units (central differences) vanishes at the solution,
    # against the prior's pull there (|u| of a sigma or more)
    u = fs.xi / sigma
    g = np.zeros((3, 6))
    for f in range(3):
        for k in range(6):
            e = np.zeros((3, 6))
            e[f, k] = 1e-4 * sigma[k]
            g[f, k] = (_cauchy_objective(terms, fs.xi + e, sigma, scale)
                       - _cauchy_objective(terms, fs.xi - e, sigma, scale)) / 2e-4
    assert np.abs(u).max() > 0.5
    assert np.abs(g).max() < 1e-3 * max(1.0, np.abs(u).max()), (np.abs(g).max(), np.abs(u).max())
