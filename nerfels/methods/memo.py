"""Matches, PnP and the Nerfels computed once: the stages an option change does not affect.

A refining method's run is matches -> PnP -> refinement (``nerfels.methods.stages``).
While debugging a pair one changes the refinement's options (``solver``, ``weighting``,
``lambda_photo``, ``iters``) far more often than the features or PnP's own, and the
matches cost the most (learned presets: 10-30 s a pair on a CPU).

**Matches and PnP: one mechanism, the ``PnPMemo``.**  Handed to a method through
``MethodContext.pnp_memo``, it answers both of the initial-pose stage's computations
(``nerfels.methods.pnp.make_pnp_stage`` wraps the feature pipeline and the PnP stage in
it) and hands the same answer to every later method built with it whose stage would
compute the same thing:

    memo = PnPMemo()
    a = get_method("planar", MethodContext(features="gt", options={"solver": "adam"}, pnp_memo=memo))
    b = get_method("planar", MethodContext(features="gt", options={"solver": "lm"}, pnp_memo=memo))
    a.estimate(ref, query); b.estimate(ref, query)   # b matches nothing and runs no RANSAC
    memo.hits, memo.misses                           # PnP: (1, 1); matches: memo.match_hits, ...

Its uses: the viewer's runs (another solver, lambda or start), a recording's keypoints
being the solver's (``memo.matches``: the latest matches handed out, ``nerfels.pipeline
.prepare_pair(..., match_once=True)``), one set of matches for every start of ``nerfels
basin`` and every method of a compare, and, with ``root`` (a folder), matches kept on disk
across runs and processes (``nerfels eval --match-cache DIR``, ``nerfels diagnose``).

The keys are content digests, so a hit can never be another input's answer:

- **matches** (``match_key``): the format version, the preset's name and full frozen
  config (``dataclasses.asdict``: keypoint count, thresholds, ``keypoint_noise_px`` of
  ``gt``, weights folder, ...), the state of the random generator handed to ``match_pair``
  (the pair's seed), and per frame its name, image size and digests of the fields the
  preset reads (``FeaturePipeline.reads``): the colour image for the detectors (so
  ``--intrinsics`` or a resampled depth map reuse a pair's features), colour, depth,
  intrinsics and pose for ``gt``; all four for a pipeline that does not say.  A pipeline
  without a dataclass config (a caller's own matcher) is keyed by its identity in memory
  and never written to disk.
- **PnP** (``pnp_key``): the matches' key, the reference's depth and intrinsics (the
  lift), the query's intrinsics and size, ``PnPConfig``, ``LiftConfig`` and the base
  seed (the pair's RANSAC seed derives from it).

Another feature preset, keypoint noise, PnP or lift option, or other pixels miss and
compute afresh; a refinement option, a start or another method hit.  The memo wraps the
plain PnP stage, innermost, so a perturbed or given start (``PerturbedPnP``,
``FixedInitialPose``, the viewer's gizmo, a basin's starts) moves the reused PnP pose
exactly as it would a fresh one.  A reused PnP reports 0 seconds for the ``features`` and
``pnp`` stages (they did not run) and otherwise the same counts and extras; its pose
equals a fresh run's bit for bit, and after a reused match the generator is where the
real computation leaves it (``tests/methods/test_memo.py``).

On disk (``root``) each pair's matches are ``<root>/<key>.npz`` (arrays and a JSON meta,
read with ``allow_pickle=False``), written atomically (``nerfels.atomic``) so concurrent
workers cannot leave a torn file; an unreadable or foreign file is a miss and is
rewritten.  A file of the first layout, keyed on every frame field, still answers (it
is re-stored under its new key).  ``size`` bounds the pairs kept in memory (least
recently used dropped first); ``size=0`` keeps none (disk only: an evaluation, where a
pair is solved once and every solve times its own PnP).

**The Nerfels.**  An ``InversionMemo`` (``MethodContext.inversion_memo``) does the same
for the ``nerfels`` method's inversion and bake, which a new start (the gizmo, a basin
cell), a refinement option or a second query against the same reference does not
change: a Nerfel's code, texture and canonical pose depend only on its reference crop,
the inversion config (seed included), the up vector and the model.  Each Nerfel is kept
under ``nerfels.solve.inversion.inversion_key`` (content digests: the crop, the config,
the model by ``model_digest``, a SHA-256 of its state), the baked grids under
``bake_key`` (the model, the Nerfels' latents and poses, the bake config), so a hit can
never be another model's or another frame's.  A reused Nerfel is exactly the stored
result (``tests/methods/test_inversion_memo.py``: bit-identical codes, textures, poses
and final pose against a fresh run); its observers get a ``StageStart`` / ``StageEnd``
flagged ``reused`` (``nerfels.solve.inversion.reused_events``).  ``store`` (optional,
``nerfels.eval.inversion_cache.InversionCache``) backs it on disk across processes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import threading
import zipfile
from collections import OrderedDict
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from nerfels.atomic import atomic_write, check_writable_folder
from nerfels.data.frame import Frame
from nerfels.errors import ConfigError
from nerfels.features.base import FRAME_FIELDS, FeaturePipeline, Keypoints, PairMatches
from nerfels.jsonio import dumps, jsonable

if TYPE_CHECKING:
    from nerfels.methods.pnp import PnPMethod, PnPStages

# The on-disk layout's version: bump when the key or the file layout changes (old files then miss).
CACHE_VERSION = 1

_ARRAYS = ("ref_xy", "ref_scores", "ref_desc", "query_xy", "query_scores", "query_desc",
           "idx_ref", "idx_query", "scores")


def array_digest(a: np.ndarray | None) -> str:
    """Hex SHA-256 of an array's dtype, shape and bytes (``"none"`` for None)."""
    if a is None:
        return "none"
    a = np.ascontiguousarray(a)
    h = hashlib.sha256()
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def _frame_value(frame: Frame, name: str) -> np.ndarray | None:
    value = getattr(frame, name)
    if name in ("K", "T_world_cam") and value is not None:
        return np.asarray(value, np.float64)
    return value


