"""The evaluation harness: run a registered method over every pair of a pairs file.

``run_evaluation`` opens a sequence, or the scenes of a collection
(``nerfels.data.collection``), runs ``get_method(name, context).estimate`` on each
reference/query pair (in this process, in ``workers`` spawned ones, or as Ray tasks on a
local instance or a cluster: ``nerfels.eval.ray_backend``), compares each
estimated ``T_query_ref`` with the ground truth ``inv(T_world_query) @ T_world_ref``,
and keeps ``OUT/results.json`` up to date:

- **strict JSON**, written atomically (temporary file + ``os.replace``) at most every
  ``save_every_s`` seconds and at the end, also when interrupted: the file always
  parses and holds every pair finished before its last save;
- **resumable**: pairs already in ``results.json`` with the same config are not rerun;
  a different config is refused (``ConfigError``) unless ``overwrite``;
- **deterministic**: each pair's randomness comes from ``pair_seed(seed, ref, query)``
  (``nerfels.data.pairs.pair_seed``: methods derive their generators from it, and the
  harness reseeds the global RNGs with it for each pair, ``numerics.global_rngs_seeded``,
  for any method that draws from those, and puts the caller's back after it), and records are ordered as in the pairs file,
  so ``workers=1`` and ``workers=N`` write the same file up to the ``seconds`` timings;
- **robust**: a method that returns ``failed`` or raises gives a failed record (error
  ``null``, the exception as ``reason``), never a dead run;
- **opt-in matches cache**: with ``match_cache=DIR`` the method's PnP stage reads and
  writes each pair's feature matches in ``DIR`` (``nerfels.methods.memo.PnPMemo`` with a folder), so runs
  of several methods on the same matches compute them once; results are identical to
  an uncached run up to timings, and each record says ``"match_cache": "hit"`` or
  ``"miss"``.  The cache is not part of the run's config.  Likewise ``inversion_cache=DIR``
  keeps the ``nerfels`` method's inverted Nerfels (``nerfels.eval.inversion_cache``): a
  later run on the same pairs and model with another refinement option inverts nothing.

Every backend solves a pair with the same code: a :class:`PairSolver` built from an
:class:`EvalSpec` (folders, formats, method and config, by value) opens each scene and
builds the method once per process, then evaluates pairs by key ``(scene, ref, query)``
(``scene`` None for a single sequence, whose records then have no ``scene`` key).  In a
collection the pair seed is that of the scene evaluated alone, so a scene's records
equal those of a run on that scene; ``--model`` may name each scene's model with
``{scene}`` (``runs/many/{scene}/model.pt``, as ``nerfels train-many`` writes them).

At the end it also writes ``OUT/table.md`` and ``OUT/curves.png``.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import multiprocessing.process
import os
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Iterator, Sequence

from nerfels.data.pairs import PairRecord, pair_seed, read_pairs_csv
from nerfels.errors import ConfigError, DatasetError, NerfelsError
from nerfels.eval.metrics import summarize
from nerfels.eval.report import RESULTS_NAME, errors_of, load_results, write_json_atomic, write_run_report
# the pair solver every backend shares (its names stay importable from here)
from nerfels.eval.pair_solver import (EvalSpec, PairKey, PairSolver, _context_from_config,  # noqa: F401
                                      _error_payload, _registering_module, raise_worker_error, solve_in_worker)
from nerfels.jsonio import dumps, jsonable
from nerfels.methods import MethodContext
from nerfels.numerics import restore_threads, set_threads

if TYPE_CHECKING:  # ray is imported only by the Ray backend, when a run asks for it
    from nerfels.eval.ray_backend import RayOptions

# What a record means, in every run's config (``results_schema``), so that a resume never
# keeps records whose ``ok`` the code no longer means (``_resume_records`` refuses them):
#   1 (no key): before the confidence test -- an ``ok`` PnP pose had passed RANSAC only;
#   2: ``ok`` also passed ``nerfels.pose.confidence``, and records carry ``confidence``.
# Bump it with a line here whenever a record's meaning changes.
RESULTS_SCHEMA = 2
RESULTS_SCHEMA_CHANGES = {1: "before the confidence test: its ok poses passed RANSAC only"}

OPTIONAL_CONFIG_KEYS = frozenset({"model_sha256", "device", "start", "start_sha256"})
"""Keys ``run_config`` writes only in some runs: known to this code even when absent from
its own config (with ``run_config``'s other keys, they are what it knows)."""

INFORMATIONAL_CONFIG_KEYS = ("nerfels_version",)
"""Config keys that never change a pair's result, listed in results.json beside the config
(``config_informational``, a top-level key: code before session 19 ignores it, so its
files still resume there).  A config key this code does not know (written by a newer
nerfels) is ignored on resume when the file lists it here, and refuses the resume,
naming it and the version that wrote it, when it does not: this code cannot tell whether
it changes the result (``_resume_records``).  A newer nerfels that adds a key only for
information lists it, and older code resumes its files."""


def run_config(method_name: str, context: MethodContext, format: str | None) -> dict:
    """The config a run is identified by (stored in ``results.json``, compared on resume):
    the method, the stored fields of its context (``MethodContext.to_dict``; the model's
    path resolved) and the sequence format.  Not the worker count nor ``max_pairs``: they
    do not change any pair's result.  The device only when it is not the CPU (an
    accelerator's arithmetic differs in the last bits, so a run there is another run;
    files written before there was a device stay resumable), the start
    (``MethodContext.start``) only when it is not ``pnp``, and for a start file the sha256
    of its bytes (``start_sha256``: a resume whose start file has changed is refused; a file
    written before the hash was recorded resumes unchecked, as before).  The model is
    identified by its content: ``model_sha256``, the sha256 of the model file's bytes
    (``model_path``, resolved, is kept for information), so a run resumes with the same
    model from another checkout or folder and is refused with another file under the same
    path (``_resume_records``); a ``{scene}`` template (a model per scene) is identified by
    its path alone, as are files written before the hash was recorded (schema 2 with
    ``model_path`` only: they resume where they did).  ``_context_from_config`` is
    its inverse.  ``results_schema`` (``RESULTS_SCHEMA``) is compared like the rest;
    ``nerfels_version`` (the code that last wrote the file) is not."""
    from nerfels._version import __version__
    from nerfels.methods.pnp import start_file_sha256

    ctx = context.to_dict()
    model = ctx.pop("model_path")
    model_sha = model_sha256(model)
    device = ctx.pop("device")
    start = ctx.pop("start")  # likewise only when not PnP's (a ground-truth start is another run)
    return {
        "method": method_name,
        "features": ctx.pop("features"),
        "keypoint_noise_px": float(ctx.pop("keypoint_noise_px")),
        "seed": int(ctx.pop("seed")),
        "model_path": str(Path(model).expanduser().resolve()) if model is not None else None,
        **({} if model_sha is None else {"model_sha256": model_sha}),
        "options": jsonable(ctx.pop("options")),
        "format": format,
        **ctx,  # a field MethodContext gains is stored too
        **({} if device == "cpu" else {"device": str(device)}),
        **({} if start == "pnp" else {"start": str(start)}),
        **({} if start in ("pnp", "gt") else {"start_sha256": start_file_sha256(start)}),
        "results_schema": RESULTS_SCHEMA,
        "nerfels_version": __version__,
    }


def model_sha256(path: str | Path | None) -> str | None:
    """The sha256 (hex) of the model file ``path`` (``run_config``'s ``model_sha256``), or
    None without a model, for a ``{scene}`` template or a path that is no readable file
    (the method's own load reports that one, naming the file)."""
    import hashlib

    from nerfels.eval.pair_solver import SCENE_PLACEHOLDER

    if path is None or SCENE_PLACEHOLDER in str(path):
        return None
    h = hashlib.sha256()
    try:
        with open(Path(path).expanduser(), "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    except OSError:
        return None
    return h.hexdigest()


# ---- worker processes ------------------------------------------------------------


@dataclass(frozen=True)
class PairWorker:
    """What one worker process holds: its solver, or the error that kept it from being
    built (handed back for every pair, so the main process raises it at once).

    Built by the pool's initializer (:meth:`start`); the pool's tasks reach it through
    ``_PROCESS_WORKER``, the one piece of process state, because ProcessPoolExecutor
    gives an initializer no other way to hand an object to the tasks.
    """

    solver: PairSolver | None = None
    error: tuple[bool, str, str] | None = None

    @classmethod
    def start(cls, spec: EvalSpec) -> "PairWorker":
        """Open the first scene and build the method now, so that a broken method fails
        the run at its first pair; an error is stored, not raised (a raising initializer
        breaks the whole pool with no message)."""
        try:
            solver = PairSolver(spec)
            solver.evaluator(spec.scenes[0][0])
            return cls(solver=solver)
        except BaseException as exc:  # noqa: BLE001 - handed back to the main process
            return cls(error=_error_payload(exc))

    def solve(self, key: PairKey) -> tuple[str, Any]:
        """``solve_in_worker``'s answer for ``key``, or the start-up error."""
        if self.error is not None:
            return "error", self.error
        return solve_in_worker(self.solver, key)


# This process's worker when it is one of the pool's (set by ``_init_worker`` only).
_PROCESS_WORKER: PairWorker | None = None

# The signals the main process handles: Ctrl-C, and SIGTERM / SIGHUP, which the
# console script turns into the same KeyboardInterrupt (nerfels.cli._signals).  It saves
# every finished pair and stops the workers, so the workers ignore them: a signal sent
# to the whole process group (a closed terminal, systemd, ``kill -- -PGID``) must not
# kill a worker first and turn the orderly stop into a broken pool.
_MAIN_PROCESS_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))


