"""The Python face of nerfels: open a pair, solve it, evaluate a method, load a model.

Everything here is also importable from ``nerfels`` itself (``nerfels.solve_pair``,
...), loaded on first use, so ``import nerfels`` stays cheap.  Run from the
repository's root, on the shipped demo (``assets/demo``)::

    import nerfels

    pair = nerfels.open_pair(nerfels.demo_scene(), "frame-000010", "frame-000018")
    result = nerfels.solve_pair(pair, method="nerfels", model="assets/demo/model.pt")
    print(result.status, pair.errors(result.T_query_ref_init), pair.errors(result.T_query_ref))

Each function is a thin layer over the modules that every command uses, so a pair
solved here is solved as ``nerfels solve`` solves it: :func:`solve_pair` builds a
``nerfels.pipeline.MethodSpec`` and runs ``nerfels.pipeline.prepare_pair``;
:func:`evaluate` is ``nerfels.eval.run_evaluation`` (``nerfels eval``); :func:`load_model`
is ``nerfels.train.checkpoint.load_model``; :func:`available_methods` and :func:`register` are the
method registry (``nerfels.methods``).  Errors are ``nerfels.errors.NerfelsError``
subclasses with one-line messages naming the file, field or value at fault.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

if TYPE_CHECKING:
    import numpy as np

    from nerfels.data.frame import Sequence as FrameSequence
    from nerfels.data.pairs import PairRecord
    from nerfels.methods.base import Method, MethodContext, PoseResult
    from nerfels.pipeline import Pair
    from nerfels.solve.events import Observer
    from nerfels.train.autodecoder import NerfelModel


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


def context(*, model: str | Path | None = None, features: str = "sift", options: Mapping[str, Any] | None = None,
            seed: int = 0, device: str = "cpu", keypoint_noise_px: float = 0.0) -> "MethodContext":
    """The ``MethodContext`` a method is built from (the keywords of :func:`solve_pair`)."""
    from nerfels.methods import MethodContext

    return MethodContext(features=features, keypoint_noise_px=float(keypoint_noise_px),
                         model_path=None if model is None else Path(model), seed=int(seed),
                         options=dict(options or {}), device=str(device))


def solve_pair(pair: "Pair", method: str = "nerfels", *, model: str | Path | None = None, features: str = "sift",
               options: Mapping[str, Any] | None = None, observers: "Sequence[Observer]" = (),
               seed: int = 0, device: str = "cpu", keypoint_noise_px: float = 0.0,
               initial_pose: "np.ndarray | None" = None) -> "PoseResult":
    """Estimate ``T_query_ref`` of ``pair`` with a registered method.

    Args:
        pair: from :func:`open_pair`.
        method: a registered method (:func:`available_methods`): ``nerfels`` (needs ``model``),
            ``planar``, ``colour``, ``pnp``, ``inerf``, ...
        model: the trained model file (``model.pt``) of a method that renders one.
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

    Returns:
        A ``PoseResult``: ``status`` (``ok`` / ``failed`` with a ``reason``; never a NaN
        pose), ``T_query_ref``, ``T_query_ref_init`` (the PnP start), ``n_matches``,
        ``n_inliers``, ``seconds`` per stage, ``extras``.
    """
    from nerfels.pipeline import MethodSpec, prepare_pair

    spec = MethodSpec(method, context(model=model, features=features, options=options, seed=seed, device=device,
                                      keypoint_noise_px=keypoint_noise_px),
                      None if initial_pose is None else _pose(initial_pose))
    return prepare_pair(pair, spec).estimate(observers=observers)


def _pose(T: Any) -> "np.ndarray":
    import numpy as np

    from nerfels.errors import ConfigError

    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ConfigError(f"initial_pose must be a finite [4, 4] T_query_ref, got shape {T.shape}")
    return T


def evaluate(dataset: str | Path, pairs: "str | Path | Sequence[PairRecord | tuple[str, str]]",
             method: str = "nerfels", out: str | Path = "runs/eval", *, model: str | Path | None = None,
             features: str = "sift", options: Mapping[str, Any] | None = None, seed: int = 0, device: str = "cpu",
             workers: int = 1, max_pairs: int | None = None, progress: bool = True, overwrite: bool = False,
             match_cache: str | Path | None = None) -> dict:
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

    Returns:
        The results dict (``nerfels.eval.harness.run_evaluation``): ``pairs`` (one
        record per pair: ``t_err_m``, ``r_err_deg``, ``status``, ...), ``summary``
        (medians, recall), ``config``.
    """
    from nerfels.eval import run_evaluation

    return run_evaluation(dataset, pairs, method, context(model=model, features=features, options=options, seed=seed,
                                                          device=device), out, workers=workers, max_pairs=max_pairs,
                          progress=progress, overwrite=overwrite, match_cache=match_cache)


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


def demo_scene(folder: str | Path = "runs/demo/scene") -> Path:
    """The folder of the demo scene: rendered from the shipped recipe
    (``assets/demo/recipe.json``) into ``folder`` the first time (a few seconds; its
    content digest checked), reused afterwards.  ``nerfels demo`` uses the same folder
    by default."""
    from nerfels.data.demo import demo_scene as _demo_scene

    return _demo_scene(folder)


def shipped_model(name: str = "demo") -> Path:
    """The file of a model shipped with the package: ``demo`` (the demo scene's),
    ``hololens-000``, ``7scenes-redkitchen`` (``nerfels.resources.shipped_models``)."""
    from nerfels.resources import shipped_model as _shipped_model

    return _shipped_model(name)


__all__ = ["open_pair", "solve_pair", "evaluate", "load_model", "available_methods", "register", "context",
           "demo_scene", "shipped_model"]
