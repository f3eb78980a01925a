"""One solver interface: an objective (a ``Problem``), a solver, a stopping rule, one loop.

Every iterative solve of the project -- the joint refinement (``solve.joint``), iNeRF
(``methods.inerf``), the texture fit (``solve.inversion.fit_texture``), the Nerfel
inversion and the ``direct`` method's alignment (``methods.direct_problem``) -- is a ``Problem`` driven by :class:`Minimisation` (``minimise`` runs it to
the end), the way PixLoc's ``BaseOptimizer`` separates its cost (residuals, validity,
Jacobians), its robust loss (IRLS weights) and its update (the damped normal equations)
from the iteration, the logging and the early stop.  Here:

- **the problem** says what is minimised.  ``objective(k, last=, jacobian=)`` returns an
  :class:`Evaluation` at the current point: the scalar ``cost`` (with its autograd
  graph for a gradient solver), the cost as residual blocks
  (``solve.lm.ResidualBlock``: residuals ``[N, d]``, validity, weight, robust kernel,
  optional Jacobian ``[N, d, n]``) for a second-order solver, and the problem's own
  record of the evaluation (``data``), from which it builds its ``StepState``
  (``event``).  A gradient solver updates ``parameters()`` in place (then
  ``project()`` restores constraints, e.g. unit-norm codes); a second-order one moves
  the point with ``retract(delta)`` and undoes a rejected step with ``restore(state())``.
  Hooks: ``begin(k, run)`` before each evaluation (coarse-to-fine levels, pruning:
  it may ``run.restart()`` the solver on new parameters), ``record`` after it (history,
  best iterate), ``stepped`` after each update.
- **the solver** (:class:`Solver`; the registry, ``nerfels.solve.solvers``:
  ``register_solver``, ``make_solver``) turns an evaluation into an update and reports it as a
  ``solve.optim.StepInfo`` (learning rate / damping / accepted: the ``StepState``
  fields).  Built in: ``"adam"`` (:class:`AdamSolver`: Adam on the parameters with a
  learning-rate :class:`Schedule`) and ``"lm"`` (:class:`LMSolver`: Levenberg-Marquardt
  with IRLS on the blocks' normal equations).  ``needs`` says what it asks of
  ``objective``: ``"gradient"`` (a differentiable cost) or ``"jacobian"`` (blocks with
  Jacobians).
- **the stopping rule** (:class:`Stop`): ``iters`` updates (counted from the last
  ``restart``), or the solver's own convergence, or an evaluation that asks to stop
  (``Evaluation.stop``) or whose cost is not finite.

The loop (:meth:`Minimisation.step`, one update per call, so drivers may stop, inspect or
resume): ``begin`` -> ``objective`` (step ``k`` evaluates the point before update ``k``)
-> ``record`` -> after the last evaluation, or on a stop, emit that step's event and
end; else the solver's update, then the step's event (every ``emit_every``-th step and
the last: ``Emitter.due``) and ``stepped``.  So a run of ``iters`` updates evaluates
``iters + 1`` times, the last evaluation being the final point's, whatever the
observers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import torch
from torch import Tensor

from nerfels.errors import ConfigError
from nerfels.solve.events import Emitter
from nerfels.solve.lm import ResidualBlock, normal_equations
from nerfels.solve.optim import Adam, LevenbergMarquardt, StepInfo
from nerfels.solve.solvers import NEEDS, available_solvers, make_solver, register_solver


@dataclass(eq=False)
class Evaluation:
    """One evaluation of a problem at its current point.

    Attributes:
        cost: the scalar cost (a tensor; for a gradient solver with its autograd graph,
            unless it was the last evaluation).
        blocks: the cost as residual blocks (``sum(b.cost() for b in blocks) == cost``),
            with Jacobians when ``objective`` was asked for them.
        data: the problem's own record of the evaluation (what its ``event`` reports).
        stop: a reason the run must end at this evaluation ("" when it may go on).
        has_jacobian: the blocks carry their Jacobians although ``objective`` was not
            asked for them (a cost that renders the secant's stencil anyway,
            ``JointConfig.lm_accept="smoothed"``): a second-order solver that accepts
            this evaluation as a trial takes its next step from them, with no new
            evaluation.
    """

    cost: Tensor
    blocks: Sequence[ResidualBlock] = ()
    data: Any = None
    stop: str = ""
    has_jacobian: bool = False


class Problem:
    """An objective for :class:`Minimisation` (module docstring).  Subclasses implement
    ``objective`` and, for the solvers they are meant for, ``parameters`` (gradient
    solvers) or ``state`` / ``restore`` / ``retract`` (second-order solvers)."""

    def objective(self, k: int, *, last: bool, jacobian: bool) -> Evaluation:
        """The cost at the current point (step ``k``; ``last``: no update follows;
        ``jacobian``: the blocks with their Jacobians)."""
        raise NotImplementedError

    # gradient solvers
    def parameters(self) -> list[Tensor]:
        """The tensors a gradient solver updates in place (leaves with ``requires_grad``)."""
        raise NotImplementedError(f"{type(self).__name__} has no parameters for a gradient solver")

    def project(self) -> None:
        """After each gradient update: put the parameters back on their constraints."""

    # second-order solvers
    def state(self) -> Any:
        """The current point, as ``restore`` takes it back."""
        raise NotImplementedError(f"{type(self).__name__} has no point for a second-order solver")

    def restore(self, state: Any) -> None:
        raise NotImplementedError(f"{type(self).__name__} has no point for a second-order solver")

    def retract(self, delta: Tensor) -> None:
        """Move the current point by the increment ``delta [n]`` (the blocks' Jacobian columns)."""
        raise NotImplementedError(f"{type(self).__name__} has no point for a second-order solver")

    # hooks
    def begin(self, k: int, run: "Minimisation") -> None:
        """Before step ``k``'s evaluation."""

    def record(self, k: int, ev: Evaluation, *, last: bool, reason: str) -> None:
        """After step ``k``'s evaluation (``reason``: why the run stops there, else "")."""

    def event(self, k: int, ev: Evaluation, info: StepInfo | None) -> Any:
        """Step ``k``'s observer event (``info``: update ``k``, None after the last
        evaluation or a stop), or None for none."""
        return None

    def stepped(self, k: int, info: StepInfo) -> None:
        """After update ``k`` (also a failed one: ``info.failed``)."""


# ------------------------------------------------------------------ learning rates


@dataclass(frozen=True)
class Schedule:
    """Learning rates per update: parameter ``i``'s rate at update ``k`` (0-based) is
    ``base[i] * factor ** (k / period)`` (``factor = 1``: constant).  The joint refinement
    and iNeRF decay by ``lr_decay`` every ``lr_decay_steps`` updates; the inversion to
    ``lr_final_factor`` over its ``iters``."""

    base: tuple[float, ...]
    factor: float = 1.0
    period: float = 1.0

    def __post_init__(self) -> None:
        if not self.base or not all(math.isfinite(b) and b >= 0 for b in self.base):
            raise ConfigError(f"Schedule: base rates must be finite numbers >= 0, got {self.base!r}")
        if not (0 < self.factor <= 1) or not (math.isfinite(self.period) and self.period > 0):
            raise ConfigError(f"Schedule: factor must be in (0, 1] and period > 0, got {self.factor!r}, "
                              f"{self.period!r}")

    @classmethod
    def constant(cls, *rates: float) -> "Schedule":
        return cls(tuple(float(r) for r in rates))

    def rates(self, k: int) -> list[float]:
        return [b * self.factor ** (k / self.period) for b in self.base]

    def rate(self, k: int) -> float:
        """The first parameter's rate at update ``k`` (what ``StepState.lr`` shows)."""
        return self.rates(k)[0]


class DecayingRate:
    """What a config with fields ``lr``, ``lr_decay`` and ``lr_decay_steps`` offers (the
    joint refinement's Adam, iNeRF): its :class:`Schedule` and the rate of one update."""

    def schedule(self) -> Schedule:
        """The learning rates: ``lr * lr_decay ** (k / lr_decay_steps)`` at update ``k``."""
        return Schedule((self.lr,), self.lr_decay, self.lr_decay_steps)

    def lr_at(self, k: int) -> float:
        """Learning rate of update ``k`` (0-based)."""
        return self.schedule().rate(k)


# ------------------------------------------------------------------ solvers


class Solver:
    """Turns evaluations into updates (module docstring).  ``converged``: why the solver
    itself ends the run ("" while it goes on)."""

    name = ""
    needs = "gradient"

    @property
    def converged(self) -> str:
        return ""

    def reset(self, problem: Problem) -> None:
        """A fresh state on ``problem``'s current parameters or point."""

    def idle(self, k: int) -> StepInfo:
        """What the solver would report for update ``k`` without taking it (the event of
        a last evaluation): a gradient solver's rate, a second-order one's damping."""
        return StepInfo()

    def evaluate(self, problem: Problem, k: int, last: bool) -> Evaluation:
        with torch.set_grad_enabled(self.needs == "gradient" and not last):
            return problem.objective(k, last=last, jacobian=self.needs == "jacobian" and not last)

    def step(self, problem: Problem, ev: Evaluation, k: int) -> StepInfo:
        raise NotImplementedError

    def info(self) -> dict:
        """JSON-ready solver details for a result (e.g. LM's rejected steps)."""
        return {}


class AdamSolver(Solver):
    """Adam (``solve.optim.Adam``) on ``problem.parameters()`` with rates from ``schedule``
    (one per parameter); a non-finite gradient fails the step.

    Args:
        schedule: the learning rates.
        rule: Adam's arithmetic order (``solve.optim``: ``"kingma"`` or ``"torch"``).
        check_finite: fail on a non-finite gradient (False: update with it).
    """

    name = "adam"
    needs = "gradient"

    def __init__(self, schedule: Schedule, rule: str = "kingma", check_finite: bool = True):
        self.schedule, self.rule, self.check_finite = schedule, rule, check_finite
        self.adam: Adam | None = None

    def reset(self, problem: Problem) -> None:
        self.adam = Adam(problem.parameters(), rule=self.rule)

    def idle(self, k: int) -> StepInfo:
        return StepInfo(lr=self.schedule.rate(k))

    def step(self, problem: Problem, ev: Evaluation, k: int) -> StepInfo:
        params = self.adam.params
        grads = torch.autograd.grad(ev.cost, params, allow_unused=True, materialize_grads=True)
        if self.check_finite and not all(bool(torch.isfinite(g).all()) for g in grads):
            return StepInfo(lr=self.schedule.rate(k), failed="non-finite gradient")
        info = self.adam.step(list(grads), self.schedule.rates(k))
        problem.project()
        return info


class LMSolver(Solver):
    """Levenberg-Marquardt (``solve.optim.LevenbergMarquardt``) on the normal equations of
    the evaluation's blocks (``solve.lm``): a trial step is evaluated at
    ``retract(delta)`` and kept when it lowers the cost, else undone.  The evaluation at
    an accepted point (without Jacobians) is reused; the Jacobians are computed there
    when the next step needs them, unless that evaluation has them already
    (``Evaluation.has_jacobian``)."""

    name = "lm"
    needs = "jacobian"

    def __init__(self, damping: float = 1e-3, step_tol: float = 1e-10, cost_tol: float = 1e-10,
                 gain_tol: float = 0.0, rule: str = "marquardt"):
        self.settings = (damping, step_tol, cost_tol, gain_tol, rule)
        self.lm = LevenbergMarquardt(*self.settings)
        self.rejected = 0  # in the states before the current one
        self._ev: Evaluation | None = None
        self._has_J = False
        self.accepted: bool | None = None  # the last step's outcome

    @property
    def converged(self) -> str:
        return self.lm.converged

    @property
    def mu(self) -> float:
        return self.lm.mu

    def idle(self, k: int) -> StepInfo:
        return StepInfo(damping=self.lm.mu)

    def reset(self, problem: Problem) -> None:
        self.rejected += self.lm.rejected
        self.lm = LevenbergMarquardt(*self.settings)
        self._ev, self._has_J, self.accepted = None, False, None

    def evaluate(self, problem: Problem, k: int, last: bool) -> Evaluation:
        if self._ev is None or (not last and not self._has_J):
            with torch.no_grad():
                self._ev = problem.objective(k, last=last, jacobian=not last)
            self._has_J = not last
        return self._ev

    def step(self, problem: Problem, ev: Evaluation, k: int) -> StepInfo:
        with torch.no_grad():
            H, g = normal_equations(list(ev.blocks))
            start, candidate = problem.state(), []

            def trial(delta: Tensor) -> float:  # the cost at the moved point, kept for the commit
                problem.retract(delta)
                candidate[:] = [problem.state(), problem.objective(k + 1, last=False, jacobian=False)]
                problem.restore(start)
                return float(candidate[1].cost)

            info = self.lm.step(H, g, float(ev.cost), trial)
            if info.accepted:
                problem.restore(candidate[0])
                self._ev, self._has_J = candidate[1], bool(candidate[1].has_jacobian)
        if not info.failed:
            self.accepted = bool(info.accepted)
        return info

    def info(self) -> dict:
        return {"rejected": self.rejected + self.lm.rejected, "converged": self.lm.converged}


# ------------------------------------------------------------------ the built-in solvers


@register_solver("adam")
def _adam(config: Any) -> AdamSolver:
    """The joint refinement's Adam (the paper): ``lr`` decayed by ``lr_decay`` every ``lr_decay_steps``."""
    return AdamSolver(config.schedule())


@register_solver("lm")
def _lm(config: Any) -> LMSolver:
    return LMSolver(config.lm_damping, config.lm_step_tol, config.lm_cost_tol,
                    getattr(config, "lm_gain_tol", 0.0), getattr(config, "lm_damping_rule", "marquardt"))


# ------------------------------------------------------------------ stopping and the loop


@dataclass(frozen=True)
class Stop:
    """When a run ends: after ``iters`` updates since the run's last ``restart``, when the
    solver has converged, or at an evaluation that asks to stop or (``finite``) whose
    cost is not finite."""

    iters: int
    finite: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.iters, int) and self.iters >= 0):
            raise ConfigError(f"Stop: iters must be an integer >= 0, got {self.iters!r}")

    def over(self, updates: int, solver: Solver) -> bool:
        """Whether the evaluation after ``updates`` updates is the last."""
        return updates >= self.iters or bool(solver.converged)

    def check(self, k: int, ev: Evaluation) -> str:
        """Why the run ends at step ``k``'s evaluation ("" when it may go on)."""
        if ev.stop:
            return ev.stop
        if self.finite and not math.isfinite(float(ev.cost.detach())):
            return f"non-finite cost at step {k}"
        return ""