@contextlib.contextmanager
def _main_process_signals_blocked() -> Iterator[None]:
    """Block the main process's signals in this thread while the pool starts.

    A spawned process inherits the signal mask of the thread that starts it, so no
    signal can end a worker (default action) before ``_init_worker`` ignores them; the
    resource tracker multiprocessing starts here keeps SIGHUP blocked for good (it
    ignores SIGINT and SIGTERM itself).  Signals that arrive meanwhile reach this
    process when the block ends.
    """
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    before = signal.pthread_sigmask(signal.SIG_BLOCK, _MAIN_PROCESS_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, before)


def _ignore_main_process_signals() -> None:
    """In a worker: ignore the main process's signals (then unblock them, blocked since
    the spawn, so that processes a method starts get a clean mask), and exit as soon
    as the main process is gone: a worker deaf to SIGTERM must not outlive a main
    process that was killed outright (SIGKILL, out of memory)."""
    for signum in _MAIN_PROCESS_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _MAIN_PROCESS_SIGNALS)
    parent = multiprocessing.parent_process()
    if parent is not None:
        threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True, name="nerfels-parent-watch").start()


def _exit_with_parent(parent: multiprocessing.process.BaseProcess) -> None:
    parent.join()  # returns once the main process has exited (its end of the spawn pipe closed)
    os._exit(1)  # no cleanup to do: the main process held every finished pair


