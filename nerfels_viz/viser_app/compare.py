"""Several methods on one pair, stepped in lockstep: the model behind the Compare tab.

Pure numpy, no viser.  ``CompareWorker`` solves the runs of
``nerfels.pipeline.prepare_compare`` (one set of matches, one start) one after the
other in a thread, each with its own ``worker.SolveWorker`` (a ``LiveRecorder`` per
run).  ``Lockstep`` turns their events into one step axis: **the iteration** of the
stage that moves the query pose (``refine``; ``dense``, ``inerf`` for those methods;
a Nerfel's inversion moves no pose and is not on it).  At iteration ``s`` each run
shows its latest emitted step at or before ``s`` -- a run that converged in 10 LM
iterations stays at its end while an Adam run goes on -- and a run without such steps
(``pnp``) its result's pose.

``RUN_COLOURS`` gives run ``j`` its colour (frustum, curves, the strip rows' band),
distinct from each other and from the scene's own cameras (``scene.COLOURS``).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.pipeline import PairRun
from nerfels_viz.viser_app.state import INVERSION, PatchView, Timeline
from nerfels_viz.viser_app.worker import SolveWorker

RUN_COLOURS = ((228, 26, 28), (0, 170, 190), (130, 70, 210), (150, 95, 40), (255, 110, 180), (20, 40, 150),
               (110, 130, 0), (90, 90, 90), (0, 120, 80), (180, 0, 90))
"""RGB of run ``j`` (``run_colour``); none is a scene camera's colour (``scene.COLOURS``)."""


def run_colour(j: int) -> tuple[int, int, int]:
    """The colour of the ``j``-th run (cycling past ``len(RUN_COLOURS)`` runs)."""
    return RUN_COLOURS[j % len(RUN_COLOURS)]


def css(rgb: tuple[int, int, int]) -> str:
    """``#rrggbb`` of an RGB triple."""
    return "#%02x%02x%02x" % tuple(int(c) for c in rgb)


