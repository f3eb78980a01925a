"""How good is the ground truth itself?  Depth-free and depth-based residual floors, a time
offset between camera and trajectory, and the directions of the methods' errors (issue 20).

A relative pose ``T_query_ref`` (``docs/conventions.md``) is judged by the matches alone:

- ``sampson_residuals``: the signed first-order geometric (Sampson) distance, in query
  pixels, of each match from the epipolar geometry ``F = K_q^-T [t]_x R K_r^-1``.  It reads
  no depth, so a depth map misregistered to its colour image cannot enter it; it sees the
  rotation and the *direction* of the translation (5 dof), not its length.
- ``reprojection_residuals``: the distance in query pixels of the reference points lifted
  with the reference depth and projected with ``T`` (6 dof, reads the depth).

``fit_epipolar`` / ``fit_reprojection`` find the pose the matches prefer (robust
least squares from a start, ``soft_l1`` (or ``cauchy``, redescending, for a match set with
outliers) at ``scale_px``, re-solved at the residuals' own scale where that is far above it), with the formal covariance of
that estimate from the residuals' own robust scale (``1.4826 MAD``) and the Gauss-Newton
information at the solution.  ``PoseFloor`` compares a pose (the ground truth) with that
optimum: the rotation angle between them, the angle between their translation directions
(and, for the reprojection fit, the distance of their translations), the formal sigma of
the optimum (``sqrt(trace)`` of the rotation block: the size an error-free pose's distance
would have under the matches' noise alone), the *excess* (``sqrt(max(0, d^2 - sigma^2))``:
the part of the distance the matches' noise does not explain) and the Mahalanobis
``chi2`` of the difference (about its dof, 5 or 6, for an error-free pose).  The excess of
the pose's residual cost over the optimum's, in units of the residual variance, is
``delta_cost`` (about ``chi2 / 2`` where the cost is quadratic).

Trajectory: ``interpolate_poses`` evaluates a trajectory sampled at times ``t_k`` at any
time by SE(3) interpolation between neighbouring samples (``T_k exp(s log(T_k^-1
T_{k+1}))``, the body-frame geodesic; extrapolated along the end segments), so
``shifted_trajectory(times, T, delta)`` is the trajectory re-read ``delta`` later: the
pose each frame would carry if the tracker ran ``delta`` behind the camera (by default
from a quadratic through each sample and its two neighbours in the tangent space at the
sample, second-order exact, so a scan of ``delta`` is not pulled towards the samples).

Directions: ``error_vectors`` gives a pose's error against the truth as the rotation
vector of ``R_est R_gt^T`` (degrees, the query frame: the left twist's rotation) and the
translation difference (metres); ``direction_agreement`` the cosine of two such vectors
and ``leave_one_out_share`` the share of one method's squared error along the mean
direction of the *other* methods' (1/3 for directions independent in 3D).

Tests: tests/eval/test_gt_check.py (a synthetic pair whose ground truth carries a planted
rotation error is recovered by the epipolar and reprojection floors; a synthetic trajectory
read with a planted time offset is recovered by the scan; the residuals against closed
forms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from nerfels.geometry.numpy_ops import hat_np as _hat, invert_pose, se3_exp_np, se3_log_np  # noqa: F401 (se3_* re-exported)


# ---------------------------------------------------------------- residuals
def _homogeneous(xy: np.ndarray) -> np.ndarray:  # [N, 2] -> [N, 3]
    xy = np.asarray(xy, np.float64)
    return np.concatenate([xy, np.ones((len(xy), 1))], 1)


def fundamental(K_ref: np.ndarray, K_query: np.ndarray, T_query_ref: np.ndarray) -> np.ndarray:  # [3, 3]
    """``F`` with ``x_q^T F x_r = 0`` for a match ``(x_r, x_q)`` in pixels under ``T_query_ref``."""
    T = np.asarray(T_query_ref, np.float64)
    E = _hat(T[:3, 3]) @ T[:3, :3]
    return np.linalg.inv(np.asarray(K_query, np.float64)).T @ E @ np.linalg.inv(np.asarray(K_ref, np.float64))


def sampson_residuals(xy_ref: np.ndarray, xy_query: np.ndarray,  # [N, 2], [N, 2] pixels
                      K_ref: np.ndarray, K_query: np.ndarray,  # [3, 3], [3, 3]
                      T_query_ref: np.ndarray) -> np.ndarray:  # [4, 4] -> [N] px (signed)
    """Signed Sampson distances (pixels) of the matches from ``T_query_ref``'s epipolar
    geometry: ``x_q^T F x_r / sqrt((F x_r)_1^2 + (F x_r)_2^2 + (F^T x_q)_1^2 + (F^T x_q)_2^2)``.
    The length of the translation does not enter; a zero translation gives NaN rows."""
    return sampson_from_fundamental(fundamental(K_ref, K_query, T_query_ref), xy_ref, xy_query)


def sampson_from_fundamental(F: np.ndarray,  # [3, 3], or [N, 3, 3]: one per match
                             xy_ref: np.ndarray, xy_query: np.ndarray) -> np.ndarray:  # [N, 2], [N, 2] -> [N] px
    """The signed Sampson distances of :func:`sampson_residuals` for a fundamental matrix,
    or for one per match (a rolling shutter's per-row relative poses)."""
    xr, xq = _homogeneous(xy_ref), _homogeneous(xy_query)
    if F.ndim == 2:
        Fx = xr @ F.T  # [N, 3]: F x_r
        Ftx = xq @ F  # [N, 3]: F^T x_q
    else:
        Fx = np.einsum("nij,nj->ni", F, xr)
        Ftx = np.einsum("nji,nj->ni", F, xq)
    num = np.einsum("ni,ni->n", xq, Fx)
    den = np.sqrt(Fx[:, 0] ** 2 + Fx[:, 1] ** 2 + Ftx[:, 0] ** 2 + Ftx[:, 1] ** 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / den


def reprojection_residuals(points_ref: np.ndarray, xy_query: np.ndarray,  # [N, 3] ref camera, [N, 2]
                           K_query: np.ndarray, T_query_ref: np.ndarray) -> np.ndarray:  # -> [N, 2] px
    """``project(K_q, T points) - xy_query`` (pixels); rows behind the camera are NaN."""
    T = np.asarray(T_query_ref, np.float64)
    p = np.asarray(points_ref, np.float64) @ T[:3, :3].T + T[:3, 3]
    z = p[:, 2:3]
    with np.errstate(invalid="ignore", divide="ignore"):
        uv = p[:, :2] / z
    K = np.asarray(K_query, np.float64)
    uv = np.stack([K[0, 0] * uv[:, 0] + K[0, 1] * uv[:, 1] + K[0, 2], K[1, 1] * uv[:, 1] + K[1, 2]], 1)
    out = uv - np.asarray(xy_query, np.float64)
    out[(z[:, 0] <= 0)] = np.nan
    return out


def robust_scale(r: np.ndarray) -> float:
    """``1.4826 MAD`` of the finite entries of ``r`` (about 0), the residuals' noise scale."""
    r = np.abs(np.asarray(r, np.float64).ravel())
    r = r[np.isfinite(r)]
    return float(1.4826 * np.median(r)) if r.size else math.nan


# ---------------------------------------------------------------- the pose the matches prefer
def _tangent_basis(t: np.ndarray) -> np.ndarray:  # [3] -> [3, 2] orthonormal, orthogonal to t
    u = t / np.linalg.norm(t)
    a = np.eye(3)[int(np.argmin(np.abs(u)))]
    b1 = np.cross(u, a)
    b1 /= np.linalg.norm(b1)
    return np.stack([b1, np.cross(u, b1)], 1)


@dataclass(frozen=True, eq=False)
class PoseFit:
    """A robust least-squares pose and its formal uncertainty.

    Attributes:
        T: ``[4, 4]`` the optimum (``T_query_ref``; an epipolar fit keeps its start's
            translation length).
        kind: ``epipolar`` (5 dof: rotation, translation direction) or ``reprojection`` (6).
        scale_px: the residuals' robust scale at the optimum (``1.4826 MAD``, pixels).
        covariance: ``[k, k]`` the formal covariance of the parameters (rotation vector
            in radians, then the translation direction's two tangent angles in radians or
            the translation in metres), ``scale_px^2 (J^T W J)^-1`` with the robust weights.
        n: residuals used.
    """

    T: np.ndarray
    kind: str
    scale_px: float
    covariance: np.ndarray
    n: int

    @property
    def sigma_r_deg(self) -> float:
        """``sqrt(trace)`` of the rotation block (degrees): the expected rotation distance of
        an error-free pose from this optimum under the residuals' noise."""
        return math.degrees(math.sqrt(max(float(np.trace(self.covariance[:3, :3])), 0.0)))

    @property
    def sigma_t(self) -> float:
        """``sqrt(trace)`` of the translation block: radians of direction (epipolar) or metres."""
        return math.sqrt(max(float(np.trace(self.covariance[3:, 3:])), 0.0))


def _params_to_pose(p: np.ndarray, T0: np.ndarray, kind: str, B: np.ndarray | None) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(p[:3]).as_matrix() @ T0[:3, :3]
    if kind == "epipolar":
        t0 = T0[:3, 3]
        d = t0 / np.linalg.norm(t0) + B @ p[3:5]
        T[:3, 3] = np.linalg.norm(t0) * d / np.linalg.norm(d)
    else:
        T[:3, 3] = T0[:3, 3] + p[3:6]
    return T


def pose_params(T: np.ndarray, T0: np.ndarray, kind: str) -> np.ndarray:
    """The parameters of ``T`` in ``fit_*``'s chart around ``T0`` (rotation vector of
    ``R R0^T``; the translation direction's tangent coordinates, or ``t - t0``)."""
    T, T0 = np.asarray(T, np.float64), np.asarray(T0, np.float64)
    w = Rotation.from_matrix(T[:3, :3] @ T0[:3, :3].T).as_rotvec()
    if kind == "epipolar":
        B = _tangent_basis(T0[:3, 3])
        u0 = T0[:3, 3] / np.linalg.norm(T0[:3, 3])
        u = T[:3, 3] / np.linalg.norm(T[:3, 3])
        return np.concatenate([w, (B.T @ u) / float(u @ u0)])
    return np.concatenate([w, T[:3, 3] - T0[:3, 3]])


def _fit(residual: Callable[[np.ndarray], np.ndarray], T0: np.ndarray, kind: str, scale_px: float,
         n_params: int, loss: str = "soft_l1") -> PoseFit:
    B = _tangent_basis(T0[:3, 3]) if kind == "epipolar" else None

    def fun(p):
        r = residual(_params_to_pose(p, T0, kind, B))
        return np.where(np.isfinite(r), r, 0.0)

    p = np.zeros(n_params)
    f_scale = scale_px
    for _ in range(3):  # the loss at the residuals' own scale where it is far above the given one
        res = least_squares(fun, p, loss=loss, f_scale=f_scale, x_scale=1e-3,
                            xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200)
        p = res.x
        r = fun(p)
        s = robust_scale(r)
        if not s > 1.5 * f_scale:
            break
        f_scale = s
    # the Gauss-Newton information with Huber-like weights at the robust scale
    eps = 1e-7
    J = np.stack([(fun(p + eps * e) - fun(p - eps * e)) / (2 * eps) for e in np.eye(n_params)], 1)
    k = 1.345 * s
    w = np.where(np.abs(r) <= k, 1.0, k / np.abs(r).clip(min=1e-300))
    info = (J * w[:, None]).T @ J
    cov = s ** 2 * np.linalg.pinv(info)
    return PoseFit(T=_params_to_pose(p, T0, kind, B), kind=kind, scale_px=s, covariance=cov, n=int(len(r)))


def fit_epipolar(xy_ref: np.ndarray, xy_query: np.ndarray, K_ref: np.ndarray, K_query: np.ndarray,
                 T_start: np.ndarray, scale_px: float = 1.0, loss: str = "soft_l1") -> PoseFit:
    """The rotation and translation direction minimising the robust Sampson cost of the
    matches, from ``T_start`` (whose translation length it keeps; module docstring)."""
    T0 = np.asarray(T_start, np.float64)
    if not np.linalg.norm(T0[:3, 3]) > 0:
        raise ValueError("fit_epipolar: the start's translation is zero; the epipolar geometry is undefined")
    return _fit(lambda T: sampson_residuals(xy_ref, xy_query, K_ref, K_query, T), T0, "epipolar", scale_px, 5, loss)


def fit_reprojection(points_ref: np.ndarray, xy_query: np.ndarray, K_query: np.ndarray,
                     T_start: np.ndarray, scale_px: float = 1.0, loss: str = "soft_l1") -> PoseFit:
    """The pose minimising the robust reprojection cost of the lifted points, from ``T_start``."""
    return _fit(lambda T: reprojection_residuals(points_ref, xy_query, K_query, T).ravel(),
                np.asarray(T_start, np.float64), "reprojection", scale_px, 6, loss)


@dataclass(frozen=True)
class PoseFloor:
    """A pose against the optimum of a ``PoseFit`` (module docstring).

    Attributes:
        kind: the fit's kind.
        median_px: the median absolute residual (pixels) at the pose; median_px_best: at
            the optimum.
        delta_cost: ``(C(pose) - C(optimum)) / scale^2`` with ``C = sum r^2 / 2`` over the
            residuals under ``3 scale`` at the optimum.
        r_deg: rotation angle between the pose and the optimum; sigma_r_deg: the optimum's
            formal rotation sigma; excess_r_deg: ``sqrt(max(0, r^2 - sigma^2))``.
        t_dir_deg: angle between the translations' directions; t_m: distance of the
            translations (reprojection fits; None for epipolar ones).
        chi2: Mahalanobis distance squared of the pose's parameters from the optimum's
            (about ``dof`` for an error-free pose); dof: 5 or 6.
    """

    kind: str
    median_px: float
    median_px_best: float
    delta_cost: float
    r_deg: float
    sigma_r_deg: float
    excess_r_deg: float
    t_dir_deg: float
    t_m: float | None
    chi2: float
    dof: int

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def pose_floor(fit: PoseFit, T: np.ndarray, residual: Callable[[np.ndarray], np.ndarray]) -> PoseFloor:
    """``T`` against ``fit``'s optimum; ``residual(T) -> [N]`` the fit's residuals."""
    T = np.asarray(T, np.float64)
    r_best, r_T = residual(fit.T), residual(T)
    keep = np.isfinite(r_best) & np.isfinite(r_T) & (np.abs(r_best) <= 3 * fit.scale_px)
    delta = 0.5 * float(np.sum(r_T[keep] ** 2) - np.sum(r_best[keep] ** 2)) / fit.scale_px ** 2
    d = pose_params(T, fit.T, fit.kind)
    chi2 = float(d @ np.linalg.pinv(fit.covariance) @ d)
    r_deg = math.degrees(float(np.linalg.norm(d[:3])))
    sig = fit.sigma_r_deg
    return PoseFloor(kind=fit.kind, median_px=float(np.nanmedian(np.abs(r_T))),
                     median_px_best=float(np.nanmedian(np.abs(r_best))), delta_cost=delta, r_deg=r_deg,
                     sigma_r_deg=sig, excess_r_deg=math.sqrt(max(0.0, r_deg ** 2 - sig ** 2)),
                     t_dir_deg=_angle_deg(T[:3, 3], fit.T[:3, 3]),
                     t_m=None if fit.kind == "epipolar" else float(np.linalg.norm(T[:3, 3] - fit.T[:3, 3])),
                     chi2=chi2, dof=len(d))


def epipolar_floor(xy_ref, xy_query, K_ref, K_query, T_start, poses: dict[str, np.ndarray],
                   scale_px: float = 1.0, loss: str = "soft_l1") -> tuple[PoseFit, dict[str, PoseFloor]]:
    """``fit_epipolar`` from ``T_start`` and ``pose_floor`` of each of ``poses``."""
    fit = fit_epipolar(xy_ref, xy_query, K_ref, K_query, T_start, scale_px, loss)

    def res(T):
        return sampson_residuals(xy_ref, xy_query, K_ref, K_query, T)

    return fit, {k: pose_floor(fit, T, res) for k, T in poses.items()}


def reprojection_floor(points_ref, xy_query, K_query, T_start, poses: dict[str, np.ndarray],
                       scale_px: float = 1.0, loss: str = "soft_l1") -> tuple[PoseFit, dict[str, PoseFloor]]:
    """``fit_reprojection`` from ``T_start`` and ``pose_floor`` of each of ``poses`` (the
    residual: both pixel components)."""
    fit = fit_reprojection(points_ref, xy_query, K_query, T_start, scale_px, loss)

    def res(T):
        return reprojection_residuals(points_ref, xy_query, K_query, T).ravel()

    return fit, {k: pose_floor(fit, T, res) for k, T in poses.items()}


# ---------------------------------------------------------------- a time offset
def interpolate_poses(times: np.ndarray, T_world_cam: np.ndarray,  # [F] increasing, [F, 4, 4]
                      at: np.ndarray) -> np.ndarray:  # [M] -> [M, 4, 4]
    """The trajectory at times ``at``: between the neighbouring samples ``k, k+1`` the
    body-frame geodesic ``T_k exp(s log(T_k^-1 T_{k+1}))``, ``s = (t - t_k) / (t_{k+1} -
    t_k)``; before the first or after the last sample the end segment extrapolated."""
    times = np.asarray(times, np.float64)
    T_world_cam = np.asarray(T_world_cam, np.float64)
    if times.ndim != 1 or len(times) < 2 or not np.all(np.diff(times) > 0):
        raise ValueError("interpolate_poses: times must be at least 2 strictly increasing values")
    at = np.atleast_1d(np.asarray(at, np.float64))
    k = np.clip(np.searchsorted(times, at, side="right") - 1, 0, len(times) - 2)
    out = np.empty((len(at), 4, 4))
    for i, (ki, t) in enumerate(zip(k, at)):
        s = (t - times[ki]) / (times[ki + 1] - times[ki])
        xi = se3_log_np(invert_pose(T_world_cam[ki]) @ T_world_cam[ki + 1])
        out[i] = T_world_cam[ki] @ se3_exp_np(s * xi)
    return out


def shifted_trajectory(times: np.ndarray, T_world_cam: np.ndarray, delta: float,
                       method: str = "quadratic") -> np.ndarray:  # [F, 4, 4]
    """Each sample re-read at ``t_k + delta``.

    ``geodesic``: ``interpolate_poses`` (piecewise: its error grows linearly in ``delta``
    from each sample, ``~ delta h |acceleration| / 2`` for a gap ``h``, which biases a scan
    of ``delta`` towards 0).  ``quadratic`` (default): in the tangent space at sample
    ``k``, the quadratic ``xi(s) = A s + B s^2`` through ``log(T_k^-1 T_{k-1})`` at
    ``-h_0``, 0 at 0 and ``log(T_k^-1 T_{k+1})`` at ``h_1``, so ``T_k exp(xi(delta))`` is
    exact to second order at every ``delta`` (error ``O(delta h^2)`` in the third
    derivative); the end samples use the geodesic of their one segment."""
    times = np.asarray(times, np.float64)
    T_world_cam = np.asarray(T_world_cam, np.float64)
    if method == "geodesic":
        return interpolate_poses(times, T_world_cam, times + float(delta))
    if method != "quadratic":
        raise ValueError(f"shifted_trajectory: method must be 'quadratic' or 'geodesic', got {method!r}")
    out = interpolate_poses(times, T_world_cam, times + float(delta))
    d = float(delta)
    for k in range(1, len(times) - 1):
        h0, h1 = times[k] - times[k - 1], times[k + 1] - times[k]
        inv = invert_pose(T_world_cam[k])
        xm = se3_log_np(inv @ T_world_cam[k - 1])
        xp = se3_log_np(inv @ T_world_cam[k + 1])
        # A (-h0) + B h0^2 = xm;  A h1 + B h1^2 = xp
        B = (xp / h1 + xm / h0) / (h0 + h1)
        A = xp / h1 - B * h1
        out[k] = T_world_cam[k] @ se3_exp_np(A * d + B * d * d)
    return out


def scan_minimum(deltas: Sequence[float], cost: Callable[[float], float]) -> tuple[float, np.ndarray]:
    """``cost`` over ``deltas`` and the minimum refined by a parabola through the best grid
    point and its neighbours (the grid point itself at an end of the grid): ``(delta*, costs)``."""
    d = np.asarray(deltas, np.float64)
    c = np.array([cost(float(x)) for x in d])
    i = int(np.nanargmin(c))
    if 0 < i < len(d) - 1:
        x0, x1, x2 = d[i - 1:i + 2]
        y0, y1, y2 = c[i - 1:i + 2]
        den = (x0 - x1) * (x0 - x2) * (x1 - x2)
        a = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / den
        b = (x2 ** 2 * (y0 - y1) + x1 ** 2 * (y2 - y0) + x0 ** 2 * (y1 - y2)) / den
        if a > 0:
            return float(np.clip(-b / (2 * a), x0, x2)), c
    return float(d[i]), c


# ---------------------------------------------------------------- error directions
def error_vectors(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(rotation vector of R_est R_gt^T in degrees [3], t_est - t_gt in metres [3])``: the
    error's direction in the query frame (its norms are the pose errors of the conventions)."""
    T_est, T_gt = np.asarray(T_est, np.float64), np.asarray(T_gt, np.float64)
    w = np.degrees(Rotation.from_matrix(T_est[:3, :3] @ T_gt[:3, :3].T).as_rotvec())
    return w, T_est[:3, 3] - T_gt[:3, 3]


def direction_agreement(a: np.ndarray, b: np.ndarray) -> float:
    """The cosine of the angle between two error vectors (NaN where either is zero)."""
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    return float(a @ b / (na * nb)) if na > 0 and nb > 0 else math.nan


def leave_one_out_share(vectors: dict[str, np.ndarray]) -> dict[str, float]:
    """Per method, the share ``(e . u)^2 / |e|^2`` of its error along ``u``, the direction of
    the mean of the *other* methods' unit error vectors (so a method does not explain
    itself; independent directions in 3D give 1/3 on average)."""
    units = {k: v / np.linalg.norm(v) for k, v in vectors.items() if np.linalg.norm(v) > 0}
    out = {}
    for k, u in units.items():
        others = [w for j, w in units.items() if j != k]
        if not others:
            out[k] = math.nan
            continue
        m = np.sum(others, 0)
        out[k] = float((u @ m) ** 2 / (m @ m)) if m @ m > 0 else math.nan
    return out
