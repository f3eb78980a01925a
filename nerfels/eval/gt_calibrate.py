"""Can one global camera calibration make the ground truth agree with the matches?  (issue
20 item 5, docs/results.md §3.38)

§3.32 found the matches contradicting the ground truth depth-free on every real pair when
the pixels are read through the file's pinhole ``K``.  This module fits global camera
parameters with the ground-truth poses FIXED, minimising the robust Sampson residuals of
the matches over a set of pairs, so that a held-out set can say whether the corrected
camera makes the truth consistent with the matches.

The camera (:class:`CameraModel`; the same camera images the reference and the query):

- intrinsics ``fx, fy, cx, cy`` (pixels) of the ideal pinhole;
- Brown radial distortion ``k1, k2`` on normalised coordinates: a point whose ideal
  normalised coordinates are ``x_n`` is *observed* at ``K (x_n (1 + k1 r^2 + k2 r^4))``,
  ``r = |x_n|`` (``distort``); the residuals read the keypoints *undistorted*
  (``undistort``: the radius inverted by Newton's method, a fixed number of steps so the
  residual is a smooth function of ``k1, k2``), as pixels of the ideal pinhole ``K``;
- a hand-eye extrinsic ``X = T_cam_traj`` (``[4, 4]``, the trajectory's body frame into
  the camera frame): a trajectory's relative pose ``T_query_ref(traj)`` is the camera's
  ``X T_query_ref(traj) X^-1`` (``camera_relative_pose``).  For redkitchen ``X`` is the
  depth-to-colour extrinsic (7-Scenes' poses are the depth camera's); for HoloLens the
  error of the head-tracker-to-camera calibration the dataset applied.

``pair_residuals(pair, camera) -> [N]`` (pixels, signed Sampson distances of the pair's
matches at the camera's reading of the truth) is a plain function of the pair data and the
camera, so another model (a rolling shutter) can compose with ``undistort`` /
``camera_relative_pose`` / ``gt_check.sampson_residuals``.

``fit_camera(pairs, base, groups)`` frees the named parameter groups (:data:`GROUPS`:
``f`` = fx, fy; ``c`` = cx, cy; ``k`` = k1, k2; ``xr`` = X's rotation (a rotation vector,
radians); ``xt`` = X's translation (metres)), starting at ``base``, with ``soft_l1`` at
``scale_px`` (1 px, as ``gt_check``), and returns a :class:`CameraFit`: the camera, the
formal covariance ``s^2 (J^T W J)^-1`` (``s`` the residuals' ``1.4826 MAD``), a
pair-clustered sandwich covariance (``H^-1 (sum_p g_p g_p^T) H^-1`` with ``g_p`` the pair's
weighted score: honest where the errors within a pair are correlated, as a per-pair pose
error makes them), and the condition number of the information matrix in correlation form
(scale-free; large = a degenerate combination of parameters).

Identifiability (first order): a principal-point shift ``dc`` moves every ray as a camera
rotation of ``dc / f`` about the perpendicular axis does, up to the ray's squared field
angle, so ``c`` and ``xr``'s x/y components are nearly degenerate; ``xt`` enters a pair's
translation as ``(I - R) t_X``, i.e. scaled by the pair's rotation angle, and a Sampson
residual only sees its component across the translation direction.

``evaluate_camera(pairs, camera)`` reads each (held-out) pair through the camera: the
median |Sampson| at the corrected truth, the matches' epipolar optimum refit under the same
camera model (``gt_check.fit_epipolar`` on the undistorted keypoints with the camera's
``K``), the corrected truth's rotation distance from it and its chi2 on 5 dof.

``fit_frame_corrections(pairs, camera)`` asks the other question: a pose correction per
*frame* (``T_world_cam Exp(xi)``, so a pair's truth becomes ``Exp(-xi_q) T Exp(xi_r)``), with a
weak Gaussian prior fixing what the matches cannot see (a common rigid motion and scale of the
whole trajectory), solved by ``nerfels.eval.frame_corrections`` (the solve ``pseudo_gt`` uses too);
``FrameFit.corrected(pair)`` applies it to a pair the fit did not see.
``fit_frame_focal(pairs, camera)`` gives each frame its own focal length instead (an
autofocusing camera: ``K_f = diag(s_f, s_f, 1) K`` about the principal point, a weak prior
``s_f ~ 1 +- 0.02``), alone, with a global fx, fy, or beside the 6-dof correction;
``FrameFocalFit.corrected(pair)`` reads each frame's keypoints as ``K`` would have seen them
(``rescale_keypoints``).

Units: pixels (intrinsics, residuals), dimensionless (``k1``, ``k2``), radians (rotation
parameters; reports in degrees), metres (translations).

Tests: tests/eval/test_gt_calibrate.py (synthetic pairs imaged through a camera with
planted focal length, principal point, distortion and extrinsic, 0.3 px noise, poses known:
each is recovered; the distortion's inverse round-trips; nothing planted reads the identity;
a trajectory with planted per-frame errors: corrections fitted on some pairs predict the others;
frames each imaged with a planted focal scale: the scales are recovered, held-out pairs predicted).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Iterable, Sequence

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from nerfels.eval.frame_corrections import PairTerm, corrected_relative_pose, prior_sigma, solve_frame_corrections
from nerfels.eval.gt_check import fit_epipolar, pose_floor, robust_scale, sampson_residuals, se3_exp_np
from nerfels.geometry.numpy_ops import invert_pose

GROUPS: dict[str, tuple[str, ...]] = {
    "f": ("fx", "fy"),
    "c": ("cx", "cy"),
    "k": ("k1", "k2"),
    "xr": ("xr_x", "xr_y", "xr_z"),
    "xt": ("xt_x", "xt_y", "xt_z"),
}
"""The parameter groups ``fit_camera`` can free, and their parameters' names."""

