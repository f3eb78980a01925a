"""The Python face of nerfels: open a pair, solve it, evaluate a method, load a model.

Everything here is also importable from ``nerfels`` itself (``nerfels.solve_pair``,
...), loaded on first use, so ``import nerfels`` stays cheap.  Run from any folder, on
the shipped demo (``assets/demo``; ``model="demo"`` names its model)::

    import nerfels

    pair = nerfels.open_pair(nerfels.demo_scene(), "frame-000010", "frame-000018")
    result = nerfels.solve_pair(pair, method="nerfels", model="demo")
    print(result.status, pair.errors(result.T_query_ref_init), pair.errors(result.T_query_ref))

Each function is a thin layer over the modules that every command uses, so a pair
solved here is solved as ``nerfels solve`` solves it: :func:`solve_pair` builds a
``nerfels.pipeline.MethodSpec`` and runs ``nerfels.pipeline.prepare_pair``;
:func:`evaluate` is ``nerfels.eval.run_evaluation`` (``nerfels eval``); :func:`basin` is
``nerfels basin``'s map (``nerfels.eval.basin.map_starts``, ``workers`` processes); :func:`load_model`
is ``nerfels.train.checkpoint.load_model``; :func:`available_methods` and :func:`register` are the
method registry (``nerfels.methods``).  Errors are ``nerfels.errors.NerfelsError``
subclasses with one-line messages naming the file, field or value at fault; a keyword a
function does not take names its near miss (``solve_pair(modle=...)``: "did you mean
'model'?").

Threads: :func:`solve_pair`, :func:`evaluate` and :func:`basin` run on ``threads=1``
torch thread by default, as every command does (``--threads``, default 1), so a pair
solved here gives ``nerfels solve``'s figures digit for digit on any machine, and the
process's own thread count is put back when the call returns.  ``threads=None`` leaves
torch's setting as it is (its default: every core), which on this project's 2 shared
cores cost 5.6x the CPU seconds for the demo pair and moved its final pose (README,
"Python").
"""

from __future__ import annotations

import functools
import inspect
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

if TYPE_CHECKING:
    import numpy as np

    from nerfels.data.frame import Sequence as FrameSequence
    from nerfels.data.pairs import PairRecord
    from nerfels.eval.basin import BasinConfig
    from nerfels.methods.base import Method, MethodContext, PoseResult
    from nerfels.pipeline import Pair
    from nerfels.solve.events import Observer
    from nerfels.train.autodecoder import NerfelModel


def _keywords(fn: Callable) -> Callable:
    """``fn`` refusing a keyword it does not take with its near miss: a
    ``nerfels.errors.KeywordError`` (a ``TypeError`` and a ``NerfelsError``) worded as
    Python's own, plus ``(did you mean 'model'?)``."""
    names = list(inspect.signature(fn).parameters)

    @functools.wraps(fn)
    def checked(*args: Any, **kwargs: Any) -> Any:
        unknown = [k for k in kwargs if k not in names]
        if unknown:
            from nerfels.errors import KeywordError, did_you_mean

            raise KeywordError(f"{fn.__name__}() got an unexpected keyword argument {unknown[0]!r}"
                               f"{did_you_mean(unknown[0], names)}")
        return fn(*args, **kwargs)

    return checked


@_keywords
def open_pair(dataset: "FrameSequence | str | Path", ref: str | int, query: str | int,
              format: str | None = None) -> "Pair":
    """The pair ``ref`` -> ``query`` of ``dataset``.

    Args:
        dataset: a sequence folder (7-Scenes, HoloLens, ScanNet, TUM, synthetic; see
            ``nerfels.data.open_sequence``) or an open ``Sequence``.
        ref, query: frame names (``"frame-000010"``) or indices.
        format: the reader's name; None detects it from the folder.

    Returns:
        A ``nerfels.pipeline.Pair``: ``ref`` and ``query`` frames (``rgb``, ``depth``,
        ``K``, ``T_world_cam``), ``T_query_ref_gt`` (the ground truth, or None) and
        ``errors(T_query_ref) -> (t_err_m, r_err_deg)``.
    """
    from nerfels.pipeline import open_pair as _open_pair

    return _open_pair(dataset, str(ref), str(query), format=format)