def _frame_key(frame: Frame, reads: tuple[str, ...]) -> dict[str, Any]:
    key: dict[str, Any] = {"name": frame.name, "size": [int(frame.rgb.shape[1]), int(frame.rgb.shape[0])]}
    key.update({name: array_digest(_frame_value(frame, name)) for name in reads})
    return key


def _config_dict(pipeline: FeaturePipeline) -> Any:
    """The pipeline's config as JSON-ready data; None when it has no dataclass config
    (then its matches are keyed by the pipeline's identity)."""
    config = getattr(pipeline, "config", None)
    if config is None or not dataclasses.is_dataclass(config):
        return None
    return jsonable(dataclasses.asdict(config))


def _reads(pipeline: FeaturePipeline) -> tuple[str, ...]:
    reads = tuple(getattr(pipeline, "reads", FRAME_FIELDS))
    unknown = sorted(set(reads) - set(FRAME_FIELDS))
    if unknown:
        raise ConfigError(f"feature preset {getattr(pipeline, 'name', pipeline)!r}: reads unknown frame "
                          f"field(s) {', '.join(unknown)}; known: {', '.join(FRAME_FIELDS)}")
    return tuple(name for name in FRAME_FIELDS if name in reads)  # one order: one key


def _rng_state(rng: np.random.Generator) -> Any:
    # Big ints (PCG64's 128-bit state) as strings: JSON keeps them exactly either way,
    # but strings also survive tools that read numbers as doubles.
    def conv(v):
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
            return str(int(v))
        if isinstance(v, np.ndarray):
            return [conv(x) for x in v.tolist()]
        return v

    return conv(rng.bit_generator.state)


def _restore_rng(rng: np.random.Generator, state: Any) -> None:
    def conv(v):
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        if isinstance(v, str) and v.lstrip("-").isdigit():
            return int(v)
        return v

    rng.bit_generator.state = conv(state)


