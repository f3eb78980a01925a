"""The one refinement template of the methods that refine the PnP pose photometrically.

``colour``, ``planar``, ``simulated``, ``nerfels`` and ``nerfels-known`` are each a
``RefineMethod`` with its own ``PatchSource`` (docs/architecture.md, "Adding a patch
model"), and run, per pair:

1. ``features`` and ``pnp``: exactly the ``pnp`` method (``PnPMethod.solve``: same
   matches, same per-pair seed, same RANSAC), whose pose is ``T_query_ref_init``;
2. ``select``: ``nerfels.solve.select_keypoints`` over the PnP inliers the source
   finds usable (8 x 6 grid, best 6 by the reference keypoint's detection score), or
   the source's own selection;
3. the source's patch model, built on the selected keypoints (with its own stages and
   events: the ``nerfels`` method's inversion and bake);
4. ``refine``: ``nerfels.solve.refine_pose`` optimises Eq. 3 from the PnP pose against
   that patch model.

A pair whose PnP fails is a failed pair (the PnP reason), never an exception.  A
refinement that met a non-finite value returns its best finite iterate (status still
``ok``; ``extras["refine"]["status"] == "fallback"`` and the message say so).

Options (``context.options``; strings from a command line are converted):

- ``preset``: ``fast`` (default since issue 21: Levenberg-Marquardt on the noise-model
  objective with a predicted-decrease stop and gain-ratio damping, docs/results.md
  §3.22), ``paper-real`` (also ``paper``: the paper's Adam, 200 iterations, the default
  before), ``paper-synthetic`` or ``noise`` (LM on the noise model, the older stopping
  rule) (``JointConfig.preset``);
- ``solver`` (``adam``, the paper's, or ``lm``: the refinement's; the PnP stage's
  solver is ``pnp_solver``) and ``weighting`` (``paper`` or ``noise``), with ``robust_photo``, ``robust_photo_scale``, ``affine_brightness``, ``brightness``
  (``none``/``patch``/``frame``/``frame-rgb``: the photometric term's brightness model),
  ``sigma_px_min``, ``sigma_photo_min``, ``lm_damping``, ``lm_step_tol``, ``lm_cost_tol``
  (``JointConfig``).  Under ``weighting=noise`` the reprojection term is the PnP
  stage's own final objective (``refine_from_pnp``): its loss and scale (poselib: Cauchy
  at half ``ransac_px``) over the matches it refined, replacing ``robust`` and
  ``robust_scale_px``, so that with ``lambda_photo=0`` the refinement returns the PnP
  pose and only the photometric term moves it; its noise scale ``sigma_px`` is measured
  at PnP's own solution over those matches (``reprojection_sigma``), whatever start
  ``init_perturb_*`` or a given initial pose chose (at a moved start the residuals are
  the move, not keypoint noise), while ``sigma_photo`` is estimated at the start;
- every other ``JointConfig`` field by name except ``emit_every``: ``lambda_photo``,
  ``iters``, ``lr``, ``lr_decay``, ``lr_decay_steps``, ``robust``
  (``none``/``huber``/``cauchy``), ``robust_scale_px``, ``reprojection`` (true;
  ``false`` optimises the photometric term alone, the paper's first ablation),
  ``returned`` (``final``, the paper; ``best`` returns the lowest-loss iterate); they
  override the preset;
- ``init_perturb_m`` and ``init_perturb_deg`` (default 0, off): move the PnP pose by a
  rigid motion of exactly this translation (metres) and rotation (degrees) against it,
  in a direction drawn from the pair's seed (``nerfels.solve.joint.perturb_pose``), so
  refinements start from a chosen initial error (the ablations' bins).  The moved pose
  is the method's ``T_query_ref_init`` (the harness's ``t_err_init_m`` /
  ``r_err_init_deg`` measure it) and ``extras["init_perturbation"]`` records the sizes
  and the unperturbed PnP pose;
- ``blur_sigmas`` (``JointConfig.blur_sigmas``; ``"4,2,1,0"``: Gaussian blurs in
  pixels, coarse to fine; default none): the refinement runs once per level on the
  query and reference images blurred alike by ``nerfels.solve.blur.blur_rgb``, the
  patch model rebuilt from the blurred reference (``RefineMethod.level_inputs``);
- ``regrid`` (default 0, off; at most 20), ``regrid_tol_deg`` (0.005) and ``regrid_tol_m``
  (5e-5): after the solve, up to ``regrid`` rounds each re-choosing the patch model's query
  pixels where the last solve ended (the splat's and the Nerfels' 16 x 16 grid over each
  sphere's box, fixed at the start otherwise; planar and colour patches follow the pose and
  have none), re-estimating the noise scales there as at a start and solving again with the
  same solver and options, until a round moves the pose by less than the tolerances
  (``nerfels.solve.regrid``, docs/results.md §3.74); ``extras["regrid"]`` records the
  first solve and each round (iterations, its own cost at its start and end, how far it
  moved, the stop reason), ``iterations`` counts every round's, observers see each round as
  a further ``refine`` stage whose ``StageStart.info`` / ``StageEnd.result`` carry
  ``regrid_round``;
- ``n_select`` and ``grid`` (``"8x6"``: columns x rows) for the selection, and
  ``drop_matches`` (``"17 42"``: match indices never selected, ``SelectionConfig.drop_matches``);
  ``strategy`` (``keypoints``, the paper, or ``coverage``: the patch centres at strong,
  spread, depth-valid image gradient of the reference, not at keypoints) with
  ``min_spacing`` (pixels, 0: automatic), ``window`` (default: the method's patch
  footprint, ``patch_size`` or ``2 footprint_radius + 1``), ``min_valid``,
  ``min_gradient``, ``depth_range``, ``depth_min``, ``depth_edge`` (the
  ``SelectionConfig`` fields; :func:`choose_centres`);
- the method's own patch options (``colour``: ``footprint_radius``; ``planar``:
  ``patch_size``);
- everything else goes to the ``pnp`` method's option parser (``ransac_px``,
  ``lift_*``, ``features_*``, ...).

``extras``: the ``pnp`` method's extras plus ``n_selected``, ``selected`` (reference
keypoint positions), ``iterations``, ``loss_initial``/``loss_final`` (each term),
``refine`` (the ``JointResult`` summary) and the configs used.
"""

