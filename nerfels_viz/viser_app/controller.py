"""The viser app's controller: it owns the shown pair, the timeline and the solve.

``Controller`` holds one ``state.Timeline`` (the events of a loaded history or of the
running solve, over one global step index) and the selected step, and tells the
``scene.Scene`` and every panel (``panels.PANELS``) when either changes: a new
timeline (``Panel.on_timeline``) or a new step (``Scene.show_step``,
``Panel.on_step``, in one ``server.atomic()`` batch).  A solve runs in a
``worker.SolveWorker`` thread; a poll thread adds its new events to the timeline
(``Timeline.extend``: the cost of a look is the new events, not all of them), so the
page keeps answering while the solver works.  One solve at a time: every client
shares the controller, and a client pressing **Run** (or changing the pair) while a
solve runs is told so in a notification of its own (``SolveBusy``), the status line
keeps showing the running solve.

**Live updates at the rate a person can see.**  The poll thread wakes at a solve's
first event (``LiveRecorder.arrived``: the first inversion step is shown as soon as it
is emitted) and then redraws the latest step at most every ``LIVE_MIN_S`` seconds and
at most ``LIVE_SHARE`` of the time: after a redraw that took ``c`` CPU seconds the
next waits ``max(LIVE_MIN_S, c / LIVE_SHARE)`` seconds and until the solve thread has
had ``c / LIVE_SOLVER_SHARE`` CPU seconds more (so on a loaded machine, where the solver
gets a fraction of a core, the redraws still cost at most that share of its work) (the images of every panel, their PNG
and JPEG encoding and the websocket messages are the cost, and they hold Python's
lock the solver needs too).  The steps in between are on the timeline and the slider
all the same; the last step is always drawn when the solve ends.  The status line
says the stage running, the iteration and the seconds of the stages done, and at
the end every stage's seconds.

**Stop** (``stop_solve``: the controls' Stop button) ends the solve at its next event
and every panel's own long loop (``Panel.stop_work``: the basin's starts, a compare's
runs), each within a step of its solver.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from typing import Any

import numpy as np

from nerfels.data.frame import Sequence
from nerfels.errors import ConfigError, DatasetError
from nerfels.geometry.numpy_ops import invert_pose
from nerfels.methods.memo import InversionMemo, PnPMemo
from nerfels.methods.stages import RefinementCapture
from nerfels.pipeline import MethodSpec, Pair, open_pair, prepare_pair
from nerfels.pose.confidence import describe_confidence
from nerfels.solve.events import Recorder
from nerfels_viz.viser_app.inputs import SolveBusy, check_keypoint_noise, parse_options  # noqa: F401 (their old home)
from nerfels_viz.viser_app.panels import PANELS
from nerfels_viz.viser_app.panels.options import gui_options
from nerfels_viz.viser_app.scene import Scene
from nerfels_viz.viser_app.state import Timeline
from nerfels_viz.viser_app.worker import SolveWorker

POLL_S = 0.25  # seconds between looks for a new solve or a solve's end when no event arrives
LIVE_MIN_S = 0.1  # at most 10 live redraws a second (module docstring)
LIVE_SHARE = 0.1  # and at most this share of the poll thread's time spent redrawing
LIVE_SOLVER_SHARE = 0.25  # and at most this share of the solve thread's CPU seconds since the last
CLOSE_WAIT_S = 120.0  # the bound on waiting for the app's own threads at a close (see ``stop``)


class Coalescer:
    """Runs a client's GUI callbacks one at a time per GUI element, latest first, at a
    bounded rate, so a client flooding one element (1000 slider moves a second) costs a
    redraw now and then, not a queue of thousands, and another client's **Run** is not
    starved.

    ``submit(key, fn)`` keeps ``fn`` as the element's latest request; when no call of
    that element is in flight, the calling thread runs it now, then, while requests
    arrived meanwhile, the latest of them only, each after ``max(min_interval, c /
    share)`` seconds where ``c`` is the CPU time the previous call took.  Requests in
    between are dropped: GUI callbacks read their element's current value, so the
    latest is what the person (or client) asked for last.  Returns whether ``fn`` ran in
    this call (False: left to the call in flight).
    """

    def __init__(self, min_interval: float = 0.05, share: float = 0.25):
        self.min_interval, self.share = float(min_interval), float(share)
        self._lock = threading.Lock()
        self._pending: dict[Any, Any] = {}
        self._running: set = set()
        self.calls = 0  # callbacks run (tests, the flood benchmark)
        self.dropped = 0  # requests replaced by a later one before they ran

    def submit(self, key, fn) -> bool:
        with self._lock:
            if key in self._pending:
                self.dropped += 1
            self._pending[key] = fn
            if key in self._running:
                return False
            self._running.add(key)
        next_at = 0.0
        try:
            while True:
                wait = next_at - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                with self._lock:
                    fn = self._pending.pop(key, None)
                    if fn is None:
                        self._running.discard(key)
                        return True
                    self.calls += 1
                c0 = time.thread_time()
                try:
                    fn()
                finally:
                    next_at = time.monotonic() + max(self.min_interval, (time.thread_time() - c0) / self.share)
        except BaseException:
            with self._lock:
                self._running.discard(key)
            raise


def stage_line(seconds: dict[str, float]) -> str:
    """``features 0.25 s, pnp 0.01 s, ...``: a run's seconds per stage, in their order
    (the non-finite left out)."""
    return ", ".join(f"{k} {float(v):.2f} s" for k, v in seconds.items()
                     if v is not None and np.isfinite(float(v)))


def live_status(head: str, tl: Timeline, elapsed: float) -> str:
    """The status line of a running solve: ``head``, the seconds since Run, the stage
    running and its iteration, and the seconds of the stages done (the PnP stage's from
    its ``PnPMatches``, the others' ``tl.stage_seconds``)."""
    started = [k for k in tl.stage_starts if k not in tl.results]
    if len(tl):
        s = tl.steps[-1]
        now = s.stage + (f" of Nerfel {s.nerfel}" if s.nerfel is not None else "") + f", iteration {s.step}"
    elif started:
        now = started[-1].replace("/", " of Nerfel ")
    else:
        now = "matching and PnP"
    m = getattr(tl, "matches", None)  # the PnP stage's seconds (features, pnp) ride on its matches
    seconds = dict((m.result.get("seconds") or {}) if m is not None else {})
    seconds.update(tl.stage_seconds)
    done = stage_line(seconds)
    return f"{head}: {elapsed:.1f} s, {now}" + (f"; done: {done}" if done else "")


class Controller:
    """The pair, timeline and solve of one server, and the scene and panels that show them.

    Args:
        server: the viser server (configured; its GUI and scene are filled here).
        seq: the sequence pairs are taken from.
        defaults: the GUI's defaults for a run (method, features, options, noise, model).
        methods, features: the names the method and feature dropdowns offer.
        pairs: the pairs CSV's rows for the pair dropdown (``nerfels.data.pairs``).
        radius: the Nerfel sphere radius (the model's), or None.
        tsne: ``[N, 2]`` the model's code t-SNE, or None.

    Nothing runs until ``start()``; ``stop()`` ends a running solve (at its next event)
    and the controller's threads.
    """

    def __init__(self, server, seq: Sequence, defaults: MethodSpec, methods: list[str], features: list[str],
                 pairs: list | None = None, radius: float | None = None, tsne: np.ndarray | None = None):
        self.server, self.seq, self.defaults = server, seq, defaults
        self.methods, self.features, self.pairs = methods, features, list(pairs or [])
        self.tsne = tsne
        self._lock = threading.RLock()
        self._closed = threading.Event()
        self.pair: Pair | None = None
        self.timeline = Timeline([])
        self.worker: SolveWorker | None = None
        self.result = None
        self.drag_pose: np.ndarray | None = None  # [4, 4] T_ref_query of the gizmo once dragged
        # every run's matches and PnP, reused by later runs whose PnP settings agree (a
        # changed solver, lambda or start refines again only; panels.options)
        self.memo = PnPMemo()
        # every run's inverted Nerfels and bake, reused by later runs on the same reference
        # crops and model (a new start, a changed refinement option, a basin cell)
        self.inversion_memo = InversionMemo()
        self._seen = 0  # events shown of the running solve; -1: a new solve, -2: finished and shown
        self._fed = 0  # events of the running solve added to the timeline
        self._wake = threading.Event()  # a new solve: the poll thread looks at once
        self.live_redraws = 0  # live redraws of the latest solve (``nerfels bench view``)
        self.coalescer = Coalescer()  # the clients' GUI callbacks (``guarded``)
        self.first_shown: float | None = None  # perf_counter when its first step was shown
        self.scene = Scene(server, radius, on_drag=self._dragged)
        self.gui: dict[str, Any] = {}
        self.dock = server.gui.add_panel()  # strips, plots and codes: tabs docked left, beside the 3D view
        self.panels = [make(self) for make in PANELS]
        self.dock.dock_left()
        self.dock.set_width(360)
        self._threads = [threading.Thread(target=self._poll_loop, name="nerfels-view-poll", daemon=True)] + [
            threading.Thread(target=p.loop, args=(self._closed,), name=f"nerfels-view-{type(p).__name__}",
                             daemon=True) for p in self.panels if p.loop is not None]

    # -- what is shown ------------------------------------------------------------------

    @property
    def nodes(self) -> dict[str, Any]:
        """The scene's nodes by name (``scene.SCENE_NODES``)."""
        return self.scene.nodes

    @property
    def radius(self) -> float | None:
        return self.scene.radius

    @property
    def ref(self):
        return None if self.pair is None else self.pair.ref

    @property
    def query(self):
        return None if self.pair is None else self.pair.query

    @property
    def T_gt(self) -> np.ndarray | None:  # [4, 4]
        """The shown pair's ground-truth ``T_query_ref`` (None without poses)."""
        return None if self.pair is None else self.pair.T_query_ref_gt

    # -- lifetime -----------------------------------------------------------------------

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        """Stop a running solve (at its next event) and the controller's threads."""
        self._closed.set()
        self._wake.set()
        w = self.worker
        for p in self.panels:
            p.stop_work()
        # Each thread stops at its next event or evaluation; wait until it has.  A daemon
        # thread still inside torch when the interpreter exits ends the process in "terminate
        # called without an active exception" (exit 134: finalisation ends it by
        # pthread_exit, whose unwinding cannot pass torch's C++ frames), and one evaluation can
        # take seconds: the process's first torch.func transform (the Pull tab's first
        # Jacobian, a solve's first LM step) imports torch._dynamo, sympy and all.  The 5 s and
        # 2 s this waited before returned with such a thread at work (session 17).
        if w is not None and w.running:
            w.stop()
            w.join(timeout=CLOSE_WAIT_S)
        for t in self._threads:
            if t.is_alive():
                t.join(timeout=CLOSE_WAIT_S)

    # -- actions ------------------------------------------------------------------------

    def set_pair(self, ref: str, query: str) -> None:
        """Show pair (``ref``, ``query``): its point cloud and cameras; clears the timeline."""
        pair = open_pair(self.seq, ref, query)
        with self._lock:
            if self.worker is not None and self.worker.running:
                raise SolveBusy("a solve is running; change the pair when it has finished")
            self._refuse_if_busy("change the pair")
            self.pair = pair
            self.gui["ref"].value, self.gui["query"].value = pair.ref.name, pair.query.name
            self.scene.show_pair(pair)
            self._set_timeline(Timeline([], self.T_gt))
            self._place_gizmo()

    def load_history(self, history: Recorder, ref: str | None = None, query: str | None = None) -> None:
        """Show a recorded solve (a ``Recorder`` or its ``.npz``) without solving; with
        ``ref``/``query`` it is the pair's history (else the current pair's)."""
        if not isinstance(history, Recorder):
            history = Recorder.load(history)
        if ref is not None:
            self.set_pair(ref, query)
        if self.pair is None:
            raise ConfigError("load_history: no pair is shown; pass ref and query")
        history.check_pair(self.seq.root, self.ref.name, self.query.name)
        with self._lock:
            self.worker = None
            self._set_timeline(Timeline(history.events, self.T_gt))
            self._place_gizmo()
            self._status(f"history: {len(self.timeline)} steps of {self.ref.name} -> {self.query.name}")
            if len(self.timeline):
                self.show_step(len(self.timeline) - 1)

    def run(self, ref: str | None = None, query: str | None = None, method: str | None = None,
            features: str | None = None, options: dict | None = None,
            T_query_ref_init: np.ndarray | None = None, keypoint_noise_px: float | None = None) -> SolveWorker:
        """Start solving a pair in the worker thread (defaults: the GUI's values); returns the worker.

        ``T_query_ref_init`` ``[4, 4]`` starts a refining method there instead of at PnP.
        """
        g = self.gui
        with self._lock:
            if self.worker is not None and self.worker.running:
                raise SolveBusy(f"a solve is already running ({self.ref.name} -> {self.query.name}); "
                                "wait for it to finish")
            self._refuse_if_busy("run")
            ref = ref or g["ref"].value
            query = query or g["query"].value
            if self.pair is None or ref != self.ref.name or query != self.query.name:
                self.set_pair(ref, query)
            spec = self.run_spec(method, features, options, T_query_ref_init, keypoint_noise_px)
            # the run's objective kept for the Pull tab (panels.information), measured after the run
            spec = dataclasses.replace(spec, context=dataclasses.replace(spec.context,
                                                                         refinement_capture=RefinementCapture()))
            method, features = spec.name, spec.context.features
            run = prepare_pair(self.pair, spec)
            if self.scene.radius is None:
                self.scene.radius = run.nerfel_radius
            self.result = None
            self._seen, self._fed, self.live_redraws, self.first_shown = -1, 0, 0, None
            self._set_timeline(Timeline([], self.T_gt))
            start = ("the dragged pose" if T_query_ref_init is not None
                     else "the ground truth" if spec.context.start == "gt" else "PnP")
            self._run_head = f"solving {self.ref.name} -> {self.query.name} with {method} ({features}) from {start}"
            self._status(f"{self._run_head} ...")
            self.worker = SolveWorker(run).start()
            self._wake.set()
            return self.worker

    def stop_solve(self) -> None:
        """Stop the running solve at its next event, and every panel's own solves
        (``Panel.stop_work``); returns at once (the poll thread shows the end)."""
        w = self.worker
        if w is not None and w.running:
            w.stop()
        for p in self.panels:
            p.stop_work()

    def run_spec(self, method: str | None = None, features: str | None = None, options: dict | None = None,
                 T_query_ref_init: np.ndarray | None = None, keypoint_noise_px: float | None = None) -> MethodSpec:
        """The ``MethodSpec`` of a run: the values given, else the GUI's method, features,
        noise and start and the app's default options; built with the app's ``PnPMemo`` and
        ``InversionMemo``."""
        g = self.gui
        noise = check_keypoint_noise(g["noise"].value if keypoint_noise_px is None else keypoint_noise_px)
        method = method or g["method"].value
        # the Start choice (PnP has no start of its own: it ignores it)
        start = "pnp" if method == "pnp" else (g["start"].value if "start" in g else self.defaults.context.start)
        context = dataclasses.replace(
            self.defaults.context, features=features or g["features"].value, keypoint_noise_px=noise,
            options=dict(self.defaults.context.options if options is None else options), pnp_memo=self.memo,
            start=start, inversion_memo=self.inversion_memo)
        return MethodSpec(method, context, T_query_ref_init)

    def gui_options(self) -> dict[str, str]:
        """The options the GUI asks for: the Options text and the option fields (``panels.options``)."""
        return gui_options(self.gui, parse_options(self.gui["options"].value))

    def show_step(self, k: int) -> None:
        """Move the step slider (and with it the scene and images) to global step ``k``."""
        slider = self.gui["step"]
        if slider.value == int(k):  # assigning the same value fires no callback
            self.set_step(int(k))
        else:
            slider.value = int(k)

    def set_step(self, k: int) -> None:
        """Show global step ``k``: the scene and every panel, in one atomic batch."""
        with self._lock:
            tl = self.timeline
            if not 0 <= k < len(tl):
                return
            with self.server.atomic():
                self.scene.show_step(tl, k)
                for p in self.panels:
                    p.on_step(tl, k)

    def gizmo_pose(self) -> np.ndarray:
        """``[4, 4]`` ``T_query_ref`` of the gizmo's current pose (the pose a run "from gizmo" starts at)."""
        return self.scene.gizmo_pose()

    def reset_gizmo(self) -> None:
        self._place_gizmo()
        self.gui["from_gizmo"].value = False

    def guarded(self, fn, event=None) -> None:
        """Run a GUI callback; an error becomes the status line instead of a dead callback,
        except ``SolveBusy``: a notification to the client of ``event`` only (the status line
        keeps showing the running solve to every client).  A client's callbacks go through
        the ``Coalescer`` (one at a time per GUI element, the latest first, at a bounded
        rate); the server's own value changes (no client) run at once."""
        client = getattr(event, "client", None)
        target = getattr(event, "target", None)
        if client is not None and target is not None:
            key = getattr(getattr(target, "_impl", None), "uuid", None) or id(target)
            self.coalescer.submit(key, lambda: self._guarded(fn, event))
        else:
            self._guarded(fn, event)

    def _guarded(self, fn, event=None) -> None:
        try:
            fn()
        except SolveBusy as exc:
            client = getattr(event, "client", None)
            if client is None:
                self._status(f"**busy:** {exc}")
            else:
                client.add_notification("nerfels: busy", str(exc), color="yellow", auto_close_seconds=10.0)
        except (ConfigError, DatasetError, KeyError, ValueError) as exc:
            self._status(f"**error:** {exc}")

    def _run_clicked(self) -> None:
        init = self.gizmo_pose() if self.gui["from_gizmo"].value else None
        self.run(options=self.gui_options(), T_query_ref_init=init)

    def _refuse_if_busy(self, what: str) -> None:
        """SolveBusy when a panel's own solves run (``Panel.busy``: a compare)."""
        for p in self.panels:
            why = p.busy()
            if why:
                raise SolveBusy(f"{why}; {what} when it has finished")

    def _status(self, text: str) -> None:
        self.gui["status"].content = text

    # -- internals ----------------------------------------------------------------------

    def _dragged(self, T_ref_query: np.ndarray) -> None:  # [4, 4]
        self.drag_pose = T_ref_query
        self.gui["from_gizmo"].value = True
        err = self.pair.errors(invert_pose(T_ref_query))
        if err is not None:
            self._status(f"gizmo pose: {100 * err[0]:.1f} cm, {err[1]:.2f} deg from the ground truth; "
                         "press **Run** to start there")

    def _place_gizmo(self) -> None:
        """Put the gizmo at the run's initial pose, else at the ground truth (drag from there)."""
        T = self.timeline.T_query_ref_init
        self.scene.place_gizmo(T if T is not None else self.T_gt)
        self.drag_pose = None

    def _set_timeline(self, timeline: Timeline, live: bool = False) -> None:
        """Show a (new or grown) timeline in every panel; with no steps, hide the step nodes."""
        with self._lock:
            self.timeline = timeline
            for p in self.panels:
                p.on_timeline(timeline, live)
            if len(timeline) == 0:
                with self.server.atomic():
                    self.scene.hide_steps()

    def _poll_loop(self) -> None:
        """Add a running solve's new events to the timeline and redraw its latest step, at
        the rate of the module docstring; show the end once."""
        next_at = 0.0  # monotonic time before which no live redraw starts
        solver_at: float | None = None  # the solve thread's CPU seconds before which none starts
        last: SolveWorker | None = None
        while not self._closed.is_set():
            w = self.worker
            if w is None or self._seen == -2:  # nothing running, or its end shown
                self._wake.wait(POLL_S)
                self._wake.clear()
                continue
            if w is not last:  # a new solve: its first event is shown at once
                last, next_at, solver_at = w, 0.0, None
            w.recorder.arrived.wait(POLL_S)
            while w.running and not self._closed.is_set() and not self._due(w, next_at, solver_at):
                self._closed.wait(0.02)
            if self._closed.is_set():
                break
            w.recorder.arrived.clear()
            c0 = time.thread_time()
            try:
                self._update(w)
            except Exception as exc:  # never let the poll thread die silently
                self._status(f"**error while updating:** {type(exc).__name__}: {exc}")
            c = time.thread_time() - c0
            next_at = time.monotonic() + max(LIVE_MIN_S, c / LIVE_SHARE)
            cpu = w.thread_cpu()
            solver_at = None if cpu is None else cpu + c / LIVE_SOLVER_SHARE

    @staticmethod
    def _due(w: SolveWorker, next_at: float, solver_at: float | None) -> bool:
        """Whether the next live redraw may start: ``LIVE_MIN_S`` and its share of the
        wall time have passed, and the solve thread has had its share of CPU since (on a
        loaded machine the solver gets a fraction of a core: the redraws keep to a share
        of its progress, not of the clock)."""
        if time.monotonic() < next_at:
            return False
        cpu = w.thread_cpu() if solver_at is not None else None
        return cpu is None or cpu >= solver_at

    def _update(self, w: SolveWorker) -> None:
        """One look at worker ``w``: its new events onto the timeline, the latest step
        shown (with "Follow the solve"), the status line; its end once it has ended."""
        done = not w.running  # before reading: every event of a finished solve is in
        with self._lock:
            if w is not self.worker or self._seen == -2:
                return
            new = w.recorder.since(self._fed)
            if not new and not done:
                return
            self._fed += len(new)
            tl = self.timeline.extend(new)
            self._set_timeline(tl, live=not done)
            if len(tl) and self.gui["follow"].value:
                self.show_step(len(tl) - 1)
            if len(tl) and self.first_shown is None:
                self.first_shown = time.perf_counter()
            self._seen = self._fed
            if done:
                self._finish(w)
                self._seen = -2
            else:
                self.live_redraws += 1
                self._status(live_status(self._run_head, tl, time.perf_counter() - w.started))

    def _finish(self, w: SolveWorker) -> None:
        self.result = w.result
        self._place_gizmo()
        if w.error is not None:
            self._status(f"**solve failed:** `{w.error.strip().splitlines()[-1]}`")
            return
        if w.stopped or w.result is None:
            tl = self.timeline
            at = f" at step {len(tl) - 1} ({tl.steps[-1].stage})" if len(tl) else " before its first step"
            done = stage_line(tl.stage_seconds)
            self._status(f"**stopped** after {w.seconds:.1f} s{at}" + (f"; stages done: {done}" if done else ""))
            return
        r = w.result
        line = f"**{r.status}** after {w.seconds:.1f} s" + (f" ({r.reason})" if r.reason else "")
        stages = stage_line(r.seconds)
        if stages:
            line += f"; stages: {stages}"
        if r.seconds.get("features") == 0.0 and r.seconds.get("pnp") == 0.0:  # PnPMemo's mark of a reuse
            line += " (matches and PnP reused)"
        if r.extras.get("inversion_reused"):  # InversionMemo's count
            line += f" (reused {r.extras['inversion_reused']} inverted Nerfels)"
        if r.status == "ok" and r.confidence:  # a failed pose's reason already says it
            line += f"; confidence: {describe_confidence(r.confidence)}"
        for label, T in (("initial", r.T_query_ref_init), ("final", r.T_query_ref)):
            err = self.pair.errors(T)
            if err is not None:
                line += f"; {label} {100 * err[0]:.2f} cm, {err[1]:.3f} deg"
        self._status(line)


__all__ = ["Controller", "Coalescer", "SolveBusy", "parse_options", "check_keypoint_noise", "live_status", "stage_line",
           "LIVE_MIN_S", "LIVE_SHARE", "LIVE_SOLVER_SHARE"]