def _sha(payload: Any) -> str:
    return hashlib.sha256(dumps(payload, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def match_key(pipeline: FeaturePipeline, ref: Frame, query: Frame, rng: np.random.Generator,
              reads: tuple[str, ...] | None = None) -> str:
    """The key (hex SHA-256) of ``pipeline.match_pair(ref, query, rng)`` (module
    docstring); ``reads``: the frame fields digested (default the pipeline's ``reads``).
    A pipeline without a dataclass config is keyed by its identity (not for disk)."""
    config = _config_dict(pipeline)
    reads = _reads(pipeline) if reads is None else reads
    payload = {
        "version": CACHE_VERSION,
        "preset": getattr(pipeline, "name", type(pipeline).__qualname__),
        "config": config if config is not None else {"identity": id(pipeline)},
        "ref": _frame_key(ref, reads),
        "query": _frame_key(query, reads),
        "rng": _rng_state(rng),
    }
    return _sha(payload)


def pnp_key(stage: "PnPMethod", ref: Frame, query: Frame, matches_key: str) -> str:
    """The key of ``stage.solve(ref, query)`` given its matches' key (module docstring)."""
    return _sha({
        "matches": matches_key, "seed": int(stage.seed),
        "pnp": repr(stage.pnp_config), "lift": repr(stage.lift_config),
        "ref_depth": array_digest(ref.depth), "ref_K": array_digest(np.asarray(ref.K, np.float64)),
        "query_K": array_digest(np.asarray(query.K, np.float64)),
        "query_size": [int(query.width), int(query.height)],
    })


@dataclasses.dataclass(frozen=True, eq=False)
class _Matched:
    matches: PairMatches
    rng_after: Any
    owner: Any  # the pipeline, for an identity-keyed one (its id may not be reused while held)


def check_cache_root(what: str, root: str | Path, writable: bool = True) -> None:
    """ConfigError (``"<what> <root>: exists and is not a folder"``) when the cache folder
    ``root`` exists and is not a folder; with ``writable``, OSError naming it when it could
    not be created or written (``nerfels.atomic.check_writable_folder``): what a command
    checks before any pair (``PnPMemo.check_root``, ``InversionCache.check_root``)."""
    if Path(root).exists() and not Path(root).is_dir():
        raise ConfigError(f"{what} {root}: exists and is not a folder")
    if writable:
        check_writable_folder(root)


class PnPMemo:
    """Matches and PnP stage outputs by content key, in memory and optionally on disk
    (module docstring); thread-safe.

    Args:
        size: pairs-and-settings kept in memory (least recently used dropped first); 0:
            none (with ``root``: disk only).
        root: a folder the matches are kept in across processes (created on first
            write); None: memory only.

    Attributes:
        hits, misses: PnP solves answered from the memo / computed.
        match_hits, match_misses: matches answered (from memory or disk) / computed.
        disk_hits: of the match hits, those read from ``root``.
        last_hit: whether the latest matches came from the memo (None before any, or
            after the caller reset it).
        matches: the latest matches handed out (None before any).
        pipeline: the latest pipeline ``wrap`` made (None: no PnP stage was built on it);
            ``n_wrapped``: how many it made.
    """

    def __init__(self, size: int = 16, root: str | Path | None = None):
        if not isinstance(size, int) or isinstance(size, bool) or size < 0:
            raise ValueError(f"PnPMemo size must be an integer >= 0, got {size!r}")
        self.size = size
        self.root = None if root is None else Path(root)
        if self.root is not None:
            self.check_root(self.root, writable=False)
        self.hits = self.misses = 0
        self.match_hits = self.match_misses = self.disk_hits = 0
        self.last_hit: bool | None = None
        self.matches: PairMatches | None = None
        self.pipeline: MemoPipeline | None = None
        self.n_wrapped = 0
        self._matched: OrderedDict[str, _Matched] = OrderedDict()
        self._stages: OrderedDict[str, "PnPStages"] = OrderedDict()
        self._pending: dict[str, threading.Event] = {}  # PnP keys being computed now (``solve``)
        self._lock = threading.Lock()

    @staticmethod
    def check_root(root: str | Path, writable: bool = True) -> None:
        """:func:`check_cache_root` of a match cache folder."""
        check_cache_root("match cache", root, writable)

    # -- the two stages it answers --------------------------------------------------

    def wrap(self, pipeline: FeaturePipeline) -> "MemoPipeline":
        """The matcher stage (``nerfels.methods.stages.MatcherStage``): ``pipeline``'s
        matches through this memo."""
        wrapped = MemoPipeline(pipeline, self)
        with self._lock:
            self.pipeline = wrapped
            self.n_wrapped += 1
        return wrapped

    def wrap_stage(self, stage: "PnPMethod") -> "MemoPnP":
        """The initial-pose stage that answers ``stage.solve`` from this memo."""
        return MemoPnP(self, stage)

    def match(self, pipeline: FeaturePipeline, ref: Frame, query: Frame, rng: np.random.Generator) -> PairMatches:
        """``pipeline.match_pair(ref, query, rng)``, computed once per key; ``rng`` is
        left where the computation leaves it."""
        key = match_key(pipeline, ref, query, rng)
        keyed = _config_dict(pipeline) is not None
        legacy = None
        if keyed and self.root is not None and _reads(pipeline) != FRAME_FIELDS:
            legacy = match_key(pipeline, ref, query, rng, reads=FRAME_FIELDS)  # the first layout's key
        found = self._recall(key, pipeline, keyed, legacy)
        if found is None:
            matches = pipeline.match_pair(ref, query, rng)
            found = _Matched(matches, _rng_state(rng), None if keyed else pipeline)
            if keyed and self.root is not None:
                self.store(key, matches, found.rng_after)
            with self._lock:
                self.match_misses += 1
                self.last_hit = False
                self._remember(self._matched, key, found)
        else:
            _restore_rng(rng, found.rng_after)
        with self._lock:
            self.matches = found.matches
        return found.matches

    def solve(self, stage: "PnPMethod", ref: Frame, query: Frame) -> "PnPStages":
        """``stage.solve(ref, query)``, computed once per key; a reused output reports 0
        seconds for its stages.  A caller asking for a key another thread is computing waits
        for that result instead of computing it again (the viewer's truth line and a Run
        on one pair); if that computation raises, the waiter computes it itself."""
        from nerfels.data.pairs import pair_seed

        inner = stage.pipeline.pipeline if isinstance(stage.pipeline, MemoPipeline) else stage.pipeline
        rng = np.random.default_rng(pair_seed(stage.seed, ref.name, query.name))  # what solve matches with
        key = pnp_key(stage, ref, query, match_key(inner, ref, query, rng))
        while True:
            with self._lock:
                found = self._stages.get(key)
                if found is not None:
                    self._stages.move_to_end(key)
                    self.hits += 1
                    self.matches = found.matches
                    break
                pending = self._pending.get(key)
                if pending is None:  # this thread computes it
                    pending = self._pending[key] = threading.Event()
                    break
            pending.wait()  # another thread's: then recalled above (or computed here if it failed)
        if found is not None:
            return dataclasses.replace(found, seconds={k: 0.0 for k in found.seconds})
        # computed outside the lock: matching may take seconds, and other pairs may be asked meanwhile
        try:
            stages = stage.solve(ref, query)
            with self._lock:
                self.misses += 1
                self._remember(self._stages, key, stages)
        finally:
            with self._lock:
                del self._pending[key]
            pending.set()
        return stages

    # -- memory and disk ------------------------------------------------------------

    def _recall(self, key: str, pipeline: FeaturePipeline, keyed: bool, legacy: str | None) -> _Matched | None:
        with self._lock:
            found = self._matched.get(key)
            if found is not None and (keyed or found.owner is pipeline):
                self._matched.move_to_end(key)
                self.match_hits += 1
                self.last_hit = True
                return found
        if not keyed or self.root is None:
            return None
        loaded = self.load(key)
        if loaded is None and legacy is not None:
            # a file of the first layout, keyed on every frame field: the same matches
            loaded = self.load(legacy)
            if loaded is not None:
                self.store(key, *loaded)
        if loaded is None:
            return None
        found = _Matched(*loaded, None)
        with self._lock:
            self.match_hits += 1
            self.disk_hits += 1
            self.last_hit = True
            self._remember(self._matched, key, found)
        return found

    def _remember(self, table: OrderedDict, key: str, value: Any) -> None:  # under the lock
        if self.size == 0:
            return
        table[key] = value
        table.move_to_end(key)
        while len(table) > self.size:
            table.popitem(last=False)

    def path(self, key: str) -> Path:
        if self.root is None:
            raise ConfigError("PnPMemo.path: this memo has no folder (root)")
        return self.root / f"{key}.npz"

    def load(self, key: str) -> tuple[PairMatches, Any] | None:
        """``(matches, rng state after matching)`` stored under ``key`` in ``root``, or None."""
        p = self.path(key)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                a = {k: z[k] for k in _ARRAYS}
                meta = json.loads(str(z["meta"]))
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):  # torn or foreign: recompute
            return None
        if not isinstance(meta, dict) or meta.get("version") != CACHE_VERSION or meta.get("key") != key:
            return None
        m = PairMatches(
            kp_ref=Keypoints(a["ref_xy"], a["ref_scores"], a["ref_desc"]),
            kp_query=Keypoints(a["query_xy"], a["query_scores"], a["query_desc"]),
            idx_ref=a["idx_ref"], idx_query=a["idx_query"], scores=a["scores"],
        )
        return m, meta["rng_after"]

    def store(self, key: str, matches: PairMatches, rng_after: Any) -> Path:
        """Write ``matches`` under ``key`` in ``root`` atomically; returns the file."""
        self.root.mkdir(parents=True, exist_ok=True)
        meta = dumps({"version": CACHE_VERSION, "key": key, "rng_after": rng_after})
        arrays = {
            "ref_xy": matches.kp_ref.xy, "ref_scores": matches.kp_ref.scores, "ref_desc": matches.kp_ref.descriptors,
            "query_xy": matches.kp_query.xy, "query_scores": matches.kp_query.scores,
            "query_desc": matches.kp_query.descriptors,
            "idx_ref": matches.idx_ref, "idx_query": matches.idx_query, "scores": matches.scores,
        }
        with atomic_write(self.path(key), "wb") as f:
            np.savez(f, meta=np.array(meta), **{k: np.asarray(v) for k, v in arrays.items()})
        return self.path(key)

    def __len__(self) -> int:
        return len(self._stages)

    # -- across processes (``nerfels basin --workers``: the parent's matches and PnP) --

    def __getstate__(self) -> dict[str, Any]:
        """What a pickled copy keeps: the content-keyed matches and PnP outputs and the
        counters; not the lock, the latest wrapped pipeline (its detector may be a
        network), nor matches keyed by a pipeline's identity (meaningless elsewhere)."""
        with self._lock:
            state = dict(self.__dict__)
            state["_matched"] = OrderedDict((k, v) for k, v in self._matched.items() if v.owner is None)
            state["_stages"] = OrderedDict(self._stages)
        del state["_lock"]
        state["_pending"] = {}
        state["pipeline"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()


class MemoPipeline:
    """A ``FeaturePipeline`` whose ``match_pair`` goes through a ``PnPMemo``
    (``extract`` is not kept).  Made by ``PnPMemo.wrap``."""

    def __init__(self, pipeline: FeaturePipeline, memo: PnPMemo):
        self.pipeline, self.memo = pipeline, memo
        self.name = getattr(pipeline, "name", "features")
        self.reads = _reads(pipeline)

    @property
    def config(self):
        return getattr(self.pipeline, "config", None)

    def extract(self, frame: Frame) -> Keypoints:
        return self.pipeline.extract(frame)

    def match_pair(self, ref: Frame, query: Frame, rng: np.random.Generator) -> PairMatches:
        return self.memo.match(self.pipeline, ref, query, rng)


class MemoPnP:
    """An initial-pose stage (``stages.InitialPoseStage``): ``stage.solve`` through a
    ``PnPMemo``.  Composed by ``nerfels.methods.pnp.make_pnp_stage`` for
    ``MethodContext.pnp_memo``."""

    def __init__(self, memo: PnPMemo, stage: "PnPMethod"):
        self.memo, self.stage = memo, stage
        self.name = getattr(stage, "name", "pnp")

    @property
    def pnp_config(self):
        """The wrapped stage's ``PnPConfig`` (as a bare ``PnPMethod`` has it)."""
        return self.stage.pnp_config

    def solve(self, ref: Frame, query: Frame) -> "PnPStages":
        return self.memo.solve(self.stage, ref, query)


def model_digest(model: Any) -> str:
    """Hex SHA-256 of what a ``NerfelModel`` renders and reports with: its decoder's
    weights and buffers (``state_dict``, names, dtypes, shapes, bytes; a ``DeviceField``'s
    wrapped decoder), the training codes and textures, the radius and the training config
    (decoder, render settings, background).  Equal for the same file loaded twice, on any
    device; different for a model trained one step further."""
    from nerfels.solve.inversion import feed_digest

    h = hashlib.sha256()
    config = getattr(model, "config", None)
    to_dict = getattr(config, "to_dict", None)
    stored = to_dict() if callable(to_dict) else repr(config)
    if isinstance(stored, dict):
        # a field added after the shipped models (``DIGEST_OMITS_AT_DEFAULT``), at its
        # default, is left out: the digest of a model trained without it is unchanged
        defaults = {f.name: f.default for f in dataclasses.fields(config)}
        for name in getattr(type(config), "DIGEST_OMITS_AT_DEFAULT", ()):
            if name in stored and stored[name] == defaults.get(name, dataclasses.MISSING):
                del stored[name]
    h.update(json.dumps({"radius": float(model.radius), "config": stored}, sort_keys=True, default=repr).encode())
    decoder = getattr(model.decoder, "decoder", model.decoder)  # a DeviceField's own decoder
    for name, value in sorted(decoder.state_dict().items()):
        feed_digest(h, f"decoder.{name}", value)
    feed_digest(h, "codes", model.codes)
    feed_digest(h, "textures", getattr(model, "textures", None))
    return h.hexdigest()


def bake_key(model_digest: str, latents: Any,  # [P, d] tensor
             T_ref_nerfel: Any,  # [P, 4, 4] tensor
             config: Any) -> str:
    """Hex SHA-256 of what decides ``nerfels.solve.nerfel_patches.bake_nerfels``: the model,
    the Nerfels' latents and poses, the ``BakeConfig``."""
    from nerfels.solve.inversion import MEMO_VERSION, feed_digest

    h = hashlib.sha256()
    h.update(json.dumps({"version": MEMO_VERSION, "model": model_digest, "bake": repr(config)}).encode())
    feed_digest(h, "latents", latents)
    feed_digest(h, "T_ref_nerfel", T_ref_nerfel)
    return h.hexdigest()


class InversionMemo:
    """Inverted Nerfels and baked grids by content key (module docstring); thread-safe.

    Args:
        size: Nerfels kept in memory (least recently used dropped first; about 15 kB each
            for a textured ``32 x 32`` model), and ``size // 8`` bakes.
        store: an optional backing store with ``load(key) -> InversionResult | None`` and
            ``save(key, result)`` (``nerfels.eval.inversion_cache.InversionCache``):
            consulted on a memory miss, written on every new inversion.

    Attributes:
        hits, misses: Nerfels answered from the memo (memory or store) / inverted.
        store_hits: of the hits, those read from the store.
        bake_hits, bake_misses: bakes reused / computed.
    """

    def __init__(self, size: int = 512, store: Any = None):
        if not isinstance(size, int) or isinstance(size, bool) or size < 1:
            raise ValueError(f"InversionMemo size must be an integer >= 1, got {size!r}")
        self.size, self.store = size, store
        self.hits = self.misses = self.store_hits = 0
        self.bake_hits = self.bake_misses = 0
        self._entries: OrderedDict[str, Any] = OrderedDict()
        self._bakes: OrderedDict[str, Any] = OrderedDict()
        self._frames: OrderedDict[str, list] = OrderedDict()  # keypoints_key -> invert_keypoints' list
        self.frame_hits = 0
        self._digests: dict[int, tuple[Any, str]] = {}
        self._lock = threading.Lock()

    def digest(self, model: Any) -> str:
        """``model_digest(model)``, computed once per model object held by this memo."""
        with self._lock:
            known = self._digests.get(id(model))
            if known is not None and known[0] is model:
                return known[1]
        d = model_digest(model)
        with self._lock:
            self._digests[id(model)] = (model, d)  # holds the model: its id cannot be reused meanwhile
            while len(self._digests) > 4:
                self._digests.pop(next(iter(self._digests)))
        return d

    def bind(self, model: Any) -> "BoundInversionMemo":
        """The view ``invert_keypoints(..., memo=...)`` takes for ``model``."""
        return BoundInversionMemo(self, self.digest(model))

    def get(self, key: str):
        """The ``InversionResult`` stored under ``key`` (a copy, ``reused=True``), or None."""
        with self._lock:
            res = self._entries.get(key)
            if res is not None:
                self._entries.move_to_end(key)
                self.hits += 1
                return res.copy(reused=True)
        res = self.store.load(key) if self.store is not None else None
        if res is None:
            return None
        with self._lock:
            self.hits += 1
            self.store_hits += 1
            self._remember(self._entries, key, res, self.size)
        return res.copy(reused=True)

    def put(self, key: str, result: Any) -> None:
        """Keep a fresh inversion (a copy) under ``key``, and write it to the store."""
        kept = result.copy(reused=False)
        with self._lock:
            self.misses += 1
            self._remember(self._entries, key, kept, self.size)
        if self.store is not None:
            self.store.save(key, kept)

    def bake(self, key: str, compute: Callable[[], Any]) -> tuple[Any, bool]:
        """``(the bake under key, reused)``: ``compute()`` once per key (in memory only;
        a bake is a fraction of a second against the inversions' seconds)."""
        with self._lock:
            baked = self._bakes.get(key)
            if baked is not None:
                self._bakes.move_to_end(key)
                self.bake_hits += 1
                return baked, True
        baked = compute()
        with self._lock:
            self.bake_misses += 1
            self._remember(self._bakes, key, baked, max(1, self.size // 8))
        return baked, False

    def keypoints(self, key: str, compute: Callable[[], list]) -> tuple[list, bool]:
        """``(invert_keypoints' list, reused)`` for one reference frame's keypoints under
        ``keypoints_key``: ``compute()`` (``invert_keypoints`` with this memo, which keeps
        each Nerfel) once per key; a repeat returns copies of the same results flagged
        ``reused`` (and the same ValueErrors of skipped keypoints) without cutting the crops
        and hashing them again (≈0.1 s a pair of 6 Nerfels, docs/results.md §3.26).  In
        memory only, ``size // 8`` frames; each hit counts its Nerfels in ``hits``."""
        with self._lock:
            found = self._frames.get(key)
            if found is not None:
                self._frames.move_to_end(key)
                self.frame_hits += 1
                self.hits += sum(not isinstance(r, ValueError) for r in found)
                return [r if isinstance(r, ValueError) else r.copy(reused=True) for r in found], True
        out = compute()
        kept = [r if isinstance(r, ValueError) else r.copy(reused=False) for r in out]
        with self._lock:
            self._remember(self._frames, key, kept, max(1, self.size // 8))
        return out, False

    @staticmethod
    def _remember(table: OrderedDict, key: str, value: Any, size: int) -> None:
        table[key] = value
        table.move_to_end(key)
        while len(table) > size:
            table.popitem(last=False)

    def __len__(self) -> int:
        return len(self._entries)

    # -- across processes (``nerfels basin --workers``: the parent's Nerfels and bakes) --

    def __getstate__(self) -> dict[str, Any]:
        """What a pickled copy keeps: the Nerfels, the bakes, the keypoint lists, the store and the counters;
        not the lock nor the model digests (they hold this process's model objects, and
        a copy digests its own models once)."""
        with self._lock:
            state = dict(self.__dict__)
            state["_entries"], state["_bakes"] = OrderedDict(self._entries), OrderedDict(self._bakes)
            state["_frames"] = OrderedDict(self._frames)
        del state["_lock"]
        state["_digests"] = {}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()


def keypoints_key(model_digest: str, rgb: np.ndarray, depth: np.ndarray, camera: Any, keypoints_xy: np.ndarray,
                  keypoint_depths: np.ndarray, config: Any, up_cam: Any = None) -> str:
    """The hex SHA-256 of everything ``invert_keypoints(model, rgb, depth, camera,
    keypoints_xy, keypoint_depths, config, up_cam=up_cam, skip_unusable=True)`` depends
    on (``InversionMemo.keypoints``): the model's digest, the whole reference image and
    depth, the camera, the keypoints and their depths, the config and the up direction,
    and the inversion's ``MEMO_VERSION``."""
    from nerfels.solve.inversion import MEMO_VERSION, feed_digest

    h = hashlib.sha256()
    h.update(json.dumps({"version": MEMO_VERSION, "what": "keypoints", "model": str(model_digest),
                         "config": config.to_dict(), "camera": dataclasses.asdict(camera)}, sort_keys=True).encode())
    feed_digest(h, "rgb", np.asarray(rgb))
    feed_digest(h, "depth", np.asarray(depth))
    feed_digest(h, "xy", np.asarray(keypoints_xy, np.float64))
    feed_digest(h, "z", np.asarray(keypoint_depths, np.float64))
    feed_digest(h, "up_cam", None if up_cam is None else np.asarray(up_cam, np.float64).reshape(3))
    return h.hexdigest()


@dataclasses.dataclass(frozen=True, eq=False)
class BoundInversionMemo:
    """An ``InversionMemo`` for one model: what ``invert_keypoints`` calls."""

    memo: InversionMemo
    model_digest: str

    def get(self, key: str):
        return self.memo.get(key)

    def put(self, key: str, result: Any) -> None:
        self.memo.put(key, result)


__all__ = ["PnPMemo", "MemoPipeline", "MemoPnP", "match_key", "pnp_key", "array_digest", "CACHE_VERSION",
           "InversionMemo", "BoundInversionMemo", "model_digest", "bake_key", "keypoints_key"]
