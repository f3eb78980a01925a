"""Issue 21 item 3: LM's predicted-decrease stop and gain-ratio damping (``solve.lm.Damping``,
``solve.optim.LevenbergMarquardt``), and the ``fast`` preset the refining methods default to.

On the real pairs most of LM's rejected steps came after the cost had converged: below
about 1e-5 of itself the cost is not smooth (float32 bakes, bilinear kinks), so the
Gauss-Newton steps there are rejected one after another while the damping climbs a decade
per rejection.  The tests below build that situation exactly: a quadratic whose cost is
evaluated with a deterministic, non-smooth perturbation of known size.
"""
import math

import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.methods.refine import DEFAULT_PRESET, split_refine_options
from nerfels.solve.joint import JointConfig
from nerfels.solve.lm import MU_FACTOR, MU_MIN, MU_RETRY, Damping, damped_step, predicted_decrease
from nerfels.solve.optim import LevenbergMarquardt

A = torch.tensor([[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 2.0]], dtype=torch.float64)  # SPD
X_STAR = torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64)
C0 = 10.0  # the cost at the minimum


N_KINK = torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64) / math.sqrt(3.0)
X_KINK = X_STAR - 0.01 * N_KINK  # a wall 1 cm short of the smooth part's minimum


def _cost(x, slope=0.0):
    """``C0 + (x - x*)^T A (x - x*)`` plus a ramp ``slope max(0, (x - x_k) . n)`` that the
    Gauss-Newton model does not see: past the wall at ``x_k`` (a cell edge of a bake, a
    sample leaving a footprint) the cost rises faster than the smooth part falls."""
    d = x - X_STAR
    return float(C0 + d @ A @ d + slope * torch.clamp((x - X_KINK) @ N_KINK, min=0.0))


def _run(lm, x, jitter, cap=60):
    """LM on ``_cost`` (residuals ``L (x - x*)``, ``A = L^T L``: H = A, g = A (x - x*)):
    ``(x, iterations, accepted, trials)``."""
    trials = [0]
    its = acc = 0
    cost = _cost(x, jitter)
    while not lm.done and its < cap:
        kept = []

        def trial(delta):
            trials[0] += 1
            kept[:] = [x + delta]
            return _cost(kept[0], jitter)

        info = lm.step(A, A @ (x - X_STAR), cost, trial)
        its += 1
        if info.accepted:
            x, acc = kept[0], acc + 1
            cost = _cost(x, jitter)
    return x, its, acc, trials[0]


def test_predicted_decrease_is_exact_on_a_quadratic():
    x = torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)
    g = A @ (x - X_STAR)
    for mu in (0.0, 1e-3, 1.0, 10.0):
        delta = damped_step(A, g, mu) if mu > 0 else -torch.linalg.solve(A, g)
        assert predicted_decrease(A, g, delta) == pytest.approx(_cost(x) - _cost(x + delta), rel=1e-12)


def test_gain_tol_stops_before_the_trial_and_names_the_rule():
    x = X_STAR + 1e-4
    lm = LevenbergMarquardt(damping=1e-3, step_tol=0.0, cost_tol=0.0, gain_tol=1e-6)
    info = lm.step(A, A @ (x - X_STAR), _cost(x), lambda d: pytest.fail("no trial below lm_gain_tol"))
    # predicted ~ (x - x*)^T A (x - x*) ~ 1e-7 < 1e-6 x 10
    assert info.converged == "predicted decrease below lm_gain_tol" and lm.done and info.accepted is False
    assert lm.rejected == 0  # a stop is not a rejected step
    off = LevenbergMarquardt(damping=1e-3, step_tol=0.0, cost_tol=0.0)  # gain_tol 0: the old rule, a trial
    calls = []
    off.step(A, A @ (x - X_STAR), _cost(x), lambda d: calls.append(d) or _cost(x + d))
    assert len(calls) == 1 and not off.done