# each parameter's typical size, for the solver's scaling (px, px, 1, rad, m)
_X_SCALE = {"fx": 1.0, "fy": 1.0, "cx": 1.0, "cy": 1.0, "k1": 0.01, "k2": 0.01,
            "xr_x": 1e-3, "xr_y": 1e-3, "xr_z": 1e-3, "xt_x": 1e-3, "xt_y": 1e-3, "xt_z": 1e-3}

CHI2_5DOF_95 = 11.0705
"""The 95% point of chi2 on 5 degrees of freedom."""


@dataclass(frozen=True, eq=False)
class CameraModel:
    """A pinhole camera with Brown radial distortion and a hand-eye extrinsic (module docstring).

    Attributes:
        fx, fy, cx, cy: the ideal pinhole's intrinsics (pixels).
        k1, k2: radial distortion (observed = distort(ideal); dimensionless).
        X: ``[4, 4]`` ``T_cam_traj``, identity when the trajectory is the camera's.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    X: np.ndarray = field(default_factory=lambda: np.eye(4))

    @classmethod
    def from_K(cls, K: np.ndarray) -> "CameraModel":
        """The camera of a pinhole ``K`` (skew must be zero), no distortion, identity extrinsic."""
        K = np.asarray(K, np.float64)
        if K.shape != (3, 3) or abs(K[0, 1]) > 1e-9:
            raise ValueError(f"CameraModel.from_K: expected a zero-skew [3, 3] K, got {K.tolist()}")
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))

    @property
    def K(self) -> np.ndarray:  # [3, 3]
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def values(self) -> dict[str, float]:
        """Every parameter of :data:`GROUPS` by name (X as rotation vector and translation)."""
        w = Rotation.from_matrix(self.X[:3, :3]).as_rotvec()
        t = self.X[:3, 3]
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "k1": self.k1, "k2": self.k2,
                "xr_x": w[0], "xr_y": w[1], "xr_z": w[2], "xt_x": t[0], "xt_y": t[1], "xt_z": t[2]}

    def with_values(self, **v: float) -> "CameraModel":
        """A copy with the named parameters (names of :meth:`values`) replaced."""
        cur = self.values()
        unknown = set(v) - set(cur)
        if unknown:
            raise ValueError(f"CameraModel.with_values: unknown parameters {sorted(unknown)}")
        cur.update({k: float(x) for k, x in v.items()})
        X = np.eye(4)
        X[:3, :3] = Rotation.from_rotvec([cur["xr_x"], cur["xr_y"], cur["xr_z"]]).as_matrix()
        X[:3, 3] = [cur["xt_x"], cur["xt_y"], cur["xt_z"]]
        return replace(self, fx=cur["fx"], fy=cur["fy"], cx=cur["cx"], cy=cur["cy"], k1=cur["k1"], k2=cur["k2"], X=X)

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "k1": self.k1, "k2": self.k2,
                "X": np.asarray(self.X, np.float64).tolist()}


# ---------------------------------------------------------------- distortion
def distort(xy_ideal: np.ndarray, camera: CameraModel) -> np.ndarray:  # [N, 2] px -> [N, 2] px
    """Where a point seen at ideal-pinhole pixel ``xy_ideal`` is observed through the lens."""
    xy = np.asarray(xy_ideal, np.float64)
    x = (xy[:, 0] - camera.cx) / camera.fx
    y = (xy[:, 1] - camera.cy) / camera.fy
    r2 = x * x + y * y
    s = 1.0 + camera.k1 * r2 + camera.k2 * r2 * r2
    return np.stack([camera.fx * x * s + camera.cx, camera.fy * y * s + camera.cy], 1)


def undistort(xy_observed: np.ndarray, camera: CameraModel, steps: int = 8) -> np.ndarray:  # [N, 2] -> [N, 2] px
    """The ideal-pinhole pixel of an observed (distorted) pixel: the inverse of :func:`distort`.

    The observed normalised radius ``r_d = r (1 + k1 r^2 + k2 r^4)`` is inverted for ``r`` by
    ``steps`` Newton steps from ``r = r_d`` (a fixed count, so the result is smooth in
    ``k1, k2``; quadratic convergence reaches float64 in 4-5 steps for ``|k1 r^2| < 0.3``).
    """
    xy = np.asarray(xy_observed, np.float64)
    xd = (xy[:, 0] - camera.cx) / camera.fx
    yd = (xy[:, 1] - camera.cy) / camera.fy
    if camera.k1 == 0.0 and camera.k2 == 0.0:
        return xy.copy()
    rd = np.sqrt(xd * xd + yd * yd)
    r = rd.copy()
    k1, k2 = camera.k1, camera.k2
    for _ in range(steps):
        r2 = r * r
        f = r * (1.0 + k1 * r2 + k2 * r2 * r2) - rd
        df = 1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2
        r = r - f / df
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(rd > 0, r / np.where(rd > 0, rd, 1.0), 1.0)
    return np.stack([camera.fx * xd * ratio + camera.cx, camera.fy * yd * ratio + camera.cy], 1)


# ---------------------------------------------------------------- the pair as the camera reads it
def camera_relative_pose(T_query_ref_traj: np.ndarray, X: np.ndarray) -> np.ndarray:  # [4, 4]
    """The camera's relative pose ``X T X^-1`` of a trajectory's relative pose ``T``."""
    X = np.asarray(X, np.float64)
    return X @ np.asarray(T_query_ref_traj, np.float64) @ invert_pose(X)


@dataclass(frozen=True, eq=False)
class CalibPair:
    """One pair's matches and its trajectory relative pose.

    Attributes:
        xy_ref, xy_query: ``[N, 2]`` observed keypoints (pixels, as the feature detector saw them).
        T_traj: ``[4, 4]`` the ground truth's ``T_query_ref`` as the file gives it.
        ref, query: frame names.
    """

    xy_ref: np.ndarray
    xy_query: np.ndarray
    T_traj: np.ndarray
    ref: str = ""
    query: str = ""


def pair_residuals(pair: CalibPair, camera: CameraModel) -> np.ndarray:  # -> [N] px
    """Signed Sampson distances (ideal-pinhole pixels) of the pair's undistorted matches from
    the epipolar geometry of the camera's reading of the truth, ``X T_traj X^-1``."""
    K = camera.K
    return sampson_residuals(undistort(pair.xy_ref, camera), undistort(pair.xy_query, camera), K, K,
                             camera_relative_pose(pair.T_traj, camera.X))