class Minimisation:
    """``problem`` minimised by ``solver`` until ``stop``, one update per :meth:`step`
    (module docstring for the order of the calls).

    Attributes:
        k: the next step to evaluate.
        start: the step the current phase (``restart``) began at.
        stopped: why the run ended early ("" when it ran to its end or goes on).
        last: the last evaluation (None before the first).
    """

    def __init__(self, problem: Problem, solver: Solver, stop: Stop, emitter: Emitter | None = None):
        if solver.needs not in NEEDS:
            raise ConfigError(f"solver {solver.name!r}: needs must be one of {', '.join(NEEDS)}")
        self.problem, self.solver, self.stop = problem, solver, stop
        self.emitter = emitter or Emitter()
        self.k = self.start = 0
        self.stopped = ""
        self.done = False
        self.last: Evaluation | None = None
        solver.reset(problem)

    def over(self, k: int | None = None) -> bool:
        """Whether step ``k``'s (default: the next) evaluation ends the current phase."""
        return self.stop.over((self.k if k is None else k) - self.start, self.solver)

    def restart(self, stop: Stop | None = None) -> None:
        """A new phase from the next step: the solver's state afresh on the problem's
        current parameters, the update count from 0 (``stop`` replaces the rule)."""
        self.solver.reset(self.problem)
        self.start = self.k
        if stop is not None:
            self.stop = stop

    def step(self) -> bool:
        """Evaluate step ``k``, record and report it, and (unless the run ends there)
        update once.  False once the run is over."""
        if self.done:
            return False
        k, problem, emitter = self.k, self.problem, self.emitter
        problem.begin(k, self)
        last = self.over(k)
        ev = self.solver.evaluate(problem, k, last)
        self.last = ev
        reason = self.stop.check(k, ev)
        problem.record(k, ev, last=last, reason=reason)
        if reason or last:
            if emitter.due(k, True):
                self._emit(k, ev, None)
            self.stopped, self.done = reason, True
            return False
        info = self.solver.step(problem, ev, k)
        if emitter.due(k):
            self._emit(k, ev, info)
        problem.stepped(k, info)
        if info.failed:
            self.stopped, self.done = f"{info.failed} at step {k}", True
            return False
        self.k = k + 1
        return True

    def run(self) -> "Minimisation":
        while self.step():
            pass
        return self

    def _emit(self, k: int, ev: Evaluation, info: StepInfo | None) -> None:
        event = self.problem.event(k, ev, info)
        if event is not None:
            self.emitter.emit(event)


def minimise(problem: Problem, solver: Solver, stop: Stop, emitter: Emitter | None = None) -> Minimisation:
    """Run ``problem`` with ``solver`` until ``stop``; the finished :class:`Minimisation`."""
    return Minimisation(problem, solver, stop, emitter).run()


__all__ = ["AdamSolver", "DecayingRate", "Evaluation", "LMSolver", "Minimisation", "NEEDS", "Problem", "Schedule", "Solver", "Stop",
           "available_solvers", "make_solver", "minimise", "register_solver"]
