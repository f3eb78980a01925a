"""The ``dense`` method: PnP, then Open3D's dense RGB-D odometry from the PnP pose.

The comparator a user would reach for instead of Nerfels: direct alignment of the
whole reference RGB-D frame to the query (Steinbruecker et al., ICCV-W 2011, with the
hybrid photometric + geometric term of Park et al., ICCV 2017), as
``open3d.pipelines.odometry.compute_rgbd_odometry`` implements it with
``RGBDOdometryJacobianFromHybridTerm``.  Per pair:

1. ``features``, ``pnp``: exactly the ``pnp`` method (``PnPMethod.solve``: same matches,
   seed and RANSAC); its pose is ``T_query_ref_init``.  A failed PnP is a failed pair.
2. ``dense``: Open3D's coarse-to-fine Gauss-Newton on the twist of ``T_query_ref`` from
   ``odo_init = T_query_ref_init``.  Open3D calls the reference the *source* and the
   query the *target* and returns the "transform from source to target": the matrix
   mapping source-camera points to target-camera points, i.e. ``T_query_ref`` in this
   project's naming (docs/conventions.md) -- ``tests/methods/test_dense_method.py``
   checks it on a synthetic pair with exact depth and a known pose.  Its camera model
   ``u = fx x / z + cx`` puts pixel centres at integers, as ours, so ``K`` is passed
   unchanged; it has one intrinsic for both images, so a pair whose two ``K`` (or image
   sizes) differ, or whose ``K`` has skew, fails with that reason.

Depth: frames hold metres with 0 invalid, so the RGB-D images are built with
``depth_scale = 1`` and ``depth_trunc = depth_max`` (Open3D's ``create_from_color_and_depth``
would otherwise divide by 1000 and cut at 3 m); odometry then ignores depths outside
``[depth_min, depth_max]``.  Colour becomes Open3D's intensity ``(0.299 R + 0.587 G +
0.114 B) / 255``.

Energy (what the events and ``extras`` report, at a pose ``T``): over Open3D's own
correspondences (``compute_correspondence``: reference pixels whose point, moved by
``T``, lands on a query pixel with valid depth within ``depth_diff_max`` of it),
``photometric`` = mean (I_ref - I_query)^2, ``geometric`` = mean (z' - D_query)^2 (m^2,
``z'`` the moved point's depth) and ``total`` = 0.032 photometric + 0.968 geometric
(Open3D's ``LAMBDA_HYBRID_DEPTH`` = 0.968 weighting), with ``n_correspondences``.
Open3D exposes no per-iteration hook, so observers see the ``dense`` stage as
``StageStart``, ``StepState`` at step 0 (the initial pose) and at step
``sum(iterations)`` (the returned pose), and ``StageEnd``.

A run Open3D reports as unsuccessful (too few correspondences), that returns a
non-finite or non-rigid matrix, or whose information matrix (``sum J^T J`` over the
correspondences at its pose) is singular -- Open3D 0.20 reports success with none --
returns the initial pose (status ``ok``,
``extras["dense"]["status"] == "fallback"`` with Open3D's outcome as the message), as
the refining methods do with a failed refinement: the pair's PnP pose is kept.

Options (``context.options``; strings from a command line are converted): every
``DenseConfig`` field by name (``depth_max``, ``depth_min``, ``depth_diff_max``,
``iterations`` as ``"20,10,5"``), ``init_perturb_m`` / ``init_perturb_deg`` (move the
PnP start as for the refining methods, ``nerfels.methods.refine``), and everything else
for the ``pnp`` method (``ransac_px``, ``lift_*``, ``features_*``, ...).

Open3D is an optional dependency (extra ``dense``, ``make install``): it is imported when
a ``dense`` method is built, and its absence is a one-line ConfigError.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from nerfels._config import Config, check_fields
from nerfels.data.frame import Frame
from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import is_rigid, transform_points_np
from nerfels.methods import register
from nerfels.methods.base import MethodContext
from nerfels.methods.options import config_options, parse_option
from nerfels.methods.pnp import PnPMethod, config_and_stage, split_config_options
from nerfels.methods.stages import PairFailed, PnPBasedMethod

STAGE = "dense"
# Open3D's weight of the depth term in the hybrid energy (RGBDOdometryJacobian.cpp).
LAMBDA_HYBRID_DEPTH = 0.968
TERMS = ("hybrid", "colour")  # DenseConfig.term


@dataclass(frozen=True)
class DenseConfig(Config):
    """Settings of Open3D's RGB-D odometry; defaults are ``OdometryOption()``'s (0.20).

    Attributes:
        depth_max: depths above this (metres) are ignored, in both frames (Open3D: 4.0).
        depth_min: depths below this are ignored (Open3D: 0.0; 0 is always invalid).
        depth_diff_max: a reference pixel and the query pixel it lands on correspond
            only if their depths differ by at most this (metres; Open3D: 0.03).
        iterations: Gauss-Newton iterations per pyramid level, coarsest level first
            (``len(iterations)`` levels, each half the previous resolution; Open3D:
            ``(20, 10, 5)``).
        term: ``"hybrid"`` (Open3D's photometric + depth energy,
            ``RGBDOdometryJacobianFromHybridTerm``) or ``"colour"`` (its photometric term
            alone, ``RGBDOdometryJacobianFromColorTerm``: the query's depth then only decides
            which pixels correspond, within ``depth_diff_max``).
    """

    depth_max: float = 4.0
    depth_min: float = 0.0
    depth_diff_max: float = 0.03
    iterations: tuple[int, ...] = (20, 10, 5)
    term: str = "hybrid"

    def __post_init__(self) -> None:
        its = self.iterations
        check_fields(self, [
            ("depth_min", np.isfinite(self.depth_min) and self.depth_min >= 0, "a finite number >= 0"),
            ("depth_max", np.isfinite(self.depth_max) and self.depth_max > self.depth_min, "finite and > depth_min"),
            ("depth_diff_max", np.isfinite(self.depth_diff_max) and self.depth_diff_max > 0, "a finite number > 0"),
            ("iterations", isinstance(its, tuple) and len(its) >= 1
             and all(isinstance(k, (int, np.integer)) and k >= 0 for k in its) and sum(its) >= 1,
             "one or more integers >= 0 (per pyramid level, coarsest first) with a positive sum"),
            ("term", self.term in TERMS, f"one of {', '.join(TERMS)}"),
        ])


_JACOBIANS = {"hybrid": "RGBDOdometryJacobianFromHybridTerm", "colour": "RGBDOdometryJacobianFromColorTerm"}


def parse_iterations(value: Any) -> tuple[int, ...]:
    """``"20,10,5"``, ``"20x10x5"`` or a sequence of integers -> ``(20, 10, 5)``."""
    return parse_option(config_options(DenseConfig)["iterations"], value, STAGE)


def _open3d():
    try:
        import open3d as o3d
    except ImportError as exc:
        raise ConfigError(f"the dense method needs Open3D, which is not importable ({exc}); install the extra: "
                          "pip install -e '.[dense]' (or make install)") from None
    return o3d


@dataclass(frozen=True, eq=False)
class DenseResult:
    """Outcome of ``refine_dense``.

    Attributes:
        T_query_ref: ``[4, 4]`` the returned pose (the initial one on fallback).
        status: ``"ok"`` or ``"fallback"``; message: why it fell back.
        information: ``[6, 6]`` Open3D's information matrix (zeros on fallback).
        loss_initial, loss_final: the energy terms at the initial and returned poses.
        seconds: wall time of the Open3D call.
    """

    T_query_ref: np.ndarray  # [4, 4]
    status: str
    message: str
    information: np.ndarray  # [6, 6]
    loss_initial: dict
    loss_final: dict
    seconds: float

    def summary(self) -> dict:
        return {"status": self.status, "message": self.message, "loss_initial": self.loss_initial,
                "loss_final": self.loss_final, "seconds": self.seconds}


def _rgbd(o3d, frame: Frame, config: DenseConfig):
    """Open3D ``RGBDImage`` of a frame: intensity in [0, 1], depth in metres (0 outside
    ``[depth_min, depth_max]``)."""
    depth = np.asarray(frame.depth, np.float32)
    depth = np.where(np.isfinite(depth) & (depth >= config.depth_min), depth, 0.0).astype(np.float32)
    return o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(frame.rgb)), o3d.geometry.Image(np.ascontiguousarray(depth)),
        depth_scale=1.0, depth_trunc=config.depth_max, convert_rgb_to_intensity=True)


def _option(o3d, config: DenseConfig):
    return o3d.pipelines.odometry.OdometryOption(
        iteration_number_per_pyramid_level=o3d.utility.IntVector([int(k) for k in config.iterations]),
        depth_diff_max=config.depth_diff_max, depth_min=config.depth_min, depth_max=config.depth_max)


def hybrid_energy(o3d, src, tgt, K: np.ndarray,  # [3, 3]
                  T_query_ref: np.ndarray,  # [4, 4]
                  option) -> dict:
    """The energy terms of the module docstring at ``T_query_ref`` over Open3D's
    correspondences between the ``RGBDImage``s ``src`` (reference) and ``tgt`` (query)."""
    d_src, d_tgt = np.asarray(src.depth), np.asarray(tgt.depth)  # [H, W] metres, 0 invalid
    nan = lambda d: o3d.geometry.Image(np.where(d > 0, d, np.nan).astype(np.float32))  # Open3D's invalid is NaN
    corr = np.asarray(o3d.pipelines.odometry.compute_correspondence(K, T_query_ref, nan(d_src), nan(d_tgt), option))
    if len(corr) == 0:
        return {"photometric": float("nan"), "geometric": float("nan"), "total": float("nan"), "n_correspondences": 0}
    us, vs, ut, vt = corr.T  # [C] each: reference pixel (u_s, v_s) -> query pixel (u_t, v_t)
    z = d_src[vs, us].astype(np.float64)
    rays = np.linalg.solve(K, np.stack([us, vs, np.ones_like(us)]).astype(np.float64)).T  # [C, 3]
    moved = transform_points_np(T_query_ref, rays * z[:, None])  # [C, 3] in the query camera
    photo = float(np.mean((np.asarray(src.color)[vs, us] - np.asarray(tgt.color)[vt, ut]) ** 2))
    geo = float(np.mean((moved[:, 2] - d_tgt[vt, ut]) ** 2))
    return {"photometric": photo, "geometric": geo,
            "total": (1 - LAMBDA_HYBRID_DEPTH) * photo + LAMBDA_HYBRID_DEPTH * geo, "n_correspondences": int(len(corr))}


def refine_dense(ref: Frame, query: Frame,
                 T_query_ref_init: np.ndarray,  # [4, 4]
                 config: DenseConfig = DenseConfig(), observers: Sequence[Any] = ()) -> DenseResult:
    """Open3D's hybrid RGB-D odometry from ``T_query_ref_init`` (module docstring, step 2).

    Raises ValueError when the two frames do not share one pinhole camera (Open3D takes
    one intrinsic); the method turns that into a failed pair.
    """
    from nerfels.solve.events import Emitter, StageEnd, StageStart, StepState

    o3d = _open3d()
    K = np.asarray(ref.K, np.float64)
    if (ref.width, ref.height) != (query.width, query.height) or not np.allclose(K, query.K, rtol=1e-9, atol=1e-9):
        raise ValueError("the reference and query frames have different image sizes or intrinsics; Open3D's "
                         "RGB-D odometry takes one camera for both")
    if K[0, 1] != 0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise ValueError(f"K has skew or is not a pinhole matrix, which Open3D's camera cannot represent: {K.tolist()}")
    T0 = np.asarray(T_query_ref_init, np.float64)
    emitter = Emitter(observers)
    intrinsic = o3d.camera.PinholeCameraIntrinsic(ref.width, ref.height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    option = _option(o3d, config)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):  # no console warnings per pair
        src, tgt = _rgbd(o3d, ref, config), _rgbd(o3d, query, config)
        loss0 = hybrid_energy(o3d, src, tgt, K, T0, option)
        if emitter.active:
            emitter.emit(StageStart(stage=STAGE, config=config.to_dict(), T_query_ref=T0.copy(), info={
                "image_size": [ref.width, ref.height], "n_levels": len(config.iterations),
                "n_valid_depth_ref": int(np.count_nonzero(np.asarray(src.depth) > 0)),
                "jacobian": _JACOBIANS[config.term]}))
            emitter.emit(StepState(stage=STAGE, step=0, T_query_ref=T0.copy(), losses=loss0, lr=float("nan")))
        t0 = time.perf_counter()
        success, T, info = o3d.pipelines.odometry.compute_rgbd_odometry(
            src, tgt, intrinsic, T0, getattr(o3d.pipelines.odometry, _JACOBIANS[config.term])(), option)
        seconds = time.perf_counter() - t0
        T, info = np.array(T, np.float64), np.array(info, np.float64)
        rigid, why = is_rigid(T, tol=1e-6)
        eig = np.linalg.eigvalsh(info) if np.isfinite(info).all() else np.zeros(6)  # [6] ascending
        status, message = "ok", ""
        if not success:
            status, message = "fallback", "Open3D odometry reported failure (too few correspondences); returned the initial pose"
        elif not rigid:
            status, message = "fallback", f"Open3D odometry returned an invalid pose ({why}); returned the initial pose"
        elif not eig[0] > 1e-12 * max(eig[-1], 1e-300):
            # Open3D 0.20 reports success even when no pixel corresponds at its result
            # (measured: a start with no depth in range stays put, one with 43
            # correspondences drifts 2.9 m): its information matrix is then singular.
            status, message = "fallback", ("Open3D odometry's information matrix is singular (no or degenerate "
                                           "correspondences at its pose); returned the initial pose")
        if status != "ok":
            T, info = T0.copy(), np.zeros((6, 6))
        loss1 = hybrid_energy(o3d, src, tgt, K, T, option)
    res = DenseResult(T, status, message, info, loss0, loss1, seconds)
    if emitter.active:
        emitter.emit(StepState(stage=STAGE, step=int(sum(config.iterations)), T_query_ref=T.copy(), losses=loss1,
                               lr=float("nan")))
        emitter.emit(StageEnd(stage=STAGE, result=res.summary(), T_query_ref=T.copy(), seconds=seconds))
    return res


# ------------------------------------------------------------------------ the method



class DenseMethod(PnPBasedMethod):
    """PnP -> Open3D's dense RGB-D odometry (module docstring).

    Args:
        pnp: the PnP stage (``PnPMethod`` or a wrapper such as ``PerturbedPnP``) giving
            the initial pose.
        config: ``DenseConfig``.
    """

    name = STAGE

    def __init__(self, pnp: PnPMethod, config: DenseConfig = DenseConfig()):
        self.pnp, self.config = pnp, config

    def refine_pnp(self, st, ref: Frame, query: Frame, observers: Sequence[Any], seconds: dict,
                   extras: dict) -> np.ndarray:  # [4, 4]
        """``T_query_ref`` from the PnP stage's output ``st`` (``PnPBasedMethod.estimate``);
        ``observers`` see the ``dense`` stage."""
        try:
            res = refine_dense(ref, query, st.pnp.T_query_ref, self.config, observers)
        except ValueError as exc:  # frames Open3D cannot take (different cameras, skew)
            raise PairFailed(f"dense: {exc}") from None
        seconds.update(dense=res.seconds)
        extras.update(loss_initial=res.loss_initial, loss_final=res.loss_final, dense=res.summary(),
                      information=res.information, dense_config=self.config.to_dict())
        return res.T_query_ref


def split_options(options: dict[str, Any]) -> tuple[DenseConfig, dict[str, float], dict[str, Any]]:
    """``(DenseConfig, initial-pose perturbation, the rest for the pnp parser)``."""
    return split_config_options(options, DenseConfig, STAGE)


@register("dense")
def make_dense(context: MethodContext) -> DenseMethod:
    """Factory for ``get_method("dense", context)`` (module docstring for the options)."""
    _open3d()  # a missing Open3D fails when the method is built, not on the first pair
    config, pnp = config_and_stage(STAGE, context, DenseConfig)
    return DenseMethod(pnp, config)


__all__ = ["DenseConfig", "DenseMethod", "DenseResult", "LAMBDA_HYBRID_DEPTH", "STAGE", "hybrid_energy",
           "make_dense", "parse_iterations", "refine_dense", "split_options"]