from __future__ import annotations

import dataclasses
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, ClassVar, Sequence

import numpy as np

from nerfels.data.frame import Frame
from nerfels.errors import ConfigError
from nerfels.methods.base import MethodContext
# PerturbedPnP lives beside the PnP stage now (make_pnp_stage composes it); imported here for its users
from nerfels.methods.options import config_options, parse_options, value_options
from nerfels.methods.pnp import PerturbedPnP, PnPMethod, make_pnp_stage
from nerfels.methods.stages import PnPBasedMethod

# The refining methods' refinement when no ``preset`` option is given (``JointConfig.preset``):
# ``fast`` (LM on the noise model, docs/results.md §3.22); ``preset=paper`` is the paper's Adam-200.
DEFAULT_PRESET = "fast"
# Initial-pose perturbation (ablations; module docstring): option -> default (0 = off).
_PERTURB_OPTIONS = {"init_perturb_m": 0.0, "init_perturb_deg": 0.0}


@dataclass(frozen=True, eq=False)
class SelectedKeypoints:
    """The keypoints chosen for patches, with what a patch model needs.

    Attributes:
        index: ``[K]`` indices into the pair's matches (-1: a centre the coverage
            strategy placed, no match).
        xy_ref: ``[K, 2]`` reference keypoints (pixels).
        points_ref: ``[K, 3]`` their 3D points in the reference camera (metres).
        depth_ref: ``[K]`` their z-depths (metres).
        xy_query: ``[K, 2]`` the matched query keypoints (a coverage centre: its point
            projected at the PnP pose).
        camera_ref, camera_query: ``PinholeCamera``s of the two frames.
    """

    index: np.ndarray  # [K]
    xy_ref: np.ndarray  # [K, 2]
    points_ref: np.ndarray  # [K, 3]
    depth_ref: np.ndarray  # [K]
    xy_query: np.ndarray  # [K, 2]
    camera_ref: Any
    camera_query: Any


