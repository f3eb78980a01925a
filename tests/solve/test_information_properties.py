"""Properties of ``nerfels.solve.information`` that its closed-form tests leave open
(docs/testing.md): the cost slices on *asymmetric* offsets against ``term_costs`` at the
moved poses computed here (symmetric offsets cannot tell the rotation axes from the
translation ones, nor degrees from radians, by their argmin); the joint term is the sum
of the terms in the cost, figure by figure; the derived deviations against central
differences of ``t`` and ``c = -R^T t`` under the left twist."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfels.geometry.se3 import se3_exp
from nerfels.solve.information import cost_slices, pose_information, term_costs, term_information

from .test_information import _planar_problem


@pytest.fixture(scope="module")
def planar():
    return _planar_problem()


def test_cost_slices_are_term_costs_at_the_moved_poses(planar):
    problem, T_true = planar
    T = se3_exp(torch.tensor([0.002, -0.001, 0.003, 0.004, -0.002, 0.001], dtype=torch.float64)) @ T_true
    offs_t, offs_r = np.array([0.003, -0.011]), np.array([0.4, -1.3])
    sl = cost_slices(problem, T, offs_t, offs_r)
    for j in range(6):
        for i in range(2):
            xi = torch.zeros(6, dtype=torch.float64)
            xi[j] = float(np.radians(offs_r[i])) if j < 3 else float(offs_t[i])
            want = term_costs(problem, se3_exp(xi) @ T)
            for term, value in want.items():
                assert sl[term][j, i] == pytest.approx(value, rel=1e-12), (term, j, i)


def test_the_joint_term_is_the_sum_of_the_terms_in_the_cost(planar):
    problem, T_true = planar
    T = se3_exp(torch.tensor([0.003, 0.001, -0.002, -0.006, 0.004, 0.002], dtype=torch.float64)) @ T_true
    info = pose_information(problem, T, patches=False)
    assert info.in_cost == ("reprojection", "photometric")
    rep, pho, joint = info.terms["reprojection"], info.terms["photometric"], info.terms["joint"]
    for name in ("gradient", "hessian", "fisher"):
        np.testing.assert_allclose(getattr(joint, name), getattr(rep, name) + getattr(pho, name), rtol=1e-12,
                                   err_msg=name)
    assert joint.cost == pytest.approx(rep.cost + pho.cost, rel=1e-12) and joint.n == rep.n + pho.n
    costs = term_costs(problem, T)
    assert rep.cost == pytest.approx(costs["reprojection"], rel=1e-12)
    assert pho.cost == pytest.approx(costs["photometric"], rel=1e-12)


def test_deviations_are_the_covariance_through_central_differences_of_t_and_c():
    """A full-rank fisher with distinct scales: ``sigma_t_m``, ``sigma_r_deg`` (degrees)
    and ``centre_cov_m2`` against ``d t / d xi`` and ``d c / d xi`` of ``exp(xi) T``
    by central differences, at a pose with a non-trivial rotation and translation."""
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 6)) * np.array([30.0, 20.0, 50.0, 4.0, 9.0, 2.0])
    fisher = A.T @ A + np.diag([1.0, 2.0, 3.0, 0.5, 0.2, 0.1])
    cov = np.linalg.inv(fisher)
    T = se3_exp(torch.tensor([0.4, -0.3, 0.2, 0.5, -1.2, 0.8], dtype=torch.float64))
    info = term_information(T, np.zeros(6), fisher, fisher, 1.0, 0.0, 6)
    h = 1e-6

    def moved(xi):
        Tm = (se3_exp(torch.from_numpy(xi)) @ T).numpy()
        return Tm[:3, 3], -Tm[:3, :3].T @ Tm[:3, 3]

    Jt, Jc = np.zeros((3, 6)), np.zeros((3, 6))
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        (tp, cp), (tm, cm) = moved(d), moved(-d)
        Jt[:, j], Jc[:, j] = (tp - tm) / (2 * h), (cp - cm) / (2 * h)
    np.testing.assert_allclose(info.sigma_t_m, np.sqrt(np.diag(Jt @ cov @ Jt.T)), rtol=1e-6)
    np.testing.assert_allclose(info.centre_cov_m2, Jc @ cov @ Jc.T, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(info.sigma_r_deg, np.degrees(np.sqrt(np.diag(cov)[:3])), rtol=1e-12)
    # The shift is the Newton step -H^-1 g, in the twist's order (omega, v).
    g = rng.normal(size=6)
    np.testing.assert_allclose(term_information(T, g, fisher, fisher, 1.0, 0.0, 6).shift,
                               -np.linalg.solve(fisher, g), rtol=1e-9)
