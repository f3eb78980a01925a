"""One pair of a run solved by key, the same way by every backend of the evaluation harness.

A :class:`PairSolver` built from an :class:`EvalSpec` (folders, formats, method and config,
by value: picklable) opens each scene and builds the method once per process
(:class:`PairEvaluator`, from the run's config through :func:`_context_from_config`),
then evaluates pairs by key ``(scene, ref, query)``.  ``nerfels.eval.harness`` (this
process, worker processes) and ``nerfels.eval.ray_backend`` (Ray tasks) both run pairs
through it, so neither imports the other for it; :func:`solve_in_worker` /
:func:`raise_worker_error` carry a worker's error back to the main process and
:func:`lost_record` is the record of a pair whose process died.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from nerfels.data.pairs import pair_seed
from nerfels.errors import ConfigError, NerfelsError
from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose
from nerfels.jsonio import jsonable
from nerfels.methods import MethodContext, PoseResult, get_method
from nerfels.numerics import global_rngs_seeded

# Traceback lines kept in a record of a method that raised: enough to find the bug.
_TRACEBACK_LINES = 12




# In a collection's --model, the placeholder for each scene's name.
SCENE_PLACEHOLDER = "{scene}"

PairKey = tuple  # (scene: str | None, ref: str, query: str)


def scene_model_path(model_path: str | None, scene: str | None) -> str | None:
    """``model_path`` with ``{scene}`` replaced by the scene's name (unchanged without it)."""
    if model_path is None or scene is None:
        return model_path
    return model_path.replace(SCENE_PLACEHOLDER, scene)


def _context_from_config(config: dict, scene: str | None = None, model_file: str | None = None) -> MethodContext:
    """The method context of ``config`` (``run_config``) for one scene: every stored
    field of it, device included (``MethodContext.from_dict``); ``model_file`` replaces
    the model's path (a worker's local copy of it)."""
    from nerfels._config import stored_fields

    fields = {f.name for f in stored_fields(MethodContext)}
    stored = {k: v for k, v in config.items() if k in fields}
    stored["model_path"] = model_file or scene_model_path(config["model_path"], scene)
    return MethodContext.from_dict(stored)


class PairEvaluator:
    """One method on one sequence: evaluates pairs by name.  Built once per process (per
    model: the scenes of a collection sharing a model share the evaluator, passing their
    own ``sequence`` to :meth:`evaluate`)."""

    def __init__(self, sequence, method_name: str, context: MethodContext, match_cache: str | Path | None = None,
                 inversion_cache: str | Path | None = None):
        self.sequence = sequence
        self.context = context
        self.cache = None
        if inversion_cache is not None:  # a nerfels method's Nerfels through a memo backed by the folder
            from nerfels.eval.inversion_cache import InversionCache
            from nerfels.methods.memo import InversionMemo

            context = replace(context, inversion_memo=InversionMemo(store=InversionCache(inversion_cache)))
        if match_cache is not None:  # the method's matches through a memo kept on disk only
            from nerfels.methods.memo import PnPMemo

            # size 0: nothing kept in memory, so every solve runs (and times) its own PnP
            self.cache = PnPMemo(size=0, root=match_cache)
            context = replace(context, pnp_memo=self.cache)
        self.method = get_method(method_name, context)
        if self.cache is not None and not self.cache.n_wrapped:
            raise ConfigError(f"--match-cache: method {method_name!r} has no PnP feature-matching stage whose "
                              "matches could be cached")

    def evaluate(self, ref_name: str, query_name: str, sequence=None) -> dict:
        """The JSON record of one pair of ``sequence`` (default: the evaluator's; see
        ``run_evaluation`` for its keys)."""
        seq = self.sequence if sequence is None else sequence
        # each pair starts from its own seed, and the caller's generators are put back after
        # it (an in-process evaluation left them reseeded before session 20)
        with global_rngs_seeded(pair_seed(self.context.seed, ref_name, query_name)):
            return self._evaluate(seq, ref_name, query_name)

    def _evaluate(self, seq, ref_name: str, query_name: str) -> dict:
        t0 = time.perf_counter()
        # Frames that cannot be read are a dataset problem, not a method failure: raise.
        ref, query = seq[ref_name], seq[query_name]
        t_load = time.perf_counter() - t0
        tb = None
        t1 = time.perf_counter()
        if self.cache is not None:
            self.cache.last_hit = None
        try:
            result = self.method.estimate(ref, query)
            if not isinstance(result, PoseResult):
                raise TypeError(f"estimate returned {type(result).__name__}, expected PoseResult")
        except Exception as exc:  # a bug in the method must not kill a long run
            result = PoseResult.failed(f"{type(exc).__name__}: {exc}")
            tb = traceback.format_exc().strip().splitlines()[-_TRACEBACK_LINES:]
        t_total = time.perf_counter() - t1

        T_gt = relative_pose(ref.T_world_cam, query.T_world_cam)  # T_query_ref
        rec: dict[str, Any] = {"ref": ref_name, "query": query_name, "status": result.status}
        if result.status == "ok":
            t_err, r_err = pose_errors_np(result.T_query_ref, T_gt)
            rec.update(t_err_m=float(t_err), r_err_deg=float(r_err))
        else:
            rec.update(t_err_m=None, r_err_deg=None)
        rec.update(
            n_matches=int(result.n_matches),
            n_inliers=int(result.n_inliers),
            seconds=jsonable({**result.seconds, "load_frames": t_load, "total": t_total}),
            reason=result.reason,
        )
        if tb is not None:
            rec["traceback"] = tb
        if self.cache is not None and self.cache.last_hit is not None:
            rec["match_cache"] = "hit" if self.cache.last_hit else "miss"
        if result.T_query_ref_init is not None:
            t0_err, r0_err = pose_errors_np(result.T_query_ref_init, T_gt)
            rec.update(t_err_init_m=jsonable(t0_err), r_err_init_deg=jsonable(r0_err))
        rec["T_query_ref"] = jsonable(np.asarray(result.T_query_ref)) if result.T_query_ref is not None else None
        rec["extras"] = jsonable(result.extras)
        rec["confidence"] = jsonable(result.confidence)
        return rec


