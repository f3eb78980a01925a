"""Where the pose information is: each term's gradient, Hessian, bias and covariance.

At a pose ``T`` (``T_query_ref``) the joint objective (``nerfels.solve.joint``) is a sum
of residual blocks (``nerfels.solve.lm``), ``C(xi) = sum_b a_b sum_i rho_b(|r_bi|^2)``
over the left twist ``xi`` of ``exp(xi) T``.  For each term ``b`` (``reprojection``,
``photometric``, and every patch of the photometric term: the rows of one patch), as the
solver weighs it (noise scales, ``lambda_photo``, robust kernels, the brightness model),
with the solver's own residuals and Jacobians (``JointOptimizer.term_blocks``):

- ``gradient`` ``[6]``: ``dC_b / dxi = 2 sum a_b w_i J_i^T r_i`` (``w_i = rho'``: IRLS);
- ``hessian`` ``[6, 6]``: the Gauss-Newton approximation ``2 sum a_b w_i J_i^T J_i`` of
  ``d^2 C_b / dxi^2`` (exact where the residuals vanish);
- ``shift`` ``[6]``: ``-H^+ g``, the Gauss-Newton step that term alone would make from
  ``T``: at the truth, the term's *bias* (where its minimum lies, to first order).  The
  pseudo-inverse ignores the directions the term does not see (a single patch sees
  about two); ``rank`` says how many it sees;
- ``fisher`` ``[6, 6]``: the information of the term's residuals,
  ``sum w_i J_i^T J_i / sigma_b^2`` with ``sigma_b`` the residual scale per component
  (``JointOptimizer.noise_scales``: the noise model's robust estimate, ``1.4826 MAD``),
  whatever the weight ``a_b`` the objective gives it; its inverse ``covariance`` is the
  pose covariance the term implies alone (infinite along what it does not see).  The
  photometric samples are treated as independent, which neighbouring pixels are not
  (bilinear interpolation, blur): the photometric covariance is optimistic;
- derived, in the units of ``docs/conventions.md``'s pose errors: ``shift_t_m`` and
  ``shift_r_deg``, the translation and rotation error of ``exp(shift) T`` against ``T``
  (so at the truth they compare with a run's drift); ``sigma_r_deg [3]`` (per axis of
  the twist's rotation, query frame) and ``sigma_t_m [3]`` (per axis of ``T``'s
  translation, ``dt = -[t]_x omega + v``); ``centre_cov_m2 [3, 3]``: the covariance of
  the query camera's centre in the reference camera frame (``c = -R^T t``,
  ``dc = -R^T v``), for ellipsoids.

``joint``: the objective as configured (the terms in the cost: photometric alone under
``reprojection=False``): its gradient, Hessian and shift (the undamped LM step from
``T``); its fisher the sum of the included terms' (information adds).

**Secants** (``pose_information(..., fd_step=h)``): the same figures with every Jacobian
taken as a central difference of the residuals over ``exp(+-h e_j) T`` (``h`` in rad
and m of the twist; ``JointOptimizer.term_blocks``' ``fd_step``: the patch model's colours
and the query sampled at its pixels, the brightness held at ``T``'s; for the Nerfels and
the splat, whose pixels are fixed, ``lm_jacobian="central-differences"`` at ``lm_fd_step=h``;
LM's own Jacobian under ``lm_jacobian="secant"``), the residuals, weights and noise scales unchanged.  A cost that is rough at a scale finer than ``h`` (the Nerfels' MLP density,
docs/results.md §3.42, §3.49) has an exact derivative much larger than its slope over
``h``: its exact Hessian counts the roughness as information, its secant one does not.
At a tiny ``h`` the secant figures are the exact ones (tests/solve/test_information_secant.py:
a quadratic plus a fine sinusoid, whose secant over whole periods is the quadratic's).

``cost_slices``: each term's cost along the six twist axes through a pose, ``C_b(exp(s
e_j) T)``, rotation axes in degrees and translation axes in metres.

Tests: gradients and Hessians against central differences of the block costs in
float64, the camera-centre and translation Jacobians against differences, and closed
forms: the reprojection shift from a known offset is that offset, and its covariance is
the Monte-Carlo covariance of the least-squares pose under known pixel noise
(tests/solve/test_information.py).
"""

from __future__ import annotations

import math
import dataclasses
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from nerfels.geometry.se3 import pose_errors, se3_exp
from nerfels.solve.lm import ResidualBlock