def _init_worker(spec: EvalSpec) -> None:
    """Spawned-process initializer, the worker's entry point: thread limits (before the
    method is built: N processes each with all cores' worth of threads would
    oversubscribe the CPU), the main process's signals ignored, then its
    :class:`PairWorker`."""
    global _PROCESS_WORKER
    set_threads(spec.threads, opencv=True)
    # Ctrl-C, SIGTERM and SIGHUP are the main process's to handle: it saves results and
    # stops the pool.
    _ignore_main_process_signals()
    _PROCESS_WORKER = PairWorker.start(spec)


def _worker_evaluate(key: PairKey) -> tuple[str, Any]:
    return _PROCESS_WORKER.solve(key)


def pool_results(items: Sequence[Any], task: Callable[[Any], tuple[str, Any]], workers: int,
                 initializer: Callable[..., None], initargs: tuple, broken: str,
                 order: Callable[[Any], Any] | None = None,
                 salvage: Callable[[Any, Any], None] | None = None) -> Iterator[tuple[Any, Any]]:
    """``task(item)`` for every item on ``workers`` spawned processes, each started by
    ``initializer(*initargs)`` (which calls ``_ignore_main_process_signals``): yields
    ``(item, payload)`` of each ``("ok", payload)`` answer as it finishes (those that
    finish together in ``order(item)`` order), raises a worker's ``("error", ...)``
    answer (``raise_worker_error``) and NerfelsError(``broken``) when a worker ended
    abruptly.  The pool of ``eval --workers`` and ``basin --workers``.

    Interrupted (a signal while it waits, the consumer closing it -- close it in a
    ``finally`` --, an error): the workers are killed at once (SIGKILL: they ignore the
    main process's signals, ``_MAIN_PROCESS_SIGNALS``, and have nothing to save), the
    queued items dropped and the processes waited for, none left behind.  Then every
    answer that finished but was not taken is handed to ``salvage(item, payload)``:
    those finished together and not yet yielded, the one the consumer was handling when
    it was interrupted, and those still in the pipe when the signal came (the pool's
    manager thread reads the pipe before it notices the killed workers, so joining it
    -- shutdown(wait=True) -- settles them)."""
    with _main_process_signals_blocked():  # the pool's queues start the resource tracker
        ex = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=initializer,
                                 initargs=initargs)
    futures: dict = {}
    taken: set = set()  # futures whose answer the consumer has taken (asked for the next after it)
    try:
        with _main_process_signals_blocked():  # spawn starts the workers inside submit
            futures = {ex.submit(task, item): item for item in items}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in (sorted(done, key=lambda f: order(futures[f])) if order is not None else done):
                try:
                    kind, payload = fut.result()
                except BrokenProcessPool:
                    raise NerfelsError(broken) from None
                if kind == "error":
                    raise_worker_error(payload)
                yield futures[fut], payload
                taken.add(fut)
    except BaseException:
        for proc in list((getattr(ex, "_processes", None) or {}).values()):  # no public terminate
            proc.kill()
        ex.shutdown(wait=True, cancel_futures=True)
        if salvage is not None:
            for fut, item in futures.items():
                if (fut not in taken and fut.done() and not fut.cancelled() and fut.exception() is None
                        and fut.result()[0] == "ok"):
                    salvage(item, fut.result()[1])
        raise
    ex.shutdown(wait=True)