class CompareWorker:
    """Solves ``runs`` (``{method: PairRun}``, in order) one after the other in a daemon
    thread, each in a ``SolveWorker`` of its own (``workers[method]``: its recorder,
    result, error, seconds).  ``stop()`` ends the running one at its next event and
    skips the rest."""

    def __init__(self, runs: dict[str, PairRun]):
        self.runs = dict(runs)
        self.workers = {m: SolveWorker(r) for m, r in self.runs.items()}
        self.current: str | None = None  # the method being solved
        self.seconds = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="nerfels-compare", daemon=True)

    def start(self) -> "CompareWorker":
        self._thread.start()
        return self

    def _run(self) -> None:
        t0 = time.perf_counter()
        try:
            for m, w in self.workers.items():
                if self._stop.is_set():
                    break
                self.current = m
                w.start()
                w.join()
        finally:
            self.current = None
            self.seconds = time.perf_counter() - t0

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def stop(self) -> None:
        """Stop the running solve at its next event and skip the runs after it."""
        self._stop.set()
        for w in self.workers.values():
            w.stop()

    def join(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def n_events(self) -> int:
        """Events so far over all runs (the poll's cue that something changed)."""
        return sum(len(w.recorder) for w in self.workers.values())


@dataclass(frozen=True, eq=False)
class RunState:
    """One run of a compare: its method, colour, timeline and (once done) result.

    Attributes:
        method: the registered method name.
        colour: RGB (``run_colour``).
        timeline: its events so far (``state.Timeline``).
        result: its ``PoseResult`` once solved, else None.
        error: the traceback's last line when it raised, else None.
        seconds: wall time of its solve (0 until it ran).
    """

    method: str
    colour: tuple[int, int, int]
    timeline: Timeline
    result: object | None = None
    error: str | None = None
    seconds: float = 0.0


class Lockstep:
    """Runs on one iteration axis (module docstring).

    Args:
        runs: the runs' states, in compare order.
        T_query_ref_start: ``[4, 4]`` the shared start (shown before a run has steps).
        T_query_ref_gt: ``[4, 4]`` ground truth, or None.
    """

    def __init__(self, runs: list[RunState], T_query_ref_start: np.ndarray | None = None,
                 T_query_ref_gt: np.ndarray | None = None):
        self.runs = {r.method: r for r in runs}
        self.T_start = None if T_query_ref_start is None else np.asarray(T_query_ref_start, np.float64)
        self.T_gt = None if T_query_ref_gt is None else np.asarray(T_query_ref_gt, np.float64)
        # per run: (iterations [n] ascending, global step indices [n]) of its pose stage
        self._axis = {}
        for m, r in self.runs.items():
            steps = [s for s in r.timeline.steps if s.stage != INVERSION]
            self._axis[m] = (np.array([s.step for s in steps], np.int64), np.array([s.index for s in steps], np.int64))

    @property
    def methods(self) -> list[str]:
        return list(self.runs)

    @property
    def last(self) -> int:
        """The last iteration any run reached (0 when none has steps yet)."""
        ends = [int(it[-1]) for it, _ in self._axis.values() if len(it)]
        return max(ends) if ends else 0

    def iterations(self, method: str) -> np.ndarray:
        """``[n]`` the iterations at which ``method`` emitted a pose-stage step."""
        return self._axis[method][0]

    def index_at(self, method: str, s: int) -> int | None:
        """Global step of ``method``'s timeline shown at iteration ``s``: its latest
        pose-stage step at or before ``s`` (None before its first or without any)."""
        it, idx = self._axis[method]
        j = int(np.searchsorted(it, s, side="right")) - 1
        return int(idx[j]) if j >= 0 else None

    def pose_at(self, method: str, s: int) -> np.ndarray | None:
        """``[4, 4]`` ``T_query_ref`` of ``method`` at iteration ``s``: its step's pose; a run
        without pose steps its result's pose once solved; else the shared start."""
        r = self.runs[method]
        k = self.index_at(method, s)
        if k is not None:
            return r.timeline.pose_at(k)
        if not len(self._axis[method][0]) and r.result is not None and r.result.T_query_ref is not None:
            return np.asarray(r.result.T_query_ref, np.float64)
        return self.T_start

    def patches_at(self, method: str, s: int) -> dict[int, PatchView]:
        """``{name: PatchView}`` of ``method`` at iteration ``s`` (``Timeline.patches_at``)."""
        k = self.index_at(method, s)
        return {} if k is None else self.runs[method].timeline.patches_at(k)

    def curve(self, method: str, term: str) -> tuple[np.ndarray, np.ndarray]:
        """(``[n]`` iterations, ``[n]`` float64 loss ``term``; NaN where absent) of ``method``."""
        r = self.runs[method]
        _, idx = self._axis[method]
        y = np.array([float(r.timeline.steps[k].event.losses.get(term, np.nan)) for k in idx], np.float64)
        return self._axis[method][0].astype(np.float64), y

    def error_curve(self, method: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(``[n]`` iterations, ``[n]`` translation errors m, ``[n]`` rotation errors deg), None
        without a ground truth; a solved run without pose steps (``pnp``) is one point at
        iteration 0, its result's pose."""
        if self.T_gt is None:
            return None
        it, idx = self._axis[method]
        res = self.runs[method].result
        if len(idx):
            T = np.stack([self.runs[method].timeline.pose_at(int(k)) for k in idx])
        elif res is not None and res.T_query_ref is not None:
            it, T = np.zeros(1, np.int64), np.asarray(res.T_query_ref, np.float64)[None]
        else:
            return np.zeros(0), np.zeros(0), np.zeros(0)
        t, r = pose_errors_np(T, self.T_gt[None])
        return it.astype(np.float64), np.atleast_1d(t), np.atleast_1d(r)

    def aligned(self, curves: dict[str, tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, list[np.ndarray]]:
        """(``[n]`` the union of the curves' iterations, one ``[n]`` series per curve): one x
        array for a uPlot chart.  Between and after its points a run keeps its latest value
        (what the lockstep shows there); NaN only before its first point."""
        xs = [x for x, _ in curves.values() if len(x)]
        x = np.unique(np.concatenate(xs)) if xs else np.zeros(0)
        out = []
        for xi, yi in curves.values():
            j = np.searchsorted(xi, x, side="right") - 1  # [n] the latest point at or before each x
            out.append(np.where(j >= 0, np.asarray(yi, np.float64)[np.maximum(j, 0)] if len(xi) else np.nan, np.nan))
        return x, out

    def final_errors(self) -> dict[str, tuple[float, float] | None]:
        """``{method: (t_err m, r_err deg)}`` of each solved run's returned pose (None
        without a ground truth, a result, or a pose)."""
        out = {}
        for m, r in self.runs.items():
            T = None if r.result is None else r.result.T_query_ref
            if T is None or self.T_gt is None:
                out[m] = None
            else:
                t, rr = pose_errors_np(np.asarray(T, np.float64), self.T_gt)
                out[m] = (float(t), float(rr))
        return out


__all__ = ["CompareWorker", "Lockstep", "RunState", "RUN_COLOURS", "run_colour", "css"]