def test_gain_ratio_damping_arithmetic():
    d = Damping(1e-3, "gain-ratio")
    d.accepted(0.9)
    assert d.mu == pytest.approx(1e-4)  # the model predicted well: / 10
    d.accepted(0.5)
    assert d.mu == pytest.approx(1e-4)  # fair: kept
    d.accepted(0.1)
    assert d.mu == pytest.approx(2e-4)  # poor: x 2
    d.rejected()
    assert d.mu == pytest.approx(MU_RETRY)  # 2e-3 raised to the retry floor
    d.rejected()
    assert d.mu == pytest.approx(MU_RETRY * MU_FACTOR)
    for _ in range(30):
        d.accepted(1.0)
    assert d.mu == MU_MIN
    m = Damping(1e-8)  # marquardt: x 10 from wherever, / 10 whatever the ratio
    m.rejected()
    assert m.mu == pytest.approx(1e-7)
    m.accepted(0.1)
    assert m.mu == pytest.approx(1e-8)
    with pytest.raises(ConfigError, match="damping rule"):
        Damping(1e-3, "nielsen")


def test_on_a_smooth_quadratic_both_rules_reach_the_minimum():
    x0 = torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)
    for lm in (LevenbergMarquardt(1e-3, 1e-12, 0.0), LevenbergMarquardt(1e-3, 1e-12, 0.0, 1e-12, "gain-ratio")):
        x, its, acc, _ = _run(lm, x0.clone(), 0.0)
        torch.testing.assert_close(x, X_STAR, rtol=0, atol=1e-6)
        assert acc >= 1 and its < 20


def test_on_a_rough_cost_the_fast_rule_stops_where_the_old_one_rejects_on():
    """The issue-21 situation ("aarrrrrrrrrr" on HoloLens): the first step lands near the
    smooth part's minimum, past a wall the model does not see; every later Gauss-Newton step
    there gains less than the ramp costs.  The old rule (step and cost tolerances 1e-10)
    rejects them one after another, a decade of damping each, until the step is under 1e-10;
    the ``fast`` rule stops as soon as the step's predicted decrease is below 1e-5 of the
    cost, without a trial, at the same point."""
    x0 = torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)
    slope = 1.0  # the ramp's: 15x the smooth part's at the wall
    old = LevenbergMarquardt(1e-3, 1e-10, 1e-10)
    old_x, old_its, old_acc, old_trials = _run(old, x0.clone(), slope)
    cfg = JointConfig.preset("fast")
    new = LevenbergMarquardt(cfg.lm_damping, cfg.lm_step_tol, cfg.lm_cost_tol, cfg.lm_gain_tol, cfg.lm_damping_rule)
    new_x, new_its, new_acc, new_trials = _run(new, x0.clone(), slope)
    assert old.converged == "step below lm_step_tol" and old_its - old_acc >= 10  # the wasted trials
    assert new.converged == "predicted decrease below lm_gain_tol" and new_trials <= 2 and new_its <= 3
    assert _cost(new_x, slope) <= _cost(old_x, slope) + 1e-5 * C0
    assert float((new_x - old_x).abs().max()) < 1e-6


def test_fast_preset_is_the_refining_default_and_paper_is_unchanged():
    fast = JointConfig.preset("fast")
    assert (fast.solver, fast.weighting, fast.lambda_photo, fast.iters) == ("lm", "noise", 1.0, 50)
    assert (fast.lm_damping_rule, fast.lm_gain_tol, fast.lm_damping) == ("gain-ratio", 1e-5, 1e-3)
    assert DEFAULT_PRESET == "fast"
    assert split_refine_options("planar", {}, {})[0] == fast
    paper = split_refine_options("planar", {"preset": "paper"}, {})[0]
    assert paper == JointConfig() == JointConfig.preset("paper-real")
    assert (paper.solver, paper.weighting, paper.iters, paper.lambda_photo) == ("adam", "paper", 200, 1000.0)
    assert (paper.lm_damping_rule, paper.lm_gain_tol) == ("marquardt", 0.0)  # LM fields as before (unused by Adam)
    noise = JointConfig.preset("noise")  # the older LM preset keeps its stopping rule
    assert (noise.lm_damping_rule, noise.lm_gain_tol) == ("marquardt", 0.0)
    for bad in ({"lm_gain_tol": -1.0}, {"lm_gain_tol": math.nan}, {"lm_damping_rule": "nielsen"}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            JointConfig(**bad)
