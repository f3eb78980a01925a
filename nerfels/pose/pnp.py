"""Robust absolute pose (PnP + RANSAC) from 2D query keypoints and 3D reference points.

Given reference-camera points ``X_ref [M, 3]`` and the query keypoints ``x_query [M, 2]``
they were matched to, ``estimate_pnp`` finds ``T_query_ref`` such that

    x_query ~ pi(K_query (R X_ref + t)),   T_query_ref = [R t; 0 1],

with RANSAC for outliers and an optional Levenberg-Marquardt refinement on the inliers.

Solvers (``PnPConfig.solver``):

- ``"poselib"`` (primary): ``poselib.estimate_absolute_pose`` (P3P inside LO-RANSAC,
  then a robust bundle refinement).  Its pose maps world to camera; the world here is
  the reference camera, so the returned ``Rt`` is ``T_query_ref`` directly.  Its
  ``PINHOLE`` model projects ``u = fx x / z + cx`` with no half-pixel shift, i.e. the
  same pixel-centre-at-integer convention as ``docs/conventions.md``, so ``K``'s
  entries are passed unchanged (tested: a noise-free synthetic projection recovers
  the pose to better than 1e-6).  Its RANSAC takes a ``seed`` and runs
  single-threaded, so a fixed seed gives bit-identical results.
- ``"opencv"`` (fallback, and used automatically when poselib cannot be imported):
  ``cv2.solvePnPRansac`` with USAC/MAGSAC++ scoring (never OpenCV's classic RANSAC),
  configured through ``cv2.UsacParams`` so that the seed is ours
  (``randomGeneratorState`` takes the seed's low 31 bits; single-threaded), then
  ``cv2.solvePnPRefineLM`` on the inliers.  OpenCV uses the same projection.

The final inlier set is recomputed from the final pose for both solvers: a match is an
inlier when the point is in front of the query camera and its reprojection error is
at most ``ransac_px``.  Failures (too few matches, degenerate geometry, too few
inliers, solver exceptions, non-finite or non-rigid output) return a ``PnPResult``
with ``status="failed"`` and a reason; nothing is raised for them.  A pose that passes
them then goes through the confidence test (``nerfels.pose.confidence``, thresholds
``PnPConfig.accept``): the inliers' spread over the image, matches behind the camera, a
second RANSAC hypothesis on the left-over matches, how well a pose 10 degrees or more
away explains the matches (ambiguity); a pose that fails it is failed too,
the reason naming the criterion, and ``PnPResult.confidence`` holds the criteria values
either way.

Default threshold: 4 px at 640x480, chosen by measurement (see ``PnPConfig.ransac_px``).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from nerfels._config import check_fields, setting
from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import is_rigid
from nerfels.pose.confidence import ConfidenceConfig, PoseConfidence, far_pose_support, measure_confidence

try:  # poselib is a declared dependency; the OpenCV path exists for installs without it.
    import poselib

    HAVE_POSELIB = True
except ImportError:  # pragma: no cover - exercised only on installs without poselib
    poselib = None
    HAVE_POSELIB = False


@dataclass(frozen=True)
class PnPConfig:
    """PnP + RANSAC settings.

    Attributes:
        solver: ``"poselib"`` or ``"opencv"`` (``"poselib"`` falls back to OpenCV when
            poselib is not importable).
        ransac_px: inlier threshold on the reprojection error, in query pixels.
            4 px, measured with OpenCV SIFT (ratio 0.8) + poselib on the shared real
            pairs (median rotation / translation error at 1, 2, 4, 8, 12 px):
            HoloLens 2 frames apart 0.60/0.39/0.38/0.44/0.45 deg, 7-Scenes 10 apart
            1.02/1.00/0.84/0.83/0.84 deg, 20 apart 1.72/1.62/1.60/1.77/1.78 deg:
            1-2 px lose inliers, 8-12 px admit bad ones.  hloc's 12 px is for
            SuperPoint on ~1024 px images.  At 1 px Gaussian noise 4 px keeps
            99.97 % of true inliers.
        max_iterations: RANSAC iteration cap.
        min_iterations: RANSAC iterations always run (poselib only).
        confidence: RANSAC success probability that stops sampling early.
        seed: RANSAC random seed (results are deterministic for a fixed seed).
        refine: run Levenberg-Marquardt on the inliers after RANSAC (poselib's bundle
            adjustment with a Cauchy loss; OpenCV's ``solvePnPRefineLM``, squared loss).
        refine_iterations: LM iteration cap.
        min_matches: fewer usable 2D-3D matches than this fail before RANSAC.
        min_inliers: fewer inliers than this fail after RANSAC.
        min_spread_px: the query keypoints' standard deviation along their narrowest
            principal axis must exceed this (all in a tiny area or on a line: degenerate).
        min_relative_spread_3d: the 3D points' standard deviation along their
            second principal axis, divided by their median distance from the reference
            camera, must exceed this (all nearly collinear or coincident: degenerate).
        accept: the confidence test after RANSAC (``nerfels.pose.confidence``): a pose
            that fails it is a failed pair with the reason in words.
    """

    solver: str = setting("poselib", choices=("poselib", "opencv"), text="'poselib' or 'opencv'")
    ransac_px: float = setting(4.0, gt=0, unit="pixels")
    max_iterations: int = 10_000
    min_iterations: int = 100
    confidence: float = setting(0.9999, gt=0, lt=1)
    seed: int = setting(0, ge=0, lt=2**32, text="in [0, 2**32)")
    refine: bool = True
    refine_iterations: int = setting(100, ge=0)
    min_matches: int = 6
    min_inliers: int = 6
    min_spread_px: float = 2.0
    min_relative_spread_3d: float = 1e-3
    accept: ConfidenceConfig = ConfidenceConfig()

    def __post_init__(self) -> None:
        check_fields(self)  # NaN and infinity first (`inf > 0` passes a bound), then the fields' bounds
        if self.max_iterations < 1 or self.min_iterations < 0 or self.min_iterations > self.max_iterations:
            raise ConfigError(
                f"PnPConfig needs 0 <= min_iterations <= max_iterations, max_iterations >= 1; got "
                f"min_iterations={self.min_iterations!r}, max_iterations={self.max_iterations!r}"
            )
        # P3P needs 3 points plus one to disambiguate; below 4 no solver can run.
        if self.min_matches < 4 or self.min_inliers < 4:
            raise ConfigError(
                f"PnPConfig.min_matches and min_inliers must be >= 4, got {self.min_matches!r}, "
                f"{self.min_inliers!r}"
            )
        if self.min_spread_px < 0 or self.min_relative_spread_3d < 0:
            raise ConfigError("PnPConfig.min_spread_px and min_relative_spread_3d must be >= 0")
        if not isinstance(self.accept, ConfidenceConfig):
            raise ConfigError(f"PnPConfig.accept must be a ConfidenceConfig, got {type(self.accept).__name__}")

    @property
    def effective_solver(self) -> str:
        """The solver that will actually run (``opencv`` when poselib is missing)."""
        return self.solver if (self.solver != "poselib" or HAVE_POSELIB) else "opencv"


@dataclass(frozen=True, eq=False)
class PnPResult:
    """Outcome of ``estimate_pnp``.

    Attributes:
        status: ``"ok"`` or ``"failed"``.
        T_query_ref: ``[4, 4]`` reference-to-query pose, or None when failed.
        inliers: ``[M]`` bool over the input matches (all False when failed before or
            inside the solver).
        n_matches: number of input matches ``M``.
        n_inliers: ``inliers.sum()``.
        reason: why it failed (empty when ok).
        seconds: wall time of the whole call.
        solver: the solver that ran (``poselib`` / ``opencv``).
        ransac_iterations: RANSAC iterations reported by the solver (0 if unknown).
        refine_inliers: ``[M]`` bool, the matches the solver's final refinement
            minimised over (poselib: its RANSAC inliers, measured before the bundle
            adjustment, which can differ from ``inliers``), or None when no refinement ran.
        refine_loss: that refinement's robust loss on the pixel distance (``"cauchy"``
            for poselib's bundle adjustment, ``"none"`` for OpenCV's LM; ``""`` if none).
        refine_scale_px: its scale in query pixels (poselib: half of ``ransac_px``).
        confidence: the criteria values of the final pose (``PoseConfidence``), also when
            it failed the confidence test; None when no pose was found.
    """

    status: str
    T_query_ref: np.ndarray | None  # [4, 4]
    inliers: np.ndarray  # [M] bool
    n_matches: int
    n_inliers: int
    reason: str = ""
    seconds: float = 0.0
    solver: str = ""
    ransac_iterations: int = 0
    refine_inliers: np.ndarray | None = None  # [M] bool
    refine_loss: str = ""
    refine_scale_px: float = 0.0
    confidence: PoseConfidence | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def reprojection_errors(
    T_query_ref: np.ndarray,  # [4, 4]
    points_ref: np.ndarray,  # [M, 3]
    xy_query: np.ndarray,  # [M, 2]
    K: np.ndarray,  # [3, 3]
) -> np.ndarray:
    """Pixel distance ``[M]`` between ``xy_query`` and the projected points; inf behind the camera."""
    p = points_ref @ T_query_ref[:3, :3].T + T_query_ref[:3, 3]  # [M, 3] query camera
    z = p[:, 2]
    front = z > 1e-9
    uvw = p @ K.T
    uv = uvw[:, :2] / np.where(front, uvw[:, 2], 1.0)[:, None]
    err = np.linalg.norm(uv - xy_query, axis=-1)
    return np.where(front, err, np.inf)


def _degeneracy(xy: np.ndarray, X: np.ndarray, config: PnPConfig) -> str:
    """Reason string when the 2D or 3D points are degenerate, else ``""``."""
    # Narrowest principal standard deviation of the 2D points (0 if collinear).
    s2 = np.linalg.svd(xy - xy.mean(0), compute_uv=False) / np.sqrt(len(xy))
    if s2[-1] <= config.min_spread_px:
        return (
            f"degenerate: query keypoints span too small an area (narrowest spread {s2[-1]:.3g} px "
            f"<= min_spread_px={config.min_spread_px:g})"
        )
    s3 = np.linalg.svd(X - X.mean(0), compute_uv=False) / np.sqrt(len(X))
    scale = float(np.median(np.linalg.norm(X, axis=-1)))
    if not scale > 0 or s3[1] <= config.min_relative_spread_3d * scale:
        return (
            f"degenerate: 3D points are (nearly) collinear or coincident (second spread {s3[1]:.3g} m "
            f"<= {config.min_relative_spread_3d:g} x median range {scale:.3g} m)"
        )
    return ""


# What poselib's estimate_absolute_pose (v2.0.5) refines after RANSAC: a Cauchy loss
# (BundleOptions' default) whose scale its Python wrapper sets to half the RANSAC
# threshold in pixels (pybind/pyposelib.cc: loss_scale = 0.5 * max_reproj_error), over
# the RANSAC inliers; PoseLib/robust.cc divides residuals and scale alike by the focal
# length, which leaves the minimiser that of the pixel-space loss.
POSELIB_REFINE_LOSS, POSELIB_REFINE_SCALE_OF_THRESHOLD = "cauchy", 0.5


def _solve_poselib(
    xy: np.ndarray, X: np.ndarray, K: np.ndarray, width: int, height: int, config: PnPConfig
) -> tuple[np.ndarray, int, np.ndarray]:
    """(T_query_ref [4, 4], RANSAC iterations, the bundle adjustment's inliers [N] bool) from poselib."""
    camera = {
        "model": "PINHOLE",
        "width": int(width),
        "height": int(height),
        "params": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])],
    }
    ransac_opt = {
        "max_reproj_error": float(config.ransac_px),
        "max_iterations": int(config.max_iterations),
        "min_iterations": int(config.min_iterations),
        "success_prob": float(config.confidence),
        "seed": int(config.seed),
    }
    # max_iterations = 0 turns poselib's final bundle adjustment off.
    # loss_type / loss_scale stay poselib's (POSELIB_REFINE_*; a test checks LM reproduces the pose).
    bundle_opt = {"max_iterations": int(config.refine_iterations) if config.refine else 0}
    pose, info = poselib.estimate_absolute_pose(xy, X, camera, ransac_opt, bundle_opt)
    T = np.eye(4)
    T[:3, :] = np.asarray(pose.Rt, dtype=np.float64)
    return T, int(info.get("iterations", 0)), np.asarray(info.get("inliers", np.zeros(len(xy))), dtype=bool)