@_keywords
def context(*, model: str | Path | None = None, features: str = "sift", options: Mapping[str, Any] | None = None,
            seed: int = 0, device: str = "cpu", keypoint_noise_px: float = 0.0) -> "MethodContext":
    """The ``MethodContext`` a method is built from (the keywords of :func:`solve_pair`).

    A keyword of the wrong type is a one-line ``ConfigError`` naming it (``options`` a
    list, ``seed`` a string, a misspelt ``device``), never Python's own error from deep
    inside; ``model`` may name a shipped model (:func:`shipped_model`)."""
    import numbers

    from nerfels.errors import ConfigError
    from nerfels.methods import MethodContext
    from nerfels.render.device import check_device
    from nerfels.resources import model_file

    if options is not None and not isinstance(options, Mapping):
        raise ConfigError(f"options must be a mapping of option names to values, such as {{'iters': 100}}, "
                          f"got a {type(options).__name__}: {options!r:.80}")
    if options is not None and not all(isinstance(k, str) for k in options):
        raise ConfigError(f"options must be keyed by option names (strings), got keys {list(options)!r:.80}")
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ConfigError(f"seed must be an integer, got {seed!r:.80}")
    if not isinstance(features, str):
        raise ConfigError(f"features must be a preset name (a string such as 'sift'), got {features!r:.80}")
    if isinstance(keypoint_noise_px, bool) or not isinstance(keypoint_noise_px, numbers.Real):
        raise ConfigError(f"keypoint_noise_px must be a number of pixels, got {keypoint_noise_px!r:.80}")
    check_device(str(device), "device", here=False)  # the name; a method with a model checks it can be used
    return MethodContext(features=features, keypoint_noise_px=float(keypoint_noise_px),
                         model_path=None if model is None else model_file(model), seed=int(seed),
                         options=dict(options or {}), device=str(device))


@_keywords
def solve_pair(pair: "Pair", method: str = "nerfels", *, model: str | Path | None = None, features: str = "sift",
               options: Mapping[str, Any] | None = None, observers: "Sequence[Observer]" = (),
               seed: int = 0, device: str = "cpu", keypoint_noise_px: float = 0.0,
               initial_pose: "np.ndarray | None" = None, threads: int | None = 1) -> "PoseResult":
    """Estimate ``T_query_ref`` of ``pair`` with a registered method.

    Args:
        pair: from :func:`open_pair`.
        method: a registered method (:func:`available_methods`): ``nerfels`` (needs ``model``),
            ``planar``, ``colour``, ``pnp``, ``inerf``, ...
        model: the trained model file (``model.pt``) of a method that renders one, or a
            shipped model's name (``demo``, ``hololens-000``, ``7scenes-redkitchen``).
        features: the feature preset of the PnP stage (``sift``, ``disk``,
            ``aliked+lightglue``, ``gt``).
        options: method options, as ``nerfels solve --option KEY=VALUE`` takes them
            (``{"iters": 100}``; values may be strings or numbers).
        observers: objects with ``on_event(event)`` (``nerfels.solve.events.Observer``),
            given every event of every stage (``StageStart``, ``StepState``,
            ``StageEnd``); ``nerfels.Recorder`` keeps them (``save`` writes them as .npz).
        seed: the base seed (the pair's own seed derives from it and the frame names).
        device: where a method with a model evaluates its decoder (``cpu``, ``cuda``,
            ``cuda:N``).
        keypoint_noise_px: noise added to query keypoints (``gt`` features only).
        initial_pose: ``[4, 4]`` ``T_query_ref`` to start a refining method from
            instead of its PnP pose.
        threads: torch threads for the call (default 1, as ``nerfels solve --threads``:
            the same figures on every machine), the process's count put back after;
            None: torch's own setting, left as it is (every core by default; the final
            pose then depends on the machine's core count).

    Returns:
        A ``PoseResult``: ``status`` (``ok`` / ``failed`` with a ``reason``; never a NaN
        pose), ``T_query_ref``, ``T_query_ref_init`` (the PnP start), ``n_matches``,
        ``n_inliers``, ``seconds`` per stage, ``extras``.
    """
    from nerfels.pipeline import MethodSpec, prepare_pair

    spec = MethodSpec(method, context(model=model, features=features, options=options, seed=seed, device=device,
                                      keypoint_noise_px=keypoint_noise_px),
                      None if initial_pose is None else _pose(initial_pose))
    if threads is None:
        return prepare_pair(pair, spec).estimate(observers=observers)
    from nerfels.numerics import restore_threads, set_threads

    # torch loaded first (PnP alone never loads it): a torch that loaded during the call
    # would keep the call's count, and the process's could not be put back
    import torch  # noqa: F401

    before = set_threads(threads, "threads")
    try:
        return prepare_pair(pair, spec).estimate(observers=observers)
    finally:
        restore_threads(before)


