"""The optimiser layer: the arithmetic of Adam and Levenberg-Marquardt updates.

Every iterative solver of the project -- the joint refinement (``solve.joint``), the
Nerfel inversion and its texture fit (``solve.inversion``), the iNeRF baseline
(``methods.inerf``) and the ``direct`` method (``methods.direct_problem``) -- is a ``solve.problem.Problem`` run by that module's one loop;
its solvers (``AdamSolver``, ``LMSolver``) delegate the update to one of these, which
returns a ``StepInfo``:

    info = optimiser.step(...)          # Adam: (grads, lr); LM: (H, g, cost, trial)
    StepState(..., **info.event_fields())   # lr / damping / accepted, as the viewer shows them

``Adam`` (Kingma & Ba 2015, torch's defaults: betas 0.9 / 0.999, eps 1e-8, bias
correction, no weight decay) on a list of parameter tensors with one learning rate per
tensor.  Two orders of the same arithmetic, each bit-identical to the results its users
had before this layer existed (``scripts/optim_bit_identity.py``):

- ``rule="kingma"``: ``p -= lr * m_hat / (sqrt(v_hat) + eps)`` with ``m_hat = m / (1 -
  b1^t)``, ``v_hat = v / (1 - b2^t)`` -- the joint refinement's and iNeRF's;
- ``rule="torch"``: ``torch.optim.Adam``'s single-tensor CPU path (``m.lerp_(g, 1 - b1)``,
  ``p.addcdiv_(m, sqrt(v) / sqrt(1 - b2^t) + eps, value=-lr / (1 - b1^t))``) -- the
  inversion's, which used ``torch.optim.Adam`` itself.

They differ only in rounding (about 1e-16 relative per step; tested against
``torch.optim.Adam``: ``torch`` bit for bit, ``kingma`` to 1e-12).  Written out because
constructing ``torch.optim.Adam`` imports ``torch._dynamo``, about 2.5 s of start-up per
process for optimisers of a few hundred numbers.

``LevenbergMarquardt`` on a 6-DoF (or any ``n``-DoF) increment, given the Gauss-Newton
normal equations ``(H, g)`` at the current point (``solve.lm`` for the derivation): it
solves ``(H + mu diag(H)) delta = -g``, asks the caller's ``trial(delta)`` for the
cost there, accepts the step only if that cost is finite and lower (``mu /= 10``), else
rejects it (``mu *= 10``), and stops (``converged``) when the step norm falls below
``step_tol``, the decrease the Gauss-Newton model predicts for the step is below
``gain_tol`` of the cost (checked before the trial, which it saves; off by default), an
accepted step lowers the cost by less than ``cost_tol`` of it, or the damping reaches
its cap.  ``rule="gain-ratio"`` updates ``mu`` from how well the model predicted the
accepted step (``solve.lm.Damping``).  The caller keeps the candidate ``trial`` evaluated and
commits it when ``info.accepted``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from torch import Tensor

from nerfels.errors import ConfigError
from nerfels.solve.lm import Damping, damped_step, predicted_decrease

ADAM_RULES = ("kingma", "torch")


@dataclass(frozen=True)
class StepInfo:
    """What one optimiser update did.

    Attributes:
        lr: Adam: the learning rate of the update (the first parameter's); LM: 0.0.
        damping: LM: the damping ``mu`` the step was solved with (None for Adam).
        accepted: LM: whether the step lowered the cost and was kept (None for Adam).
        step_norm: Euclidean norm of the proposed increment (LM; NaN for Adam, which
            does not form it).
        converged: LM: why the solver stops after this step ("" while it goes on).
        failed: why the step could not be taken (a non-finite increment; "" when fine).
    """

    lr: float = 0.0
    damping: float | None = None
    accepted: bool | None = None
    step_norm: float = math.nan
    converged: str = ""
    failed: str = ""

    def event_fields(self) -> dict:
        """``{lr, damping, accepted}``: the ``StepState`` fields this update fills."""
        return {"lr": float(self.lr), "damping": self.damping, "accepted": self.accepted}


class Adam:
    """Adam on parameter tensors updated in place (module docstring for the two ``rule``s).

    Args:
        params: one tensor or a sequence of them (each keeps its own moments).
        betas, eps: torch's defaults.
        rule: ``"kingma"`` or ``"torch"``: the order of the arithmetic.
    """

    def __init__(self, params: Tensor | Sequence[Tensor], betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8, rule: str = "kingma"):
        if rule not in ADAM_RULES:
            raise ConfigError(f"Adam rule must be one of {', '.join(ADAM_RULES)}, got {rule!r}")
        self.params = [params] if isinstance(params, Tensor) else list(params)
        self.b1, self.b2 = betas
        self.eps = eps
        self.rule = rule
        self.m = [torch.zeros_like(p) for p in self.params]
        self.v = [torch.zeros_like(p) for p in self.params]
        self.t = 0

    @property
    def param(self) -> Tensor:
        """The first (for one-tensor users: the only) parameter."""
        return self.params[0]

    @torch.no_grad()
    def step(self, grads: Tensor | Sequence[Tensor], lr: float | Sequence[float]) -> StepInfo:
        """One update of every parameter with its gradient and learning rate (a single
        ``lr`` applies to all)."""
        grads = [grads] if isinstance(grads, Tensor) else list(grads)
        lrs = [float(lr)] * len(self.params) if isinstance(lr, (int, float)) else [float(x) for x in lr]
        if len(grads) != len(self.params) or len(lrs) != len(self.params):
            raise ValueError(f"Adam.step: {len(self.params)} parameters but {len(grads)} gradients and "
                             f"{len(lrs)} learning rates")
        self.t += 1
        b1, b2, t = self.b1, self.b2, self.t
        for p, g, m, v, a in zip(self.params, grads, self.m, self.v, lrs):
            if self.rule == "kingma":
                m.mul_(b1).add_(g, alpha=1 - b1)
                v.mul_(b2).addcmul_(g, g, value=1 - b2)
                p.sub_(a * (m / (1 - b1**t)) / ((v / (1 - b2**t)).sqrt() + self.eps))
            else:  # torch.optim.Adam's _single_tensor_adam, float step count
                m.lerp_(g, 1 - b1)
                v.mul_(b2).addcmul_(g, g, value=1 - b2)
                step = float(t)
                denom = (v.sqrt() / (1 - b2**step) ** 0.5).add_(self.eps)
                p.addcdiv_(m, denom, value=-(a / (1 - b1**step)))
        return StepInfo(lr=lrs[0])


class LevenbergMarquardt:
    """Levenberg-Marquardt steps with acceptance and Marquardt damping (module docstring).

    Args:
        damping: initial ``mu`` (relative to ``diag(H)``).
        step_tol: stop when the step's norm is below this.
        cost_tol: stop when an accepted step lowers the cost by less than this fraction.
        gain_tol: stop, before trying it, when the decrease the Gauss-Newton model
            predicts for the step is below this fraction of the cost (0: off).
        rule: the damping update (``solve.lm.Damping``: ``marquardt`` or ``gain-ratio``).
    """

    def __init__(self, damping: float = 1e-3, step_tol: float = 1e-10, cost_tol: float = 1e-10,
                 gain_tol: float = 0.0, rule: str = "marquardt"):
        self.damping = Damping(damping, rule)
        self.step_tol, self.cost_tol, self.gain_tol = float(step_tol), float(cost_tol), float(gain_tol)
        self.converged = ""  # why it stopped ("" while it goes on)
        self.rejected = 0  # rejected steps so far

    @property
    def mu(self) -> float:
        """The damping the next step is solved with."""
        return self.damping.mu

    @property
    def done(self) -> bool:
        return bool(self.converged)

    @torch.no_grad()
    def step(self, H: Tensor,  # [n, n] Gauss-Newton Hessian at the current point
             g: Tensor,  # [n] gradient / 2 at the current point
             cost: float,  # the current cost
             trial: Callable[[Tensor], float],  # delta [n] -> cost at the candidate (caller keeps it)
             ) -> StepInfo:
        """Solve the damped system, try the step, accept or reject it."""
        mu = self.damping.mu
        delta = damped_step(H, g, mu)  # [n]
        if not bool(torch.isfinite(delta).all()):
            return StepInfo(damping=mu, accepted=False, failed="non-finite LM step")
        norm = float(delta.norm())
        if norm < self.step_tol:
            self.converged = "step below lm_step_tol"
            return StepInfo(damping=mu, accepted=False, step_norm=norm, converged=self.converged)
        predicted = predicted_decrease(H, g, delta)
        if self.gain_tol > 0 and predicted < self.gain_tol * abs(cost):
            self.converged = "predicted decrease below lm_gain_tol"
            return StepInfo(damping=mu, accepted=False, step_norm=norm, converged=self.converged)
        new = trial(delta)
        accepted = math.isfinite(new) and new < cost
        if accepted:
            self.damping.accepted((cost - new) / predicted if predicted > 0 else 0.0)
            if cost - new <= self.cost_tol * abs(cost):
                self.converged = "cost decrease below lm_cost_tol"
        else:
            self.damping.rejected()
            self.rejected += 1
            if self.damping.exhausted:
                self.converged = "damping at its maximum: no step lowers the cost"
        return StepInfo(damping=mu, accepted=accepted, step_norm=norm, converged=self.converged)


__all__ = ["ADAM_RULES", "Adam", "LevenbergMarquardt", "StepInfo"]