@dataclass(frozen=True)
class EvalSpec:
    """What any process needs to evaluate the pairs of one run, by value (picklable, and
    small: frames travel by path, models by path or through Ray's object store).

    Attributes:
        scenes: ``(scene, sequence folder, format)`` per scene the pairs use (scene None
            for a single sequence).
        open_kwargs: keyword arguments of ``open_sequence``.
        method_name: the registered method.
        method_module: ``(module, file)`` a fresh process must import for the method to
            be registered (``_registering_module``), or None.
        config: the run's config (``run_config``): the method's context.
        threads: torch / OpenCV threads per process.
        match_cache: the matches cache folder, or None.
        inversion_cache: the inverted Nerfels' folder, or None.
    """

    scenes: tuple[tuple[str | None, str, str], ...]
    open_kwargs: dict
    method_name: str
    method_module: tuple[str, str | None] | None
    config: dict
    threads: int
    match_cache: str | None = None
    inversion_cache: str | None = None

    def model_path(self, scene: str | None) -> str | None:
        """The model file of ``scene`` (``--model`` with ``{scene}`` replaced), or None."""
        return scene_model_path(self.config["model_path"], scene)


class PairSolver:
    """Evaluates the pairs of one run by key ``(scene, ref, query)``: the one code path of
    every backend (this process, worker processes, Ray tasks).

    Each scene's sequence is opened on first use (``sequences`` may pass ones already
    open) and the method is built once per model file, so a process pays for both once.
    ``local_model(path)`` maps a model file to the file to load (Ray workers: a local
    copy of the bytes from the object store); the identity by default.
    """

    def __init__(self, spec: EvalSpec, sequences: dict | None = None,
                 local_model: Callable[[str], str] | None = None):
        self.spec = spec
        self._folders = {scene: (folder, fmt) for scene, folder, fmt in spec.scenes}
        self._sequences = dict(sequences or {})
        self._evaluators: dict[str | None, PairEvaluator] = {}
        self._local_model = local_model

    def sequence(self, scene: str | None):
        if scene not in self._sequences:
            from nerfels.data import open_sequence

            folder, fmt = self._folders[scene]
            self._sequences[scene] = open_sequence(folder, format=fmt, **self.spec.open_kwargs)
        return self._sequences[scene]

    def evaluator(self, scene: str | None) -> PairEvaluator:
        model = self.spec.model_path(scene)
        if model not in self._evaluators:
            if self.spec.method_module is not None:
                _import_registering_module(self.spec.method_module)  # methods registered outside nerfels
            local = self._local_model(model) if (model is not None and self._local_model is not None) else None
            context = _context_from_config(self.spec.config, scene, local)
            self._evaluators[model] = PairEvaluator(self.sequence(scene), self.spec.method_name, context,
                                                    self.spec.match_cache, self.spec.inversion_cache)
        return self._evaluators[model]

    def evaluate(self, key: PairKey) -> dict:
        """The record of one pair (``run_evaluation`` lists its keys), with ``scene`` first
        for a pair of a collection."""
        scene, ref, query = key
        rec = self.evaluator(scene).evaluate(ref, query, self.sequence(scene))
        return rec if scene is None else {"scene": scene, **rec}


