"""The optimiser layer (nerfels.solve.optim): Adam's two arithmetic orders against
torch.optim.Adam (bit for bit / 1e-12), LM's acceptance, damping and convergence on a
nonlinear least-squares problem with a known minimum, and the events' fields."""

from __future__ import annotations

import math

import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.solve.lm import MU_FACTOR
from nerfels.solve.optim import Adam, LevenbergMarquardt, StepInfo


def _params(dtype):
    g = torch.Generator().manual_seed(0)
    return [torch.randn(4, 6, generator=g, dtype=dtype), torch.randn(4, 3, generator=g, dtype=dtype),
            torch.randn(4, 8, generator=g, dtype=dtype)]


def _loss(ps, A):
    return sum(((p @ A[: p.shape[-1], : p.shape[-1]]) ** 2).sum() + p.sin().sum() for p in ps)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_torch_rule_is_bit_identical_to_torch_adam_with_groups_and_a_schedule(dtype):
    """Three tensors with their own rates decayed every step, as the inversion drives it."""
    A = torch.randn(8, 8, generator=torch.Generator().manual_seed(1), dtype=dtype)
    ours = [p.clone().requires_grad_(True) for p in _params(dtype)]
    theirs = [p.clone().requires_grad_(True) for p in _params(dtype)]
    base = (0.02, 0.01, 0.05)
    opt = Adam(ours, rule="torch")
    ref = torch.optim.Adam([{"params": [p], "lr": lr} for p, lr in zip(theirs, base)])
    for k in range(25):
        lrs = [lr * 0.2 ** (k / 25) for lr in base]
        info = opt.step(torch.autograd.grad(_loss(ours, A), ours), lrs)
        for grp, lr in zip(ref.param_groups, lrs):
            grp["lr"] = lr
        ref.zero_grad(set_to_none=False)
        _loss(theirs, A).backward()
        ref.step()
        assert info.lr == lrs[0] and info.damping is None and info.accepted is None
    for a, b in zip(ours, theirs):
        assert torch.equal(a.detach(), b.detach())


def test_kingma_rule_equals_torch_adam_to_rounding():
    A = torch.randn(8, 8, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    ours = [p.clone().requires_grad_(True) for p in _params(torch.float64)]
    theirs = [p.clone().requires_grad_(True) for p in _params(torch.float64)]
    opt, ref = Adam(ours), torch.optim.Adam(theirs, lr=0.03)
    for _ in range(25):
        opt.step(torch.autograd.grad(_loss(ours, A), ours), 0.03)
        ref.zero_grad()
        _loss(theirs, A).backward()
        ref.step()
    for a, b in zip(ours, theirs):
        torch.testing.assert_close(a.detach(), b.detach(), rtol=1e-12, atol=1e-14)


def test_adam_errors_are_clear():
    with pytest.raises(ConfigError, match="rule"):
        Adam(torch.zeros(3), rule="sgd")
    opt = Adam([torch.zeros(3), torch.zeros(2)])
    with pytest.raises(ValueError, match="2 parameters but 1 gradients"):
        opt.step([torch.ones(3)], 0.1)


def _rosenbrock_problem():
    """Residuals ``r(x) = [10 (x1 - x0^2), 1 - x0]``: minimum 0 at ``(1, 1)``."""
    def residual(x):
        return torch.stack([10 * (x[1] - x[0] ** 2), 1 - x[0]])

    def jac(x):
        return torch.tensor([[-20 * x[0], 10.0], [-1.0, 0.0]], dtype=x.dtype)

    return residual, jac


def test_lm_reaches_the_known_minimum_with_a_monotone_cost():
    residual, jac = _rosenbrock_problem()
    x = torch.tensor([-1.2, 1.0], dtype=torch.float64)
    lm = LevenbergMarquardt(damping=1e-3, step_tol=1e-14, cost_tol=0.0)
    costs = [float((residual(x) ** 2).sum())]
    infos = []
    while not lm.done and len(infos) < 200:
        r, J = residual(x), jac(x)
        kept = []

        def trial(delta):
            kept[:] = [x + delta]
            return float((residual(kept[0]) ** 2).sum())

        info = lm.step(J.T @ J, J.T @ r, costs[-1], trial)
        infos.append(info)
        if info.accepted:
            x = kept[0]
        costs.append(float((residual(x) ** 2).sum()))
    torch.testing.assert_close(x, torch.ones(2, dtype=torch.float64), rtol=0, atol=1e-9)
    assert all(b <= a for a, b in zip(costs, costs[1:]))  # never above the previous cost
    assert lm.converged and len(infos) < 60
    # damping: /10 after an accepted step, x10 after a rejected one
    for a, b in zip(infos, infos[1:]):
        assert b.damping == pytest.approx(a.damping / MU_FACTOR if a.accepted else a.damping * MU_FACTOR)


def test_lm_rejects_a_non_finite_or_higher_trial_and_raises_the_damping():
    H, g = torch.eye(2, dtype=torch.float64), torch.tensor([1.0, 0.0], dtype=torch.float64)
    lm = LevenbergMarquardt(damping=1e-3)
    for value in (math.inf, math.nan, 5.0):
        mu = lm.mu
        info = lm.step(H, g, 1.0, lambda delta: value)
        assert info.accepted is False and info.damping == mu and lm.mu == pytest.approx(mu * MU_FACTOR)
        # the step solved (H + mu diag H) delta = -g
        assert info.step_norm == pytest.approx(1.0 / (1.0 + mu))
    assert lm.rejected == 3 and not lm.done
    stop = LevenbergMarquardt(damping=1e-3, step_tol=10.0)
    info = stop.step(H, g, 1.0, lambda delta: pytest.fail("no trial below step_tol"))
    assert info.converged == "step below lm_step_tol" and stop.done and info.accepted is False
    bad = LevenbergMarquardt().step(H, torch.tensor([math.nan, 0.0], dtype=torch.float64), 1.0, lambda d: 0.0)
    assert bad.failed == "non-finite LM step"


def test_step_info_fills_the_event_fields():
    assert StepInfo(lr=0.01).event_fields() == {"lr": 0.01, "damping": None, "accepted": None}
    assert StepInfo(damping=1e-3, accepted=True).event_fields() == {"lr": 0.0, "damping": 1e-3, "accepted": True}