def _run_parallel(keys: list[PairKey], workers: int, spec: EvalSpec, on_record) -> None:
    """Every pair on ``workers`` processes (``pool_results``), each record to
    ``on_record`` as it finishes; interrupted, every pair that finished is kept too (the
    record ``on_record`` was taking when interrupted is handed over again: it keys its
    records)."""
    results = pool_results(keys, _worker_evaluate, workers, _init_worker, (spec,),
                           broken="an evaluation worker process ended abruptly (killed, or out of memory?); the "
                                  "pairs finished before are kept in results.json: rerun the same command to resume",
                           salvage=lambda key, record: on_record(record))
    try:
        for _, record in results:
            on_record(record)
    finally:
        results.close()


# ---- the run -----------------------------------------------------------------------


def _as_pairs(pairs: str | Path | Iterable[PairRecord | tuple[str, str]]) -> tuple[list[PairKey], str | None]:
    """``(scene, ref, query)`` keys of the pairs (scene None without a scene column) and
    the pairs file's resolved path (None for pairs given in memory)."""
    if isinstance(pairs, (str, Path)):
        keys = [(p.scene, p.ref, p.query) for p in read_pairs_csv(pairs)]
        if not keys:
            raise DatasetError(Path(pairs), "no pairs after the header")
        return keys, str(Path(pairs).resolve())
    keys = []
    for p in pairs:
        keys.append((p.scene, p.ref, p.query) if isinstance(p, PairRecord) else (None, str(p[0]), str(p[1])))
    if len(set(keys)) != len(keys):
        raise ConfigError("pairs: a (ref, query) pair is listed twice")
    if not keys:
        raise ConfigError("pairs: no pairs to evaluate")
    return keys, None