def _pose(T: Any) -> "np.ndarray":
    import numpy as np

    from nerfels.errors import ConfigError

    try:
        T = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"initial_pose must be a [4, 4] array of numbers (T_query_ref), got {T!r:.80}") from None
    if T.shape != (4, 4):
        raise ConfigError(f"initial_pose must be a [4, 4] T_query_ref, got shape {T.shape}")
    if not np.isfinite(T).all():
        raise ConfigError(f"initial_pose must be finite, got {int((~np.isfinite(T)).sum())} NaN or infinite "
                          f"entries of 16")
    return T


@_keywords
def evaluate(dataset: str | Path, pairs: "str | Path | Sequence[PairRecord | tuple[str, str]]",
             method: str = "nerfels", out: str | Path = "runs/eval", *, model: str | Path | None = None,
             features: str = "sift", options: Mapping[str, Any] | None = None, seed: int = 0, device: str = "cpu",
             workers: int = 1, max_pairs: int | None = None, progress: bool = True, overwrite: bool = False,
             match_cache: str | Path | None = None, threads: int = 1) -> dict:
    """Run ``method`` over the pairs of a sequence or a collection, as ``nerfels eval``
    does, writing ``OUT/results.json`` (resumable), ``table.md`` and ``curves.png``.

    Args:
        dataset: a sequence folder or a collection of them.
        pairs: a pairs CSV (``nerfels pairs``) or ``(ref, query)`` tuples.
        method, model, features, options, seed, device: as for :func:`solve_pair`.
        out: the output folder (created).
        workers: processes to solve pairs in (1: this one).
        max_pairs: only the first ``max_pairs`` pairs.
        progress: show progress on stderr (``nerfels.progress``).
        overwrite: discard an existing ``results.json`` of a different run.
        match_cache: a folder caching each pair's matches across runs.
        threads: torch / OpenCV threads in each process solving pairs (default 1, as
            ``nerfels eval --threads``); this process's are put back after.

    Returns:
        The results dict (``nerfels.eval.harness.run_evaluation``): ``pairs`` (one
        record per pair: ``t_err_m``, ``r_err_deg``, ``status``, ...), ``summary``
        (medians, recall), ``config``.
    """
    from nerfels.eval import run_evaluation

    return run_evaluation(dataset, pairs, method, context(model=model, features=features, options=options, seed=seed,
                                                          device=device), out, workers=workers, max_pairs=max_pairs,
                          progress=progress, overwrite=overwrite, match_cache=match_cache,
                          threads_per_worker=threads)


