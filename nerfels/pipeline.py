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
PnP (``MethodContext.initial_pose``: a ``FixedInitialPose`` stage, the viewer's dragged
gizmo; the pose is projected onto SE(3)), ``MethodContext.start = "gt"`` at the pair's
ground truth (``GroundTruthStart``); ``prepare_pair(..., match_once=True)`` matches the
pair once and has the method solve with exactly those matches (``MethodContext.pnp_memo``:
a ``nerfels.methods.memo.PnPMemo``, the one way matches and PnP are reused), so a
recording's keypoints are the solver's.  Both are stages the method is built with
(``nerfels.methods.stages``); nothing here touches a built method.

``prepare_compare(pair, spec, ["nerfels", "planar"])`` builds several methods for one
pair on one set of matches and PnP (one ``PnPMemo``) from one start (a compare recording,
the viewer's Compare tab).
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence as TypingSequence

import numpy as np

from nerfels.data.frame import Frame, Sequence
from nerfels.data.pairs import pair_seed
from nerfels.features.base import PairMatches
from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose
from nerfels.methods import Method, MethodContext, PoseResult, get_method
from nerfels.methods.pnp import FixedInitialPose  # noqa: F401  (re-exported: what T_query_ref_init builds)
from nerfels.methods.memo import PnPMemo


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
    of ``dataset``, a sequence or its folder (``format``: the reader, default detected).
    ConfigError when both name one frame (as a pairs file's row may not)."""
    if not isinstance(dataset, Sequence):
        from nerfels.data.readers import open_sequence

        dataset = open_sequence(dataset, format=format)
    a, b = dataset.find_frame(str(ref)), dataset.find_frame(str(query))
    if a.name == b.name:
        from nerfels.errors import ConfigError

        raise ConfigError(f"ref {str(ref)!r} and query {str(query)!r} are the same frame {a.name!r} of {dataset.root}; "
                          f"a pair needs two frames")
    return Pair.of(a, b)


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


def build_method(spec: MethodSpec, memo: PnPMemo | None = None) -> Method:
    """The registered method of ``spec`` (``get_method``), built to start from
    ``spec.T_query_ref_init`` when given (``MethodContext.initial_pose``; ConfigError for
    a method without a PnP stage to start from it) and to reuse matches and PnP through
    ``memo`` when given (``MethodContext.pnp_memo``)."""
    context = spec.context
    if spec.T_query_ref_init is not None:
        context = dataclasses.replace(context, initial_pose=spec.T_query_ref_init)
    if memo is not None:
        context = dataclasses.replace(context, pnp_memo=memo)
    return get_method(spec.name, context)


def start_pose(pair: Pair, spec: MethodSpec, memo: PnPMemo | None = None) -> np.ndarray:  # [4, 4]
    """The ``T_query_ref`` ``spec``'s method starts refining from: its declared
    initial-pose stage (``PnPBasedMethod.pnp``) run once on ``pair``, through ``memo``
    when given (which then holds the matches and PnP for every later build).
    ConfigError for a method without such a stage, a failed PnP, or a start file that
    lacks the pair or has it failed (its own reason, naming the file)."""
    from nerfels.errors import ConfigError
    from nerfels.methods.base import START_POSES
    from nerfels.methods.stages import PnPBasedMethod

    method = build_method(spec, memo=memo)
    if not isinstance(method, PnPBasedMethod):
        raise ConfigError(f"method {spec.name!r} has no PnP stage to start from a given pose; "
                          f"use a refining method (planar, colour, nerfels, ...)")
    st = method.pnp.solve(pair.ref, pair.query)
    if not st.pnp.ok:
        start = spec.context.start
        if start not in START_POSES and st.pnp.reason.startswith(f"--start {start}: "):
            # PnP solved; the start file lacks the pair or has it failed (pnp.FileStart): say so
            raise ConfigError(f"{st.pnp.reason}: no start for {pair.ref.name} -> {pair.query.name}")
        raise ConfigError(f"PnP failed on {pair.ref.name} -> {pair.query.name} ({st.pnp.reason}): no start")
    return np.asarray(st.pnp.T_query_ref, np.float64)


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


def _memo_of(spec: MethodSpec) -> PnPMemo:
    """``spec``'s own ``PnPMemo`` (``MethodContext.pnp_memo``), or a new one."""
    return spec.context.pnp_memo if spec.context.pnp_memo is not None else PnPMemo()


def prepare_pair(pair: Pair, spec: MethodSpec, match_once: bool = False) -> PairRun:
    """Build ``spec``'s method for ``pair``; with ``match_once`` build it with a
    ``PnPMemo`` (``spec.context.pnp_memo``, or a new one) and match the pair now (the
    seed its PnP stage matches with, ``pair_seed(context.seed, ...)``), so its ``solve``
    hands out these matches, kept as ``PairRun.matches`` (None for a method without a
    PnP stage)."""
    memo = _memo_of(spec) if match_once else None
    method = build_method(spec, memo=memo)
    matches = None
    if memo is not None and memo.pipeline is not None:  # the method built a PnP stage on it
        rng = np.random.default_rng(pair_seed(spec.context.seed, pair.ref.name, pair.query.name))
        matches = memo.pipeline.match_pair(pair.ref, pair.query, rng)
    return PairRun(pair, spec, method, matches)


_UNKNOWN_OPTION = re.compile(r"unknown pnp option '([^']+)'")


def options_taken(name: str, context: MethodContext, options: dict[str, Any]) -> set[str]:
    """The keys of ``options`` method ``name`` takes: the method is built with them (no
    model, matcher, start or memo: its option check comes first) and each key it refuses
    as unknown is left out in turn; any other error ends the search (a value's problem is
    the real build's to report)."""
    from nerfels.errors import ConfigError

    opts = dict(options)
    trial = dataclasses.replace(context, model_path=None, matcher=None, initial_pose=None, pnp_memo=None)
    while True:
        try:
            get_method(name, dataclasses.replace(trial, options=dict(opts)))
        except ConfigError as exc:
            m = _UNKNOWN_OPTION.search(str(exc))
            if m is not None and m.group(1) in opts:
                del opts[m.group(1)]
                continue
        return set(opts)


def options_per_method(methods: TypingSequence[str], context: MethodContext,
                       options: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """``{method: the entries of options it takes}`` (``options_taken``): a shared option
    goes only to the methods that take it; ConfigError naming an option none of
    ``methods`` takes."""
    from nerfels.errors import ConfigError

    taken = {m: options_taken(m, context, options) for m in methods}
    orphans = sorted(set(options) - set().union(*taken.values()))
    if orphans:
        raise ConfigError(f"option{'s' if len(orphans) > 1 else ''} {', '.join(repr(k) for k in orphans)}: "
                          f"taken by none of the compared methods ({', '.join(methods)})")
    return {m: {k: v for k, v in options.items() if k in taken[m]} for m in methods}


def prepare_compare(pair: Pair, spec: MethodSpec, methods: TypingSequence[str],
                    options: dict[str, dict] | None = None) -> dict[str, PairRun]:
    """``{method: PairRun}`` of each of ``methods`` (in order) on ``pair``, every one built
    from ``spec`` but its name (and its options where ``options`` names the method: that
    dict instead of ``spec.context.options``; methods take different options), all
    solving with the same matches and PnP (one ``PnPMemo``: ``spec.context.pnp_memo``, or
    a new one; matched now) from the same start:
    ``spec.T_query_ref_init`` when given, else the first refining method's PnP pose
    (``start_pose``); a ``pnp`` run is PnP itself on those matches, by default with the
    PnP settings of the shared options (``nerfels.methods.pnp.pnp_options``: that pose
    when no start is given).  The shared options (``spec.context.options``) go to each
    method ``options`` does not name only as far as it takes them
    (``options_per_method``).  ConfigError for no method, a repeated
    one, no refining method to start from (only ``pnp``), options for a method not
    in ``methods``, or a shared option none of the methods without their own takes."""
    from nerfels.errors import ConfigError

    methods, options = list(methods), dict(options or {})
    if not methods or len(set(methods)) != len(methods):
        raise ConfigError(f"compare: each method once, at least one; got {', '.join(methods) or 'none'}")
    refining = [m for m in methods if m != "pnp"]
    if not refining:
        raise ConfigError("compare: needs a refining method besides pnp (nerfels, planar, colour, ...)")
    stray = sorted(set(options) - set(methods))
    if stray:
        raise ConfigError(f"compare: options for {', '.join(stray)}, which is not compared ({', '.join(methods)})")
    if "pnp" in methods and "pnp" not in options:
        from nerfels.methods.pnp import pnp_options

        options["pnp"] = pnp_options(dict(spec.context.options))
    shared_to = [m for m in methods if m not in options]
    if shared_to and spec.context.options:
        options.update(options_per_method(shared_to, spec.context, dict(spec.context.options)))
    specs = {m: dataclasses.replace(
        spec, name=m, T_query_ref_init=None,
        context=dataclasses.replace(spec.context, options=dict(options[m])) if m in options else spec.context)
        for m in methods}
    if "pnp" in specs:  # PnP itself has no start (a ground-truth start is the refining methods')
        specs["pnp"] = dataclasses.replace(specs["pnp"], context=dataclasses.replace(specs["pnp"].context,
                                                                                     start="pnp"))
    memo = _memo_of(spec)
    T_start = start_pose(pair, specs[refining[0]], memo=memo)  # matches the pair once, for every build
    if spec.T_query_ref_init is not None:
        T_start = np.asarray(spec.T_query_ref_init, np.float64)
    runs = {}
    for m in methods:
        built = specs[m] if m == "pnp" else dataclasses.replace(specs[m], T_query_ref_init=T_start)
        runs[m] = PairRun(pair, built, build_method(built, memo=memo), memo.matches)
    return runs


__all__ = ["Pair", "open_pair", "MethodSpec", "build_method", "start_pose", "PairRun", "prepare_pair",
           "prepare_compare", "options_taken", "options_per_method", "FixedInitialPose"]
