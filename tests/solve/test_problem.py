"""The one solver interface (nerfels.solve.problem): a Problem driven by Minimisation with
Adam or LM reaches the known minimum of a nonlinear least-squares problem, the loop's
order (iters + 1 evaluations, events every emit_every-th step and the last, the update's
rate / damping in them), the stopping rule, restarts and the registry's errors."""

from __future__ import annotations

import math

import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.solve.events import Emitter, Recorder, StepState
from nerfels.solve.lm import ResidualBlock
from nerfels.solve.problem import AdamSolver, Evaluation, LMSolver, Minimisation, Problem, Schedule, Stop, minimise
from nerfels.solve.solvers import available_solvers, make_solver

F64 = torch.float64


class Curve(Problem):
    """Fit ``y = a exp(b t)`` to exact samples of ``a = 2, b = -0.7``: the minimum is known
    (cost 0 at (2, -0.7)); residuals [N, 1], Jacobian [N, 1, 2] analytic."""

    TRUE = (2.0, -0.7)

    def __init__(self, x0=(1.0, 0.0), nan_at: int | None = None):
        self.t = torch.linspace(0, 3, 20, dtype=F64)
        self.y = self.TRUE[0] * torch.exp(self.TRUE[1] * self.t)
        self.x = torch.tensor(x0, dtype=F64, requires_grad=True)
        self.nan_at, self.calls, self.recorded, self.steps = nan_at, 0, [], []

    def parameters(self):
        return [self.x]

    def objective(self, k, *, last, jacobian):
        self.calls += 1
        a, b = self.x[0], self.x[1]
        e = torch.exp(b * self.t)
        r = (a * e - self.y)[:, None]
        if self.nan_at is not None and k >= self.nan_at:
            r = r * math.nan
        J = torch.stack([e, a * self.t * e], -1)[:, None, :] if jacobian else None
        block = ResidualBlock(r, torch.ones(len(r), dtype=torch.bool), 1.0, "none", 1.0, J)
        return Evaluation(block.cost(), [block], data=float(block.cost().detach()))

    def state(self):
        return self.x.detach().clone()

    def restore(self, state):
        self.x = state.clone().requires_grad_(True)

    def retract(self, delta):
        self.x = (self.x.detach() + delta).requires_grad_(True)

    def record(self, k, ev, *, last, reason):
        self.recorded.append((k, ev.data, last, reason))

    def stepped(self, k, info):
        self.steps.append((k, info))

    def event(self, k, ev, info):
        lr = 0.0 if info is None else info.lr
        return StepState(stage="curve", step=k, T_query_ref=None, losses={"total": ev.data}, lr=lr,
                         damping=None if info is None else info.damping)


def test_lm_reaches_the_known_minimum_with_a_monotone_cost():
    p = Curve()
    run = minimise(p, LMSolver(1e-3), Stop(100))
    assert run.stopped == "" and run.solver.converged  # converged before the cap
    torch.testing.assert_close(p.x.detach(), torch.tensor(Curve.TRUE, dtype=F64), rtol=0, atol=1e-8)
    costs = [c for _, c, _, _ in p.recorded]
    assert all(b <= a for a, b in zip(costs, costs[1:])) and costs[-1] < 1e-16


def test_adam_with_a_schedule_descends_and_the_loop_order_is_fixed():
    p = Curve()
    rec = Recorder()
    sched = Schedule((0.05,), 0.5, 10.0)
    run = Minimisation(p, AdamSolver(sched), Stop(30), Emitter([rec], 7))
    n = 0
    while run.step():
        n += 1
    assert n == 30 and run.done and not run.step()
    # iters + 1 evaluations, the last without an update
    assert [k for k, *_ in p.recorded] == list(range(31)) and p.recorded[-1][2] and not p.recorded[-2][2]
    assert [k for k, _ in p.steps] == list(range(30))
    # each update's rate is the schedule's, and the events carry it
    assert [info.lr for _, info in p.steps] == [0.05 * 0.5 ** (k / 10.0) for k in range(30)]
    steps = rec.steps("curve")
    assert [s.step for s in steps] == [0, 7, 14, 21, 28, 30]
    assert [s.lr for s in steps[:-1]] == [0.05 * 0.5 ** (k / 10.0) for k in (0, 7, 14, 21, 28)]
    assert p.recorded[-1][1] < 0.25 * p.recorded[0][1]


