"""PnP and the Nerfels computed once: the stages an option change does not affect.

A refining method's run is matches -> PnP -> refinement (``nerfels.methods.stages``).
While debugging a pair one changes the refinement's options (``solver``, ``weighting``,
``lambda_photo``, ``iters``) far more often than the features or PnP's own, and the
matches cost the most (learned presets: 10-30 s a pair on a CPU).  A ``PnPMemo``
handed to a method through ``MethodContext.pnp_memo`` keeps the initial-pose stage's
output (``PnPStages``: matches, lifted points, PnP) and hands it back to every later
method built with the same memo whose PnP stage would compute the same thing:

    memo = PnPMemo()
    a = get_method("planar", MethodContext(features="gt", options={"solver": "adam"}, pnp_memo=memo))
    b = get_method("planar", MethodContext(features="gt", options={"solver": "lm"}, pnp_memo=memo))
    a.estimate(ref, query); b.estimate(ref, query)   # b matches nothing and runs no RANSAC
    memo.hits, memo.misses                           # (1, 1)

The key is everything that decides a ``PnPMethod.solve``: the pair's frame names, the
feature pipeline's name and frozen config (``keypoint_noise_px`` of ``gt`` included),
``PnPConfig``, ``LiftConfig`` and the base seed (the pair's RANSAC and noise seed
derive from it).  Another feature preset, keypoint noise or PnP option misses and
computes afresh; a pipeline without a config (a caller's own matcher) is keyed by
its identity, so it is never shared between builds.  A hit also checks that the
frames hold the same images, depth, intrinsics and poses as those it was computed on (the
memo is meant for one sequence; a reopened one with other content recomputes).

The memo wraps the plain PnP stage, innermost (``make_pnp_stage``), so a perturbed or
given start (``PerturbedPnP``, ``FixedInitialPose``, the viewer's gizmo, ``nerfels
basin``'s starts) moves the reused PnP pose exactly as it would a fresh one.  A reused
run reports 0 seconds for the ``features`` and ``pnp`` stages (they did not run) and
otherwise the same counts and extras; its pose equals a fresh run's bit for bit
(``tests/methods/test_memo.py``).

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
from collections import OrderedDict
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from nerfels.data.frame import Frame

if TYPE_CHECKING:
    from nerfels.methods.pnp import PnPMethod, PnPStages


def _config_key(obj: Any) -> Any:
    """A hashable stand-in for a frozen config: its repr (every field, floats exact)."""
    return None if obj is None else (type(obj).__qualname__, repr(obj))


def _pipeline_key(pipeline: Any) -> Any:
    """The feature pipeline's name and config, or its identity when it has no config."""
    config = getattr(pipeline, "config", None)
    if config is None or not dataclasses.is_dataclass(config):
        return ("id", id(pipeline))
    return (getattr(pipeline, "name", type(pipeline).__qualname__), _config_key(config))


def _same_frame(a: Frame, b: Frame) -> bool:
    """Whether two frames hold the same colour, depth, intrinsics and pose (the ``gt``
    preset matches with poses); identity is enough."""
    if a is b:
        return True
    return (a.name == b.name and np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
            and np.array_equal(np.asarray(a.K), np.asarray(b.K))
            and np.array_equal(np.asarray(a.T_world_cam), np.asarray(b.T_world_cam)))


@dataclasses.dataclass(frozen=True, eq=False)
class _Entry:
    ref: Frame
    query: Frame
    stages: "PnPStages"


class PnPMemo:
    """PnP stage outputs by pair and settings (module docstring); thread-safe.

    Args:
        size: pairs-and-settings kept (least recently used dropped first).

    Attributes:
        hits, misses: solves answered from the memo / computed.
    """

    def __init__(self, size: int = 16):
        if not isinstance(size, int) or size < 1:
            raise ValueError(f"PnPMemo size must be an integer >= 1, got {size!r}")
        self.size = size
        self.hits = 0
        self.misses = 0
        self._entries: OrderedDict[tuple, _Entry] = OrderedDict()
        self._lock = threading.Lock()

    def wrap(self, stage: "PnPMethod") -> "MemoPnP":
        """The initial-pose stage that answers ``stage.solve`` from this memo."""
        return MemoPnP(self, stage)

    def key(self, stage: "PnPMethod", ref: Frame, query: Frame) -> tuple:
        """What decides ``stage.solve(ref, query)`` (module docstring)."""
        return (ref.name, query.name, int(stage.seed), _pipeline_key(stage.pipeline),
                _config_key(stage.pnp_config), _config_key(stage.lift_config))

    def solve(self, stage: "PnPMethod", ref: Frame, query: Frame) -> "PnPStages":
        """``stage.solve(ref, query)``, computed once per key; a reused output reports
        0 seconds for its stages."""
        key = self.key(stage, ref, query)
        with self._lock:
            entry = self._entries.get(key)
            if entry is not None and _same_frame(entry.ref, ref) and _same_frame(entry.query, query):
                self._entries.move_to_end(key)
                self.hits += 1
                return dataclasses.replace(entry.stages, seconds={k: 0.0 for k in entry.stages.seconds})
        # computed outside the lock: matching may take seconds, and other pairs may be asked meanwhile
        stages = stage.solve(ref, query)
        with self._lock:
            self.misses += 1
            self._entries[key] = _Entry(ref, query, stages)
            self._entries.move_to_end(key)
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)
        return stages

    def __len__(self) -> int:
        return len(self._entries)


class MemoPnP:
    """An initial-pose stage (``stages.InitialPoseStage``): ``stage.solve`` through a
    ``PnPMemo``.  Composed by ``nerfels.methods.pnp.make_pnp_stage`` for
    ``MethodContext.pnp_memo``."""

    def __init__(self, memo: PnPMemo, stage: "PnPMethod"):
        self.memo, self.stage = memo, stage
        self.name = getattr(stage, "name", "pnp")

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
    h.update(json.dumps({"radius": float(model.radius), "config": to_dict() if callable(to_dict) else repr(config)},
                        sort_keys=True, default=repr).encode())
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

    @staticmethod
    def _remember(table: OrderedDict, key: str, value: Any, size: int) -> None:
        table[key] = value
        table.move_to_end(key)
        while len(table) > size:
            table.popitem(last=False)

    def __len__(self) -> int:
        return len(self._entries)


@dataclasses.dataclass(frozen=True, eq=False)
class BoundInversionMemo:
    """An ``InversionMemo`` for one model: what ``invert_keypoints`` calls."""

    memo: InversionMemo
    model_digest: str

    def get(self, key: str):
        return self.memo.get(key)

    def put(self, key: str, result: Any) -> None:
        self.memo.put(key, result)


__all__ = ["PnPMemo", "MemoPnP", "InversionMemo", "BoundInversionMemo", "model_digest", "bake_key"]
