"""Levenberg-Marquardt with IRLS on a 6-DoF left twist: the second-order pieces.

The joint objective (``nerfels.solve.joint``) is a sum of robust residual blocks,

    C(xi) = sum_b  a_b  sum_i  rho_b(|r_bi(xi)|^2),     T(xi) = exp(xi) T_k

with ``r_bi`` a ``d``-vector (``d = 2`` pixels for a keypoint, ``d = 3`` colours for a
patch sample), ``a_b`` the block's weight and ``rho_b`` one of ``joint.robust_loss``'s
kernels.  Around the current pose ``T_k`` (``xi = 0``), with ``J_bi = d r_bi / d xi``
and the IRLS weights ``w_bi = rho_b'(|r_bi|^2)`` (Triggs et al. 2000, sec. 4.3; what
poselib's ``lm_impl`` does), Gauss-Newton approximates

    H = sum a_b w_bi J_bi^T J_bi,     g = sum a_b w_bi J_bi^T r_bi      (= grad C / 2)

and Levenberg-Marquardt solves ``(H + mu diag(H)) delta = -g`` (Marquardt's scaling,
so radians and metres are damped alike).  A step is *accepted* only when the true
robust cost at ``exp(delta) T_k`` is lower (then ``mu /= 10``); otherwise it is
rejected, the pose stays and ``mu *= 10`` -- so the returned cost never exceeds the
start's.  Run to a stationary point of ``C``, this is the fixed point of IRLS.

Jacobians: the reprojection block analytically (``reprojection_jacobian``: for a
query-frame point ``p = (x, y, z)``, ``d p / d xi = [-[p]_x, I]`` under the left
update, times the pinhole's ``d uv / d p``), the photometric block by reverse mode per
ray for the Nerfels (``patch_jacobian``, ``"reverse-per-ray"``: each ray its own copy
of the twist, three backward passes) or forward-mode autograd for the other patch
models (the six pose tangents pushed through ``predict`` in one vectorised pass),
chained with the exact derivative of the bilinear
sampling of the query image (``bilinear_derivative``; PyTorch's ``grid_sample`` has
no forward-mode rule, so it is applied by hand).  Tests
check each Jacobian against the other and against central finite differences in
float64 (tests/solve/test_lm.py).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

from nerfels.errors import ConfigError
from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.so3 import hat

ROBUST_LOSSES = ("none", "huber", "cauchy")  # robust_loss's kernels (JointConfig.robust, robust_photo)

# Damping bounds and factor (poselib's lm_impl: 1e-10 .. 1e10, x/÷ 10).
MU_MIN, MU_MAX, MU_FACTOR = 1e-10, 1e10, 10.0
# Damping(rule="gain-ratio"): a rejected step is retried with mu >= this.  With Marquardt's
# scaling a damping below about 1e-3 leaves the step as it was (within 1% on the issue-21
# pairs), so climbing back from 1e-8 one decade per rejection retried the same step 5 times.
MU_RETRY = 1e-2


def bilinear_derivative(image: Tensor,  # [C, H, W]
                         uv: Tensor,  # [..., 2]
                         ) -> tuple[Tensor, Tensor]:
    """``(d/du, d/dv)`` ``[..., C]`` of the bilinear interpolation of ``image`` at ``uv``.

    With ``u0 = floor(u)`` (clamped to ``[0, W - 2]``) and ``fu = u - u0`` (likewise
    ``v``): ``d/du = (1 - fv) (I[v0, u0+1] - I[v0, u0]) + fv (I[v0+1, u0+1] - I[v0+1, u0])``
    and symmetrically ``d/dv``.  Outside the image ``grid_sample``'s border clamp makes
    the value constant, so the derivative there is 0.
    """
    C, H, W = image.shape
    u, v = uv[..., 0], uv[..., 1]
    u0 = u.detach().floor().clamp(0, W - 2)
    v0 = v.detach().floor().clamp(0, H - 2)
    fu, fv = (u - u0).clamp(0, 1), (v - v0).clamp(0, 1)
    i00 = (v0 * W + u0).long()
    flat = image.reshape(C, H * W).to(uv.dtype)

    def at(idx: Tensor) -> Tensor:  # [..., C]
        return flat[:, idx.reshape(-1)].T.reshape(*idx.shape, C)

    I00, I01, I10, I11 = at(i00), at(i00 + 1), at(i00 + W), at(i00 + W + 1)
    fu, fv = fu[..., None], fv[..., None]
    du = (1 - fv) * (I01 - I00) + fv * (I11 - I10)
    dv = (1 - fu) * (I10 - I00) + fu * (I11 - I01)
    inside_u = ((u >= 0) & (u <= W - 1))[..., None]
    inside_v = ((v >= 0) & (v <= H - 1))[..., None]
    zero = torch.zeros((), dtype=uv.dtype)
    return torch.where(inside_u, du, zero), torch.where(inside_v, dv, zero)


def reprojection_jacobian(T: Tensor,  # [4, 4] T_query_ref
                          points: Tensor,  # [M, 3] reference camera
                          camera: PinholeCamera) -> tuple[Tensor, Tensor]:
    """``uv [M, 2]`` projections and ``J [M, 2, 6]`` = ``d uv / d xi`` of ``exp(xi) T`` at 0."""
    p = points @ T[:3, :3].T + T[:3, 3]  # [M, 3] query camera
    uv, _ = camera.project(p)
    x, y, z = p.unbind(-1)
    zs = torch.where(z.abs() > 1e-9, z, torch.full_like(z, 1e-9))
    zero = torch.zeros_like(z)
    d_uv_d_p = torch.stack([  # [M, 2, 3]
        torch.stack([camera.fx / zs, zero, -camera.fx * x / zs**2], -1),
        torch.stack([zero, camera.fy / zs, -camera.fy * y / zs**2], -1),
    ], -2)
    eye = torch.eye(3, dtype=p.dtype).expand(len(p), 3, 3)
    d_p_d_xi = torch.cat([-hat(p), eye], -1)  # [M, 3, 6]: omega x p + v
    return uv, d_uv_d_p @ d_p_d_xi


def pose_tangents(T: Tensor,  # [4, 4]
                  ) -> Tensor:
    """``[6, 4, 4]``: ``d (exp(xi) T) / d xi_j`` at ``xi = 0`` = ``G_j T`` with the generators
    ``G_j`` of ``[omega, v]`` (``hat(e_j)`` in the rotation block, ``e_j`` in the translation
    column)."""
    G = torch.zeros(6, 4, 4, dtype=T.dtype)
    G[:3, :3, :3] = hat(torch.eye(3, dtype=T.dtype))
    G[3:, :3, 3] = torch.eye(3, dtype=T.dtype)
    return G @ T


JACOBIAN_METHODS = ("reverse-per-ray", "forward-ad", "central-differences")


# torch's forward-mode AD keeps its levels process-wide, not per thread: two threads in
# ``torch.func.jvp`` at once (the viewer's Pull tab measuring while a solve runs) break
# each other's levels ("forward AD level with an invalid index"), or send one to the
# central-difference fallback.  ``patch_jacobian`` holds this lock around its jvp.
_FORWARD_AD = threading.RLock()


def patch_jacobian(model, T: Tensor,  # [4, 4]
                   fd_step: float = 1e-6, how: str | None = None) -> tuple[Tensor, Tensor, str]:
    """``(J_uv [P, S, 2, 6], J_colour [P, S, 3, 6], how)``: derivatives of a patch model's
    query pixels and colours in the left twist at ``T``.

    ``how`` (None: the first that applies, in this order):

    - ``"reverse-per-ray"``: a model with fixed query pixels whose colours each depend
      on the pose through their own ray only (``NerfelPatches``) offers
      ``colour_jacobian(T)``: every ray gets its own copy of the twist, and one render
      plus three backward passes (one per colour channel) give the exact Jacobian
      (``NerfelPatches.colour_jacobian``); ``J_uv`` is 0.  The baked Nerfels' default:
      their ``grid_sample`` has no forward-mode rule.
    - ``"forward-ad"``: the six pose tangents ``G_j T`` pushed through ``model.predict``
      by ``torch.func.jvp`` in one ``vmap``.
    - ``"central-differences"``: ``exp(+-h e_j) T`` with ``h = fd_step``, 12 renders
      (O(h^2) away from the bilinear kinks; the reference the others are tested
      against, tests/solve/test_lm.py).  Where forward mode fails (an operation without
      a forward-mode rule), this is the fallback.

    Passing back the ``how`` an earlier call returned skips the attempts bound to fail;
    the result is the same.
    """
    if how is not None and how not in JACOBIAN_METHODS:
        raise ConfigError(f"patch Jacobian: how must be one of {', '.join(JACOBIAN_METHODS)} or None, got {how!r}")
    tangents = pose_tangents(T)

    def f(Tx: Tensor) -> tuple[Tensor, Tensor]:
        p = model.predict(Tx)
        return p.uv, p.colour

    if how in (None, "reverse-per-ray") and hasattr(model, "colour_jacobian"):
        _, d_colour = model.colour_jacobian(T)  # [P, S, 3, 6]
        uv = model.uv
        d_uv = torch.zeros(*uv.shape, 6, dtype=torch.float64)
        return d_uv, d_colour, "reverse-per-ray"
    if how == "reverse-per-ray":
        raise ConfigError(f"patch Jacobian: {type(model).__name__} has no colour_jacobian (reverse-per-ray)")
    try:
        if how == "central-differences":
            raise NotImplementedError("known: no forward-mode rule")
        with _FORWARD_AD:  # torch's forward-AD levels are process-wide: one thread at a time
            d_uv, d_colour = torch.func.vmap(lambda t: torch.func.jvp(f, (T,), (t,))[1])(tangents)  # [6, P, S, .]
        how = "forward-ad"
    except (NotImplementedError, RuntimeError):
        if how == "forward-ad":
            raise
        d_uv, d_colour = central_differences(f, T, fd_step)
        return d_uv, d_colour, "central-differences"
    return d_uv.movedim(0, -1), d_colour.movedim(0, -1), how


def central_differences(f: Callable[[Tensor], tuple[Tensor, ...]], T: Tensor,  # [4, 4]
                        h: float) -> tuple[Tensor, ...]:
    """``(d out / d xi [..., 6], ...)``: the central differences ``(f(exp(+h e_j) T) -
    f(exp(-h e_j) T)) / 2h`` of each tensor ``f`` returns, in the left twist, without
    gradients: the derivative at a tiny ``h``, a secant over a finite one (``patch_jacobian``'s
    reference, ``JointOptimizer``'s ``lm_jacobian="secant"``)."""
    from nerfels.geometry.se3 import se3_exp

    T = T.detach()
    eye = torch.eye(6, dtype=T.dtype)
    cols = []
    with torch.no_grad():
        for j in range(6):
            plus, minus = f(se3_exp(h * eye[j]) @ T), f(se3_exp(-h * eye[j]) @ T)
            cols.append([(a - b) / (2 * h) for a, b in zip(plus, minus)])
    return tuple(torch.stack([c[i] for c in cols], -1) for i in range(len(cols[0])))


def robust_loss(r2: Tensor,  # [...] squared residuals, px^2
                kind: str, scale: float) -> Tensor:
    """``rho(r^2)`` ``[...]``: the robust kernels of the joint objective (``nerfels.solve.joint``'s
    module docstring); ``rho(r^2) ~ r^2`` for small ``r``.  :func:`robust_weight` is its IRLS weight."""
    if kind == "none":
        return r2
    s2 = scale * scale
    if kind == "huber":
        # sqrt only where used: its gradient at r2 = 0 would be inf * 0 = nan.
        r = torch.sqrt(torch.where(r2 > s2, r2, torch.full_like(r2, s2)))
        return torch.where(r2 <= s2, r2, 2 * scale * r - s2)
    if kind == "cauchy":
        return s2 * torch.log1p(r2 / s2)
    raise ConfigError(f"robust loss must be one of {', '.join(ROBUST_LOSSES)}, got {kind!r}")


def robust_weight(r2: Tensor,  # [...] squared residual norms
                  kind: str, scale: float) -> Tensor:
    """IRLS weights ``rho'(r^2)`` ``[...]`` of :func:`robust_loss`'s kernels (1 for small r)."""
    if kind == "none":
        return torch.ones_like(r2)
    if kind == "huber":
        r = torch.sqrt(r2.clamp(min=scale * scale))
        return torch.where(r2 <= scale * scale, torch.ones_like(r2), scale / r)
    if kind == "cauchy":
        return 1.0 / (1.0 + r2 / (scale * scale))
    raise ConfigError(f"robust loss must be one of none, huber, cauchy, got {kind!r}")


@dataclass(frozen=True, eq=False)
class ResidualBlock:
    """One group of residuals of the cost: ``weight * sum_i rho(|r_i|^2) / norm``.

    ``r [N, d]`` residuals (rows with ``valid`` False contribute nothing), ``J [N, d, 6]``
    their Jacobian in the twist (None when only the cost is needed), ``robust`` and
    ``scale`` the kernel (in the units of ``r``), ``weight`` the block's factor and
    ``norm`` what the sum is divided by (e.g. the number of samples of a mean; 1: a sum).
    """

    r: Tensor  # [N, d]
    valid: Tensor  # [N] bool
    weight: float
    robust: str = "none"
    scale: float = 1.0
    J: Tensor | None = None  # [N, d, 6]
    norm: float = 1.0

    def rho(self) -> Tensor:
        """``[N]`` each row's ``rho(|r_i|^2)`` (0 where not valid)."""
        r2 = (self.r**2).sum(-1)
        return torch.where(self.valid, robust_loss(r2, self.robust, self.scale), torch.zeros((), dtype=r2.dtype))

    def cost(self, rho: Tensor | None = None) -> Tensor:
        """The block's scalar cost (``rho``: its ``rho()``, when already computed)."""
        total = (self.rho() if rho is None else rho).sum()
        return self.weight * (total if self.norm == 1.0 else total / self.norm)

    def normal_equations(self) -> tuple[Tensor, Tensor]:
        """``(H [6, 6], g [6])`` of this block (module docstring)."""
        if self.J is None:
            raise ValueError("ResidualBlock.normal_equations needs the Jacobian J")
        r2 = (self.r**2).sum(-1)
        w = torch.where(self.valid, robust_weight(r2, self.robust, self.scale), torch.zeros((), dtype=r2.dtype))
        w = (self.weight if self.norm == 1.0 else self.weight / self.norm) * w  # [N]
        J = self.J.reshape(len(w), self.r.shape[-1], self.J.shape[-1])  # [N, d, 6] (N = 0 allowed)
        H = torch.einsum("n,ndi,ndj->ij", w, J, J)
        g = torch.einsum("n,ndi,nd->i", w, J, self.r)
        return H, g


def damped_step(H: Tensor,  # [6, 6]
                g: Tensor,  # [6]
                mu: float) -> Tensor:
    """``delta [6]`` solving ``(H + mu diag(H)) delta = -g``; a tiny floor on the diagonal
    keeps a direction the cost does not see (e.g. no photometric samples) from going
    singular."""
    d = torch.diagonal(H).clamp(min=1e-12 * float(torch.diagonal(H).abs().max().clamp(min=1e-300)))
    A = H + torch.diag(mu * d)
    A = A + torch.diag(torch.full_like(d, 1e-300))
    try:
        return -torch.linalg.solve(A, g)
    except RuntimeError:  # singular even damped: a gradient step scaled by the diagonal
        return -g / (mu * d).clamp(min=1e-300)


DAMPING_RULES = ("marquardt", "gain-ratio")  # Damping.rule (JointConfig.lm_damping_rule)


class Damping:
    """The LM damping ``mu`` and its update rule.

    ``rule="marquardt"`` (module docstring): an accepted step divides ``mu`` by 10, a
    rejected one multiplies it by 10.  ``rule="gain-ratio"`` (the trust-region update of
    Fletcher 1971 / Madsen, Nielsen & Tingleff 2004, sec. 2.4, on the gain ratio ``rho``
    = actual decrease / decrease the quadratic model predicted): an accepted step divides
    ``mu`` by 10 only where the model predicted well (``rho > 0.75``), keeps it for
    ``0.25 <= rho <= 0.75`` and multiplies it by 2 below; a rejected step multiplies it
    by 10 and raises it to at least ``MU_RETRY`` (1e-2).  So a run whose model is poor (a cost with kinks or float32 noise, issue 21)
    does not decay ``mu`` to 1e-10 in a few steps and then spend a rejection per decade
    climbing back.
    """

    def __init__(self, mu0: float, rule: str = "marquardt"):
        if not (math.isfinite(mu0) and mu0 > 0):
            raise ConfigError(f"LM damping must be a finite number > 0, got {mu0!r}")
        if rule not in DAMPING_RULES:
            raise ConfigError(f"LM damping rule must be one of {', '.join(DAMPING_RULES)}, got {rule!r}")
        self.mu = float(mu0)
        self.rule = rule

    def accepted(self, gain_ratio: float = 1.0) -> None:
        """After an accepted step whose actual decrease was ``gain_ratio`` times the
        predicted one (used by ``rule="gain-ratio"`` only)."""
        if self.rule == "gain-ratio":
            if gain_ratio > 0.75:
                self.mu = max(MU_MIN, self.mu / MU_FACTOR)
            elif gain_ratio < 0.25:
                self.mu = min(MU_MAX, self.mu * 2.0)
            return
        self.mu = max(MU_MIN, self.mu / MU_FACTOR)

    def rejected(self) -> None:
        mu = self.mu * MU_FACTOR
        if self.rule == "gain-ratio":  # below MU_RETRY the retried step would be the rejected one again
            mu = max(mu, MU_RETRY)
        self.mu = min(MU_MAX, mu)

    @property
    def exhausted(self) -> bool:
        """Damping at its cap: no step along the gradient lowers the cost any more."""
        return self.mu >= MU_MAX


def predicted_decrease(H: Tensor,  # [6, 6]
                       g: Tensor,  # [6] (gradient / 2)
                       delta: Tensor,  # [6]
                       ) -> float:
    """``C(0) - m(delta)``: the decrease of the cost the Gauss-Newton model
    ``m(delta) = C + 2 g^T delta + delta^T H delta`` predicts for the step ``delta``."""
    return float(-(2.0 * g @ delta + delta @ H @ delta))


def normal_equations(blocks: list[ResidualBlock]) -> tuple[Tensor, Tensor]:
    """Sum of the blocks' ``(H [n, n], g [n])`` (``n`` the Jacobians' columns, 6 for a pose)."""
    n = next((b.J.shape[-1] for b in blocks if b.J is not None), 6)
    H = torch.zeros(n, n, dtype=torch.float64)
    g = torch.zeros(n, dtype=torch.float64)
    for b in blocks:
        Hb, gb = b.normal_equations()
        H, g = H + Hb, g + gb
    return H, g


def robust_sigma(r: Tensor,  # [...] residual components
                 floor: float) -> float:
    """``max(1.4826 * median(|r|), floor)``: the noise scale of zero-mean residuals, robust to
    outliers (the MAD about 0); ``floor`` where there are none or all are tiny."""
    a = r.detach().abs().reshape(-1)
    a = a[torch.isfinite(a)]
    if a.numel() == 0:
        return float(floor)
    return max(1.4826 * float(a.median()), float(floor))


def student_sigma(r: Tensor,  # [N, d] residual vectors (d components each)
                  nu: float, floor: float, iterations: int = 30) -> float:
    """The scale ``sigma`` of a Student-t model of the residual vectors ``r`` with ``nu``
    degrees of freedom: the fixed point of ``sigma^2 = (1 / (N d)) sum_i w_i |r_i|^2``,
    ``w_i = (nu + d) / (nu + |r_i|^2 / sigma^2)`` (the maximum-likelihood scale of the
    ``d``-variate t; for ``d = 1`` Kerl et al.'s estimate, ``methods.direct.residual_scale``),
    started from :func:`robust_sigma`, iterated to a relative change of 1e-4 of ``sigma^2``
    (``iterations`` at most), at least ``floor``."""
    if r.numel() == 0:
        return float(floor)
    r = r.detach().reshape(r.shape[0], -1) if r.ndim > 1 else r.detach().reshape(-1, 1)
    r = r[torch.isfinite(r).all(-1)]
    if len(r) == 0:
        return float(floor)
    d = r.shape[-1]
    r2 = (r.to(torch.float64) ** 2).sum(-1)  # [N]
    return student_fixed_point(r2, d, nu, robust_sigma(r, floor) ** 2, floor, iterations)


def student_fixed_point(r2,  # [N] squared norms |r_i|^2: a numpy array or a tensor, finite
                        d: int, nu: float, s2: float, floor: float, iterations: int = 30) -> float:
    """The one Student-t scale iteration, behind :func:`student_sigma` and
    ``methods.direct.residual_scale``: from the start ``s2`` (``sigma^2``), the fixed point of
    ``sigma^2 = (1 / (N d)) sum_i w_i r2_i``, ``w_i = (nu + d) / (nu + r2_i / sigma^2)``, to a
    relative change of 1e-4 of ``sigma^2`` (``iterations`` at most), ``sigma^2`` kept at least
    ``floor^2``; returns ``max(sigma, floor)``.  The arithmetic is the array's own (numpy's or
    torch's ``mean``), so each caller keeps the bits it had; the callers differ only in their
    start (``direct``: numpy's median, the mean of the two middle values of an even count;
    ``student_sigma``: :func:`robust_sigma`, torch's median, the lower one)."""
    for _ in range(iterations):
        new = float((r2 * (nu + d) / (nu + r2 / s2)).mean()) / d
        done = abs(new - s2) <= 1e-4 * s2
        s2 = max(new, floor**2)
        if done:
            break
    return max(math.sqrt(s2), float(floor))


__all__ = ["JACOBIAN_METHODS", "central_differences", "student_sigma", "student_fixed_point", "bilinear_derivative", "pose_tangents", "patch_jacobian", "reprojection_jacobian", "robust_weight", "ResidualBlock",
           "damped_step", "Damping", "DAMPING_RULES", "predicted_decrease", "normal_equations", "robust_sigma"]