def test_adam_equals_the_same_updates_written_out():
    p, x = Curve(), torch.tensor((1.0, 0.0), dtype=F64)
    minimise(p, AdamSolver(Schedule.constant(0.02)), Stop(12))
    m = torch.zeros(2, dtype=F64)
    v = torch.zeros(2, dtype=F64)
    for t in range(1, 13):
        xr = x.clone().requires_grad_(True)
        cost = ((xr[0] * torch.exp(xr[1] * p.t) - p.y) ** 2).sum()
        (g,) = torch.autograd.grad(cost, xr)
        m = 0.9 * m + 0.1 * g
        v = 0.999 * v + 0.001 * g * g
        x = x - 0.02 * (m / (1 - 0.9**t)) / ((v / (1 - 0.999**t)).sqrt() + 1e-8)
    torch.testing.assert_close(p.x.detach(), x, rtol=1e-12, atol=1e-14)


def test_a_non_finite_cost_stops_the_run_and_the_last_event_is_forced():
    p = Curve(nan_at=4)
    rec = Recorder()
    run = minimise(p, AdamSolver(Schedule.constant(0.01)), Stop(50), Emitter([rec], 10))
    assert run.stopped == "non-finite cost at step 4" and run.k == 4
    assert p.recorded[-1][3] == run.stopped and len(p.steps) == 4
    assert [s.step for s in rec.steps("curve")] == [0, 4]


def test_a_non_finite_gradient_fails_the_update():
    class NaNGrad(Curve):
        def objective(self, k, *, last, jacobian):
            ev = super().objective(k, last=last, jacobian=jacobian)
            if k == 2 and not last:
                ev.cost = ev.cost + 0.0 * torch.sqrt(0.0 * self.x[0])  # finite cost, NaN gradient
            return ev

    p = NaNGrad()
    run = minimise(p, AdamSolver(Schedule.constant(0.01)), Stop(10))
    assert run.stopped == "non-finite gradient at step 2" and p.steps[-1][1].failed
    assert len(p.recorded) == 3


def test_restart_counts_iters_again_and_resets_the_solver():
    class Phases(Curve):
        def begin(self, k, run):
            if k == 5:
                run.restart()

    p = Phases()
    solver = AdamSolver(Schedule.constant(0.01))
    run = minimise(p, solver, Stop(5))
    assert run.start == 5 and [k for k, *_ in p.recorded] == list(range(11))
    assert solver.adam.t == 5  # fresh moments from step 5


def test_registry_and_errors():
    assert available_solvers()[:2] == ("adam", "lm")
    from nerfels.solve.joint import JointConfig

    cfg = JointConfig(lr=0.03, lm_damping=0.5)
    adam, lm = make_solver("adam", cfg), make_solver("lm", cfg)
    assert isinstance(adam, AdamSolver) and adam.schedule.rate(0) == 0.03 and adam.needs == "gradient"
    assert isinstance(lm, LMSolver) and lm.mu == 0.5 and lm.needs == "jacobian"
    with pytest.raises(ConfigError, match="solver must be one of adam, lm.*'sgd'"):
        make_solver("sgd", cfg)
    with pytest.raises(ConfigError, match="solver.*sgd"):
        JointConfig(solver="sgd")
    for bad in (lambda: Stop(-1), lambda: Schedule(()), lambda: Schedule((0.1,), 1.5)):
        with pytest.raises(ConfigError):
            bad()
    with pytest.raises(NotImplementedError, match="no parameters"):
        minimise(Problem(), AdamSolver(Schedule.constant(0.1)), Stop(1))