def _open_scenes(dataset_path: str | Path, keys: list[PairKey], format: str | None, open_kwargs: dict,
                 source: str | None) -> tuple[dict, tuple, str]:
    """Open the sequence, or the scenes of a collection the pairs use: ``(sequences by
    scene, EvalSpec.scenes, the format for the run's config)``; DatasetError naming the
    pairs file when pairs and dataset disagree (a scene column for a single sequence, a
    scene the collection lacks, ...)."""
    from nerfels.data import open_sequence
    from nerfels.data.collection import find_collection

    where = Path(source) if source else Path(dataset_path)
    collection = find_collection(dataset_path, format) if Path(dataset_path).is_dir() else None
    with_scene = {k[0] is not None for k in keys}
    if collection is None:
        if True in with_scene:
            raise DatasetError(where, f"the pairs name scenes (first: {next(k[0] for k in keys if k[0])!r}) but "
                                      f"{dataset_path} is a single sequence: pass the collection's folder")
        seq = open_sequence(dataset_path, format=format, **open_kwargs)
        _check_names(seq, keys, source)
        return {None: seq}, ((None, str(Path(dataset_path).resolve()), seq.format),), seq.format
    if None in with_scene:
        raise DatasetError(where, f"{dataset_path} is a collection of {len(collection)} scenes, but the pairs have "
                                  "no scene column: make them with `nerfels pairs` on the collection")
    sequences, scenes = {}, []
    for name in dict.fromkeys(k[0] for k in keys):  # scenes in pairs-file order
        try:
            scene = collection[name]
        except DatasetError:
            raise DatasetError(where, f"scene {name!r} is not in the collection {collection.root} "
                                      f"(its scenes: {', '.join(collection.names[:3])}, ...)") from None
        sequences[name] = scene.open(**open_kwargs)
        scenes.append((name, str(scene.path.resolve()), scene.format))
    for name, seq in sequences.items():
        _check_names(seq, [k for k in keys if k[0] == name], source)
    return sequences, tuple(scenes), "+".join(sorted({fmt for _, _, fmt in scenes}))


def _check_names(seq, keys: list[PairKey], source: str | None) -> None:
    names = set(seq.names)
    for i, (scene, ref, query) in enumerate(keys):
        missing = [n for n in (ref, query) if n not in names]
        if missing:
            where = Path(source) if source else Path(str(seq.root))
            sample = ", ".join(seq.names[:3])
            in_scene = f"scene {scene}, " if scene is not None else ""
            raise DatasetError(
                where,
                f"pair {i + 1} ({in_scene}{ref}, {query}): no frame named {missing[0]!r} in {seq.root} "
                f"(its frames are named like {sample}, ...)",
            )


def _check_start_file_pairs(start: str, keys: Sequence[PairKey]) -> None:
    """A pose file's start (``MethodContext.start``) that holds none of the pairs to
    evaluate is one ConfigError before any pair (else every pair failed "not in the file"
    and the run exited 0): most likely the results of another pairs file or dataset.  A
    file holding some of them is used; its missing pairs fail with that reason."""
    from nerfels.methods.base import START_POSES
    from nerfels.methods.pnp import read_start_file

    if start in START_POSES:
        return
    sf = read_start_file(start)
    held = sf.poses.keys() | sf.failed.keys()
    if sf.matrix is not None or any((r, q) in held for _, r, q in keys):
        return
    e = f", e.g. {' -> '.join(min(held))}" if held else ""  # min: one example whatever the hash seed
    raise ConfigError(f"--start {start}: none of the {len(keys)} pairs to evaluate is in it (it holds "
                      f"{len(held)} pairs{e}): the results of another pairs file or dataset?")


def record_key(rec: dict) -> PairKey:
    """The ``(scene, ref, query)`` key of a ``results.json`` record."""
    return rec.get("scene"), rec["ref"], rec["query"]


def _make_dirs(path: Path) -> list[Path]:
    """``mkdir -p path``; returns the folders it created, deepest first."""
    missing = []
    p = path
    while not p.exists() and p.parent != p:
        missing.append(p)
        p = p.parent
    path.mkdir(parents=True, exist_ok=True)
    return missing


def _remove_empty_dirs(dirs: list[Path]) -> None:
    """Remove ``dirs`` (deepest first) while they are empty; never anything in them."""
    for d in dirs:
        try:
            d.rmdir()
        except OSError:  # not empty (something else wrote there) or already gone
            return