AXES = ("rx", "ry", "rz", "tx", "ty", "tz")  # the twist's order (docs/conventions.md: [omega, v])
# Eigenvalues below this fraction of the largest (of the diagonally scaled matrix) count as unseen.
RANK_RTOL = 1e-9


def _f64(T) -> Tensor:
    return T.detach().to(torch.float64) if isinstance(T, Tensor) else torch.from_numpy(np.asarray(T, np.float64))


def _hat(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]], dtype=np.float64)


def pseudo_inverse(A: np.ndarray,  # [n, n] symmetric positive semi-definite
                   rtol: float = RANK_RTOL) -> tuple[np.ndarray, np.ndarray, int]:
    """``(A^+ [n, n], null [n, k], rank)`` of a PSD matrix in mixed units (radians, metres):
    a generalised inverse (``A A^+ A = A``; the inverse when ``A`` has full rank).

    The matrix is first scaled by its diagonal (``D^-1/2 A D^-1/2``) so that the rank
    does not depend on the units; eigenvalues at most ``rtol`` times the largest count as
    zero.  ``null``'s columns span what ``A`` does not see (zero-diagonal axes included).
    """
    A = 0.5 * (A + A.T)
    d = np.diag(A).copy()
    seen = d > 0
    s = np.where(seen, 1.0 / np.sqrt(np.where(seen, d, 1.0)), 0.0)
    w, U = np.linalg.eigh(A * s[:, None] * s[None, :])
    keep = w > rtol * max(float(w.max(initial=0.0)), 1e-300)
    inv = (U[:, keep] / w[keep]) @ U[:, keep].T
    A_plus = inv * s[:, None] * s[None, :]
    # unseen directions in the original coordinates: the dropped eigenvectors (scaled
    # back; they are orthogonal to the range of A) and the zero-diagonal axes
    null = [U[:, ~keep] * np.where(seen, s, 1.0)[:, None]] if (~keep).any() else []
    null += [np.eye(len(d))[:, ~seen]] if (~seen).any() else []
    N = np.concatenate(null, 1) if null else np.zeros((len(d), 0))
    if N.shape[1]:  # an orthonormal basis of their span
        Q, sv, _ = np.linalg.svd(N, full_matrices=False)
        N = Q[:, sv > 1e-12 * sv.max()]
    return A_plus, N, int(keep.sum())