def _option_tables(patch_defaults: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
    """The refining methods' own option tables (``nerfels.methods.options``): every
    ``JointConfig`` field but ``emit_every``, every ``SelectionConfig`` field, the
    initial-pose perturbation, the patch source's options and the regrid loop's
    (``RegridConfig``: ``regrid``, ``regrid_tol_deg``, ``regrid_tol_m``)."""
    from nerfels.solve.joint import JointConfig
    from nerfels.solve.regrid import RegridConfig
    from nerfels.solve.selection import SelectionConfig

    return (config_options(JointConfig, exclude=("emit_every",)), config_options(SelectionConfig),
            value_options(_PERTURB_OPTIONS), value_options(patch_defaults), config_options(RegridConfig))


def split_refine_options(
    method: str, options: dict[str, Any], patch_defaults: dict[str, Any]
) -> tuple[Any, Any, dict[str, Any], dict[str, Any]]:
    """(JointConfig, SelectionConfig, patch options, the rest for the ``pnp`` parser:
    the perturbation options among it)."""
    from nerfels.solve.joint import JointConfig
    from nerfels.solve.selection import SelectionConfig

    joint_t, select_t, _, patch_t, _ = _option_tables(patch_defaults)
    rest = dict(options)
    preset = str(rest.pop("preset", DEFAULT_PRESET))
    joint_kw, rest = parse_options(rest, joint_t, method)
    sel_kw, rest = parse_options(rest, select_t, method)
    patch_kw, rest = parse_options(rest, patch_t, method)
    patch_kw = {**patch_defaults, **patch_kw}
    if "window" not in sel_kw:  # the coverage window: the method's patch footprint in the reference
        if "patch_size" in patch_kw:
            sel_kw["window"] = int(patch_kw["patch_size"])
        elif "footprint_radius" in patch_kw:
            sel_kw["window"] = 2 * int(patch_kw["footprint_radius"]) + 1
    return JointConfig.preset(preset, **joint_kw), SelectionConfig(**sel_kw), patch_kw, rest


def refine_option_names(patch_defaults: dict[str, Any]) -> list[str]:
    return ["preset", *(name for table in _option_tables(patch_defaults) for name in table)]


def in_view(T_query_ref: np.ndarray, ref: Frame, query: Frame, margin: float) -> np.ndarray:  # [H, W] bool
    """The reference pixels whose depth puts them, at ``T_query_ref``, in front of the query
    camera and at least ``margin`` pixels inside its image (the part of the reference a
    patch there can be compared in; the keypoint placement gets this from the matches)."""
    H, W = ref.depth.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    z = np.asarray(ref.depth, np.float64)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(np.asarray(ref.K, np.float64)).T
    X = rays * z[..., None]
    T = np.asarray(T_query_ref, np.float64)
    p = X @ T[:3, :3].T + T[:3, 3]
    q = p @ np.asarray(query.K, np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        uq, vq = q[..., 0] / q[..., 2], q[..., 1] / q[..., 2]
        return ((p[..., 2] > 1e-6) & (z > 0) & (uq >= margin) & (uq <= query.width - 1 - margin)
                & (vq >= margin) & (vq <= query.height - 1 - margin))


def choose_centres(selection, st, ref: Frame, usable: np.ndarray,  # [M] bool
                   min_depth: float = 0.0, query: Frame | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The patch centres of ``selection`` (a ``SelectionConfig``) from a PnP stage's output
    ``st`` on reference ``ref``: ``(index [K], xy_ref [K, 2], points_ref [K, 3], depth [K])``.
    ``keypoints``: ``select_keypoints`` over the matches ``usable`` marks (their lifted
    points); ``coverage``: ``coverage_centres`` of the reference's grey image and depth,
    deeper than ``min_depth``, each lifted with its own pixel's depth, ``index`` -1."""
    from nerfels.solve.selection import coverage_centres, grey_image, select_keypoints

    m = st.matches
    if selection.strategy == "keypoints":
        sel = select_keypoints(m.xy_ref, m.kp_ref.scores[m.idx_ref], usable, ref.width, ref.height, selection)
        return sel, m.xy_ref[sel], st.lifted.points[sel], st.lifted.depth[sel]
    if ref.depth is None or ref.depth.shape != ref.rgb.shape[:2]:
        raise ConfigError(f"strategy=coverage needs the reference frame's depth at the colour resolution "
                          f"{ref.rgb.shape[:2]}, got {None if ref.depth is None else ref.depth.shape}")
    uv = coverage_centres(grey_image(ref.rgb), ref.depth, selection, min_depth,
                          allowed=None if query is None else in_view(st.pnp.T_query_ref, ref, query,
                                                                      selection.window / 2))
    xy = uv.astype(np.float64)
    z = np.asarray(ref.depth, np.float64)[uv[:, 1], uv[:, 0]]
    rays = np.linalg.solve(np.asarray(ref.K, np.float64), np.stack([xy[:, 0], xy[:, 1], np.ones(len(xy))]))
    return np.full(len(uv), -1, np.int64), xy, (rays * z).T.reshape(-1, 3), z


def _project(T: np.ndarray, X: np.ndarray, K: np.ndarray) -> np.ndarray:  # [4, 4], [K, 3] -> [K, 2]
    p = X @ np.asarray(T, np.float64)[:3, :3].T + np.asarray(T, np.float64)[:3, 3]
    q = p @ np.asarray(K, np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        return q[:, :2] / q[:, 2:3]


def refine_from_pnp(st, T_init: np.ndarray, joint, camera_query, query_image, patch_model, observers=(),
                    level_inputs=None):
    """``refine_pose`` from a PnP stage's output (``PnPStages``) with the matches and the
    reprojection kernel the weighting calls for: ``paper``, the final inliers with
    ``joint``'s kernel; ``noise``, the matches the PnP solver's final refinement ran over
    with its loss and scale (module docstring), and under ``noise`` the reprojection noise
    scale measured over those matches at PnP's own pose ``st.pnp_pose``, not at
    ``T_init``.  ``level_inputs``: ``refine_pose``'s, for ``joint.blur_sigmas``."""
    return joint_problem(st, T_init, joint, camera_query, query_image, patch_model, observers,
                         level_inputs).result()


def joint_problem(st, T_init: np.ndarray, joint, camera_query, query_image, patch_model, observers=(),
                  level_inputs=None):
    """The ``JointOptimizer`` :func:`refine_from_pnp` runs, not yet stepped: the objective
    of a refinement from ``st`` (``nerfels.solve.information`` and ``nerfels diagnose``
    evaluate it at other poses)."""
    from nerfels.solve.joint import JointOptimizer, reprojection_sigma

    used, cfg, sigma_px = st.inliers, joint, None
    if joint.weighting == "noise" and st.pnp.refine_inliers is not None:
        used = np.flatnonzero(st.lifted.valid)[st.pnp.refine_inliers]  # it indexes the valid-depth matches
        cfg = dataclasses.replace(joint, robust=st.pnp.refine_loss, robust_scale_px=st.pnp.refine_scale_px)
    X, xy = st.lifted.points[used], st.matches.xy_query[used]  # [N, 3], [N, 2]
    if joint.weighting == "noise":
        sigma_px = reprojection_sigma(st.pnp_pose, X, xy, camera_query, joint.sigma_px_min)
    return JointOptimizer(T_init, X, xy, camera_query, query_image, patch_model, cfg, observers,
                          level_inputs=level_inputs, sigma_px=sigma_px)


def refinement_stage(joint, context: MethodContext):
    """The photometric methods' ``RefinementStage``: ``JointRefinement(joint)``, wrapped by
    ``context.refinement_capture`` when given (``stages.RefinementCapture``)."""
    stage = JointRefinement(joint)
    return stage if context.refinement_capture is None else context.refinement_capture.wrap(stage)


class JointRefinement:
    """The ``stages.RefinementStage`` of the photometric methods: :func:`refine_from_pnp`
    from the stage's own pose with ``joint`` (a ``JointConfig``), in the query camera and
    image."""

    def __init__(self, joint):
        self.joint = joint

    def refine(self, st, query: Frame, patch_model, observers: Sequence[Any] = (), level_inputs=None):
        """``JointResult`` of Eq. 3 from ``st.pnp.T_query_ref`` against ``patch_model``
        (None: reprojection only, no image needed)."""
        return self.solve(st, query, patch_model, observers, level_inputs)[0]

    def solve(self, st, query: Frame, patch_model, observers: Sequence[Any] = (), level_inputs=None):
        """``(JointResult, problem)``: ``refine``'s result and the ``JointOptimizer`` that ran
        it (:func:`joint_problem`; the regrid loop evaluates its objective at the round's
        two ends, ``nerfels.solve.regrid``)."""
        from nerfels.geometry.camera import PinholeCamera
        from nerfels.solve.patches import image_tensor

        camera_query = PinholeCamera.from_K(query.K, query.width, query.height)
        image = image_tensor(query.rgb) if patch_model is not None else None
        problem = joint_problem(st, st.pnp.T_query_ref, self.joint, camera_query, image, patch_model, observers,
                                level_inputs)
        return problem.result(), problem

    def problem(self, st, query: Frame, patch_model):
        """``(problem, camera)``: the objective ``refine`` ran from ``st`` at its finest
        level (``blur_sigmas=()``), not stepped (:func:`joint_problem`), and the query's
        ``PinholeCamera`` (``stages.RefinementCapture.problem``)."""
        from nerfels.geometry.camera import PinholeCamera
        from nerfels.solve.patches import image_tensor

        camera = PinholeCamera.from_K(query.K, query.width, query.height)
        image = image_tensor(query.rgb) if patch_model is not None else None
        joint = dataclasses.replace(self.joint, blur_sigmas=())
        return joint_problem(st, st.pnp.T_query_ref, joint, camera, image, patch_model), camera


class PatchStage:
    """What the template shares with a ``PatchSource``'s hooks for one pair: the PnP
    stage's output ``st``, the ``observers``, and the pair's ``seconds`` and ``extras``
    (``PnPBasedMethod.estimate``'s), to which a hook adds its own; ``timed(name)`` times
    a stage of the hook's own (``invert``, ``bake``), which the template then does not
    count in ``refine``.  ``PatchStage.quiet(st)``: no observers, throw-away records
    (a rebuild on blurred frames, a test)."""

    def __init__(self, st, observers: Sequence[Any] = (), seconds: dict | None = None, extras: dict | None = None):
        self.st, self.observers = st, tuple(observers)
        self.seconds = {} if seconds is None else seconds
        self.extras = {} if extras is None else extras
        self.own_seconds = 0.0  # what timed() measured

    @classmethod
    def quiet(cls, st=None) -> "PatchStage":
        return cls(st)

    @contextmanager
    def timed(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dt = time.perf_counter() - t0
            self.seconds[name] = self.seconds.get(name, 0.0) + dt
            self.own_seconds += dt


class PatchSource:
    """One patch model's part of the refinement template (``RefineMethod.refine_pnp``).

    A patch model is one subclass, registered with ``@register_patch_method("name")``
    (docs/architecture.md, "Adding a patch model").  It declares its options
    (``defaults``: name -> default, converted like the given value's type; or
    ``option_defaults()``) and writes ``build``; where the default does not fit it
    overrides ``usable`` (which PnP inliers may carry a patch), ``select`` (a selection
    other than the grid over those), ``report`` (facts about its settings for
    ``extras``) and sets ``blurred_levels = False`` when it cannot be rebuilt on blurred
    frames (``blur_sigmas``: a blurred level is then refused when the method is built); ``strategies`` names the selection strategies its
    ``select`` honours (another is refused when the method is built).  It is built once per method from its converted options and
    the ``MethodContext`` (a model to load, a memo), so a bad option fails then, not on
    the first pair.

    Attributes:
        options: the converted patch options (JSON-ready; ``extras["patch_options"]``).
    """

    defaults: ClassVar[dict[str, Any]] = {}
    blurred_levels: ClassVar[bool] = True
    strategies: ClassVar[tuple[str, ...]] = ("keypoints", "coverage")

    def __init__(self, options: dict[str, Any], context: MethodContext):
        self.options = dict(options)

    @classmethod
    def option_defaults(cls) -> dict[str, Any]:
        """The patch options and their defaults (``defaults`` unless overridden)."""
        return dict(cls.defaults)

    def usable(self, st, ref: Frame) -> np.ndarray:  # [M] bool
        """The matches that may carry a patch: the PnP inliers."""
        return st.inliers

    def centre_min_depth(self) -> float:
        """Coverage centres must lie deeper than this (metres; ``strategy=coverage``)."""
        return 0.0

    def select(self, st, ref: Frame, query: Frame, selection, stage: PatchStage):
        """``SelectedKeypoints``: the grid selection (``selection``: a ``SelectionConfig``)
        over ``usable`` less the dropped matches, or with ``selection.strategy ==
        "coverage"`` the coverage centres (:func:`choose_centres`, deeper than
        ``centre_min_depth``), told to the observers that want ``matches`` (a coverage
        centre is no match: its reference pixel is in the event's ``centres_ref``).  An override returns any object
        with ``xy_ref`` ``[K, 2]`` (what ``extras["selected"]`` reports) that its ``build``
        takes, or raises ``PairFailed``."""
        from nerfels.geometry.camera import PinholeCamera
        from nerfels.methods.evidence import emit_selection

        usable = selection.usable_of(self.usable(st, ref))
        sel, xy, points, depth = choose_centres(selection, st, ref, usable, self.centre_min_depth(), query)
        emit_selection(stage.observers, sel[sel >= 0], usable, selection,
                       centres=xy[sel < 0] if (sel < 0).any() else None)
        xy_q = _project(st.pnp.T_query_ref, points, query.K)
        xy_q[sel >= 0] = st.matches.xy_query[sel[sel >= 0]]
        return SelectedKeypoints(sel, xy, points, depth, xy_q, PinholeCamera.from_K(ref.K, ref.width, ref.height),
                                 PinholeCamera.from_K(query.K, query.width, query.height))

    def build(self, ref: Frame, query: Frame, chosen, stage: PatchStage | None = None):
        """The pair's ``PatchModel`` on ``chosen`` (None: reprojection only).  Per-pair
        fitting reports to ``stage.observers`` and times itself with ``stage.timed``."""
        raise NotImplementedError(f"{type(self).__name__}.build")

    def report(self) -> dict[str, Any]:
        """Facts about this source's settings for ``extras`` (beside ``patch_options``)."""
        return {}

    def warm_starts(self, model) -> list[tuple[dict[str, Any], Any]]:
        """``[(label, patch model)]``: refinements run before the one against ``model``
        (the pair's ``build``), each started where the last ended, the first at the stage's
        start (coarse to fine: the ``nerfels`` method's ``pe_anneal``); ``label`` is
        JSON-ready (``extras["warm_starts"]``).  Default: none."""
        return []


class RefineMethod(PnPBasedMethod):
    """PnP -> selection -> the pair's patch model -> joint PnP + photometric refinement:
    the one template of every photometric method (``colour``, ``planar``, ``simulated``,
    ``nerfels``, ``nerfels-known``), which differ only in their ``PatchSource``.

    Args:
        name: the method's registered name.
        pnp: the initial-pose stage (``make_pnp_stage``) giving matches, inliers and the pose.
        refinement: the ``RefinementStage`` (``JointRefinement``); selection: ``SelectionConfig``.
        patches: the ``PatchSource``.
        regrid: the ``nerfels.solve.regrid.RegridConfig`` (default: no rounds).
    """

    def __init__(self, name: str, pnp: PnPMethod, refinement: JointRefinement, selection, patches: PatchSource,
                 regrid=None):
        from nerfels.solve.regrid import RegridConfig

        self.name = name
        self.pnp = pnp
        self.refinement = refinement
        self.selection = selection
        self.patches = patches
        self.regrid = RegridConfig() if regrid is None else regrid

    @property
    def joint(self):
        """The refinement stage's ``JointConfig``."""
        return self.refinement.joint

    @property
    def patch_options(self) -> dict[str, Any]:
        """The patch source's converted options."""
        return self.patches.options

    @property
    def model(self):
        """The patch source's Nerfel model (``nerfels``, ``nerfels-known``), else None."""
        return getattr(self.patches, "model", None)

    def _warm_starts(self, model) -> list[tuple[dict[str, Any], Any, Any]]:
        """``[(label, patch model, refinement stage)]`` run before the solve: the patch
        source's own (``PatchSource.warm_starts``, on this stage), then one secant stage
        per ``JointConfig.lm_fd_schedule`` step on the pair's model (``lm_jacobian=secant``
        over that step on the images as given, no further schedule) under a second-order
        solver (a gradient solver has no Jacobian to take)."""
        if model is None:
            return []
        from nerfels.solve.solvers import make_solver

        out = [(label, m, self.refinement) for label, m in self.patches.warm_starts(model)]
        secant = self.joint.lm_fd_schedule and make_solver(self.joint.solver, self.joint).needs == "jacobian"
        for h in self.joint.lm_fd_schedule if secant else ():
            joint = dataclasses.replace(self.joint, lm_jacobian="secant", lm_fd_step=float(h),
                                        lm_fd_schedule=(), blur_sigmas=())
            out.append(({"lm_fd_step": float(h)}, model, JointRefinement(joint)))
        return out

    def level_inputs(self, ref: Frame, query: Frame, chosen, st=None):
        """``sigma -> (query image [3, H, W], patch model)`` with both frames' colours blurred
        by ``sigma`` px through the one ``blur_rgb`` (``JointOptimizer``'s ``level_inputs``).
        The blurred frames carry float colours in [0, 1], which ``image_tensor`` (what every
        builder reads the colours through) takes like uint8."""
        from nerfels.solve.blur import blur_rgb
        from nerfels.solve.patches import image_tensor

        def build(sigma: float):
            ref_b = dataclasses.replace(ref, rgb=blur_rgb(ref.rgb, sigma))
            query_b = dataclasses.replace(query, rgb=blur_rgb(query.rgb, sigma))
            return image_tensor(query_b.rgb), self.patches.build(ref_b, query_b, chosen, PatchStage.quiet(st))

        return build

    def refine_pnp(self, st, ref: Frame, query: Frame, observers: Sequence[Any], seconds: dict,
                   extras: dict) -> np.ndarray:  # [4, 4]
        """Refined ``T_query_ref`` from the PnP stage's output ``st``
        (``PnPBasedMethod.estimate``); ``observers`` see the patch source's own stages
        (``inversion``) and ``refine``."""
        stage = PatchStage(st, observers, seconds, extras)
        t0 = time.perf_counter()
        chosen = self.patches.select(st, ref, query, self.selection, stage)
        t1 = time.perf_counter()
        seconds["select"] = t1 - t0
        extras.update(n_selected=int(len(chosen.xy_ref)), selected=chosen.xy_ref)
        own = stage.own_seconds
        model = self.patches.build(ref, query, chosen, stage)
        levels = (self.level_inputs(ref, query, chosen, st)
                  if self.joint.blur_sigmas and model is not None and self.patches.blurred_levels else None)
        warm, st_k, iters = [], st, 0
        for label, m, stage_k in self._warm_starts(model):
            r = stage_k.refine(st_k, query, m, observers)
            warm.append({**label, "iterations": r.iterations, "status": r.status, "loss_initial": r.loss_initial,
                         "loss_final": r.loss_final, "converged": r.info.get("converged"),
                         "rejected": r.info.get("rejected"), "T_query_ref": np.asarray(r.T_query_ref).tolist(),
                         # JointConfig.lm_accept: the cost the stage accepted on, the stencil's mean at its ends
                         **{k: r.info[k] for k in ("lm_accept", "smoothed_initial", "smoothed_final") if k in r.info}})
            iters += r.iterations
            st_k = dataclasses.replace(st_k, pnp=dataclasses.replace(st_k.pnp, T_query_ref=r.T_query_ref),
                                       T_query_ref_pnp=st_k.pnp_pose)
        if warm:
            extras["warm_starts"] = warm
        res = self.refinement.refine(st_k, query, model, observers, levels)
        first, T = res, res.T_query_ref
        if self.regrid.regrid and model is not None:
            out = self._regrid(res, st_k, query, model, observers)
            extras["regrid"] = {"first": {"iterations": res.iterations, "T_query_ref": np.asarray(T).tolist()},
                                **out.to_dict(self.regrid)}
            iters += out.iterations
            res, T = out.result, out.T_query_ref
        seconds["refine"] = time.perf_counter() - t1 - (stage.own_seconds - own)
        extras.update(
            iterations=iters + first.iterations,
            loss_initial=first.loss_initial,
            loss_final=res.loss_final,
            refine=res.summary(),
            joint_config=self.joint.to_dict(),
            selection_config=selection_summary(self.selection),
            patch_options=self.patches.options,
            **self.patches.report(),
        )
        return T

    def _regrid(self, first, st, query: Frame, model, observers: Sequence[Any]):
        """The regrid rounds after the solve ``first`` (``nerfels.solve.regrid.regrid_solve``):
        each re-chooses ``model``'s query pixels where the last solve ended and runs the
        refinement stage's solve from there (its noise scales estimated there, ``sigma_px`` at
        PnP's own pose as always), on the images as given (a coarse-to-fine solve's rounds
        solve its finest level); observers see each round as another ``refine`` stage whose
        ``StageStart.info`` and ``StageEnd.result`` carry ``regrid_round``."""
        from nerfels.solve.regrid import regrid_solve

        stage = self.refinement
        if self.joint.blur_sigmas:
            stage = JointRefinement(dataclasses.replace(self.joint, blur_sigmas=()))

        def solve(T_start: np.ndarray, r: int):
            st_r = dataclasses.replace(st, pnp=dataclasses.replace(st.pnp, T_query_ref=T_start),
                                       T_query_ref_pnp=st.pnp_pose)
            return stage.solve(st_r, query, model, [RoundObserver(o, r) for o in observers])

        return regrid_solve(first, model, solve, self.regrid)


class RoundObserver:
    """An observer of one regrid round's solve (``RefineMethod._regrid``): forwards every
    event, with ``regrid_round`` added to a ``StageStart``'s ``info`` and a ``StageEnd``'s
    ``result``; asks for what the observer asks for."""

    def __init__(self, observer, round_: int):
        from nerfels.solve.events import observer_wants

        self.observer, self.round = observer, int(round_)
        self.wants = observer_wants(observer)

    def on_event(self, event) -> None:
        from nerfels.solve.events import StageEnd, StageStart

        if isinstance(event, StageStart):
            event = dataclasses.replace(event, info={**event.info, "regrid_round": self.round})
        elif isinstance(event, StageEnd):
            event = dataclasses.replace(event, result={**event.result, "regrid_round": self.round})
        self.observer.on_event(event)


def selection_summary(selection) -> dict:
    """The ``selection_config`` extras of a ``SelectionConfig`` (the coverage fields only when used)."""
    out = {"n_select": selection.n_select, "grid": list(selection.grid), "strategy": selection.strategy}
    if selection.strategy == "coverage":
        out.update(min_spacing=selection.min_spacing, window=selection.window, min_valid=selection.min_valid,
                   min_gradient=selection.min_gradient, depth_range=selection.depth_range)
    return out



def split_and_make_pnp(name: str, context: MethodContext, patch_defaults: dict[str, Any]):
    """Split ``context.options`` into the refining method's own and the PnP stage's, and
    build that PnP stage (``make_pnp_stage``): ``(joint, selection, patch_options, pnp, regrid)``
    (a ``PerturbedPnP`` when ``init_perturb_m`` or ``init_perturb_deg`` is set; ``regrid``
    the ``RegridConfig``).  An option neither knows is
    a ConfigError listing both sets."""
    joint, selection, patch_options, rest = split_refine_options(name, dict(context.options), patch_defaults)
    perturb, rest = parse_options(rest, value_options(_PERTURB_OPTIONS), name)
    regrid, rest = split_regrid_options(name, rest)
    pnp = make_pnp_stage(name, context, rest, refine_option_names(patch_defaults), perturb)
    return joint, selection, patch_options, pnp, regrid


def split_regrid_options(name: str, options: dict[str, Any]):
    """``(RegridConfig, the rest)`` of ``options`` (``regrid``, ``regrid_tol_deg``,
    ``regrid_tol_m``); a value out of its range is one ConfigError line naming the method,
    the option and the value."""
    from nerfels.solve.regrid import RegridConfig

    kw, rest = parse_options(options, config_options(RegridConfig), name)
    try:
        return RegridConfig(**kw), rest
    except ConfigError as exc:
        field = str(exc).split(" ", 1)[0].split(".")[-1]
        raise ConfigError(f"{name} option {field!r}: {exc}") from None


def make_refine_method(name: str, context: MethodContext, source: type[PatchSource]) -> RefineMethod:
    """The method ``name`` for ``context``: the template with ``source`` built from its
    converted options (module docstring for the options)."""
    joint, selection, patch_options, pnp, regrid = split_and_make_pnp(name, context, source.option_defaults())
    if selection.strategy not in source.strategies:
        raise ConfigError(f"{name} option 'strategy': {selection.strategy!r} is not one this method selects by "
                          f"(it takes {', '.join(source.strategies)})")
    if not source.blurred_levels and any(b > 0 for b in joint.blur_sigmas):
        raise ConfigError(f"{name} option 'blur_sigmas': {','.join(f'{b:g}' for b in joint.blur_sigmas)} needs "
                          f"patches rebuilt on blurred frames, which {name} cannot (its patches are rendered, not "
                          f"cut from the reference image); query_blur_px blurs the query alone")
    return RefineMethod(name, pnp, refinement_stage(joint, context), selection, source(patch_options, context),
                        regrid)


def register_patch_method(name: str):
    """Class decorator over a ``PatchSource``: registers the method ``name``
    (``get_method(name, context)``) as ``make_refine_method(name, context, source)``."""
    from nerfels.methods import register

    def deco(source: type[PatchSource]) -> type[PatchSource]:
        register(name)(lambda context: make_refine_method(name, context, source))
        return source

    return deco