def _resume_records(path: Path, dataset: str, config: dict, all_keys: list[PairKey]) -> dict[PairKey, dict]:
    """Records of an earlier run in ``path`` to keep; ConfigError if that run differs."""
    old = load_results(path)
    # Compare as JSON would store them (tuples vs lists, int vs float seeds, ...).
    stored, now = old.get("config"), json.loads(dumps(config))
    schema = (stored or {}).get("results_schema", 1)
    if schema != now["results_schema"]:
        what = RESULTS_SCHEMA_CHANGES.get(schema, "by a newer nerfels" if isinstance(schema, int) and schema > 1
                                          else "of no known schema")
        raise ConfigError(
            f"{path}: its records were written by other code (results schema {schema!r}, {what}; this "
            f"nerfels writes schema {now['results_schema']}), so they are not resumed: pass --overwrite to "
            "redo them or choose another --out"
        )
    stored = stored or {}
    declared = old.get("config_informational")
    declared = set(declared) if isinstance(declared, list) and all(isinstance(k, str) for k in declared) else set()
    # declared informational: ignored only where this code does not know the key (a key it
    # knows is compared by its own rules, whatever a newer file says of it)
    declared -= set(now) | OPTIONAL_CONFIG_KEYS
    unknown = sorted(set(stored) - set(now) - OPTIONAL_CONFIG_KEYS - declared)
    if unknown:
        from nerfels._version import __version__

        said = ", ".join(f"{k!r} = {stored[k]!r:.60}" for k in unknown)
        raise ConfigError(
            f"{path}: its run was written by nerfels {stored.get('nerfels_version', '(unknown version)')} (this is "
            f"{__version__}) with config keys this nerfels does not know ({said}), which may change its result, so "
            "its records are not resumed: resume it with the nerfels that wrote it, pass --overwrite to redo the "
            "run with this one, or choose another --out"
        )
    if "start_sha256" in stored and stored.get("start") == now.get("start") \
            and stored["start_sha256"] != now.get("start_sha256"):
        raise ConfigError(
            f"{path}: its run started from {now.get('start')}, which has changed since (sha256 "
            f"{stored['start_sha256'][:12]}... then, {str(now.get('start_sha256'))[:12]}... now), so its records are not "
            "resumed: restore the file, pass --overwrite to redo the run from it, or choose another --out"
        )
    if stored.get("model_sha256") is not None and now.get("model_sha256") is not None \
            and stored["model_sha256"] != now["model_sha256"]:
        raise ConfigError(
            f"{path}: its run used the model {stored.get('model_path')} (sha256 {stored['model_sha256'][:12]}...); "
            f"the model now given, {now.get('model_path')}, is another file (sha256 {now['model_sha256'][:12]}...), "
            "so its records are not resumed: give that model, pass --overwrite to redo the run with this one, or "
            "choose another --out"
        )
    # a file written before start files were hashed has no start_sha256: resumed unchecked, as before
    ignore = set(INFORMATIONAL_CONFIG_KEYS) | declared | ({"start_sha256"} if "start_sha256" not in stored else set())
    if "model_sha256" in stored and "model_sha256" in now:
        ignore.add("model_path")  # the same bytes (checked above) from another checkout or folder
    elif "model_sha256" not in stored:
        ignore.add("model_sha256")  # written before models were hashed: the path decides, as it did
    differ = [k for k in sorted(set(now) | set(stored)) if k not in ignore and stored.get(k) != now.get(k)]
    if old.get("dataset") != dataset:
        differ.insert(0, "dataset")
    if differ:
        detail = "; ".join(
            f"{k}: stored {old.get('dataset') if k == 'dataset' else (stored or {}).get(k)!r}, "
            f"now {dataset if k == 'dataset' else now.get(k)!r}"
            for k in differ
        )
        raise ConfigError(
            f"{path}: holds results of a different run ({detail}); pass --overwrite to discard "
            f"them or choose another --out"
        )
    records = {record_key(r): r for r in old["pairs"]}
    unknown = sorted(set(records) - set(all_keys), key=str)
    if unknown:
        raise ConfigError(
            f"{path}: holds {len(unknown)} pairs that are not in the pairs file (first: "
            f"{unknown[0][1:] if unknown[0][0] is None else unknown[0]}); "
            "it was made with another pairs file: pass --overwrite or choose another --out"
        )
    return records


