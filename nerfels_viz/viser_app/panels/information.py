"""Tab "Pull": where the pose information is at the selected step (``nerfels_viz.information``).

For a run solved in the app (its objective kept by the run's
``nerfels.methods.stages.RefinementCapture``, ``Controller.run``), at the selected
step's pose, computed on demand in the panel's own thread and cached per pose (never
per solver step; a live run is measured once it has finished):

- the answer in words (``information.summary``): each term's pose standard deviation,
  which term is better informed, which patch pulls farthest from the truth;
- the query image with each patch's pull as an arrow (the image motion its own shift
  ``-H_p^+ g_p`` would cause, lengthened by the gain the label states), and the
  per-patch table (arrow colour, pull in px, shift, error after the shift);
- each term's per-axis standard deviations, shift and rank;
- in the 3D scene, ``/world/information/<term>``: the k-sigma ellipsoids of the query
  camera centre's covariance (reprojection blue, photometric red, joint grey; k the
  "ellipsoid sigma x" field) at the step's camera centre;
- a "secant step (mm)" field (``info_fd_step``; 0, the default: the exact derivative):
  every figure above (words, pulls, tables, ellipsoids) recomputed with the Jacobians
  as secants over that step (1 mm = 1 mrad of the twist), so that roughness of the cost
  finer than the step does not count as information (docs/results.md §3.49);
- the six cost slices through the pose (uPlot, one per twist axis, rotation in degrees
  and translation in metres; each term relative to its minimum over the slice), with
  the truth (green), PnP (magenta) and the current pose (orange) marked; computed
  after the rest (they take the longest).

A loaded history or a method without a joint refinement (``pnp``, ``dense``, ``direct``,
``inerf``) has no objective to measure: the tab says so.

GUI names (``app.gui``): ``info_status`` (markdown: the words), ``info_pull`` (image),
``info_patches``, ``info_terms`` (markdown), ``info_ellipsoids`` (checkbox),
``info_sigma_k`` (number), ``info_fd_step`` (number, mm), ``info_slice/<axis>`` (uPlot per axis of ``AXES``).
``shown`` is the ``StepInformation`` on screen, ``complete`` the same once its slices are drawn.
"""

from __future__ import annotations

import dataclasses
import threading
from typing import Any

import numpy as np
import viser

from nerfels_viz.information import (TERM_COLOURS, TERMS, ellipsoid_mesh, normalised, patches_markdown, pull_image,
                                     step_information, summary, terms_markdown)
from nerfels_viz.viser_app.panels.base import Panel
from nerfels_viz.viser_app.panels.markers import MARKER_SCALE
from nerfels_viz.viser_app.state import REFINE

AXES = ("rx", "ry", "rz", "tx", "ty", "tz")
WIDTH = 340
N_SLICE = 11
CACHE = 32  # poses kept per run
MARKS = {"gt": ("truth", "#3cc83c"), "pnp": ("PnP", "#c83cc8"), "current": ("this step", "#ff8c00")}
NO_OBJECTIVE = ("no objective to measure: run the pair in the app with a refining method (colour, planar, "
                "simulated, nerfels, nerfels-known); a loaded history and pnp / dense / direct / inerf have none")
NODE = "/world/information/"


class Closed(Exception):
    """The app closed while the panel measured: the measurement is dropped."""


class _UntilClosed:
    """The objective as a measurement in the panel's thread sees it: every evaluation
    (``term_blocks``, all that ``step_information`` evaluates) first checks that the app is
    still open and raises :class:`Closed` once it is not, so the thread ends within one
    evaluation of the app's close, which waits for it (``Controller.stop``: a daemon thread
    left inside torch at the interpreter's exit ends the process with "terminate called
    without an active exception", exit 134).  Without it the close would wait for the whole
    measurement: the cost slices are 66 evaluations, seconds on a loaded machine."""

    def __init__(self, problem, closed: threading.Event):
        self._problem, self._closed = problem, closed

    def term_blocks(self, *args, **kwargs):
        if self._closed.is_set():
            raise Closed
        return self._problem.term_blocks(*args, **kwargs)

    def __getattr__(self, name: str):
        return getattr(self._problem, name)


def _hex(rgb) -> str:
    return "#%02x%02x%02x" % tuple(int(c) for c in rgb)


