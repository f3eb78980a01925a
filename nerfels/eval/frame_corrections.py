"""One solver for per-frame corrections of a trajectory from depth-free pair residuals (issue
20; docs/results.md §3.38, §3.39).  ``gt_calibrate.fit_frame_corrections`` (pairs of the truth,
read through a calibrated camera) and ``pseudo_gt.solve_corrections`` (a frame graph of an
independent detector) are both this solve.

Model.  Frame ``i`` carries an unknown correction ``xi_i = [omega_i, v_i]`` (rotation vector
in radians, translation in metres), **right-multiplied, in the camera frame**:
``T'_world_cam_i = T_world_cam_i exp(xi_i)`` (``gt_check.se3_exp_np``), so a pair's relative
pose becomes ``T'_query_ref = exp(-xi_q) T_query_ref exp(xi_r)``
(:func:`corrected_relative_pose`).  A :class:`PairTerm` holds one pair's matches, its
uncorrected ``T_query_ref`` and, optionally, a hand-eye ``X = T_cam_traj`` (the camera reads
the trajectory's relative pose as ``X T X^-1``, as ``gt_calibrate.camera_relative_pose``); its
residuals are the signed Sampson distances (``gt_check.sampson_residuals``, pixels) of its
matches under the corrected pose.  :func:`solve_frame_corrections` minimises

    sum_terms sum_matches rho(s / scale_px) + 1/2 sum_i |xi_i / sigma|^2

``rho`` robust on the data only (:data:`LOSSES`; ``soft_l1`` by default): the prior is a
Gaussian, quadratic however far a correction goes (a prior row through ``soft_l1`` would cost
a large deviation only linearly).  In the quadratic regime a deviation of one ``sigma`` costs
what a residual of ``scale_px`` does.  Epipolar residuals see rotations and translation
directions only; the prior fixes the gauge (a common rigid motion of every frame) and scale.

Solver: Gauss-Newton with Levenberg-Marquardt damping and the loss as iteratively reweighted
least squares (weights ``rho'(z) / z``, :func:`irls_weight`); a term reads only its two frames'
parameters, so its Jacobian (:func:`term_jacobian`: central differences of the closed-form
residual, 12 columns, or 6 when only rotations are corrected) is assembled into dense normal
equations over the frames the terms read.  scipy's ``least_squares`` (sparse finite-difference
Jacobian, trust region) on the same objective stops short of it on real problems: on the demo
room's 118-edge graph (§3.39's control, one inlier round) its ``ftol`` stop left the cost 0.26
above this solver's (2174.39 against 2174.13), the corrections up to 0.07 deg / 0.45 cm apart,
as large as the corrections themselves; on §3.38's HoloLens fold 0 (118 pairs, 40 frames) the
former ``gt_calibrate`` fit (that solver, the prior through soft_l1) ended 0.12 above
(1015.79 against 1015.68) in 33 CPU s against this one's 24.

Per-frame focal length (optional, ``focal="scale"`` or ``"xy"``; docs/results.md §3.66).  Frame
``i`` may also carry a focal scale, one ``a_i`` on fx and fy (``"scale"``) or ``a_i = [a_x, a_y]``
apart (``"xy"``): the frame was imaged with ``K_i' = K_i`` whose fx is multiplied by ``1 + a_x``
and fy by ``1 + a_y``, the principal point kept (an autofocusing camera: focus breathing changes
the focal length).  The residuals stay in the observed pixels (each frame's ``K_i'`` read into
``gt_check.sampson_residuals``), the prior on ``a`` is Gaussian, ``sigma_focal``.  With
``focal="none"`` (the default) the solve is the rigid one above, bit for bit.

Tests: tests/eval/test_frame_corrections.py (the solve against planted corrections and
against an independent minimiser of the same objective, the prior quadratic, the Jacobian
against finite differences, rotation-only), and through its two callers
tests/eval/test_gt_calibrate.py and tests/eval/test_pseudo_gt.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nerfels.eval.gt_check import sampson_residuals, se3_exp_np
from nerfels.geometry.numpy_ops import invert_pose

LOSSES = ("soft_l1", "cauchy", "linear")
"""The robust losses of the data terms."""

FOCAL_MODELS = {"none": 0, "scale": 1, "xy": 2}
"""The per-frame focal models and their parameters a frame: none; one scale on fx and fy; fx and fy apart."""


def rho(z: np.ndarray, loss: str = "soft_l1") -> np.ndarray:
    """The robust cost of residuals ``z`` (in units of the scale), scipy's forms:
    ``soft_l1``: ``sqrt(1 + z^2) - 1``; ``cauchy``: ``log(1 + z^2) / 2`` (redescending);
    ``linear``: ``z^2 / 2``."""
    z = np.asarray(z, np.float64)
    if loss == "soft_l1":
        return np.sqrt(1.0 + z * z) - 1.0
    if loss == "cauchy":
        return 0.5 * np.log1p(z * z)
    return 0.5 * z * z


def irls_weight(z: np.ndarray, loss: str = "soft_l1") -> np.ndarray:
    """``rho'(z) / z``: the weight of a residual in the reweighted normal equations."""
    z = np.asarray(z, np.float64)
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1.0 + z * z)
    if loss == "cauchy":
        return 1.0 / (1.0 + z * z)
    return np.ones_like(z)