def _variances(cov: np.ndarray, null: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``diag(F cov F^T)`` ``[m]``, infinite where a row of ``F [m, 6]`` reaches into the
    unseen directions ``null [6, k]``."""
    var = np.einsum("mi,ij,mj->m", F, cov, F)
    if null.shape[1]:
        leak = np.linalg.norm(F @ null, axis=1) > 1e-6 * np.linalg.norm(F, axis=1).clip(min=1e-300)
        var = np.where(leak, np.inf, var)
    return var


@dataclass(frozen=True, eq=False)
class TermInformation:
    """One term's figures at one pose (module docstring; twist order ``[omega, v]``).

    Attributes:
        gradient: ``[6]``; hessian: ``[6, 6]`` (Gauss-Newton); shift: ``[6]`` ``-H^+ g``.
        rank: how many twist directions the Hessian sees (6: all).
        fisher: ``[6, 6]`` information; covariance: ``[6, 6]`` its pseudo-inverse (inf
            entries where a direction is unseen); sigma: the residual scale used.
        cost: the term's weighted cost at the pose; n: residual rows counted.
        shift_t_m, shift_r_deg: the pose error of ``exp(shift) T`` against ``T``.
        sigma_t_m: ``[3]`` std of ``T``'s translation (m); sigma_r_deg: ``[3]`` std of the
            rotation about the query axes (deg); centre_cov_m2: ``[3, 3]`` covariance of
            the query camera centre in the reference frame (inf where unseen).
    """

    gradient: np.ndarray
    hessian: np.ndarray
    shift: np.ndarray
    rank: int
    fisher: np.ndarray
    covariance: np.ndarray
    sigma: float
    cost: float
    n: int
    shift_t_m: float
    shift_r_deg: float
    sigma_t_m: np.ndarray
    sigma_r_deg: np.ndarray
    centre_cov_m2: np.ndarray

    def to_dict(self) -> dict:
        """JSON-ready (``nerfels.jsonio``: inf becomes null)."""
        return {"gradient": self.gradient, "hessian": self.hessian, "shift": self.shift, "rank": self.rank,
                "shift_t_m": self.shift_t_m, "shift_r_deg": self.shift_r_deg, "sigma_t_m": self.sigma_t_m,
                "sigma_r_deg": self.sigma_r_deg, "fisher": self.fisher, "covariance": self.covariance,
                "centre_cov_m2": self.centre_cov_m2, "sigma": self.sigma, "cost": self.cost, "n": self.n}


def term_information(T,  # [4, 4] T_query_ref
                     gradient: np.ndarray, hessian: np.ndarray,  # [6], [6, 6]
                     fisher: np.ndarray,  # [6, 6]
                     sigma: float, cost: float, n: int) -> TermInformation:
    """The derived figures (module docstring) of a term's gradient, Hessian and fisher at
    ``T``."""
    T = _f64(T)
    H_plus, _, rank = pseudo_inverse(hessian)
    shift = -H_plus @ gradient
    t_err, r_err = pose_errors(se3_exp(torch.from_numpy(shift)) @ T, T)
    cov, null, _ = pseudo_inverse(fisher)
    R, t = T[:3, :3].numpy(), T[:3, 3].numpy()
    F_t = np.concatenate([-_hat(t), np.eye(3)], 1)  # [3, 6]: dt / dxi
    F_c = np.concatenate([np.zeros((3, 3)), -R.T], 1)  # [3, 6]: dc / dxi, c = -R^T t
    var_r = _variances(cov, null, np.eye(6)[:3])
    var_t = _variances(cov, null, F_t)
    C = F_c @ cov @ F_c.T
    if null.shape[1]:
        leak = np.linalg.norm(F_c @ null, axis=1) > 1e-6
        C = np.where(leak[:, None] | leak[None, :], np.inf, C)
    cov_out = cov.copy()
    if null.shape[1]:
        leak6 = np.linalg.norm(null, axis=1) > 1e-6
        cov_out = np.where(leak6[:, None] | leak6[None, :], np.inf, cov_out)
    return TermInformation(
        gradient=gradient, hessian=hessian, shift=shift, rank=rank, fisher=fisher, covariance=cov_out,
        sigma=float(sigma), cost=float(cost), n=int(n), shift_t_m=float(t_err), shift_r_deg=float(r_err),
        sigma_t_m=np.sqrt(var_t), sigma_r_deg=np.degrees(np.sqrt(var_r)), centre_cov_m2=C)


def _block_figures(block: ResidualBlock) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, int]:
    """``(gradient [6], hessian [6, 6], unweighted IRLS J^T W J [6, 6], cost, rows)``."""
    H, g = block.normal_equations()  # sum a w J^T J, sum a w J^T r
    unit = ResidualBlock(block.r, block.valid, 1.0, block.robust, block.scale, block.J)
    H1, _ = unit.normal_equations()
    return (2 * g).numpy(), (2 * H).numpy(), H1.numpy(), float(block.cost()), int(block.valid.sum())


def _patch_blocks(block: ResidualBlock, n_patches: int) -> list[ResidualBlock]:
    """The photometric block's rows split per patch (``[P * S]`` rows, patch-major)."""
    S = len(block.r) // n_patches
    return [ResidualBlock(block.r[p * S:(p + 1) * S], block.valid[p * S:(p + 1) * S], block.weight, block.robust,
                          block.scale, block.J[p * S:(p + 1) * S], block.norm) for p in range(n_patches)]


@dataclass(frozen=True, eq=False)
class PoseInformation:
    """``pose_information``'s answer at one pose.

    Attributes:
        T_query_ref: ``[4, 4]`` the pose.
        terms: ``{"reprojection", "photometric", "joint"}`` -> ``TermInformation``
            (``photometric`` only with a patch model).
        patches: one ``TermInformation`` per patch of the photometric term.
        in_cost: the terms the objective contains (``reprojection`` is left out under
            ``reprojection=False``).
        sigmas: ``{"reprojection": px, "photometric": colour}`` residual scales used.
        fd_step: the secant's step (module docstring, "Secants"), None: the problem's own
            Jacobians (then ``to_dict`` has no ``fd_step`` key).
    """

    T_query_ref: np.ndarray
    terms: dict[str, TermInformation]
    patches: list[TermInformation]
    in_cost: tuple[str, ...]
    sigmas: dict[str, float]
    fd_step: float | None = None

    def to_dict(self) -> dict:
        out = {"T_query_ref": self.T_query_ref, "in_cost": list(self.in_cost), "sigmas": dict(self.sigmas),
               "terms": {k: v.to_dict() for k, v in self.terms.items()},
               "patches": [p.to_dict() for p in self.patches]}
        if self.fd_step is not None:
            out["fd_step"] = self.fd_step
        return out


def pose_information(problem, T,  # a JointOptimizer; [4, 4] T_query_ref
                     sigmas: tuple[float, float] | None = None, patches: bool = True,
                     fd_step: float | None = None) -> PoseInformation:
    """Each term's gradient, Hessian, shift and covariance at ``T`` (module docstring).

    Args:
        problem: a ``nerfels.solve.joint.JointOptimizer`` (its objective is evaluated at
            ``T``, it is not stepped): e.g. ``nerfels.methods.refine.joint_problem``.
        T: the pose ``[4, 4]``.
        sigmas: ``(sigma_px, sigma_photo)`` residual scales of the fisher; None: the
            problem's (``JointOptimizer.noise_scales``).
        patches: also each patch's figures.
        fd_step: every Jacobian a secant over ``exp(+-fd_step e_j) T`` (rad and m of the
            twist; module docstring, "Secants"); None: the problem's own Jacobians.
    """
    T = _f64(T)
    if T.shape != (4, 4):
        raise ValueError(f"pose_information: T must be [4, 4], got {tuple(T.shape)}")
    sigma_px, sigma_photo = problem.noise_scales() if sigmas is None else sigmas
    scale = {"reprojection": float(sigma_px), "photometric": float(sigma_photo)}
    blocks = problem.term_blocks(T, jacobian=True, fd_step=fd_step)
    in_cost = tuple(k for k in blocks if k != "reprojection" or problem.config.reprojection)
    terms: dict[str, TermInformation] = {}
    joint_g, joint_H, joint_F, joint_c, joint_n = np.zeros(6), np.zeros((6, 6)), np.zeros((6, 6)), 0.0, 0
    for name, block in blocks.items():
        g, H, H1, c, n = _block_figures(block)
        F = H1 / scale[name] ** 2
        terms[name] = term_information(T, g, H, F, scale[name], c, n)
        if name in in_cost:
            joint_g, joint_H, joint_F, joint_c, joint_n = joint_g + g, joint_H + H, joint_F + F, joint_c + c, joint_n + n
    terms["joint"] = term_information(T, joint_g, joint_H, joint_F, math.nan, joint_c, joint_n)
    per_patch: list[TermInformation] = []
    if patches and "photometric" in blocks:
        for b in _patch_blocks(blocks["photometric"], int(problem.patch_model.n_patches)):
            g, H, H1, c, n = _block_figures(b)
            per_patch.append(term_information(T, g, H, H1 / scale["photometric"] ** 2, scale["photometric"], c, n))
    return PoseInformation(T.numpy().copy(), terms, per_patch, in_cost, scale,
                           None if fd_step is None else float(fd_step))


def term_costs(problem, T) -> dict[str, float]:  # [4, 4]
    """``{"reprojection", "photometric", "total"}``: each term's weighted cost at ``T`` and
    the objective's (the terms in the cost)."""
    blocks = problem.term_blocks(_f64(T), jacobian=False)
    with torch.no_grad():
        out = {k: float(b.cost()) for k, b in blocks.items()}
    out["total"] = sum(v for k, v in out.items() if k != "reprojection" or problem.config.reprojection)
    return out


@dataclass(frozen=True, eq=False)
class PoseCost:
    """The objective at one pose, as the solver weighs it at a given colour scale
    (``pose_cost``).

    Attributes:
        total: the objective (the terms in the cost; photometric only under
            ``reprojection=False``): the value a solver's history records at that pose
            when it holds the scale ``sigma_photo``.
        terms: ``{"reprojection", "photometric"}``: each term's weighted cost.
        sigma_photo: the colour scale used.
        n_samples: the photometric samples counted (inside the masks and the image).
        brightness: ``[P, 2]`` each patch's ``(gain, bias)`` (``brightness=patch``),
            ``[C, 2]`` the frame's (``frame``, ``frame-rgb``), None without a model: the
            least-squares fit at this pose, as the solver refits it at every evaluation.
        profiled: under ``robust_photo=student-t``, the Student-t negative log-likelihood
            per sample with the scale at its maximum at this pose (``student_nll``), a
            figure that does not depend on ``sigma_photo``; else None.
        sigma_profiled: that maximum-likelihood scale (``solve.lm.student_sigma``).
    """

    total: float
    terms: dict[str, float]
    sigma_photo: float
    n_samples: int
    brightness: np.ndarray | None
    profiled: float | None
    sigma_profiled: float | None

    def to_dict(self) -> dict:
        return {"total": self.total, "terms": dict(self.terms), "sigma_photo": self.sigma_photo,
                "n_samples": self.n_samples, "brightness": self.brightness, "profiled": self.profiled,
                "sigma_profiled": self.sigma_profiled}


def student_nll(r: Tensor,  # [K, d] residual vectors (the valid ones)
                nu: float, sigma: float) -> float:
    """The ``d``-variate Student-t negative log-likelihood per vector, up to a constant:
    ``d log sigma + (nu + d) / 2 mean log(1 + |r|^2 / (nu sigma^2))``.  At a fixed
    ``sigma`` it orders poses as the solver's Student-t cost ``nu mean log(1 + |r|^2 /
    (nu sigma^2))`` does; minimised over ``sigma`` (its minimum is ``student_sigma``'s
    fixed point) it scores a pose with the scale that pose's own residuals give, which is
    what a solve that re-estimates the scale at every step settles on."""
    r = r.detach().to(torch.float64).reshape(len(r), -1)
    d = r.shape[-1]
    if len(r) == 0:
        return math.nan
    r2 = (r**2).sum(-1)
    return float(d * math.log(sigma) + 0.5 * (nu + d) * torch.log1p(r2 / (nu * sigma**2)).mean())


def pose_cost(problem, T,  # a JointOptimizer; [4, 4] T_query_ref
              sigma_photo: float | None = None) -> PoseCost:
    """The objective of ``problem`` at ``T`` with the colour scale ``sigma_photo`` (None:
    the problem's own, estimated at its start): the same patches (a patch model's query
    pixels stay where its start put them), the brightness model refitted at ``T`` as the
    solver refits it, the same kernel and weights (``JointOptimizer.terms_at``).  A splat's
    neighbour choice is made afresh at ``T`` (``SplatPatches.forget_neighbours``; the
    solver reuses one made within ``reselect_px``)."""
    return _pose_cost(problem, T, sigma_photo)[0]


def _pose_cost(problem, T, sigma_photo: float | None):
    """``(pose_cost's answer, the residual blocks at T)``."""
    from nerfels.solve.lm import student_sigma

    forget = getattr(problem.patch_model, "forget_neighbours", None)
    if forget is not None:
        forget()
    terms, blocks = problem.terms_at(_f64(T), sigma_photo)
    cfg = problem.config
    costs = {k: float(b.cost()) for k, b in blocks.items()}
    sigma = float(problem.sigma_photo if sigma_photo is None else sigma_photo)
    n, brightness, profiled, sigma_star = 0, None, None, None
    photo = blocks.get("photometric")
    if photo is not None:
        n = int(photo.valid.sum())
        b = terms.brightness if terms.brightness is not None else terms.frame_brightness
        brightness = None if b is None else b.detach().numpy().copy()
        if cfg.robust_photo == "student-t" and n:
            e = photo.r[photo.valid]
            sigma_star = float(student_sigma(e, cfg.photo_student_nu, cfg.sigma_photo_min))
            profiled = student_nll(e, cfg.photo_student_nu, sigma_star)
    return PoseCost(float(terms.total), costs, sigma, n, brightness, profiled, sigma_star), blocks


def pose_costs(problem, T,  # a JointOptimizer; [4, 4] T_query_ref
               sigmas: Sequence[float | None]) -> list[PoseCost]:
    """``pose_cost(problem, T, s)`` for each ``s`` of ``sigmas`` from one evaluation at ``T``:
    under ``weighting=noise`` the colour scale enters the photometric block only as its
    weight (``1 / sigma^2``) and its kernel's scale (``sigma`` times a constant), so the
    residuals, the brightness fit and the mask are the same for every scale."""
    from nerfels.solve.lm import ResidualBlock

    if not sigmas:
        return []
    first, blocks = _pose_cost(problem, T, sigmas[0])
    if problem.config.weighting != "noise":  # the scale is no part of the cost
        return [dataclasses.replace(first, sigma_photo=float(problem.sigma_photo if s is None else s)) for s in sigmas]
    photo = blocks.get("photometric")
    s0 = first.sigma_photo
    out = [first]
    for s in sigmas[1:]:
        s = float(problem.sigma_photo if s is None else s)
        terms = dict(first.terms)
        if photo is not None:
            f = s / s0
            b = ResidualBlock(photo.r, photo.valid, photo.weight / f**2, photo.robust, photo.scale * f, None, photo.norm)
            terms["photometric"] = float(b.cost())
        total = sum(v for k, v in terms.items() if k != "reprojection" or problem.config.reprojection)
        out.append(dataclasses.replace(first, total=float(total), terms=terms, sigma_photo=s))
    return out


def cost_slices(problem, T,  # [4, 4] the centre of the slices
                offsets_t_m: Sequence[float], offsets_r_deg: Sequence[float]) -> dict[str, np.ndarray]:
    """``{term: [6, n]}``: the costs (``term_costs``) at ``exp(s e_j) T`` for each axis
    ``j`` of ``AXES``, ``s`` from ``offsets_r_deg`` (converted to radians) on the rotation
    axes and ``offsets_t_m`` on the translation axes (both of length ``n``)."""
    T = _f64(T)
    ot, orad = np.asarray(offsets_t_m, np.float64), np.radians(np.asarray(offsets_r_deg, np.float64))
    if ot.shape != orad.shape or ot.ndim != 1:
        raise ValueError(f"cost_slices: offsets must be two 1-D lists of one length, got {ot.shape} and {orad.shape}")
    out: dict[str, np.ndarray] = {}
    for j in range(6):
        for i, s in enumerate(orad if j < 3 else ot):
            xi = torch.zeros(6, dtype=torch.float64)
            xi[j] = float(s)
            for k, v in term_costs(problem, se3_exp(xi) @ T).items():
                out.setdefault(k, np.full((6, len(ot)), np.nan))[j, i] = v
    return out


def twist_coordinates(T, T_centre) -> np.ndarray:  # [4, 4], [4, 4]
    """``[6]``: ``log(T T_centre^-1)`` with the rotation in degrees and the translation in
    metres, the coordinates of ``T`` on ``cost_slices``' axes through ``T_centre``."""
    from nerfels.geometry.se3 import se3_inverse, se3_log

    xi = se3_log(_f64(T) @ se3_inverse(_f64(T_centre))).numpy().copy()
    xi[:3] = np.degrees(xi[:3])
    return xi


def patch_anchors(model) -> np.ndarray | None:  # [P, 3]
    """Each patch's 3D anchor in the reference camera (metres): the keypoint's point
    (``ColourPatches.points_ref``, ``SplatPatches.centres``), the centre of a planar
    patch's grid on its plane, a Nerfel's centre (``NerfelPatches.T_ref_nerfel``); None
    for a model without one."""
    if hasattr(model, "T_ref_nerfel"):
        return np.asarray(model.T_ref_nerfel[:, :3, 3], np.float64)
    if hasattr(model, "centres"):
        return np.asarray(model.centres, np.float64).reshape(-1, 3)
    pts = getattr(model, "points_ref", None)
    if pts is None:
        return None
    pts = np.asarray(pts, np.float64)
    return pts.mean(1) if pts.ndim == 3 else pts


def patch_pulls(anchors: np.ndarray,  # [P, 3] reference camera
                camera, T,  # [4, 4] T_query_ref
                shifts: np.ndarray,  # [P, 6] each patch's own shift at T
                ) -> tuple[np.ndarray, np.ndarray]:
    """``(uv [P, 2], pull [P, 2])``: each anchor's query pixel at ``T`` and the image motion
    of that pixel under the patch's own shift, ``pi(exp(shift_p) T X_p) - pi(T X_p)``."""
    T = _f64(T)
    X = torch.from_numpy(np.asarray(anchors, np.float64))
    uv = camera.project(X @ T[:3, :3].T + T[:3, 3])[0]
    moved = []
    for p, d in enumerate(np.asarray(shifts, np.float64)):
        Tp = se3_exp(torch.from_numpy(np.nan_to_num(d))) @ T
        moved.append(camera.project(X[p] @ Tp[:3, :3].T + Tp[:3, 3])[0])
    return uv.numpy(), (torch.stack(moved) - uv).numpy()


__all__ = ["AXES", "patch_anchors", "patch_pulls", "PoseCost", "PoseInformation", "TermInformation", "cost_slices",
           "pose_cost", "pose_costs", "pose_information", "pseudo_inverse", "student_nll", "term_costs", "term_information",
           "twist_coordinates"]
