"""One pair, solved one way: open the pair, build the method, match once, estimate.

Every driver that solves a single reference/query pair (``nerfels solve``, ``nerfels
record``, ``nerfels demo``, the viewer's worker thread) goes through these three steps,
so a method name or a pair enters each layer once:

    pair = open_pair("out/room0", "frame-000010", "frame-000014")
    run = prepare_pair(pair, MethodSpec("nerfels", MethodContext(model_path=Path("model.pt"))))
    result = run.estimate(observers=[Recorder()])
    run.pair.errors(result.T_query_ref)     # (t_err_m, r_err_deg) against the ground truth

The steps are separate because a driver may act between them (principle 7 of the style
guide): a recording sink logs the scene (``run.matches``, ``run.nerfel_radius``) before
the solver's first event, the viewer runs ``estimate`` in a worker thread.

``MethodSpec.T_query_ref_init`` starts a refining method at a given pose instead of at
PnP (``FixedInitialPose``, the viewer's dragged gizmo); ``prepare_pair(...,
match_once=True)`` matches the pair once and has the method solve with exactly those
matches (``KnownMatches``), so a recording's keypoints are the solver's.  Both replace
the method's ``pnp`` stage (or its matcher) here, and only here, after
``nerfels.methods.get_method`` has built it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence as TypingSequence

import numpy as np

from nerfels.data.frame import Frame, Sequence
from nerfels.data.pairs import pair_seed
from nerfels.errors import ConfigError
from nerfels.features.base import PairMatches
from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose
from nerfels.methods import Method, MethodContext, PoseResult, get_method
from nerfels.methods.pnp import InitialPoseOverride, PnPStages


@dataclass(frozen=True, eq=False)
class Pair:
    """A reference/query pair of one sequence.

    Attributes:
        ref, query: the two frames.
        T_query_ref_gt: ``[4, 4]`` ground truth ``inv(T_world_query) @ T_world_ref``, or
            None where a frame has no (finite) pose.
    """

    ref: Frame
    query: Frame
    T_query_ref_gt: np.ndarray | None = None  # [4, 4]

    @staticmethod
    def of(ref: Frame, query: Frame) -> "Pair":
        """The pair with its ground truth from the frames' poses (None when not finite)."""
        T = None
        if ref.T_world_cam is not None and query.T_world_cam is not None:
            T = relative_pose(ref.T_world_cam, query.T_world_cam)
            T = T if np.isfinite(T).all() else None
        return Pair(ref, query, T)

    def errors(self, T_query_ref: np.ndarray | None) -> tuple[float, float] | None:  # [4, 4]
        """(translation error in metres, rotation error in degrees) of ``T_query_ref``
        against the ground truth; None when either is missing."""
        if T_query_ref is None or self.T_query_ref_gt is None:
            return None
        t, r = pose_errors_np(T_query_ref, self.T_query_ref_gt)
        return float(t), float(r)


def open_pair(dataset: Sequence | str | Path, ref: str, query: str, format: str | None = None) -> Pair:
    """The pair named ``ref`` -> ``query`` (frame names or indices, ``Sequence.find_frame``)
    of ``dataset``, a sequence or its folder (``format``: the reader, default detected)."""
    if not isinstance(dataset, Sequence):
        from nerfels.data.readers import open_sequence

        dataset = open_sequence(dataset, format=format)
    return Pair.of(dataset.find_frame(str(ref)), dataset.find_frame(str(query)))


@dataclass(frozen=True, eq=False)
class MethodSpec:
    """Which method to build for a run, and from where it starts.

    Attributes:
        name: a registered method (``nerfels.methods.available_methods()``).
        context: what the method may know about the run (features, model, options, seed).
        T_query_ref_init: ``[4, 4]``: start the refinement here instead of at the PnP
            pose (refining methods only); None: at PnP.
    """

    name: str = "nerfels"
    context: MethodContext = MethodContext()
    T_query_ref_init: np.ndarray | None = None  # [4, 4]


class FixedInitialPose(InitialPoseOverride):
    """A ``pnp`` stage whose ``solve`` reports ``T_query_ref_init`` as its pose: the
    refining method then starts there, with PnP's matches and inliers (its Nerfels'
    query pixels are chosen at that pose, as they would be at the PnP pose)."""

    def __init__(self, pnp, T_query_ref_init: np.ndarray):  # [4, 4]
        T = np.asarray(T_query_ref_init, np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ConfigError(f"initial pose must be a finite [4, 4] matrix, got shape {T.shape}")
        super().__init__(pnp)
        self.T = T

    def initial_pose(self, stages: PnPStages) -> np.ndarray:  # [4, 4]
        return self.T.copy()


class KnownMatches:
    """A feature pipeline handing out matches computed once (``prepare_pair(...,
    match_once=True)``), so nothing is matched twice."""

    def __init__(self, pipeline, matches: PairMatches):
        self.pipeline, self.matches = pipeline, matches
        self.name = getattr(pipeline, "name", "features")

    def extract(self, frame: Frame):
        return self.pipeline.extract(frame)

    def match_pair(self, ref: Frame, query: Frame, rng: np.random.Generator) -> PairMatches:
        return self.matches


def build_method(spec: MethodSpec) -> Method:
    """The registered method of ``spec`` (``get_method``), starting from
    ``spec.T_query_ref_init`` when given; ConfigError for a method without a PnP stage
    to start from it."""
    method = get_method(spec.name, spec.context)
    if spec.T_query_ref_init is not None:
        if not hasattr(method, "pnp"):
            raise ConfigError(f"method {spec.name!r} has no PnP stage to start from a given initial pose; "
                              "use a refining method (nerfels, planar, colour)")
        method.pnp = FixedInitialPose(method.pnp, spec.T_query_ref_init)
    return method


@dataclass(frozen=True, eq=False)
class PairRun:
    """A pair with the method built to solve it.

    Attributes:
        pair: the frames and their ground truth.
        spec: what ``method`` was built from.
        method: the built method (``estimate`` runs it).
        matches: the matches the method solves with when matched once (``prepare_pair``),
            else None.
    """

    pair: Pair
    spec: MethodSpec
    method: Method
    matches: PairMatches | None = None

    @property
    def nerfel_radius(self) -> float | None:
        """The model's Nerfel radius (metres) for methods with a trained model, else None."""
        radius = getattr(getattr(self.method, "model", None), "radius", None)
        return None if radius is None else float(radius)

    def estimate(self, observers: TypingSequence[Any] = ()) -> PoseResult:
        """Solve the pair; ``observers`` see every stage and step the method emits."""
        return self.method.estimate(self.pair.ref, self.pair.query, observers=list(observers))


def prepare_pair(pair: Pair, spec: MethodSpec, match_once: bool = False) -> PairRun:
    """Build ``spec``'s method for ``pair``; with ``match_once`` match the pair now with
    the method's PnP stage (same seed as its ``solve``) and make that stage hand out
    these matches, kept as ``PairRun.matches`` (None for a method without a PnP stage)."""
    method = build_method(spec)
    matches = None
    pnp = getattr(method, "pnp", None)
    if match_once and pnp is not None and hasattr(pnp, "pipeline"):
        rng = np.random.default_rng(pair_seed(pnp.seed, pair.ref.name, pair.query.name))
        matches = pnp.pipeline.match_pair(pair.ref, pair.query, rng)
        pnp.pipeline = KnownMatches(pnp.pipeline, matches)
    return PairRun(pair, spec, method, matches)


__all__ = ["Pair", "open_pair", "MethodSpec", "build_method", "PairRun", "prepare_pair", "FixedInitialPose",
           "KnownMatches"]