def _solve_opencv(xy: np.ndarray, X: np.ndarray, K: np.ndarray,
                  config: PnPConfig) -> tuple[np.ndarray, int, np.ndarray]:
    """(T_query_ref [4, 4], 0, the LM refinement's inliers [N] bool) from OpenCV USAC/MAGSAC++ and LM."""
    import cv2

    params = cv2.UsacParams()
    params.score = cv2.SCORE_METHOD_MAGSAC
    params.sampler = cv2.SAMPLING_UNIFORM
    params.threshold = float(config.ransac_px)
    params.confidence = float(config.confidence)
    params.maxIterations = int(config.max_iterations)
    params.randomGeneratorState = int(config.seed) & 0x7FFFFFFF  # a C int: keep 31 bits
    params.isParallel = False  # parallel USAC is not reproducible
    ok, _, rvec, tvec, inl = cv2.solvePnPRansac(
        X.astype(np.float64), xy.astype(np.float64), K.astype(np.float64), None, params=params
    )
    if not ok or inl is None or len(inl) < 4:
        raise RuntimeError("cv2.solvePnPRansac (USAC/MAGSAC++) found no model")
    if config.refine and config.refine_iterations > 0:
        idx = inl.ravel()
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, int(config.refine_iterations), 1e-12)
        rvec, tvec = cv2.solvePnPRefineLM(
            X[idx].astype(np.float64), xy[idx].astype(np.float64), K.astype(np.float64), None,
            rvec.copy(), tvec.copy(), criteria,
        )
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0]
    T[:3, 3] = np.asarray(tvec, dtype=np.float64).ravel()
    used = np.zeros(len(xy), bool)
    used[inl.ravel()] = True
    return T, 0, used  # OpenCV does not report how many iterations it ran