# ---------------------------------------------------------------- the global fit
def free_parameters(groups: Iterable[str]) -> list[str]:
    """The parameter names of ``groups`` (keys of :data:`GROUPS`), in order."""
    names: list[str] = []
    for g in groups:
        if g not in GROUPS:
            raise ValueError(f"unknown parameter group {g!r}; expected some of {', '.join(GROUPS)}")
        names += [n for n in GROUPS[g] if n not in names]
    return names


@dataclass(frozen=True, eq=False)
class CameraFit:
    """The result of :func:`fit_camera`.

    Attributes:
        camera: the fitted camera.
        names: the free parameters, in the covariances' order.
        covariance: ``[k, k]`` formal ``s^2 (J^T W J)^-1`` (matches independent).
        covariance_clustered: ``[k, k]`` pair-clustered sandwich (module docstring).
        scale_px: ``1.4826 MAD`` of the residuals at the fit.
        condition: condition number of ``J^T W J`` in correlation form.
        correlation: ``[k, k]`` the formal covariance's correlation matrix.
        n, n_pairs: residuals and pairs used; cost: the robust cost at the fit.
    """

    camera: CameraModel
    names: list[str]
    covariance: np.ndarray
    covariance_clustered: np.ndarray
    scale_px: float
    condition: float
    correlation: np.ndarray
    n: int
    n_pairs: int
    cost: float

    def sigmas(self, clustered: bool = False) -> dict[str, float]:
        C = self.covariance_clustered if clustered else self.covariance
        return {n: math.sqrt(max(float(C[i, i]), 0.0)) for i, n in enumerate(self.names)}

    def to_dict(self) -> dict:
        v = self.camera.values()
        return {"camera": self.camera.to_dict(), "free": {n: v[n] for n in self.names},
                "sigma": self.sigmas(), "sigma_clustered": self.sigmas(True), "scale_px": self.scale_px,
                "condition": self.condition, "correlation": self.correlation.tolist(), "n": self.n,
                "n_pairs": self.n_pairs, "cost": self.cost}


