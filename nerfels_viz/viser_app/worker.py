"""Solve one pair in a worker thread, collecting its events for the app.

The app's GUI thread never runs the solver: ``SolveWorker(run).start()`` runs
``run.estimate`` (a ``nerfels.pipeline.PairRun``: the pair with its method built, from
PnP or from a dragged initial pose, ``MethodSpec.T_query_ref_init``) in a daemon
thread with a ``LiveRecorder`` attached (a ``nerfels.solve.events.Recorder`` that may
be read while it is being written), and the app polls ``worker.events()`` to refresh
its timeline.

``SolveWorker.stop()`` (the app calls it on close) ends a solve at its next event:
the recorder raises ``SolveStopped`` inside the solver's observer call, the worker
thread catches it and ends with ``stopped`` set, no result and no error.
"""

from __future__ import annotations

import threading
import time
import traceback
from typing import Any

from nerfels.pipeline import PairRun
from nerfels.solve.events import Recorder


class SolveStopped(Exception):
    """Raised by a stopped ``LiveRecorder`` inside the solver, to end the solve at its next event."""


class LiveRecorder(Recorder):
    """A ``Recorder`` whose events may be read (``snapshot``, ``since``) from another
    thread; once ``stop`` is set, the next event raises ``SolveStopped`` instead of being
    kept.  ``arrived`` is set at every event kept (a reader waits on it instead of
    polling, and clears it before reading).

    Args:
        wants: the heavy fields to keep (``Recorder``).
        stop: the event that stops the solve (default: a new one of its own; a basin
            shares its Stop among the recorders of all its starts).
    """

    def __init__(self, wants=("patches", "matches"), stop: threading.Event | None = None):
        super().__init__(wants=wants)
        self._lock = threading.Lock()
        self.stop = threading.Event() if stop is None else stop
        self.arrived = threading.Event()

    def on_event(self, event) -> None:
        if self.stop.is_set():
            raise SolveStopped("the solve was stopped")
        with self._lock:
            self.events.append(event)
        self.arrived.set()

    def snapshot(self) -> list:
        """A copy of the events so far."""
        with self._lock:
            return list(self.events)

    def since(self, n: int) -> list:
        """The events after the first ``n`` (a copy)."""
        with self._lock:
            return self.events[n:]

    def __len__(self) -> int:
        return len(self.events)


class SolveWorker:
    """Runs ``run.estimate`` (a ``nerfels.pipeline.PairRun``) in a daemon thread.

    Attributes (readable from any thread): ``recorder`` (``LiveRecorder``), ``result``
    (``PoseResult`` once done), ``error`` (the traceback text if it raised), ``seconds``
    (wall), ``cpu_seconds`` (the solve thread's CPU time), ``stopped`` (``stop()`` ended
    it before the solver returned).
    """

    def __init__(self, run: PairRun):
        self.run = run
        self.recorder = LiveRecorder()
        self.result: Any = None
        self.error: str | None = None
        self.seconds = 0.0
        self.cpu_seconds = 0.0  # the solve thread's own CPU seconds
        self.started = time.perf_counter()  # set again by start()
        self.stopped = False
        self._thread = threading.Thread(target=self._run, name="nerfels-solve", daemon=True)

    def start(self) -> "SolveWorker":
        self.started = time.perf_counter()
        self._thread.start()
        return self

    def _run(self) -> None:
        # No thread count set here: it is process-wide, set once by the viewer's start
        # (``ViewerApp``), and this thread's first parallel op picks it up.
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            self.result = self.run.estimate(observers=[self.recorder])
        except SolveStopped:
            self.stopped = True
        except Exception:  # reported in the GUI; the app keeps serving
            self.error = traceback.format_exc()
        finally:
            self.seconds = time.perf_counter() - t0
            self.cpu_seconds = time.thread_time() - c0
            self.recorder.arrived.set()  # a reader waiting for events sees the end at once

    def thread_cpu(self) -> float | None:
        """The solve thread's CPU seconds so far, read from another thread (None where the
        platform cannot: no ``time.pthread_getcpuclockid``, or the thread has ended)."""
        ident = self._thread.ident
        if ident is None or not self._thread.is_alive() or not hasattr(time, "pthread_getcpuclockid"):
            return None
        try:
            return time.clock_gettime(time.pthread_getcpuclockid(ident))
        except OSError:
            return None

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


__all__ = ["SolveWorker", "SolveStopped", "LiveRecorder"]