def corrected_relative_pose(T_query_ref: np.ndarray, xi_ref: np.ndarray, xi_query: np.ndarray) -> np.ndarray:
    """``Exp(-xi_q) T Exp(xi_r)``: the relative pose after each frame's pose is corrected on the
    right, ``T_world_cam' = T_world_cam Exp(xi)`` (``xi = [omega, v]``, radians and metres in the
    camera frame; ``gt_check.se3_exp_np``)."""
    return se3_exp_np(-np.asarray(xi_query, np.float64)) @ np.asarray(T_query_ref, np.float64) @ se3_exp_np(
        np.asarray(xi_ref, np.float64))


@dataclass(frozen=True, eq=False)
class PairTerm:
    """One pair's matches under its frames' corrections.

    Attributes:
        i_ref, i_query: the frames' indices (rows of the solve's ``xi``).
        xy_ref, xy_query: ``[N, 2]`` matched pixels (ideal pinhole: undistorted if need be).
        K_ref, K_query: ``[3, 3]`` intrinsics.
        T_query_ref: ``[4, 4]`` the uncorrected trajectory's relative pose.
        X: ``[4, 4]`` ``T_cam_traj`` (the camera reads ``X T X^-1``), or None for the identity.
    """

    i_ref: int
    i_query: int
    xy_ref: np.ndarray
    xy_query: np.ndarray
    K_ref: np.ndarray
    K_query: np.ndarray
    T_query_ref: np.ndarray
    X: np.ndarray | None = None


def _camera_pose(term: PairTerm, E_ref: np.ndarray, E_query_inv: np.ndarray) -> np.ndarray:
    """The camera's corrected relative pose from the frames' correction matrices."""
    T = E_query_inv @ term.T_query_ref @ E_ref
    return T if term.X is None else term.X @ T @ invert_pose(term.X)


def _residuals(term: PairTerm, T: np.ndarray, a_ref: np.ndarray | None = None,
               a_query: np.ndarray | None = None) -> np.ndarray:
    """Sampson distances at ``T``, each frame's intrinsics through its focal scales where given
    (:func:`focal_K`); a non-finite distance (a match at an epipole) reads 0."""
    r = sampson_residuals(term.xy_ref, term.xy_query, focal_K(term.K_ref, a_ref), focal_K(term.K_query, a_query), T)
    return np.where(np.isfinite(r), r, 0.0)


def focal_K(K: np.ndarray, a: np.ndarray | None) -> np.ndarray:  # [3, 3], [2] -> [3, 3]
    """``K`` with its fx times ``1 + a[0]`` and its fy times ``1 + a[1]`` (the principal point
    kept); ``K`` itself when ``a`` is None."""
    if a is None:
        return K
    Kf = np.array(K, np.float64)
    Kf[0, :2] *= 1.0 + a[0]
    Kf[1, 1] *= 1.0 + a[1]
    return Kf


