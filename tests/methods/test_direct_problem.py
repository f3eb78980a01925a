"""The ``direct`` method on the one solver interface (``methods.direct_problem``): its
residual blocks are ``solve.lm.ResidualBlock``'s standard form (the block arithmetic on
their fields gives the cost and normal equations the numpy cost computed), the blocks'
normal equations are the whole cost's, and the run's events obey the LM layer's rules
(an accepted step moves the pose and divides the damping by 10, a rejected one keeps the
pose and multiplies it by 10; the damping restarts at each level).  Seconds: the
smooth synthetic image of test_direct_properties.py, no rendering."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfels.data.frame import Frame
from nerfels.methods.direct import (OUTSIDE_S, DirectConfig, Level, Problem, Reprojection, Samples, align, photometric_terms,
                                    se3_exp_np)
from nerfels.methods.direct_problem import DirectAlignment, blocks_of
from nerfels.solve.events import Recorder
from nerfels.solve.lm import ResidualBlock, normal_equations
from nerfels.solve.problem import LMSolver, Minimisation

from .test_direct_properties import K, H, W, _image, _level, _pose


def _samples(points: np.ndarray) -> Samples:
    M = len(points)
    return Samples(np.zeros((M, 2)), points, np.zeros(M, np.int64), 1, "all", np.zeros((M, 2), np.int64), (1, 1),
                   np.zeros((1, 2)), 1)


@pytest.mark.parametrize("robust", ["student-t", "huber", "none"])
@pytest.mark.parametrize("affine", [True, False])
def test_blocks_are_the_standard_form_of_the_cost(robust, affine):
    """``ResidualBlock.cost`` / ``normal_equations`` run on each block's fields agree with
    the cost and ``(H, g)`` the numpy evaluation computed (Student-t as Cauchy of scale
    sqrt(nu), a sample outside at rho(9), the reprojection's Cauchy in whitened pixels),
    and ``normal_equations`` over the blocks is the evaluation's ``(H, g)`` bit for bit."""
    rng = np.random.default_rng(5)
    level, points = _level(rng, 150)
    points = np.concatenate([points, [[50.0, 0.0, 1.0]]])  # one sample outside the query image
    level = Level(0, level.query, K, np.concatenate([level.ref_values, [0.5]]))
    cfg = DirectConfig(robust=robust, huber_k=0.9, student_nu=3.0, lambda_reprojection=0.6,
                       reprojection_scale_px=1.7, affine_brightness=affine)
    T = se3_exp_np(np.array([0.004, -0.003, 0.002, 0.003, 0.002, -0.004])) @ _pose()
    X = points[:30]
    p = X @ T[:3, :3].T + T[:3, 3]
    xy = (p @ K.T)[:, :2] / p[:, 2:] + rng.normal(0, 2.0, size=(30, 2))
    reproj = Reprojection(X, xy, K, 1.4, True)
    ab = np.array([0.12, -0.03]) if affine else np.zeros(2)
    n = 8 if affine else 6
    for jacobian in (True, False):
        ev = Problem(level, _samples(points), cfg, reproj).evaluate(T, ab, 0.04, jacobian)
        blocks = blocks_of(ev, cfg, reproj, n, OUTSIDE_S)
        assert len(blocks) == 2
        costs = [float(ResidualBlock.cost(b)) for b in blocks]
        np.testing.assert_allclose(costs, [ev.photo_cost, ev.reproj_cost], rtol=1e-12)
        assert float(sum(b.cost() for b in blocks)) == pytest.approx(ev.cost, rel=1e-15)
        if not jacobian:
            assert all(b.J is None for b in blocks)
            continue
        for b, (Hb, gb) in zip(blocks, [(ev.photo_H, ev.photo_g), (None, None)]):
            H_std, g_std = ResidualBlock.normal_equations(b)
            H_own, g_own = b.normal_equations()
            scale = float(H_own.abs().max())
            np.testing.assert_allclose(H_std.numpy(), H_own.numpy(), rtol=1e-10, atol=1e-13 * scale)
            np.testing.assert_allclose(g_std.numpy(), g_own.numpy(), rtol=1e-10, atol=1e-13 * float(g_own.abs().max()))
            if Hb is not None:
                np.testing.assert_array_equal(H_own.numpy(), Hb)
        Hs, gs = normal_equations(blocks)
        np.testing.assert_array_equal(Hs.numpy(), ev.H)
        np.testing.assert_array_equal(gs.numpy(), ev.g)
    # without the reprojection term: the photometric block alone
    ev = Problem(level, _samples(points), cfg, Reprojection(X, xy, K, 1.4, False)).evaluate(T, ab, 0.04, True)
    assert len(blocks_of(ev, cfg, Reprojection(X, xy, K, 1.4, False), n, OUTSIDE_S)) == 1


def _frames(rng) -> tuple[Frame, Frame, np.ndarray]:
    """A reference whose depth lifts to the points of ``_level`` (a textured slanted scene)
    and a query image that is ``_image`` itself at ``_pose()``."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    z = 2.0 + 0.3 * np.sin(0.02 * u) + 0.2 * (v / H)
    T = _pose()
    X = np.linalg.solve(K, np.stack([u.ravel(), v.ravel(), np.ones(u.size)])).T * z.reshape(-1, 1)  # ref camera
    p = X @ T[:3, :3].T + T[:3, 3]
    uq = (p @ K.T)[:, :2] / p[:, 2:]
    ref_grey = _image(uq[:, 0], uq[:, 1]).reshape(H, W)  # the query's image seen from the reference
    rgb = np.repeat(np.clip(ref_grey, 0, 1)[..., None], 3, -1)
    q = np.repeat(_image(u, v)[..., None], 3, -1)
    return Frame("r", rgb, z.astype(np.float32), K.copy(), np.eye(4)), Frame("q", q, None, K.copy(), T), T


def test_the_run_is_a_minimisation_whose_events_follow_the_lm_rules():
    """``align`` runs ``DirectAlignment`` through ``Minimisation`` with ``LMSolver``: the
    step events' ``accepted`` is the previous update's outcome, an accepted update moves
    the pose and divides the damping by 10 (Marquardt), a rejected one leaves the pose and
    multiplies it by 10; each level starts at ``lm_damping`` with ``accepted`` None; the
    levels' iterations add up to the result's; and the last event is the returned pose."""
    rng = np.random.default_rng(1)
    ref, query, T_true = _frames(rng)
    cfg = DirectConfig(direct_pixels=0, levels=2, iters=12, lm_damping=1e-4, lm_cost_tol=1e-9)
    from nerfels.methods.direct import pixel_samples

    samples = pixel_samples(ref, cfg)
    T0 = se3_exp_np(5 * np.array([0.01, -0.008, 0.006, 0.01, -0.01, 0.008])) @ T_true
    rec = Recorder()
    res = align(ref, query.rgb, query.K, T0, samples, cfg, None, [rec])
    assert res.status == "ok", res.message
    steps = rec.steps("direct")
    assert [s.step for s in steps[:-1]] == list(range(res.iterations)) and steps[-1].step == res.iterations
    assert sum(e["iterations"] for e in res.levels) == res.iterations and len(res.levels) == 2
    rejected = 0
    for prev, cur in zip(steps[:-2], steps[1:-1]):
        if cur.level != prev.level:  # a new level: a fresh LM layer
            assert cur.accepted is None and cur.damping == pytest.approx(1e-4)
            continue
        if cur.accepted:
            assert cur.damping == pytest.approx(max(prev.damping / 10, 1e-10))
            assert not np.array_equal(cur.T_query_ref, prev.T_query_ref)
        else:
            rejected += 1
            assert cur.damping == pytest.approx(prev.damping * 10)
            np.testing.assert_array_equal(cur.T_query_ref, prev.T_query_ref)
    assert 1 <= rejected <= sum(e["rejected"] for e in res.levels)  # measured: 2 of 13 updates
    np.testing.assert_array_equal(steps[-1].T_query_ref, res.T_query_ref)
    # it converged towards the query's pose from a 7.5 cm / 4 degree start
    from nerfels.geometry.numpy_ops import pose_errors_np

    assert pose_errors_np(res.T_query_ref, T_true)[0] < 0.3 * pose_errors_np(T0, T_true)[0]


def test_alignment_problem_on_the_interface_directly():
    """``DirectAlignment`` is an ordinary ``solve.problem.Problem``: a ``Minimisation`` of it
    with ``LMSolver`` lowers the cost at the finest level, and ``retract`` / ``restore``
    are the left update and its undo."""
    rng = np.random.default_rng(2)
    ref, query, T_true = _frames(rng)
    from nerfels.methods.direct import build_levels, fit_brightness, grey, pixel_samples, residual_scale

    cfg = DirectConfig(direct_pixels=0, levels=1, iters=8)
    samples = pixel_samples(ref, cfg)
    levels = build_levels(grey(ref.rgb), grey(query.rgb), ref.K, query.K, samples, 1)
    T0 = se3_exp_np(np.array([0.006, 0.004, -0.005, 0.01, 0.0, -0.01])) @ T_true
    ab0 = fit_brightness(levels[0], samples.points, T0)
    prob = DirectAlignment([Problem(levels[0], samples, cfg, None)], T0, ab0, lambda r: residual_scale(r, cfg),
                           se3_exp_np, OUTSIDE_S)
    first = float(prob.objective(0, last=False, jacobian=True).cost)
    start = prob.state()
    d = torch.tensor([0.001, 0, 0, 0, 0.002, 0, 0.01, 0.0], dtype=torch.float64)
    prob.retract(d)
    np.testing.assert_allclose(prob.T, se3_exp_np(d.numpy()[:6]) @ T0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(prob.ab, ab0 + d.numpy()[6:], rtol=0, atol=1e-15)
    prob.restore(start)
    assert prob.T is T0
    run = Minimisation(prob, LMSolver(cfg.lm_damping, cfg.lm_step_tol, cfg.lm_cost_tol), _stop(cfg.iters)).run()
    prob.finish()
    last = float(run.last.cost)
    assert not run.stopped and last < 0.5 * first
    r, valid, _, _ = photometric_terms(levels[0], samples.points, prob.T, prob.ab, jacobian=False)
    assert np.sqrt(np.mean(r[valid] ** 2)) < np.sqrt(np.mean(
        photometric_terms(levels[0], samples.points, T0, ab0, jacobian=False)[0] ** 2))


def _stop(iters: int):
    from nerfels.solve.problem import Stop

    return Stop(iters)