def slice_plot_data(si, j: int) -> tuple[tuple[np.ndarray, ...], list[str]]:
    """``(data, labels)`` of axis ``j``'s chart: ``x`` (deg or m), each term's cost
    normalised over the slice (``reprojection``, ``photometric``, ``total`` as present),
    then one vertical line per mark of ``si.marks`` (``truth``, ``PnP``, ``this step``:
    two points at the mark's ``x`` on the ``[0, 1]`` marker scale, NaN elsewhere); the
    curves get their interpolated value at each inserted ``x``."""
    x = np.asarray(si.offsets_r_deg if j < 3 else si.offsets_t_m, np.float64)
    terms = [t for t in ("reprojection", "photometric", "total") if t in si.slices]
    ys = [normalised(si.slices[t][j]) for t in terms]
    marks = [(k, float(si.marks[k][j])) for k in MARKS if k in si.marks]
    xs = list(x)
    rows = [list(y) for y in ys]
    lines: list[list[float]] = [[np.nan] * len(xs) for _ in marks]
    for m, (_, at) in enumerate(marks):
        i = int(np.searchsorted(np.asarray(xs), at, side="right"))
        vals = [float(np.interp(at, x, y, left=np.nan, right=np.nan)) for y in ys]
        xs[i:i] = [at, at]
        for r, v in zip(rows, vals):
            r[i:i] = [v, v]
        for n, line in enumerate(lines):
            line[i:i] = [0.0, 1.0] if n == m else [np.nan, np.nan]
    labels = terms + [MARKS[k][0] for k, _ in marks]
    return (np.asarray(xs), *(np.asarray(r) for r in rows), *(np.asarray(v) for v in lines)), labels


