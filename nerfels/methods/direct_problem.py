"""The ``direct`` method's alignment as a ``nerfels.solve.problem.Problem``, run by the
project's one loop (``Minimisation``) with its ``LMSolver``, as the joint refinement is.

``methods.direct`` keeps the cost (``direct.Problem.evaluate``: numpy, one pyramid level,
a fixed ``sigma``) and imports this module only when ``align`` runs, so importing the
method (its options, ``methods.registration``) loads no torch.  Here:

- :class:`DirectAlignment` is the problem: the point ``(T, alpha, beta)`` (``state`` /
  ``restore``; ``retract(delta)``: ``T <- exp(delta[:6]) T``, ``(alpha, beta) += delta[6:]``),
  the pyramid coarse to fine (``begin``: when a level's run is over -- ``iters`` updates
  or the LM layer converged -- and a finer level is left, that level's terms and
  ``sigma`` at the current point and ``run.restart()``), and ``sigma`` re-estimated at every
  linearisation point (after each accepted step, ``stepped``; ``sigma_update=start``: at each
  level's start only) and held fixed while a step is tried (``objective(jacobian=False)``).
- the ``Evaluation`` gives the cost as two residual blocks (:class:`ComputedBlock`): the
  photometric one (whitened residuals ``r / sigma``, a sample outside the query image at 3
  with a zero Jacobian row: ``rho(9)``; Student-t as ``solve.lm``'s Cauchy kernel of scale
  ``sqrt(nu)``, Huber of scale ``huber_k``, or none; divided by ``M``) and, when it is on,
  the reprojection one (``e / sigma_px``, Cauchy of scale ``reprojection_scale_px /
  sigma_px``, weight ``lambda_reprojection``, divided by ``N``).  Each block carries that
  standard form and the cost and normal equations ``direct.Problem.evaluate`` computed, so
  the port is bit-identical to the loop it replaced (``scripts/optim_bit_identity.py``)
  and ``ResidualBlock``'s own arithmetic on the same fields agrees to rounding
  (tests/methods/test_direct_problem.py).
- a linearisation point with a non-finite cost or Jacobian, or fewer than ``min_samples``
  samples in the query image, stops the run (``Evaluation.stop``); so does a failed LM step
  (``Minimisation``); ``direct.align`` then returns the start with ``status = "fallback"``.
- the events: a ``StepState`` before every update (``Minimisation`` emits it after the
  update with the damping it was solved with; ``accepted`` is the previous update's, as in
  the joint refinement) and at a stop; the final pose's event comes from ``align``, after
  its finest-level check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
import torch
from torch import Tensor

from nerfels.solve.lm import ResidualBlock
from nerfels.solve.optim import StepInfo
from nerfels.solve.problem import Evaluation, LMSolver, Minimisation, Problem, Stop

# ``methods.direct`` imports this module (in ``align``), so this one takes direct's pieces
# as arguments (the level costs, the scale estimate, the exponential, OUTSIDE_S) and
# names its types in annotations only: no import circle inside ``nerfels.methods``.


@dataclass(frozen=True, eq=False)
class ComputedBlock(ResidualBlock):
    """A residual block in ``ResidualBlock``'s standard form whose cost and normal
    equations were computed already (``value``, ``hessian [n, n]``, ``gradient [n]``:
    ``direct.Problem.evaluate``'s numpy arithmetic); ``ResidualBlock.cost(block)`` and
    ``ResidualBlock.normal_equations(block)`` recompute them from the fields."""

    value: float = 0.0
    hessian: np.ndarray | None = None  # [n, n]
    gradient: np.ndarray | None = None  # [n]

    def cost(self, rho: Tensor | None = None) -> Tensor:
        return torch.tensor(self.value, dtype=torch.float64)

    def normal_equations(self) -> tuple[Tensor, Tensor]:
        if self.hessian is None:
            raise ValueError("ComputedBlock.normal_equations: evaluated without the Jacobian")
        return torch.from_numpy(self.hessian), torch.from_numpy(self.gradient)


def photometric_kernel(config: "DirectConfig") -> tuple[str, float]:
    """``(robust, scale)`` of ``solve.lm.robust_loss`` that is ``direct.kernel`` on whitened
    residuals: Student-t ``nu log(1 + s / nu)`` is the Cauchy kernel of scale ``sqrt(nu)``."""
    if config.robust == "student-t":
        return "cauchy", math.sqrt(config.student_nu)
    if config.robust == "huber":
        return "huber", float(config.huber_k)
    return "none", 1.0


def blocks_of(ev: "direct.Evaluation", config: "DirectConfig", reproj: "Reprojection | None", n: int,
              outside_s: float) -> list[ComputedBlock]:
    """The residual blocks of one evaluation of ``direct.Problem`` (module docstring; a
    sample outside the query image costs ``rho(outside_s)``: ``direct.OUTSIDE_S``)."""
    sigma, valid = ev.sigma, ev.valid
    robust, scale = photometric_kernel(config)
    J = None if ev.J is None else torch.from_numpy((ev.J / sigma)[:, None, :])
    out = [ComputedBlock(
        r=torch.from_numpy(np.where(valid, ev.r / sigma, math.sqrt(outside_s))[:, None]),
        valid=torch.ones(len(valid), dtype=torch.bool), weight=1.0, robust=robust, scale=scale, J=J,
        norm=float(max(len(ev.r), 1)), value=ev.photo_cost, hessian=ev.photo_H, gradient=ev.photo_g)]
    if reproj is not None and reproj.active and ev.e is not None:
        s = reproj.sigma_px
        hessian = gradient = Je = None
        if ev.reproj_H is not None:
            hessian, gradient = np.zeros((n, n)), np.zeros(n)
            hessian[:6, :6], gradient[:6] = ev.reproj_H, ev.reproj_g
            Je = torch.from_numpy(np.concatenate([ev.Je / s, np.zeros((*ev.Je.shape[:2], n - 6))], -1))
        out.append(ComputedBlock(
            r=torch.from_numpy(ev.e / s), valid=torch.ones(len(ev.e), dtype=torch.bool),
            weight=float(config.lambda_reprojection), robust="cauchy", scale=config.reprojection_scale_px / s, J=Je,
            norm=float(len(ev.e)), value=ev.reproj_cost, hessian=hessian, gradient=gradient))
    return out


class LazyBlocks(Sequence):
    """An evaluation's blocks, built on first access (``blocks_of``): an LM trial, whose
    cost alone is read, builds none."""

    def __init__(self, *args):
        self._args, self._blocks = args, None

    def _get(self) -> list[ComputedBlock]:
        if self._blocks is None:
            self._blocks = blocks_of(*self._args)
        return self._blocks

    def __getitem__(self, i):
        return self._get()[i]

    def __len__(self) -> int:
        return len(self._get())


@dataclass(eq=False)
class Point:
    """The alignment's point: the pose, the brightness and (once computed: ``objective``
    fills them in on the point itself, so a state taken before a trial's evaluation
    carries them) the level's photometric terms there (``direct.photometric_terms``'s
    ``(r, valid, J, uv)``)."""

    T: np.ndarray  # [4, 4]
    ab: np.ndarray  # [2]
    terms: tuple | None = None


class DirectAlignment(Problem):
    """The direct alignment of one pair from ``T`` (module docstring).

    Args:
        costs: the cost at each pyramid level, finest first (``direct.Problem`` of the
            levels of ``direct.build_levels``; one samples, config and reprojection term).
        T, ab: the start pose and brightness.
        scale: ``r [m] -> sigma`` (``direct.residual_scale`` with the config).
        exp: the twist's exponential ``[6] -> [4, 4]`` (``direct.se3_exp_np``).
        outside_s: the whitened squared residual of a sample outside (``direct.OUTSIDE_S``).
        make_event: ``(k, T, ab, evaluation, level, damping, accepted) -> StepState``
            (``direct.align``'s), or None for no step events.

    Attributes:
        log: per finished level, coarse to fine, ``{"level", "iterations", "rejected",
            "converged", "sigma"}`` (``DirectResult.levels``).
        updates: LM updates over all levels.
    """

    def __init__(self, costs: "list[direct.Problem]", T: np.ndarray, ab: np.ndarray,
                 scale: Callable[[np.ndarray], float], exp: Callable[[np.ndarray], np.ndarray], outside_s: float,
                 make_event: Callable | None = None):
        self.costs, self.scale, self.exp, self.outside_s, self.make_event = costs, scale, exp, outside_s, make_event
        self.config, self.reproj = costs[0].config, costs[0].reproj
        self.n = costs[0].n
        self.log: list[dict] = []
        self.updates = 0
        self.run: Minimisation | None = None
        self._reason = ""
        self._enter(len(costs) - 1, Point(T, ab))

    # ---------------------------------------------------------------- levels

    def _enter(self, index: int, point: Point) -> None:
        """Level ``index`` at ``point``: its terms there and ``sigma`` from them."""
        self.cost = self.costs[index]
        self.level = self.cost.level
        terms = self.cost.residuals(point.T, point.ab, jacobian=True)
        self.point = Point(point.T, point.ab, terms)
        self.sigma = self.scale(terms[0][terms[1]])
        self.level_start, self.accepted = self.updates, None

    def _close_level(self, solver: LMSolver) -> None:
        self.log.append({"level": self.level.index, "iterations": self.updates - self.level_start,
                         "rejected": solver.lm.rejected, "converged": solver.lm.converged or "iterations",
                         "sigma": float(self.sigma)})

    def finish(self) -> None:
        """After the run: the last level's log entry."""
        self._close_level(self.run.solver)

    def begin(self, k: int, run: Minimisation) -> None:
        self.run = run
        if run.over(k) and self.level.index > 0:
            self._close_level(run.solver)
            self._enter(self.level.index - 1, self.point)
            run.restart()

    # ---------------------------------------------------------------- the point

    @property
    def T(self) -> np.ndarray:
        return self.point.T

    @property
    def ab(self) -> np.ndarray:
        return self.point.ab

    def state(self) -> Point:
        return self.point

    def restore(self, state: Point) -> None:
        self.point = state

    def retract(self, delta: Tensor) -> None:
        d = delta.numpy()
        T, ab = self.point.T, self.point.ab
        self.point = Point(self.exp(d[:6]) @ T, ab + d[6:8] if self.config.affine_brightness else ab)

    # ---------------------------------------------------------------- the cost

    def objective(self, k: int, *, last: bool, jacobian: bool) -> Evaluation:
        """The cost at the current point with the current ``sigma``; a trial
        (``jacobian=False``) computes the photometric Jacobian too, kept with the point for
        its linearisation should the step be accepted."""
        p = self.point
        if p.terms is None:
            p.terms = self.cost.residuals(p.T, p.ab, jacobian=True)
        r, valid, J, uv = p.terms
        ev = self.cost.evaluate(p.T, p.ab, self.sigma, jacobian, (r, valid, J if jacobian else None, uv))
        stop = ""
        if jacobian:
            n_in = int(ev.valid.sum())
            if not (math.isfinite(ev.cost) and np.isfinite(ev.H).all() and np.isfinite(ev.g).all()):
                stop = f"non-finite cost or Jacobian at step {k}"
            elif n_in < self.config.min_samples:
                stop = (f"{n_in} samples in the query image at step {k}, fewer than "
                        f"min_samples={self.config.min_samples}")
        return Evaluation(cost=torch.tensor(ev.cost, dtype=torch.float64),
                          blocks=LazyBlocks(ev, self.config, self.reproj, self.n, self.outside_s),
                          data=(ev, self.level, p.T, p.ab), stop=stop)

    # ---------------------------------------------------------------- hooks

    def record(self, k: int, ev: Evaluation, *, last: bool, reason: str) -> None:
        self._reason = reason

    def stepped(self, k: int, info: StepInfo) -> None:
        """After update ``k``: an accepted step re-linearises there, ``sigma`` re-estimated."""
        self.updates += 1
        self.accepted = bool(info.accepted)
        if info.accepted and self.config.sigma_update == "linearisation":
            r, valid = self.point.terms[:2]
            self.sigma = self.scale(r[valid])

    def event(self, k: int, ev: Evaluation, info: StepInfo | None) -> Any:
        """``(k, T, ab, evaluation, level, damping, accepted)`` for ``direct.align``'s
        ``StepState`` builder; None at a level's last evaluation that stops nothing (the
        final pose's event is ``align``'s)."""
        if self.make_event is None or (info is None and not self._reason):
            return None
        dev, level, T, ab = ev.data
        damping = self.run.solver.mu if info is None else info.damping
        return self.make_event(k, T, ab, dev, level, damping, self.accepted)


def solve(costs: "list[direct.Problem]", T: np.ndarray, ab: np.ndarray, emitter, make_event,
          scale: Callable[[np.ndarray], float], exp: Callable[[np.ndarray], np.ndarray],
          outside_s: float) -> DirectAlignment:
    """Run the alignment from ``(T, ab)`` with ``LMSolver`` (the config's damping and
    tolerances), ``iters`` updates a level at most; the finished problem."""
    problem = DirectAlignment(costs, T, ab, scale, exp, outside_s, make_event)
    cfg = problem.config
    solver = LMSolver(cfg.lm_damping, cfg.lm_step_tol, cfg.lm_cost_tol)
    problem.run = Minimisation(problem, solver, Stop(int(cfg.iters)), emitter)
    problem.run.run()
    problem.finish()
    return problem


__all__ = ["ComputedBlock", "DirectAlignment", "LazyBlocks", "Point", "blocks_of", "photometric_kernel", "solve"]
