"""PnP computed once per pair and settings: the stages an option change does not affect.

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
"""

from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict
from typing import TYPE_CHECKING, Any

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


__all__ = ["PnPMemo", "MemoPnP"]
