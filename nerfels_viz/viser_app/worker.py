"""Solve one pair in a worker thread, collecting its events for the app.

The app's GUI thread never runs the solver: ``SolveWorker.start()`` runs
``method.estimate`` in a daemon thread with a ``LiveRecorder`` attached (a
``nerfels.solve.events.Recorder`` that may be read while it is being written), and
the app polls ``worker.events()`` to refresh its timeline.

A dragged initial pose (the app's transform gizmo) replaces the PnP pose of the
refining methods: every refining method (``planar``, ``colour``, ``nerfels``, ...)
gets its matches, inliers and initial pose from its ``pnp`` stage's ``solve``, so
``FixedInitialPose`` wraps that stage and returns the PnP stages with
``T_query_ref`` swapped for the given pose.  The solver then starts from it (the
Nerfels' query pixels are chosen at that pose too, as they would be at the PnP pose).
Methods without a ``pnp`` stage (``pnp`` itself) cannot take one: ConfigError.

``SolveWorker.stop()`` (the app calls it on close) ends a solve at its next event:
the recorder raises ``SolveStopped`` inside the solver's observer call, the worker
thread catches it and ends with ``stopped`` set, no result and no error.
"""

from __future__ import annotations

import threading
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from nerfels.errors import ConfigError
from nerfels.methods.pnp import InitialPoseOverride
from nerfels.solve.events import Recorder


class SolveStopped(Exception):
    """Raised by a stopped ``LiveRecorder`` inside the solver, to end the solve at its next event."""


class LiveRecorder(Recorder):
    """A ``Recorder`` whose events may be read (``snapshot``) from another thread;
    once ``stop`` is set, the next event raises ``SolveStopped`` instead of being kept."""

    def __init__(self, wants=("patches",)):
        super().__init__(wants=wants)
        self._lock = threading.Lock()
        self.stop = threading.Event()

    def on_event(self, event) -> None:
        if self.stop.is_set():
            raise SolveStopped("the solve was stopped")
        with self._lock:
            self.events.append(event)

    def snapshot(self) -> list:
        """A copy of the events so far."""
        with self._lock:
            return list(self.events)

    def __len__(self) -> int:
        return len(self.events)


class FixedInitialPose(InitialPoseOverride):
    """A ``pnp`` stage whose ``solve`` reports ``T_query_ref_init`` as its pose (module docstring)."""

    def __init__(self, pnp, T_query_ref_init: np.ndarray):  # [4, 4]
        T = np.asarray(T_query_ref_init, np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ConfigError(f"initial pose must be a finite [4, 4] matrix, got shape {T.shape}")
        super().__init__(pnp)
        self.T = T

    def initial_pose(self, stages) -> np.ndarray:
        return self.T.copy()


def build_method(method: str, features: str, options: dict | None, model_path: str | Path | None,
                 T_query_ref_init: np.ndarray | None = None, keypoint_noise_px: float = 0.0):
    """The registered ``method`` for one run, starting from ``T_query_ref_init`` when given;
    ``keypoint_noise_px`` perturbs the query keypoints of ``gt`` features."""
    from nerfels.methods import MethodContext, get_method

    context = MethodContext(features=features, model_path=Path(model_path) if model_path else None,
                            options=dict(options or {}), keypoint_noise_px=float(keypoint_noise_px))
    m = get_method(method, context)
    if T_query_ref_init is not None:
        if not hasattr(m, "pnp"):
            raise ConfigError(f"method {method!r} has no PnP stage to start from a dragged pose; "
                              "use a refining method (nerfels, planar, colour)")
        m.pnp = FixedInitialPose(m.pnp, T_query_ref_init)
    return m


class SolveWorker:
    """Runs ``method.estimate(ref, query)`` in a daemon thread.

    Attributes (readable from any thread): ``recorder`` (``LiveRecorder``), ``result``
    (``PoseResult`` once done), ``error`` (the traceback text if it raised), ``seconds``,
    ``stopped`` (``stop()`` ended it before the solver returned).
    """

    def __init__(self, method, ref, query, threads: int = 1):
        self.method, self.ref, self.query, self.threads = method, ref, query, int(threads)
        self.recorder = LiveRecorder()
        self.result: Any = None
        self.error: str | None = None
        self.seconds = 0.0
        self.stopped = False
        self._thread = threading.Thread(target=self._run, name="nerfels-solve", daemon=True)

    def start(self) -> "SolveWorker":
        self._thread.start()
        return self

    def _run(self) -> None:
        import torch

        t0 = time.perf_counter()
        try:
            torch.set_num_threads(self.threads)  # shared cores: one thread is faster (nerfels solve --threads)
            self.result = self.method.estimate(self.ref, self.query, observers=[self.recorder])
        except SolveStopped:
            self.stopped = True
        except Exception:  # reported in the GUI; the app keeps serving
            self.error = traceback.format_exc()
        finally:
            self.seconds = time.perf_counter() - t0

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def stop(self) -> None:
        """Ask the solve to end at its next event (returns at once; ``join`` to wait)."""
        self.recorder.stop.set()

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the solve; whether it finished."""
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def events(self) -> list:
        return self.recorder.snapshot()


__all__ = ["SolveWorker", "SolveStopped", "LiveRecorder", "FixedInitialPose", "build_method"]
