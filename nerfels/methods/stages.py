"""The stages a method built on PnP is composed of, declared once.

Every method but ``pnp`` itself runs, per pair,

1. a **matcher** stage: the feature preset's ``match_pair``, or a given matcher
   (``MatcherStage``: ``GivenMatcher``), answered once per pair and settings by a
   ``nerfels.methods.memo.PnPMemo`` when the method is built with one (in memory, or on
   disk: the one way matches and PnP are reused);
2. an **initial-pose** stage (``InitialPoseStage.solve(ref, query) -> PnPStages``): PnP
   + RANSAC on those matches (``PnPMethod``; ``MemoPnP`` through the memo), optionally moved (``PerturbedPnP``, the
   ablations) or replaced by a given pose (``FixedInitialPose``, the viewer's gizmo);
3. its **refinement** from that pose (``PnPBasedMethod.refine_pnp``); the photometric
   methods (``colour``, ``planar``, ``simulated``, ``nerfels``, ``nerfels-known``) build a
   patch model for the pair and hand it to their ``RefinementStage`` (the joint solver
   and its settings: ``nerfels.methods.refine.JointRefinement``); ``dense``, ``direct``
   and ``inerf`` run their own solvers (Open3D's odometry, the direct alignment, iNeRF's
   loop).

Stages are chosen when the method is built: ``MethodContext.matcher``,
``MethodContext.pnp_memo`` and ``MethodContext.initial_pose`` are consumed by
``nerfels.methods.pnp.make_pnp_stage`` (the factory every such method calls), the refinement stage by the method's factory
from its options, so nobody rewires a built method afterwards.
``PnPBasedMethod.estimate`` is the opening and closing every such method shares.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any, Protocol, Sequence

import numpy as np

from nerfels.data.frame import Frame
from nerfels.features.base import FeaturePipeline
from nerfels.methods.base import PoseResult

if TYPE_CHECKING:  # the stage's output type; pnp.py imports this module's users
    from nerfels.methods.pnp import PnPStages


class MatcherStage(Protocol):
    """Where a PnP stage's matches come from (``MethodContext.matcher``): given the
    feature preset's pipeline, the pipeline the stage matches with."""

    def wrap(self, pipeline: FeaturePipeline) -> FeaturePipeline: ...


class InitialPoseStage(Protocol):
    """Matches, lifted points and an initial ``T_query_ref`` for one pair."""

    def solve(self, ref: Frame, query: Frame) -> "PnPStages": ...


class RefinementStage(Protocol):
    """Eq. 3 from an initial-pose stage's pose: the pose refined against a patch model
    (``nerfels.solve.patches.PatchModel``, built by the method for the pair; None:
    reprojection only), with the solver and its settings (``joint``: a ``JointConfig``)
    chosen when the method is built.  ``level_inputs``: ``sigma -> (query image, patch
    model)`` for coarse-to-fine levels (``JointConfig.blur_sigmas``)."""

    joint: Any

    def refine(self, st: "PnPStages", query: Frame, patch_model: Any, observers: Sequence[Any] = (),
               level_inputs: Any = None) -> Any: ...  # JointResult

    def solve(self, st: "PnPStages", query: Frame, patch_model: Any, observers: Sequence[Any] = (),
              level_inputs: Any = None) -> tuple[Any, Any]: ...  # (JointResult, the JointOptimizer run)

    def problem(self, st: "PnPStages", query: Frame, patch_model: Any) -> Any: ...  # (JointOptimizer, camera)


class GivenMatcher:
    """A ``MatcherStage`` that matches with ``pipeline`` instead of the preset's (tests'
    exact correspondences, a caller's own matcher)."""

    def __init__(self, pipeline: FeaturePipeline):
        self.pipeline = pipeline

    def wrap(self, pipeline: FeaturePipeline) -> FeaturePipeline:
        return self.pipeline