def _stack(pairs: Sequence[CalibPair], camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    rs = [pair_residuals(p, camera) for p in pairs]
    idx = np.concatenate([np.full(len(r), i) for i, r in enumerate(rs)]) if rs else np.zeros(0, int)
    r = np.concatenate(rs) if rs else np.zeros(0)
    return np.where(np.isfinite(r), r, 0.0), idx


def fit_camera(pairs: Sequence[CalibPair], base: CameraModel, groups: Iterable[str],
               scale_px: float = 1.0, loss: str = "soft_l1") -> CameraFit:
    """The camera parameters of ``groups`` minimising the robust Sampson cost of every pair's
    matches at the fixed truth, from ``base`` (whose other parameters stay fixed).  With no
    group, the base camera's own figures (an empty covariance)."""
    names = free_parameters(groups)
    v0 = base.values()
    x0 = np.array([v0[n] for n in names], np.float64)

    def cam(x):
        return base.with_values(**dict(zip(names, x))) if names else base

    def fun(x):
        return _stack(pairs, cam(x))[0]

    if names:
        res = least_squares(fun, x0, loss=loss, f_scale=scale_px, x_scale=np.array([_X_SCALE[n] for n in names]),
                            xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=400)
        x = res.x
    else:
        x = x0
    r, idx = _stack(pairs, cam(x))
    s = robust_scale(r)
    cost = float(np.sum(2.0 * (np.sqrt(1.0 + (r / scale_px) ** 2) - 1.0))) * scale_px ** 2 / 2
    k = len(names)
    if k == 0:
        z = np.zeros((0, 0))
        return CameraFit(cam(x), names, z, z, s, 1.0, z, len(r), len(pairs), cost)
    # central-difference Jacobian, each parameter stepped by a small fraction of its scale
    J = np.empty((len(r), k))
    for i, n in enumerate(names):
        h = 1e-4 * _X_SCALE[n]
        e = np.zeros(k)
        e[i] = h
        J[:, i] = (fun(x + e) - fun(x - e)) / (2 * h)
    # Huber-like weights at the robust scale, as gt_check._fit
    kk = 1.345 * s
    w = np.where(np.abs(r) <= kk, 1.0, kk / np.abs(r).clip(min=1e-300))
    H = (J * w[:, None]).T @ J
    Hinv = np.linalg.pinv(H)
    cov = s ** 2 * Hinv
    G = np.zeros((len(pairs), k))
    np.add.at(G, idx, (w * r)[:, None] * J)
    cov_cl = Hinv @ (G.T @ G) @ Hinv
    d = np.sqrt(np.clip(np.diag(H), 1e-300, None))
    Hc = H / np.outer(d, d)
    ev = np.linalg.eigvalsh(Hc)
    cond = float(ev[-1] / max(ev[0], 1e-300))
    sd = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    corr = cov / np.outer(sd, sd)
    return CameraFit(cam(x), names, cov, cov_cl, s, cond, corr, len(r), len(pairs), cost)


# ---------------------------------------------------------------- held-out evaluation
@dataclass(frozen=True)
class PairFigures:
    """One pair read through a camera (module docstring): ``median_px`` the median
    |Sampson| at the corrected truth, ``median_px_best`` at the matches' epipolar optimum
    under the same camera, ``r_deg`` the corrected truth's rotation from that optimum,
    ``sigma_r_deg`` the optimum's formal sigma, ``chi2`` (5 dof)."""

    ref: str
    query: str
    n: int
    median_px: float
    median_px_best: float
    r_deg: float
    sigma_r_deg: float
    chi2: float


def evaluate_pair(pair: CalibPair, camera: CameraModel) -> PairFigures:
    """``pair`` read through ``camera``: the corrected truth against the matches' epipolar
    optimum refit under the same camera (``gt_check.fit_epipolar``, soft_l1 at 1 px, from
    the corrected truth)."""
    K = camera.K
    xr, xq = undistort(pair.xy_ref, camera), undistort(pair.xy_query, camera)
    T = camera_relative_pose(pair.T_traj, camera.X)
    fit = fit_epipolar(xr, xq, K, K, T)
    fl = pose_floor(fit, T, lambda TT: sampson_residuals(xr, xq, K, K, TT))
    return PairFigures(pair.ref, pair.query, len(xr), fl.median_px, fl.median_px_best, fl.r_deg,
                       fl.sigma_r_deg, fl.chi2)


def summarise(figures: Sequence[PairFigures]) -> dict:
    """Medians over the pairs and the pairs whose chi2 exceeds the 5-dof 95% point."""
    med = lambda xs: float(np.median(xs)) if len(xs) else math.nan  # noqa: E731
    return {"pairs": len(figures), "median_px": med([f.median_px for f in figures]),
            "median_px_best": med([f.median_px_best for f in figures]),
            "r_deg": med([f.r_deg for f in figures]), "sigma_r_deg": med([f.sigma_r_deg for f in figures]),
            "chi2": med([f.chi2 for f in figures]),
            "over_95": int(sum(f.chi2 > CHI2_5DOF_95 for f in figures))}


def evaluate_camera(pairs: Sequence[CalibPair], camera: CameraModel) -> tuple[list[PairFigures], dict]:
    """Every pair read through ``camera`` (:func:`evaluate_pair`) and their summary."""
    figs = [evaluate_pair(p, camera) for p in pairs]
    return figs, summarise(figs)


# ---------------------------------------------------------------- per-frame pose corrections
@dataclass(frozen=True, eq=False)
class FrameFit:
    """The result of :func:`fit_frame_corrections`: ``xi`` (frame name -> ``[6]`` correction,
    rotation vector in radians then translation in metres, camera frame), ``scale_px`` (the
    residuals' ``1.4826 MAD`` at the fit), ``n`` residuals over ``n_pairs`` pairs, ``status``
    (how the solve ended: ``converged after N iterations`` or the iteration limit)."""

    xi: dict[str, np.ndarray]
    scale_px: float
    n: int
    n_pairs: int
    status: str = ""
    focal: dict[str, np.ndarray] | None = None  # frame name -> [a_x, a_y] (fx, fy times 1 + a), or None
    camera: CameraModel | None = None  # the camera the fit read its pairs through (with focal)

    def corrected(self, pair: CalibPair) -> CalibPair:
        """``pair`` with its truth corrected by its frames' corrections (zero for a frame the fit
        did not see) and, where the fit had a focal term, each frame's keypoints read as the
        camera's own ``K`` would have seen them (:func:`rescale_keypoints_xy`; read the pair
        through :attr:`camera`)."""
        z = np.zeros(6)
        T = corrected_relative_pose(pair.T_traj, self.xi.get(pair.ref, z), self.xi.get(pair.query, z))
        if self.focal is None:
            return replace(pair, T_traj=T)
        z2 = np.zeros(2)
        return replace(pair, T_traj=T,
                       xy_ref=rescale_keypoints_xy(pair.xy_ref, self.focal.get(pair.ref, z2), self.camera),
                       xy_query=rescale_keypoints_xy(pair.xy_query, self.focal.get(pair.query, z2), self.camera))


def fit_frame_corrections(pairs: Sequence[CalibPair], camera: CameraModel, prior_r_deg: float = 1.0,
                          prior_t_m: float = 0.02, translation: bool = True, scale_px: float = 1.0,
                          max_iter: int = 200, focal: str = "none", prior_focal: float = 0.01) -> FrameFit:
    """A pose correction per frame (``corrected_relative_pose``) minimising the robust (soft_l1)
    Sampson cost of every pair's matches read through ``camera``, with a weak Gaussian prior
    towards no correction (quadratic: in the quadratic regime a deviation of ``prior_r_deg`` /
    ``prior_t_m`` costs as much as one residual of ``scale_px``) that fixes what the matches
    cannot see (a common rigid motion and scale of the whole trajectory).  ``translation=False``
    corrects the rotations only.  The pairs' frames are named by ``CalibPair.ref`` / ``query``.
    The solve is ``frame_corrections.solve_frame_corrections`` (shared with
    ``pseudo_gt.solve_corrections``), each pair a term read through the camera's extrinsic.
    ``focal`` (``"scale"``: one scale on fx and fy a frame; ``"xy"``: fx and fy apart) adds each
    frame's focal length to the solve (``frame_corrections.FOCAL_MODELS``, prior ``prior_focal``);
    ``"none"`` (the default) is the rigid fit, bit for bit."""
    names = sorted({x for p in pairs for x in (p.ref, p.query)})
    if not names:
        raise ValueError("fit_frame_corrections: no pairs")
    col = {n: i for i, n in enumerate(names)}
    K = camera.K
    X = None if np.array_equal(camera.X, np.eye(4)) else np.asarray(camera.X, np.float64)
    terms = [PairTerm(col[p.ref], col[p.query], undistort(p.xy_ref, camera), undistort(p.xy_query, camera), K, K,
                      np.asarray(p.T_traj, np.float64), X) for p in pairs]
    if focal == "none":
        fs = solve_frame_corrections(len(names), terms, prior_sigma(prior_r_deg, prior_t_m), scale_px=scale_px,
                                     dof=6 if translation else 3, max_iter=max_iter)
    else:
        fs = solve_frame_corrections(len(names), terms, prior_sigma(prior_r_deg, prior_t_m), scale_px=scale_px,
                                     dof=6 if translation else 3, max_iter=max_iter, focal=focal,
                                     sigma_focal=prior_focal)
    return FrameFit({n: fs.xi[col[n]].copy() for n in names}, robust_scale(fs.residuals_end), len(fs.residuals_end),
                    len(pairs), fs.status,
                    None if fs.focal is None else {n: fs.focal[col[n]].copy() for n in names},
                    None if fs.focal is None else camera)


# ---------------------------------------------------------------- per-frame focal length (autofocus)
def rescale_keypoints(xy: np.ndarray, s: float, camera: CameraModel) -> np.ndarray:  # [N, 2] -> [N, 2] px
    """The pixels ``xy`` of a frame imaged with ``K_f = diag(s, s, 1) K`` (a focal length ``s``
    times the camera's, the same principal point) as the camera's own ``K`` would have seen them:
    ``c + (xy - c) / s`` (the lens model, if any, applies after, as to any observed pixel)."""
    c = np.array([camera.cx, camera.cy])
    return c + (np.asarray(xy, np.float64) - c) / s


def rescale_keypoints_xy(xy: np.ndarray, a: np.ndarray, camera: CameraModel) -> np.ndarray:  # [N, 2] -> [N, 2] px
    """As :func:`rescale_keypoints` with fx and fy scaled apart: the pixels of a frame imaged with
    fx times ``1 + a[0]`` and fy times ``1 + a[1]`` as the camera's ``K`` would have seen them,
    ``c + (xy - c) / (1 + a)``."""
    c = np.array([camera.cx, camera.cy])
    return c + (np.asarray(xy, np.float64) - c) / (1.0 + np.asarray(a, np.float64)[:2])


@dataclass(frozen=True, eq=False)
class FrameFocalFit:
    """The result of :func:`fit_frame_focal`: ``scale`` (frame name -> the frame's focal scale
    ``s_f``, ``K_f = diag(s_f, s_f, 1) K``), ``xi`` (frame name -> ``[6]`` pose correction as
    :class:`FrameFit`'s; zeros when the poses were not fitted), ``camera`` (the base camera with
    the global fx, fy when they were fitted), ``scale_px`` (``1.4826 MAD`` of the residuals at
    the fit), ``n`` residuals over ``n_pairs`` pairs."""

    scale: dict[str, float]
    xi: dict[str, np.ndarray]
    camera: CameraModel
    scale_px: float
    n: int
    n_pairs: int
    cost: float = math.nan  # the objective at the fit: data through soft_l1, prior quadratic

    def corrected(self, pair: CalibPair) -> CalibPair:
        """``pair`` with each frame's keypoints read through its own focal length
        (:func:`rescale_keypoints`) and its truth corrected by the frames' pose corrections (scale 1
        and no correction for a frame the fit did not see); read it through :attr:`camera`."""
        z = np.zeros(6)
        s_r, s_q = self.scale.get(pair.ref, 1.0), self.scale.get(pair.query, 1.0)
        T = corrected_relative_pose(pair.T_traj, self.xi.get(pair.ref, z), self.xi.get(pair.query, z))
        return replace(pair, xy_ref=rescale_keypoints(pair.xy_ref, s_r, self.camera),
                       xy_query=rescale_keypoints(pair.xy_query, s_q, self.camera), T_traj=T)


def data_only_soft_l1(n_data: int):
    """A ``least_squares`` loss (``loss=``; it is given ``z = (f / f_scale)^2``, returns
    ``rho, rho', rho''``): ``soft_l1``'s ``2 (sqrt(1 + z) - 1)`` on the first ``n_data`` rows
    (the data), ``z`` on the rest (a prior's rows: quadratic, as ``frame_corrections``' prior;
    through soft_l1 a prior deviation of ``k`` sigmas would cost ``2 (sqrt(1 + k^2) - 1)``, about
    ``2 k``, not ``k^2``)."""
    def loss(z: np.ndarray) -> np.ndarray:
        out = np.empty((3, z.size))
        d, p = z[:n_data], z[n_data:]
        s = np.sqrt(1.0 + d)
        out[0, :n_data], out[1, :n_data], out[2, :n_data] = 2.0 * (s - 1.0), 1.0 / s, -0.5 / s ** 3
        out[0, n_data:], out[1, n_data:], out[2, n_data:] = p, 1.0, 0.0
        return out

    return loss


def fit_frame_focal(pairs: Sequence[CalibPair], camera: CameraModel, prior_s: float = 0.02,
                    global_focal: bool = False, pose: bool = False, prior_r_deg: float = 1.0,
                    prior_t_m: float = 0.02, scale_px: float = 1.0) -> FrameFocalFit:
    """A focal scale per frame (``K_f = diag(s_f, s_f, 1) K`` about the principal point), the
    truth fixed, minimising the robust Sampson cost of every pair's matches (soft_l1 at
    ``scale_px``), with a weak Gaussian prior ``s_f ~ 1 +- prior_s`` (a deviation of ``prior_s``
    costs as much as one residual of ``scale_px``).  ``global_focal`` also frees one global fx,
    fy (the common part of the scales is then the prior's to fix: it goes to fx, fy);
    ``pose`` also frees :func:`fit_frame_corrections`' 6-dof correction per frame with its prior
    (``prior_r_deg``, ``prior_t_m``).  The camera's distortion and extrinsic are kept.  The
    objective is ``frame_corrections``': ``scale_px^2 (sum rho(r / scale_px) + 1/2 sum (x /
    prior)^2)``, soft_l1 on the data rows only, the prior (and the ``global_focal`` gauge)
    quadratic however far a parameter goes (:func:`data_only_soft_l1`).  (scipy's sparse
    ``least_squares``; not the shared ``frame_corrections`` solve, which has no per-frame focal
    scale.)"""
    from scipy.sparse import lil_matrix

    names = sorted({x for p in pairs for x in (p.ref, p.query)})
    col = {n: i for i, n in enumerate(names)}
    d = 7 if pose else 1  # per frame: s - 1, then [omega, v]
    g0 = len(names) * d  # the global fx, fy columns
    ng = 2 if global_focal else 0
    prior = np.array([prior_s] + [math.radians(prior_r_deg)] * 3 + [prior_t_m] * 3)[:d]
    sizes = [len(p.xy_ref) for p in pairs]
    X, X_inv = np.asarray(camera.X, np.float64), invert_pose(camera.X)
    und = [(undistort(p.xy_ref, camera), undistort(p.xy_query, camera)) for p in pairs]  # the lens, as K reads it

    def cam_of(x):
        return camera.with_values(fx=x[g0], fy=x[g0 + 1]) if global_focal else camera

    def fun(x):
        cam = cam_of(x)
        K = cam.K
        P = x[:g0].reshape(-1, d)
        E = {n: se3_exp_np(P[col[n], 1:]) for n in names} if pose else None
        out = []
        for p, (xr, xq) in zip(pairs, und):
            # each frame's own K_f (focal s_f fx, s_f fy; the principal point kept): the residuals stay
            # in the observed pixels (rescaling the keypoints instead would shrink them by 1 / s and
            # bias every scale upwards)
            K_r, K_q = K.copy(), K.copy()
            K_r[:2, :2] *= 1.0 + P[col[p.ref], 0]
            K_q[:2, :2] *= 1.0 + P[col[p.query], 0]
            T = p.T_traj if E is None else invert_pose(E[p.query]) @ p.T_traj @ E[p.ref]
            r = sampson_residuals(xr, xq, K_r, K_q, X @ T @ X_inv)
            out.append(np.where(np.isfinite(r), r, 0.0))
        out.append(scale_px * (P / prior).ravel())
        if global_focal:  # the gauge: the scales' mean is 1, their common part the global fx, fy's
            out.append([scale_px * float(np.mean(P[:, 0])) / 1e-5])
        return np.concatenate(out)

    m = sum(sizes) + g0 + (1 if global_focal else 0)
    S = lil_matrix((m, g0 + ng), dtype=int)
    row = 0
    for p, n in zip(pairs, sizes):
        for f in (p.ref, p.query):
            S[row:row + n, col[f] * d:(col[f] + 1) * d] = 1
        if ng:
            S[row:row + n, g0:g0 + ng] = 1
        row += n
    for i in range(g0):
        S[row + i, i] = 1
    if global_focal:
        S[row + g0, 0:g0:d] = 1
    x0 = np.concatenate([np.zeros(g0), [camera.fx, camera.fy][:ng]])
    xs = np.concatenate([np.tile(prior, len(names)), [1.0, 1.0][:ng]])
    res = least_squares(fun, x0, jac_sparsity=S, loss=data_only_soft_l1(sum(sizes)), f_scale=scale_px, x_scale=xs,
                        xtol=1e-8, ftol=1e-8, max_nfev=200)
    P = res.x[:g0].reshape(-1, d)
    r = fun(res.x)[: sum(sizes)]
    xi = {n: (P[col[n], 1:].copy() if pose else np.zeros(6)) for n in names}
    return FrameFocalFit({n: float(1.0 + P[col[n], 0]) for n in names}, xi, cam_of(res.x), robust_scale(r),
                         len(r), len(pairs), float(res.cost))


__all__ = ["CHI2_5DOF_95", "GROUPS", "CalibPair", "CameraFit", "CameraModel", "PairFigures", "camera_relative_pose",
           "FrameFit", "FrameFocalFit", "corrected_relative_pose", "distort", "evaluate_camera", "evaluate_pair", "fit_camera", "fit_frame_corrections", "free_parameters", "pair_residuals",
           "data_only_soft_l1", "fit_frame_focal", "rescale_keypoints", "rescale_keypoints_xy", "summarise", "undistort"]