def estimate_pnp(
    points_ref: np.ndarray,  # [M, 3] reference-camera points
    xy_query: np.ndarray,  # [M, 2] query pixel coordinates (pixel centres at integers)
    K_query: np.ndarray,  # [3, 3]
    width: int,
    height: int,
    config: PnPConfig = PnPConfig(),
) -> PnPResult:
    """Estimate ``T_query_ref`` from 2D-3D matches; never raises for bad geometry.

    ``width``/``height`` are the query image's size (poselib's camera needs them).
    Non-finite rows in the inputs are excluded (they are never inliers).  Shape errors
    in the arguments are programming errors and raise ``ValueError``.
    """
    t0 = time.perf_counter()
    points_ref = np.asarray(points_ref, dtype=np.float64)
    xy_query = np.asarray(xy_query, dtype=np.float64)
    K = np.asarray(K_query, dtype=np.float64)
    if points_ref.ndim != 2 or points_ref.shape[1] != 3:
        raise ValueError(f"estimate_pnp: points_ref must have shape [M, 3], got {points_ref.shape}")
    if xy_query.shape != (len(points_ref), 2):
        raise ValueError(f"estimate_pnp: xy_query must have shape [{len(points_ref)}, 2], got {xy_query.shape}")
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(f"estimate_pnp: K_query must be a finite 3x3 matrix, got {K}")
    M = len(points_ref)
    solver = config.effective_solver
    inliers = np.zeros(M, bool)

    def failed(reason: str, iterations: int = 0) -> PnPResult:
        return PnPResult("failed", None, inliers, M, 0, reason, time.perf_counter() - t0, solver, iterations)

    usable = np.isfinite(points_ref).all(-1) & np.isfinite(xy_query).all(-1)
    idx = np.flatnonzero(usable)
    if len(idx) < config.min_matches:
        return failed(f"too few matches: {len(idx)} usable of {M}, need at least min_matches={config.min_matches}")
    X, xy = points_ref[idx], xy_query[idx]
    reason = _degeneracy(xy, X, config)
    if reason:
        return failed(reason)

    try:
        if solver == "poselib":
            T, iterations, *refined = _solve_poselib(xy, X, K, width, height, config)
        else:
            T, iterations, *refined = _solve_opencv(xy, X, K, config)
    except Exception as e:  # a solver's internal failure is a failed pair, not a crashed run
        return failed(f"{solver} solver failed: {type(e).__name__}: {e}")

    rigid, why = is_rigid(T, tol=1e-6)
    if not rigid:
        return failed(f"{solver} returned an invalid pose: {why}", iterations)
    err = reprojection_errors(T, X, xy, K)
    inl = err <= config.ransac_px
    n_inl = int(inl.sum())
    if n_inl < config.min_inliers:
        return failed(f"too few inliers: {n_inl} of {len(idx)}, need at least min_inliers={config.min_inliers}", iterations)
    reason = _degeneracy(xy[inl], X[inl], config)
    if reason:
        return failed(f"inlier set is {reason}", iterations)
    second = _second_hypothesis(xy, X, K, width, height, inl, config) if config.accept.second_iterations else None
    ambiguity = None
    if config.accept.ambiguity_trials:
        ambiguity = far_pose_support(T, X, xy, K, config.ransac_px, config.accept.ambiguity_deg,
                                     config.accept.ambiguity_trials, config.seed, solver)[0]
    confidence = measure_confidence(T, X, xy, inl, width, height, config.accept, second, ambiguity)
    reason = config.accept.check(confidence)
    if reason:
        return dataclasses.replace(failed(reason, iterations), confidence=confidence)
    inliers[idx[inl]] = True
    refine_inliers, loss, scale = None, "", 0.0
    if config.refine and config.refine_iterations > 0 and refined:  # (a stand-in solver may not say)
        refine_inliers = np.zeros(M, bool)
        refine_inliers[idx[refined[0]]] = True
        if solver == "poselib":
            loss, scale = POSELIB_REFINE_LOSS, POSELIB_REFINE_SCALE_OF_THRESHOLD * float(config.ransac_px)
        else:
            loss, scale = "none", 1.0
    return PnPResult("ok", T, inliers, M, n_inl, "", time.perf_counter() - t0, solver, iterations,
                     refine_inliers, loss, scale, confidence)


def _second_hypothesis(xy: np.ndarray, X: np.ndarray, K: np.ndarray, width: int, height: int,
                       inl: np.ndarray, config: PnPConfig) -> int:
    """Inliers of the best pose RANSAC finds among the matches that are not ``inl`` (the
    first pose's inliers), counted among those matches: the support of a second,
    independent hypothesis (``ConfidenceConfig.second_iterations`` iterations, no
    refinement, the same solver and threshold).  0 when fewer than 4 matches remain or
    the solver finds nothing."""
    rest = ~inl
    if rest.sum() < 4:
        return 0
    cfg = dataclasses.replace(config, max_iterations=config.accept.second_iterations,
                              min_iterations=min(config.min_iterations, config.accept.second_iterations),
                              refine=False)
    Xr, xyr = X[rest], xy[rest]
    try:
        if config.effective_solver == "poselib":
            T2 = _solve_poselib(xyr, Xr, K, width, height, cfg)[0]
        else:
            T2 = _solve_opencv(xyr, Xr, K, cfg)[0]
    except Exception:  # no model on the leftovers: nothing competes with the first pose
        return 0
    if not np.isfinite(T2).all():
        return 0
    return int((reprojection_errors(T2, Xr, xyr, K) <= config.ransac_px).sum())