class RefinementCapture:
    """Keeps what a method's refinement stage was given and returned, for a caller that
    studies the objective afterwards (``nerfels diagnose``): built into the method
    (``MethodContext.refinement_capture``, consumed by ``refine.refinement_stage``), it
    wraps the method's ``RefinementStage`` and records, per ``refine`` call, ``st`` (the
    ``PnPStages``), ``query``, ``patch_model``, ``level_inputs`` and the ``result`` (a
    ``JointResult``); ``joint`` is the wrapped stage's ``JointConfig``.  All None before
    the first refinement."""

    def __init__(self):
        self.joint = self.st = self.query = self.patch_model = self.level_inputs = self.result = None
        self.stage = None

    def wrap(self, stage: RefinementStage) -> RefinementStage:
        self.joint, self.stage = stage.joint, stage
        return _CapturedRefinement(stage, self)

    def problem(self):
        """``(problem, camera)``: the objective the captured refinement ran, at its finest
        level (the images as given, ``blur_sigmas=()``), its noise scales estimated at the
        start (a ``nerfels.solve.joint.JointOptimizer``, not stepped: the wrapped stage's
        ``problem``, ``refine.JointRefinement.problem``) and the query's
        ``PinholeCamera``; None before the first refinement.  ``nerfels diagnose`` and the
        viewer's "Pull" tab evaluate it at other poses (``nerfels.solve.information``)."""
        if self.st is None:
            return None
        return self.stage.problem(self.st, self.query, self.patch_model)


class _CapturedRefinement:
    """The ``RefinementStage`` face of a ``RefinementCapture``."""

    def __init__(self, stage: RefinementStage, capture: RefinementCapture):
        self.stage, self.capture, self.joint = stage, capture, stage.joint

    def _record(self, st, query: Frame, patch_model, level_inputs) -> RefinementCapture:
        c = self.capture
        c.st, c.query, c.patch_model, c.level_inputs, c.result = st, query, patch_model, level_inputs, None
        return c

    def refine(self, st, query: Frame, patch_model, observers: Sequence[Any] = (), level_inputs=None):
        c = self._record(st, query, patch_model, level_inputs)
        c.result = self.stage.refine(st, query, patch_model, observers, level_inputs)
        return c.result

    def solve(self, st, query: Frame, patch_model, observers: Sequence[Any] = (), level_inputs=None):
        """The wrapped stage's ``solve`` (``(result, problem)``: the regrid rounds), recorded as ``refine``."""
        c = self._record(st, query, patch_model, level_inputs)
        c.result, problem = self.stage.solve(st, query, patch_model, observers, level_inputs)
        return c.result, problem


class PairFailed(Exception):
    """Raised by ``PnPBasedMethod.refine_pnp``: the pair fails with this reason (a
    ``PoseResult.failed`` carrying the PnP stage's counts, seconds and extras)."""


class PnPBasedMethod(ABC):
    """A method that refines (or replaces) an initial-pose stage's pose.

    ``estimate`` runs ``self.pnp.solve``, fails the pair with PnP's reason when PnP
    failed, else calls ``refine_pnp`` and returns its pose with the stage's pose as
    ``T_query_ref_init`` and the stage's ``result_fields()`` (``n_matches``,
    ``n_inliers``, ``seconds``, ``extras``), to which ``refine_pnp`` adds its own.

    Attributes:
        name: the registered name.
        pnp: the ``InitialPoseStage`` (composed by ``make_pnp_stage``).
    """

    name: str
    pnp: InitialPoseStage

    @abstractmethod
    def refine_pnp(self, st: "PnPStages", ref: Frame, query: Frame, observers: Sequence[Any],
                   seconds: dict[str, float], extras: dict[str, Any]) -> np.ndarray:  # [4, 4]
        """The refined ``T_query_ref`` from the successful stage output ``st``, adding
        this method's stage seconds and facts to ``seconds`` and ``extras``; raises
        ``PairFailed`` for a pair the method cannot solve."""

    def estimate(self, ref: Frame, query: Frame, observers: Sequence[Any] = ()) -> PoseResult:
        """``T_query_ref`` for one pair; ``observers`` see the method's stages."""
        from nerfels.methods.evidence import emit_pnp_matches

        st = self.pnp.solve(ref, query)
        emit_pnp_matches(observers, st, query)  # only to observers that want "matches"
        common = st.result_fields()
        if not st.pnp.ok:
            return PoseResult.failed(st.pnp.reason, **common)
        try:
            T = self.refine_pnp(st, ref, query, observers, common["seconds"], common["extras"])
        except PairFailed as exc:
            return PoseResult.failed(str(exc), **common)
        return PoseResult(status="ok", T_query_ref=T, T_query_ref_init=st.pnp.T_query_ref, **common)


__all__ = ["MatcherStage", "InitialPoseStage", "RefinementStage", "GivenMatcher", "RefinementCapture",
           "PairFailed", "PnPBasedMethod"]