@_keywords
def basin(pair: "Pair", method: str = "nerfels", *, model: str | Path | None = None, features: str = "sift",
          options: Mapping[str, Any] | None = None, config: "BasinConfig | None" = None, workers: int = 1,
          threads: int = 1, seed: int = 0, device: str = "cpu", start: str = "pnp",
          on_run: "Callable[[dict], Any] | None" = None) -> dict:
    """The convergence basin of ``pair``, as ``nerfels basin`` maps it (without its files).

    The pair is matched and solved by PnP once; ``method`` is then run to the end from
    every start of ``config``'s grid around the PnP pose (``start="gt"``: around the
    truth), on those matches; the ``nerfels`` method inverts and bakes its Nerfels once.

    Args:
        pair: from :func:`open_pair`, with a ground truth (convergence is judged on it).
        method, model, features, options, seed, device: as for :func:`solve_pair`.
        config: the grid (``nerfels.eval.basin.BasinConfig``; default 5 x 5, 3 starts a cell).
        workers: processes to solve the starts in: the first here, the others in
            ``workers`` spawned ones (``nerfels.eval.basin.solve_starts_in_workers``);
            the runs do not depend on it.
        threads: torch threads here and in each worker (default 1, as ``nerfels basin
            --threads``); this process's are put back after.
        on_run: called with the document so far (``complete`` false) after every run.

    Returns:
        The ``basin.json`` document (``nerfels.eval.basin.basin_document``): ``runs`` in
        start order, ``share_converged`` per cell, ``complete``.  Ctrl-C raises
        KeyboardInterrupt after the workers are stopped (``on_run`` has had every
        finished run).
    """
    import dataclasses

    from nerfels.errors import ConfigError
    from nerfels.eval.basin import (BasinConfig, StartSolver, basin_document, basin_starts, check_basin_options,
                                    map_starts)
    from nerfels.eval.pair_solver import _registering_module
    from nerfels.methods.memo import InversionMemo, PnPMemo
    from nerfels.numerics import restore_threads, set_threads
    from nerfels.pipeline import MethodSpec, start_pose

    config = BasinConfig() if config is None else config
    if pair.T_query_ref_gt is None:
        raise ConfigError(f"pair {pair.ref.name} -> {pair.query.name} has no ground-truth pose; a basin needs one")
    ctx = dataclasses.replace(context(model=model, features=features, options=options, seed=seed, device=device),
                              start=str(start), inversion_memo=InversionMemo())
    check_basin_options(ctx.options, "basin", "its config's grid, max_t_m and max_r_deg")
    before = set_threads(threads, "threads")
    try:
        spec = MethodSpec(method, ctx)
        memo = PnPMemo()
        T_centre = start_pose(pair, spec, memo=memo)
        about = {"ref": pair.ref.name, "query": pair.query.name, "features": features, "start": str(start),
                 "options": dict(ctx.options), "T_query_ref_gt": pair.T_query_ref_gt, "T_query_ref_start": T_centre,
                 "start_errors": dict(zip(("t_err_m", "r_err_deg"), pair.errors(T_centre)))}
        solver = StartSolver(method, dataclasses.replace(ctx, pnp_memo=memo), pair.ref, pair.query,
                             _registering_module(method) if workers != 1 else None)
        report = None if on_run is None else (
            lambda runs, record: on_run(basin_document(method, config, runs, False, **about)))
        runs = map_starts(basin_starts(T_centre, config), solver, pair.T_query_ref_gt, config, workers=workers,
                          threads=threads, on_run=report)
    finally:
        restore_threads(before)
    return basin_document(method, config, runs, True, **about)


@_keywords
def load_model(path: str | Path, device: str = "cpu") -> "NerfelModel":
    """The trained Nerfel model in ``path`` (``model.pt``, read without running any code
    in it), its decoder on ``device``: ``decoder``, ``codes [N, d_c]``,
    ``T_world_nerfel [N, 4, 4]``, ``config``, ``radius``."""
    from nerfels.train.checkpoint import load_model as _load_model

    return _load_model(path, device)


def available_methods() -> list[str]:
    """The registered method names, sorted (built-in and registered with :func:`register`).
    (Not named ``methods``: ``nerfels.methods`` is the package of the methods themselves.)"""
    from nerfels.methods import available_methods as _available

    return _available()


def register(name: str) -> Callable[[Callable[["MethodContext"], "Method"]], Callable[["MethodContext"], "Method"]]:
    """Decorator registering a ``MethodContext -> Method`` factory as method ``name``
    (then usable by :func:`solve_pair`, :func:`evaluate` and every command); a method is
    any object with ``estimate(ref, query, observers=()) -> PoseResult``."""
    from nerfels.methods import register as _register

    return _register(name)


@_keywords
def demo_scene(folder: str | Path = "runs/demo/scene", *, overwrite: bool = False) -> Path:
    """The folder of the demo scene: rendered from the shipped recipe
    (``assets/demo/recipe.json``) into ``folder`` the first time (a few seconds; its
    content digest checked), reused afterwards.  ``nerfels demo`` uses the same folder
    by default.  A non-empty ``folder`` that is not the demo scene is kept (an
    ``OutputExistsError``) unless ``overwrite=True``."""
    from nerfels.data.demo import demo_scene as _demo_scene

    return _demo_scene(folder, overwrite=overwrite)


@_keywords
def shipped_model(name: str = "demo") -> Path:
    """The file of a model shipped with the package: ``demo`` (the demo scene's),
    ``hololens-000``, ``7scenes-redkitchen`` (``nerfels.resources.shipped_models``)."""
    from nerfels.resources import shipped_model as _shipped_model

    return _shipped_model(name)


__all__ = ["open_pair", "solve_pair", "evaluate", "basin", "load_model", "available_methods", "register", "context",
           "demo_scene", "shipped_model"]