def term_residuals(term: PairTerm, xi_ref: np.ndarray, xi_query: np.ndarray, a_ref: np.ndarray | None = None,
                   a_query: np.ndarray | None = None) -> np.ndarray:  # -> [N] px
    """Signed Sampson distances of the term's matches under ``corrected_relative_pose`` (read
    through ``X``), each frame's intrinsics read through its focal scales ``a`` (``[2]``: fx, fy
    times ``1 + a``; :func:`focal_K`) where given; a non-finite distance (a match at an epipole)
    reads 0."""
    E_r, E_q = se3_exp_np(xi_ref), se3_exp_np(xi_query)
    return _residuals(term, _camera_pose(term, E_r, invert_pose(E_q)), a_ref, a_query)


def _expand_focal(a: np.ndarray, nf: int) -> np.ndarray:
    """A frame's ``nf`` focal parameters as ``[a_x, a_y]`` (one scale: both the same)."""
    return np.array([a[0], a[0]]) if nf == 1 else np.asarray(a[:2], np.float64)


def term_jacobian_focal(term: PairTerm, xi_ref: np.ndarray, xi_query: np.ndarray, a_ref: np.ndarray,
                        a_query: np.ndarray, dof: int = 6, nf: int = 1, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """``(r [N], J [N, 2 (dof + nf)])``: as :func:`term_jacobian` with each frame's ``nf`` focal
    parameters (``a_ref``, ``a_query``: ``[nf]``, ``FOCAL_MODELS``) after its ``dof`` pose columns:
    the columns are ``[xi_ref[:dof], a_ref, xi_query[:dof], a_query]`` (central differences, step
    ``h``)."""
    d = dof + nf
    x0 = np.concatenate([np.asarray(xi_ref, np.float64)[:dof], a_ref, np.asarray(xi_query, np.float64)[:dof],
                         a_query]).astype(np.float64)
    base_r, base_q = np.array(xi_ref, np.float64), np.array(xi_query, np.float64)

    def res(x):
        xr, xq = base_r.copy(), base_q.copy()
        xr[:dof], xq[:dof] = x[:dof], x[d:d + dof]
        return term_residuals(term, xr, xq, _expand_focal(x[dof:d], nf), _expand_focal(x[d + dof:], nf))

    r = res(x0)
    J = np.empty((len(r), 2 * d))
    for k in range(2 * d):
        e = np.zeros(2 * d)
        e[k] = h
        J[:, k] = (res(x0 + e) - res(x0 - e)) / (2 * h)
    return r, J


def term_jacobian(term: PairTerm, xi_ref: np.ndarray, xi_query: np.ndarray, dof: int = 6,
                  h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """``(r [N], J [N, 2 dof])``: the term's residuals at ``xi_ref``, ``xi_query`` (``[6]``
    each) and their derivatives with respect to the first ``dof`` components of ``xi_ref`` then
    of ``xi_query`` (central differences, step ``h``: the residual is a smooth closed form of 12
    numbers, so the derivative is exact to ``O(h^2)``)."""
    x0 = np.concatenate([xi_ref, xi_query]).astype(np.float64)
    cols = [k for k in range(12) if k % 6 < dof]
    r = term_residuals(term, x0[:6], x0[6:])
    J = np.empty((len(r), len(cols)))
    for c, k in enumerate(cols):
        e = np.zeros(12)
        e[k] = h
        xp, xm = x0 + e, x0 - e
        J[:, c] = (term_residuals(term, xp[:6], xp[6:]) - term_residuals(term, xm[:6], xm[6:])) / (2 * h)
    return r, J


@dataclass(frozen=True, eq=False)
class FrameSolve:
    """The result of :func:`solve_frame_corrections`.

    Attributes:
        xi: ``[F, 6]`` the corrections (zero rows for frames no term reads; zero translations
            when only rotations were corrected).
        used: the frames the terms read, ascending.
        cost_start, cost_end: the objective (data + prior) at zero and at the solution.
        residuals_start, residuals_end: every term's residuals (px, concatenated in the terms'
            order) at zero and at the solution.
        iterations: Gauss-Newton iterations taken; status: how the iteration ended
            (``converged after N iterations``; ``the iteration limit (N)``; or ``stopped after N
            iterations: no step lowers the cost ...`` when even the most damped step raises it).
        focal: ``[F, 2]`` each frame's focal scales ``[a_x, a_y]`` (fx, fy times ``1 + a``; the two
            equal with ``focal="scale"``; zero rows for frames no term reads), or None when the
            solve had no focal term.
    """

    xi: np.ndarray
    used: list[int]
    cost_start: float
    cost_end: float
    residuals_start: np.ndarray
    residuals_end: np.ndarray
    iterations: int
    status: str
    focal: np.ndarray | None = None

    @property
    def converged(self) -> bool:
        return self.status.startswith("converged")


def solve_frame_corrections(n_frames: int, terms: list[PairTerm], sigma: np.ndarray, scale_px: float = 1.0,
                            loss: str = "soft_l1", dof: int = 6, max_iter: int = 100,
                            tol: float = 1e-10, focal: str = "none", sigma_focal: float = 0.01) -> FrameSolve:
    """The corrections ``xi [n_frames, 6]`` minimising the robust Sampson cost of ``terms``
    plus the Gaussian prior ``sigma`` (``[6]``: radians then metres, or ``[3]`` with
    ``dof=3``), module docstring.  ``dof=3`` corrects rotations only.  ``focal`` (``"none"``,
    ``"scale"``, ``"xy"``; :data:`FOCAL_MODELS`) adds each frame's focal scale(s), prior
    ``sigma_focal`` (dimensionless; 0.01 = 1%).  Stops when an iteration lowers the cost by at
    most ``tol`` of it, or after ``max_iter`` iterations."""
    if not terms:
        raise ValueError("solve_frame_corrections: no pair terms")
    if loss not in LOSSES:
        raise ValueError(f"solve_frame_corrections: loss must be one of {', '.join(LOSSES)}, got {loss!r}")
    if dof not in (3, 6):
        raise ValueError(f"solve_frame_corrections: dof must be 3 (rotation) or 6, got {dof}")
    sigma = np.asarray(sigma, np.float64).ravel()[:dof]
    if len(sigma) != dof or not np.all(sigma > 0):
        raise ValueError(f"solve_frame_corrections: sigma must hold {dof} positive values, got {sigma.tolist()}")
    if focal not in FOCAL_MODELS:
        raise ValueError(f"solve_frame_corrections: focal must be one of {', '.join(FOCAL_MODELS)}, got {focal!r}")
    nf = FOCAL_MODELS[focal]
    if nf and not (math.isfinite(sigma_focal) and sigma_focal > 0):
        raise ValueError(f"solve_frame_corrections: sigma_focal must be a positive number, got {sigma_focal!r}")

    for k, t in enumerate(terms):
        if not (0 <= t.i_ref < n_frames and 0 <= t.i_query < n_frames):
            raise ValueError(f"solve_frame_corrections: a term reads frames {t.i_ref}, {t.i_query} of {n_frames}")
        for field in ("xy_ref", "xy_query", "K_ref", "K_query", "T_query_ref", "X"):
            a = getattr(t, field)
            if a is not None and not np.all(np.isfinite(np.asarray(a, np.float64))):
                raise ValueError(f"solve_frame_corrections: term {k} (frames {t.i_ref}, {t.i_query}) holds a "
                                 f"non-finite {field}")
    used = sorted({t.i_ref for t in terms} | {t.i_query for t in terms})
    col = {f: k for k, f in enumerate(used)}
    d = dof + nf  # a frame's parameters: its pose correction, then its focal scale(s)
    n_par = d * len(used)
    prior = np.r_[1.0 / sigma ** 2, [1.0 / sigma_focal ** 2] * nf] if nf else 1.0 / sigma ** 2
    P = np.tile(prior, len(used))  # the prior's information (diagonal)

    def unpack(p):
        xi = np.zeros((n_frames, 6))
        xi[used, :dof] = p.reshape(-1, d)[:, :dof]
        return xi

    def unpack_focal(p):  # [F, 2]: each frame's [a_x, a_y]
        a = np.zeros((n_frames, 2))
        q = p.reshape(-1, d)[:, dof:]
        a[used] = q if nf == 2 else np.repeat(q, 2, axis=1)
        return a

    def data_res(p):
        xi = unpack(p)
        E = {f: se3_exp_np(xi[f]) for f in used}  # each frame's correction once an evaluation
        E_inv = {f: invert_pose(T) for f, T in E.items()}
        if not nf:
            return np.concatenate([_residuals(t, _camera_pose(t, E[t.i_ref], E_inv[t.i_query])) for t in terms])
        a = unpack_focal(p)
        return np.concatenate([_residuals(t, _camera_pose(t, E[t.i_ref], E_inv[t.i_query]), a[t.i_ref],
                                                a[t.i_query]) for t in terms])

    def cost(p):
        return float(np.sum(rho(data_res(p) / scale_px, loss)) + 0.5 * np.sum(P * p * p))

    def block(f):
        return np.arange(d * col[f], d * col[f] + d)

    p = np.zeros(n_par)
    c = cost_start = cost(p)
    lam = 1e-6
    status, it = f"the iteration limit ({max_iter})", 0
    for it in range(1, max_iter + 1):
        xi = unpack(p)
        if nf:
            q = p.reshape(-1, d)
        A = np.diag(P)
        g = P * p
        for t in terms:
            if nf:
                r, J = term_jacobian_focal(t, xi[t.i_ref], xi[t.i_query], q[col[t.i_ref], dof:],
                                           q[col[t.i_query], dof:], dof, nf)
            else:
                r, J = term_jacobian(t, xi[t.i_ref], xi[t.i_query], dof)
            z, J = r / scale_px, J / scale_px
            w = irls_weight(z, loss)
            idx = np.r_[block(t.i_ref), block(t.i_query)]
            A[np.ix_(idx, idx)] += (J * w[:, None]).T @ J
            g[idx] += J.T @ (w * z)
        stuck = False
        while True:
            step = np.linalg.solve(A + lam * np.diag(np.diag(A)), -g)
            c_new = cost(p + step)
            if c_new <= c:
                break
            lam *= 10.0
            if lam > 1e8:
                stuck = True
                break
        if stuck:  # no damped step lowers the cost: a minimum to rounding only if the model agrees
            predicted = 0.5 * float(g @ np.linalg.solve(A, g))  # the undamped Gauss-Newton step's decrease
            if predicted <= tol * max(c, 1.0):
                status = f"converged after {it} iterations"
            else:
                status = (f"stopped after {it} iterations: no step lowers the cost (damping above 1e8) although "
                          f"the model predicts a decrease of {predicted:.3g}")
            break
        p = p + step
        lam = max(lam / 10.0, 1e-9)
        done = abs(c - c_new) <= tol * max(c, 1.0) or np.max(np.abs(step)) < 1e-12
        c = c_new
        if done:
            status = f"converged after {it} iterations"
            break
    return FrameSolve(xi=unpack(p), used=used, cost_start=cost_start, cost_end=c,
                      residuals_start=data_res(np.zeros(n_par)), residuals_end=data_res(p), iterations=it,
                      status=status, focal=unpack_focal(p) if nf else None)


def prior_sigma(sigma_r_deg: float, sigma_t_m: float) -> np.ndarray:
    """``[6]`` the prior's sigmas in the solve's units (radians, metres)."""
    return np.array([math.radians(sigma_r_deg)] * 3 + [sigma_t_m] * 3)


__all__ = ["FOCAL_MODELS", "FrameSolve", "LOSSES", "PairTerm", "corrected_relative_pose", "focal_K", "irls_weight",
           "prior_sigma", "rho", "solve_frame_corrections", "term_jacobian", "term_jacobian_focal", "term_residuals"]