def lost_record(key: PairKey, reason: str) -> dict:
    """The failed record of a pair whose process died each time it ran it (killed, out of
    memory, node lost): the keys of a failed :meth:`PairEvaluator.evaluate` record."""
    scene, ref, query = key
    rec = {"ref": ref, "query": query, "status": "failed", "t_err_m": None, "r_err_deg": None, "n_matches": 0,
           "n_inliers": 0, "seconds": {}, "reason": reason, "T_query_ref": None, "extras": {},
           "confidence": None}
    return rec if scene is None else {"scene": scene, **rec}


def solve_in_worker(solver: PairSolver, key: PairKey) -> tuple[str, Any]:
    """``("ok", record)`` of one pair, or ``("error", payload)`` for an error that must
    stop the run (a frame that cannot be read, a method that cannot be built), for the
    main process to re-raise with ``raise_worker_error``."""
    try:
        return "ok", solver.evaluate(key)
    except Exception as exc:  # noqa: BLE001 - dataset errors; re-raised in the main process
        return "error", _error_payload(exc)


def _error_payload(exc: BaseException) -> tuple[bool, str, str]:
    """``(is a user error, message, traceback)``: a ``NerfelsError``'s own words (the line a
    serial run prints), any other error with its type."""
    user = isinstance(exc, NerfelsError)
    return (user, str(exc) if user else f"{type(exc).__name__}: {exc}", traceback.format_exc())


def raise_worker_error(payload: tuple[bool, str, str]) -> None:
    is_user_error, message, tb = payload
    if is_user_error:
        # Our own errors already say what to fix; the original type may not unpickle.
        raise NerfelsError(message)
    raise RuntimeError(f"evaluation worker failed: {message}\n--- worker traceback ---\n{tb}")


def _registering_module(method_name: str) -> tuple[str, str | None] | None:
    """``(module name, its file)`` a spawned worker must import for ``method_name`` to be
    registered, or None when nothing needs importing.

    Built-in methods register themselves on ``get_method``; methods registered by other
    code (a plugin, a test) live in the module that defined their factory.  The file is
    the fallback for modules not importable by name from a fresh process (pytest's
    importlib mode, a script's folder not on ``sys.path``).  ``__main__`` needs no
    import: spawn re-runs the main script in each worker.
    """
    from nerfels import methods

    if methods.is_builtin(method_name):
        return None
    name = getattr(methods.get_factory(method_name), "__module__", None)
    if name in (None, "__main__", "__mp_main__"):
        return None
    return name, getattr(sys.modules.get(name), "__file__", None)


def _import_registering_module(module: tuple[str, str | None]) -> None:
    name, file = module
    if name in sys.modules:
        return
    try:
        importlib.import_module(name)
        return
    except ModuleNotFoundError:
        if file is None:
            raise
    # Load the file under the same name, so that its factory registers as it did in the
    # main process.
    spec = importlib.util.spec_from_file_location(name, file)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load module {name!r} from {file}")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)


__all__ = ["EvalSpec", "PairEvaluator", "PairKey", "PairSolver", "SCENE_PLACEHOLDER", "lost_record",
           "raise_worker_error", "scene_model_path", "solve_in_worker"]
