"""Invariants of the one solver interface (nerfels.solve.problem) that hold for any
problem, checked by counting and by rescaling rather than by pinned numbers: a solver's
bookkeeping over restarts is the sum of what its updates reported, a gradient solver
leaves the problem on its constraint after every update, each step's event is built
before the problem hears of that update, and LM's stopping rules are relative (the same
problem with its residuals scaled stops at the same update for the same reason)."""

from __future__ import annotations

import math

import pytest
import torch

from nerfels.solve.events import Emitter, Recorder, StepState
from nerfels.solve.lm import ResidualBlock
from nerfels.solve.problem import AdamSolver, Evaluation, LMSolver, Minimisation, Problem, Schedule, Stop, minimise

from .test_problem import Curve

F64 = torch.float64
NOT_REJECTIONS = ("step below lm_step_tol", "predicted decrease below lm_gain_tol")


class Phases(Curve):
    """``Curve`` with a restart (a new phase, as a coarse-to-fine level) at given steps."""

    def __init__(self, restarts=(3, 6), **kw):
        super().__init__(**kw)
        self.restarts = restarts

    def begin(self, k, run):
        if k in self.restarts:
            run.restart()


def test_lm_rejections_are_counted_over_every_phase():
    """``LMSolver.info()["rejected"]`` is the number of updates it reported as tried and
    not accepted, whichever phase they fell in (start far: rejections in two phases)."""
    p = Phases(x0=(0.1, 2.0))
    solver = LMSolver(damping=1e-3, step_tol=0.0, cost_tol=0.0)
    minimise(p, solver, Stop(4))
    rejected = [k for k, info in p.steps if info.accepted is False and not info.failed
                and info.converged not in NOT_REJECTIONS]
    phases = {0 if k < 3 else 1 if k < 6 else 2 for k in rejected}
    assert len(phases) >= 2  # the property is about several phases
    assert solver.info()["rejected"] == len(rejected)


class Sphere(Problem):
    """Minimise ``|x - 2 u|^2`` on the unit sphere in 5-D (``u`` a unit vector; the
    constrained minimum is ``u``): ``project`` normalises ``x``."""

    def __init__(self):
        g = torch.Generator().manual_seed(4)
        self.d = torch.randn(5, generator=g, dtype=F64)
        x = torch.randn(5, generator=g, dtype=F64)
        self.x0 = x / x.norm()
        self.x = self.x0.clone().requires_grad_(True)
        self.norms = []

    def parameters(self):
        return [self.x]

    def project(self):
        with torch.no_grad():
            self.x.div_(self.x.norm())

    def objective(self, k, *, last, jacobian):
        return Evaluation(((self.x - 2 * self.d / self.d.norm()) ** 2).sum())

    def stepped(self, k, info):
        self.norms.append(float(self.x.detach().norm()))


def test_a_gradient_solver_leaves_the_problem_on_its_constraint_after_every_update():
    p = Sphere()
    run = minimise(p, AdamSolver(Schedule((0.1,), 0.2, 40)), Stop(120))
    assert len(p.norms) == 120 and not run.stopped
    assert max(abs(n - 1.0) for n in p.norms) < 1e-12
    u = p.d / p.d.norm()  # and it moved towards the constrained minimum u
    assert float((p.x.detach() - u).norm()) < 0.5 * float((p.x0 - u).norm())


class Watched(Phases):
    """Records, when each event is built, how many updates ``stepped`` has seen."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.seen_at_event = []

    def event(self, k, ev, info):
        self.seen_at_event.append((k, len(self.steps), info is None))
        return super().event(k, ev, info)


@pytest.mark.parametrize("solver", ["adam", "lm"])
def test_each_event_is_built_before_the_problem_hears_of_its_update(solver):
    """Step ``k``'s event (after update ``k``) is built when ``stepped`` has run for the
    ``k`` earlier updates only, so what a problem keeps from ``stepped`` (the joint
    refinement's ``accepted``) is the previous update's there; the last event has all."""
    p = Watched(x0=(1.0, 0.0))
    s = AdamSolver(Schedule.constant(0.05)) if solver == "adam" else LMSolver(1e-3, 0.0, 0.0)
    run = Minimisation(p, s, Stop(4), Emitter([Recorder()]))
    run.run()
    assert [k for k, *_ in p.seen_at_event] == list(range(run.k + 1))
    for k, seen, last in p.seen_at_event:
        assert seen == k, (k, seen, last)


@pytest.mark.parametrize("gain_tol,cost_tol", [(1e-5, 0.0), (0.0, 1e-6)])
def test_lm_stops_at_the_same_update_for_the_same_reason_when_the_residuals_are_scaled(gain_tol, cost_tol):
    """The tolerances are relative to the cost: residuals times 1e3 or 1e-3 (the cost
    times 1e6 or 1e-6) change neither where nor why LM stops."""

    class Scaled(Curve):
        def __init__(self, s):
            super().__init__(x0=(1.0, 0.0))
            self.s = s

        def objective(self, k, *, last, jacobian):
            ev = super().objective(k, last=last, jacobian=jacobian)
            b = ev.blocks[0]
            block = ResidualBlock(b.r * self.s, b.valid, 1.0, "none", 1.0, None if b.J is None else b.J * self.s)
            return Evaluation(block.cost(), [block], data=float(block.cost().detach()))

    outcomes = []
    for s in (1.0, 1e3, 1e-3):
        p = Scaled(s)
        solver = LMSolver(damping=1e-3, step_tol=0.0, cost_tol=cost_tol, gain_tol=gain_tol, rule="gain-ratio")
        run = minimise(p, solver, Stop(60))
        outcomes.append((run.k, solver.info()["converged"]))
    assert outcomes[0][1] and outcomes[0][0] < 60  # it stopped by the tolerance, not the cap
    assert outcomes[1] == outcomes[0] and outcomes[2] == outcomes[0]