def run_evaluation(
    dataset_path: str | Path,
    pairs: str | Path | Sequence[PairRecord | tuple[str, str]],
    method_name: str,
    context: MethodContext,
    out_dir: str | Path,
    workers: int = 1,
    max_pairs: int | None = None,
    format: str | None = None,
    progress: bool = True,
    overwrite: bool = False,
    open_kwargs: dict | None = None,
    threads_per_worker: int = 1,
    save_every_s: float = 1.0,
    match_cache: str | Path | None = None,
    ray: "RayOptions | None" = None,
    inversion_cache: str | Path | None = None,
) -> dict:
    """Evaluate ``method_name`` on the pairs of a sequence or collection; return the results dict.

    Args:
        dataset_path: a sequence folder ``nerfels.data.open_sequence`` can read, or a
            collection of them (``nerfels.data.collection``).
        pairs: a pairs CSV (``ref,query,overlap,rot_deg,trans_m``, after ``scene`` for
            a collection), or PairRecords / ``(ref, query)`` tuples.
        method_name: a registered method (``nerfels.methods.available_methods()``).
        context: the method's context (features, keypoint noise, seed, model, options);
            in a collection ``{scene}`` in the model path names each scene's model.
        out_dir: where ``results.json``, ``table.md`` and ``curves.png`` go (created).
        workers: processes to run pairs in (1 = this process; >1 spawns them, each
            opening the sequence and building the method once).
        max_pairs: evaluate only the first ``max_pairs`` pairs of the file.
        format: the sequence format (None = detect); ``open_kwargs`` go to the reader.
        progress: show progress (a bar on a terminal, a few lines in a log: ``nerfels.progress``).
        overwrite: discard an existing ``results.json`` of a different config.
        threads_per_worker: torch / OpenCV threads per process, in every mode, so
            results do not depend on how many threads split a reduction.
        save_every_s: at most this long between saves of ``results.json``.
        match_cache: a folder caching each pair's feature matches across runs
            (``nerfels.methods.memo.PnPMemo`` with a folder); None (default) computes them every time.
            The method must have a PnP stage (ConfigError otherwise).
        inversion_cache: a folder keeping the ``nerfels`` method's inverted Nerfels
            across runs (``nerfels.eval.inversion_cache``); other methods ignore it.
        ray: run the pairs as Ray tasks (``nerfels.eval.ray_backend.RayOptions``: the
            cluster's address, resources per task, retries) instead of ``workers``.

    Returns:
        ``{"dataset", "pairs_file", "method", "features", "config", "complete",
        "pairs": [record, ...], "summary": summarize(...)}``, and for a collection
        ``"summary_by_scene": {scene: summarize(...)}``.  A record holds ``ref``,
        ``query`` (after ``scene`` in a collection), ``status`` (``ok``/``failed``),
        ``t_err_m`` and ``r_err_deg`` (None
        when failed), ``n_matches``, ``n_inliers``, ``seconds`` (the method's stages plus
        ``load_frames`` and ``total``), ``reason``, ``T_query_ref`` (4x4 list or None),
        ``extras``, ``confidence`` (the PnP stage's confidence criteria,
        ``PoseResult.confidence``, or None); also ``t_err_init_m`` / ``r_err_init_deg`` when the method reports
        an initial pose, ``traceback`` when it raised, and ``match_cache`` (``hit`` /
        ``miss``) when ``match_cache`` is given.
    """
    from nerfels.progress import progress as progress_bar

    if not isinstance(context, MethodContext):
        raise ConfigError(f"context must be a MethodContext, found {type(context).__name__}")
    if not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers must be an integer >= 1, found {workers!r}")
    if not isinstance(threads_per_worker, int) or threads_per_worker < 1:
        raise ConfigError(f"the threads per worker (--threads) must be an integer >= 1, found {threads_per_worker!r}")
    if max_pairs is not None and (not isinstance(max_pairs, int) or max_pairs < 1):
        raise ConfigError(f"max_pairs must be an integer >= 1, found {max_pairs!r}")
    open_kwargs = dict(open_kwargs or {})
    all_keys, pairs_file = _as_pairs(pairs)
    keys = all_keys[:max_pairs] if max_pairs is not None else all_keys
    _check_start_file_pairs(context.start, keys)
    sequences, scenes, run_format = _open_scenes(dataset_path, all_keys, format, open_kwargs, pairs_file)
    is_collection = None not in sequences
    dataset = str(Path(dataset_path).resolve())
    config = run_config(method_name, context, run_format)
    if open_kwargs:
        config["open_kwargs"] = jsonable(open_kwargs)
    spec = EvalSpec(scenes=scenes, open_kwargs=open_kwargs, method_name=method_name,
                    method_module=_registering_module(method_name), config=config, threads=threads_per_worker,
                    match_cache=None if match_cache is None else str(Path(match_cache).resolve()),
                    inversion_cache=None if inversion_cache is None else str(Path(inversion_cache).resolve()))

    # before any pair: a cache folder that is a file or cannot be written is one line
    if match_cache is not None:
        from nerfels.methods.memo import PnPMemo

        PnPMemo.check_root(match_cache)
    if inversion_cache is not None:
        from nerfels.eval.inversion_cache import InversionCache

        InversionCache.check_root(inversion_cache)
    out_dir = Path(out_dir)
    created = _make_dirs(out_dir)
    results_path = out_dir / RESULTS_NAME
    records: dict[PairKey, dict] = {}
    if results_path.exists() and not overwrite:
        records = _resume_records(results_path, dataset, config, all_keys)
    order = {k: i for i, k in enumerate(all_keys)}
    todo = [k for k in keys if k not in records]

    def snapshot() -> dict:
        recs = sorted(records.values(), key=lambda r: order[record_key(r)])
        res = {
            "dataset": dataset,
            "pairs_file": pairs_file,
            "method": method_name,
            "features": context.features,
            "config": config,
            "config_informational": list(INFORMATIONAL_CONFIG_KEYS),
            "complete": all(k in records for k in keys),
            "pairs": recs,
        }
        res["summary"] = summarize(*errors_of(res))
        if is_collection:
            res["summary_by_scene"] = {name: summarize(*errors_of(res, scene=name))
                                       for name in dict.fromkeys(r["scene"] for r in recs)}
        return res

    last_save = [time.monotonic()]
    unsaved = [0]  # records finished since the last save

    def save() -> None:
        write_json_atomic(results_path, snapshot())
        last_save[0] = time.monotonic()
        unsaved[0] = 0

    bar = None  # started once the method is built: a bad option is then one line, no progress before it
    n_failed = [sum(r["status"] != "ok" for r in records.values())]

    def on_record(rec: dict) -> None:
        records[record_key(rec)] = rec
        unsaved[0] += 1
        n_failed[0] += rec["status"] != "ok"
        bar.update(1)
        bar.set_postfix(failed=n_failed[0], refresh=False)
        if time.monotonic() - last_save[0] >= save_every_s:
            save()

    try:
        if todo and ray is None and workers == 1:
            solver = PairSolver(spec, sequences)
            solver.evaluator(todo[0][0])  # built before the limit, so that its imports are restored too
        bar = progress_bar(
            total=len(keys), initial=len(keys) - len(todo), disable=not progress,
            desc=f"{method_name} / {context.features}", unit="pair", dynamic_ncols=True,
        )
        if todo and ray is not None:
            from nerfels.eval.ray_backend import run_ray

            run_ray(todo, spec, ray, on_record)
        elif todo and workers == 1:
            before = set_threads(threads_per_worker, opencv=True)
            try:
                for k in todo:
                    on_record(solver.evaluate(k))
            finally:
                restore_threads(before)
        elif todo:
            _run_parallel(todo, min(workers, len(todo)), spec, on_record)
    except BaseException:
        if not unsaved[0] and not results_path.exists():
            # Failed or interrupted before any pair finished (a frame that cannot be
            # read, a method that cannot be built): leave no empty --out folder behind.
            _remove_empty_dirs(created)
        raise
    finally:
        if bar is not None:
            bar.close()
        # Whatever happened, the file on disk holds every finished pair.  Only if there
        # is one: a run that failed to start must not leave a file that then blocks a
        # corrected config.
        if unsaved[0]:
            save()
    save()
    results = snapshot()
    write_run_report(results, out_dir)
    return results