class InformationPanel(Panel):
    """The "Pull" tab (module docstring)."""

    def __init__(self, app):
        super().__init__(app)
        gui, g = app.server.gui, app.gui
        self.tab = app.dock.add_tab("Pull", viser.Icon.ARROWS_MOVE)
        self.shown = self.complete = None  # on screen; on screen with its slices
        self._cache: dict[tuple, Any] = {}
        self._problems: dict[int, Any] = {}  # id(capture) -> (capture, (problem, camera)) of the last runs
        self._asked: tuple | None = None  # (timeline, global step)
        self._wake = threading.Event()
        self._closed: threading.Event | None = None  # the app's, once ``loop`` runs
        self._nodes: dict[str, Any] = {}
        with self.tab:
            g["info_status"] = gui.add_markdown(NO_OBJECTIVE)
            g["info_pull"] = gui.add_image(np.full((8, WIDTH, 3), 255, np.uint8), label="query: each patch's pull",
                                           format="jpeg", jpeg_quality=90, visible=False)
            g["info_patches"] = gui.add_markdown("")
            g["info_terms"] = gui.add_markdown("")
            g["info_ellipsoids"] = gui.add_checkbox("ellipsoids in 3D", initial_value=True,
                                                    hint="the query camera centre's covariance per term")
            g["info_sigma_k"] = gui.add_number("ellipsoid sigma x", initial_value=3.0, min=0.5, max=100.0, step=0.5,
                                               hint="draw the k-sigma ellipsoids")
            g["info_fd_step"] = gui.add_number("secant step (mm)", initial_value=0.0, min=0.0, max=100.0, step=0.5,
                                               hint="0: the exact derivative; h: every figure with the Jacobians "
                                                    "as secants over +-h mm / mrad (roughness finer than h is "
                                                    "not information)")
            self.slices = gui.add_folder("cost slices through this step", expand_by_default=True)
        for key in ("info_ellipsoids", "info_sigma_k"):
            g[key].on_update(lambda e: app.guarded(self._redraw_ellipsoids, e))
        g["info_fd_step"].on_update(lambda e: app.guarded(self._remeasure, e))

    def fd_step(self) -> float | None:
        """The secant step in rad / m of the twist (the field's mm / 1000), None at 0."""
        mm = float(self.app.gui["info_fd_step"].value)
        return None if not (mm > 0) else min(mm, 100.0) / 1000.0

    def _remeasure(self, _event=None) -> None:
        """The secant step changed: measure the step on screen again."""
        if self._asked is not None:
            self._wake.set()

    # -- what to measure ----------------------------------------------------------------

    def _objective(self, tl):
        """``(capture, problem, camera)`` of the run ``tl`` shows, or None (module docstring)."""
        w = self.app.worker
        if w is None or w.running or not len(tl):
            return None
        last = tl.steps[-1].event
        if not any(e is last for e in reversed(w.recorder.events)):
            return None  # another run's timeline (a compared run loaded)
        capture = w.run.spec.context.refinement_capture
        if capture is None or capture.st is None:
            return None
        hit = self._problems.get(id(capture))
        if hit is None or hit[0] is not capture:
            self._problems = {id(capture): (capture, capture.problem())}
            self._cache.clear()
            hit = self._problems[id(capture)]
        return capture, *hit[1]

    def pose(self, tl, k: int) -> np.ndarray | None:
        """The pose measured for global step ``k``: its refine step's, else the nearest
        refine step's (the first before the refinement, the last after)."""
        s = tl.steps[k]
        if s.stage != REFINE:
            idx = [t.index for t in tl.steps if t.stage == REFINE]
            if not idx:
                return tl.pose_at(k)
            k = idx[0] if k < idx[0] else idx[-1]
        return tl.pose_at(k)

    def measure(self, tl, k: int, slices: bool = True):
        """``StepInformation`` at global step ``k`` of ``tl`` (cached), or None without an
        objective or a finite pose; runs in the caller's thread."""
        obj = self._objective(tl)
        if obj is None:
            return None
        capture, problem, camera = obj
        if self._closed is not None:  # once the loop runs: stop at the next evaluation when the app closes
            problem = _UntilClosed(problem, self._closed)
        T = self.pose(tl, k)
        T = None if T is None else np.array(T, np.float64)  # a copy: the events' arrays are read-only
        if T is None or not np.isfinite(T).all():
            return None
        h = self.fd_step()
        key = (id(capture), np.asarray(T, np.float64).tobytes(), h)
        si = self._cache.get(key)
        if si is None or (slices and not si.slices):
            T_pnp = tl.matches.T_query_ref if tl.matches is not None else tl.T_query_ref_init
            # the slices do not depend on the secant step: another step's at this pose are reused
            other = next((v for (c, t, _), v in self._cache.items() if c == key[0] and t == key[1] and v.slices),
                         None)
            si = step_information(problem, camera, T, self.app.T_gt, T_pnp, n_slice=N_SLICE,
                                  slices=slices and other is None, **({} if h is None else {"fd_step": h}))
            if slices and other is not None:
                si = dataclasses.replace(si, slices=other.slices, offsets_t_m=other.offsets_t_m,
                                         offsets_r_deg=other.offsets_r_deg)
            if len(self._cache) >= CACHE:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = si
        return si

    # -- hooks and thread ---------------------------------------------------------------

    def on_timeline(self, tl, live: bool = False) -> None:
        if live or not len(tl):
            self.app.gui["info_status"].content = ("measured once the run has finished" if live and len(tl)
                                                   else NO_OBJECTIVE)
            self._hide()

    def on_step(self, tl, k: int) -> None:
        self._asked = (tl, k)
        self._wake.set()

    def loop(self, closed: threading.Event) -> None:
        """Measure each asked step until the app closes (module docstring); a measurement
        in progress then stops at its next evaluation (``_UntilClosed``)."""
        self._closed = closed
        while not closed.is_set():
            if not self._wake.wait(0.25):
                continue
            self._wake.clear()
            job = self._asked
            if job is None:
                continue
            try:
                self._measure_and_show(*job)
            except Closed:
                return
            except Exception as exc:  # shown, never a dead thread
                self.app.gui["info_status"].content = f"**measuring failed:** {type(exc).__name__}: {exc}"

    def _current(self, job) -> bool:
        return self._asked is job or (self._asked is not None and self._asked[0] is job[0]
                                      and self._asked[1] == job[1])

    def _measure_and_show(self, tl, k: int) -> None:
        job = (tl, k)
        if self._objective(tl) is None:
            self.app.gui["info_status"].content = NO_OBJECTIVE if not (self.app.worker and self.app.worker.running) \
                else "measured once the run has finished"
            self._hide()
            return
        self.app.gui["info_status"].content = f"measuring step {k} ..."
        si = self.measure(tl, k, slices=False)
        if si is None:
            self.app.gui["info_status"].content = f"step {k} has no finite pose to measure"
            self._hide()
            return
        if not self._current(job):
            return
        with self.app._lock:
            self.show(si, k, slices_pending=True)
        si = self.measure(tl, k, slices=True)
        if self._current(job):
            with self.app._lock:
                self.show(si, k)

    # -- drawing ------------------------------------------------------------------------

    def show(self, si, k: int, slices_pending: bool = False) -> None:
        """Put ``si`` (a ``StepInformation`` at global step ``k``) on screen."""
        g = self.app.gui
        self.shown = si
        g["info_status"].content = f"**step {k}:** {summary(si)}" + (" (cost slices: computing ...)"
                                                                     if slices_pending else "")
        q = self.app.query
        if si.uv is not None and q is not None:
            img, gain = pull_image(q.rgb, si.uv, si.pull, WIDTH)
            g["info_pull"].image = img
            g["info_pull"].label = f"query: each patch's pull (its own shift's image motion), arrows x{gain:.3g}"
            g["info_pull"].visible = True
        else:
            g["info_pull"].visible = False
        g["info_patches"].content = patches_markdown(si)
        g["info_terms"].content = terms_markdown(si)
        self._redraw_ellipsoids()
        if si.slices:
            self._show_slices(si)
            self.complete = si

    def _show_slices(self, si) -> None:
        g = self.app.gui
        colours = {"reprojection": _hex(TERM_COLOURS["reprojection"]), "photometric": _hex(TERM_COLOURS["photometric"]),
                   "total": _hex(TERM_COLOURS["total"])}
        for j, axis in enumerate(AXES):
            data, labels = slice_plot_data(si, j)
            key = f"info_slice/{axis}"
            h = g.get(key)
            if h is not None and [s["label"] for s in h.series[1:]] == labels:
                h.data = data
                h.visible = True
                continue
            if h is not None:
                h.remove()
            n_terms = len(labels) - sum(lab in {v[0] for v in MARKS.values()} for lab in labels)
            series = [viser.uplot.Series(label="deg" if j < 3 else "m")]
            series += [viser.uplot.Series(label=lab, stroke=colours.get(lab, "#888"), width=2, spanGaps=True)
                       for lab in labels[:n_terms]]
            series += [viser.uplot.Series(label=lab, stroke=next(c for n, c in MARKS.values() if n == lab), width=1.5,
                                          dash=(4.0, 3.0), scale=MARKER_SCALE, spanGaps=False)
                       for lab in labels[n_terms:]]
            scales = {"x": {"time": False, "auto": True}, "y": {"auto": False, "range": (-0.05, 1.1)},
                      MARKER_SCALE: {"auto": False, "range": (-0.05, 1.1)}}
            axes = ({"label": "deg" if j < 3 else "m", "labelSize": 16}, {"size": 44, "label": "cost, 0-1",
                                                                          "labelSize": 16})
            with self.slices:
                g[key] = self.app.server.gui.add_uplot(
                    data, tuple(series), title=f"{axis} ({'deg' if j < 3 else 'm'})", scales=scales, aspect=1.6,
                    axes=axes, legend={"live": False}, padding=(14, 12, 0, 0))

    def _redraw_ellipsoids(self) -> None:
        si, g, scene = self.shown, self.app.gui, self.app.server.scene
        on = si is not None and bool(g["info_ellipsoids"].value)
        k = float(g["info_sigma_k"].value)
        for term in TERMS:
            name = NODE + term
            e = None if not on else si.ellipsoids.get(term)
            old = self._nodes.pop(name, None)
            if old is not None:
                old.remove()
            if e is None:
                continue
            half, R = e
            v, f = ellipsoid_mesh(si.centre, k * half, R)
            self._nodes[name] = scene.add_mesh_simple(name, v, f, color=TERM_COLOURS[term], opacity=0.35,
                                                      wireframe=term != "reprojection")

    def _hide(self) -> None:
        self.shown = self.complete = None
        g = self.app.gui
        g["info_pull"].visible = False
        g["info_patches"].content = g["info_terms"].content = ""
        for axis in AXES:
            h = g.get(f"info_slice/{axis}")
            if h is not None:
                h.visible = False
        for h in self._nodes.values():
            h.remove()
        self._nodes.clear()


__all__ = ["InformationPanel", "slice_plot_data", "AXES"]
