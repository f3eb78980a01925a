"""Tab "Compare": several methods on the shown pair, on the same matches from the same
start, stepped in lockstep on one slider.

Pick the methods (one checkbox each), press **Run compare**: the runs of
``nerfels.pipeline.prepare_compare`` (matched once, one start: PnP's pose, or the
gizmo's with **Start from gizmo** ticked) are solved one after the other in a
``compare.CompareWorker`` thread, and the tab follows them live.  The **Iteration**
slider walks every run at once (``compare.Lockstep``): each estimate's camera
(``/world/compare/<method>``) in the run's own colour (``compare.RUN_COLOURS``), the
total loss and the translation / rotation errors of all runs overlaid (step marked,
``markers``), per Nerfel / patch one strip with a row per run (a band in the run's
colour, then observed | rendered | residual, every row on one window of the query
image at one scale: ``strip_window``, ``windowed``), and a table of each run's start and
final errors.  **Show on the Step slider** loads one compared run as the app's own
timeline (the Nerfels, Plots and Solver tabs then show it, the compare's cameras step
aside).

Options: every run gets the Pair panel's options (its fields and Options text,
``Controller.gui_options``) updated by this tab's ``KEY=VALUE`` items, and
``METHOD.KEY=VALUE`` items for that method only (methods take different options;
``planar.patch_size=8``); a ``pnp`` run takes the PnP settings of the shared ones
(``nerfels.methods.pnp.pnp_options``).

GUI names (``app.gui``): ``compare/<method>`` (the checkboxes), ``compare_options``,
``compare_run``, ``compare_status``, ``compare_step``, ``compare_step_label``,
``compare_table``, ``compare_inspect`` (a compared run) and ``compare_show`` (its
button), ``compare_loss``, ``compare_t_err``, ``compare_r_err``,
``compare_strip_legend``, ``compare_strip/<i>``.  ``panel.table`` holds the table's
numbers, ``panel.nodes`` the frustums by method.
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np
import viser

from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import invert_pose
from nerfels.pipeline import MethodSpec, prepare_compare
from nerfels_viz.viser_app.compare import CompareWorker, Lockstep, RunState, css, run_colour
from nerfels_viz.viser_app.panels.base import Panel
from nerfels_viz.viser_app.panels.markers import MarkedPlot
from nerfels_viz.rerun_sink import residual_colours, to_uint8
from nerfels_viz.viser_app.panels.strips import RESIDUAL_RANGE, STRIP_HEIGHT
from nerfels_viz.viser_app.scene import pose_to_viser
from nerfels_viz.viser_app.state import PatchView, Timeline

POLL_S = 0.25  # seconds between looks at a running compare
BAND_PX = 8  # width of a strip row's colour band
LATE = 1e9  # viser order of the strips' legend: after the plots, which appear when the first run reports
_NODE = "/world/compare/"


def parse_compare_options(text: str, methods: list[str]) -> tuple[dict[str, str], dict[str, dict[str, str]]]:
    """(shared options, ``{method: its own options}``) of ``"iters=50, planar.patch_size=8"``;
    ConfigError for a bad item or ``METHOD.`` naming a method not in ``methods``."""
    from nerfels_viz.viser_app.inputs import parse_options

    shared: dict[str, str] = {}
    own: dict[str, dict[str, str]] = {}
    for key, value in parse_options(text).items():
        method, dot, name = key.partition(".")
        if not dot:
            shared[key] = value
        elif method in methods and name:
            own.setdefault(method, {})[name] = value
        else:
            raise ConfigError(f"compare option {key}={value}: {method!r} is not a compared method "
                              f"({', '.join(methods)}); write METHOD.KEY=VALUE")
    return shared, own


def run_options(shared: dict, own: dict[str, dict], methods: list[str]) -> dict[str, dict]:
    """``prepare_compare``'s per-method options: ``shared`` updated by a method's own, for
    the methods that have their own (``pnp``: the PnP settings of ``shared`` first)."""
    from nerfels.methods.pnp import pnp_options

    return {m: {**(pnp_options(shared) if m == "pnp" else shared), **own[m]} for m in methods if m in own}


OUTSIDE = np.array([200, 200, 200], np.uint8)  # a window pixel no sample of the row covers


def strip_window(views: list[PatchView], height: int = STRIP_HEIGHT) -> tuple[np.ndarray, float, tuple[int, int]]:
    """``(box [4] = u0, v0, u1, v1 in query pixels, scale in canvas px per query px,
    (rows, cols))``: the one window every row of a compare strip shows, the union of the
    views' sample extents (each sample a pixel: +-0.5), ``height`` canvas rows tall."""
    uv = np.concatenate([np.asarray(v.uv, np.float64).reshape(-1, 2) for v in views])
    uv = uv[np.isfinite(uv).all(-1)]
    lo, hi = uv.min(0) - 0.5, uv.max(0) + 0.5
    scale = height / max(hi[1] - lo[1], 1e-9)
    cols = max(1, int(round((hi[0] - lo[0]) * scale)))
    return np.array([lo[0], lo[1], hi[0], hi[1]]), float(scale), (int(height), cols)


def windowed(view: PatchView, box: np.ndarray, scale: float, size: tuple[int, int]) -> np.ndarray:
    """``[rows, 3 cols + 4, 3]`` uint8: observed | rendered | residual of ``view`` in the
    query window ``box`` at ``scale`` (``strip_window``): each canvas pixel shows the
    view's sample nearest to the query pixel under its centre, ``OUTSIDE`` where none
    lies within 0.75 of the samples' spacing -- so every run's row of a strip covers the
    same field of view at the same scale, whatever its patch's sample grid."""
    from scipy.spatial import cKDTree

    rows, cols = size
    uv = np.asarray(view.uv, np.float64).reshape(-1, 2)
    ok = np.isfinite(uv).all(-1)
    tree = cKDTree(uv[ok])
    spacing = float(np.median(tree.query(uv[ok], k=2)[0][:, 1])) if ok.sum() > 1 else 1.0
    jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
    q = np.stack([box[0] + (jj + 0.5) / scale, box[1] + (ii + 0.5) / scale], -1).reshape(-1, 2)
    d, idx = tree.query(q)
    idx = np.flatnonzero(ok)[idx]
    near = d <= 0.75 * max(spacing, 1e-9)
    panels = []
    for img in (to_uint8(view.observed), to_uint8(view.rendered),
                residual_colours(view.residual, view.mask, RESIDUAL_RANGE)):
        flat = np.asarray(img).reshape(-1, 3)[idx]
        flat[~near] = OUTSIDE
        panels.append(flat.reshape(rows, cols, 3))
    gap = np.full((rows, 2, 3), 255, np.uint8)
    return np.concatenate([panels[0], gap, panels[1], gap, panels[2]], 1)


def compare_strip(rows: list[tuple[tuple[int, int, int], PatchView]]) -> np.ndarray:
    """``[H, W, 3]`` uint8: one row per (run colour, view): a band in the colour, then
    observed | rendered | residual on the window all rows share (``strip_window``,
    ``windowed``: equal fields of view), rows 2 px apart on white."""
    box, scale, size = strip_window([v for _, v in rows])
    imgs = [windowed(v, box, scale, size) for _, v in rows]
    width = max(i.shape[1] for i in imgs)
    out = []
    for (colour, _), img in zip(rows, imgs):
        h = img.shape[0]
        band = np.empty((h, BAND_PX, 3), np.uint8)
        band[:] = colour
        pad = np.full((h, width - img.shape[1], 3), 255, np.uint8)
        out += [np.concatenate([band, np.full((h, 2, 3), 255, np.uint8), img, pad], 1),
                np.full((2, BAND_PX + 2 + width, 3), 255, np.uint8)]
    return np.concatenate(out[:-1], 0)


class ComparePanel(Panel):
    """The "Compare" tab (module docstring); ``loop`` follows a running compare."""

    def __init__(self, app):
        super().__init__(app)
        gui, g = app.server.gui, app.gui
        self._lock = threading.RLock()
        self.worker: CompareWorker | None = None
        self.lockstep: Lockstep | None = None
        self.table: dict[str, dict] = {}
        self.nodes: dict[str, object] = {}
        self._pair = None
        self._T_start: np.ndarray | None = None  # [4, 4] the shown compare's start
        self._seen = -1  # events shown of the running compare; -2 once its end is shown
        self.tab = app.dock.add_tab("Compare", viser.Icon.LAYOUT_COLUMNS)
        d = app.defaults
        first = [d.name] + [m for m in ("planar", "colour", "pnp") if m != d.name and m in app.methods][:1]
        with self.tab:
            with gui.add_folder("Runs"):
                for m in app.methods:
                    g[f"compare/{m}"] = gui.add_checkbox(m, initial_value=m in first)
                g["compare_options"] = gui.add_text(
                    "Compare options", initial_value="",
                    hint="over the Pair panel's options: KEY=VALUE for every run, METHOD.KEY=VALUE for one "
                         "(e.g. iters=50, planar.patch_size=8)")
                g["compare_run"] = gui.add_button("Run compare", icon=viser.Icon.PLAYER_PLAY)
                g["compare_status"] = gui.add_markdown("tick two or more methods and press **Run compare** "
                                                       "(the start: PnP, or the gizmo with *Start from gizmo*)")
            g["compare_step"] = gui.add_slider("Iteration", min=0, max=0, step=1, initial_value=0, disabled=True)
            g["compare_step_label"] = gui.add_markdown("")
            g["compare_table"] = gui.add_markdown("")
            g["compare_inspect"] = gui.add_dropdown("Inspect run", ("-",), initial_value="-", disabled=True)
            g["compare_show"] = gui.add_button("Show on the Step slider", disabled=True,
                                               hint="load this run as the app's timeline (Nerfels, Plots, Solver tabs)")
            self.plots = {key: MarkedPlot(app, self.tab, key, title, log) for key, title, log in (
                ("compare_loss", "total loss per run (log)", True), ("compare_t_err", "translation error (cm)", False),
                ("compare_r_err", "rotation error (deg)", False))}
            g["compare_strip_legend"] = gui.add_markdown(
                "per Nerfel / patch, a row per run: observed | rendered | residual "
                f"(blue -{RESIDUAL_RANGE} .. red +{RESIDUAL_RANGE})", order=LATE)
        g["compare_run"].on_click(lambda e: app.guarded(self._run_clicked, e))
        g["compare_step"].on_update(lambda e: app.guarded(lambda: self.show(int(g["compare_step"].value)), e))
        g["compare_show"].on_click(lambda e: app.guarded(lambda: self.inspect(g["compare_inspect"].value), e))

    # -- actions ------------------------------------------------------------------------

    def checked(self) -> list[str]:
        """The ticked methods, in the dropdown's order."""
        return [m for m in self.app.methods if self.app.gui[f"compare/{m}"].value]

    def busy(self) -> str | None:
        """Why another solve must wait (a compare is running), else None."""
        w = self.worker
        return None if w is None or not w.running else f"a compare is running ({', '.join(w.runs)})"

    def run(self, methods: list[str] | None = None, options: str | None = None,
            T_query_ref_init: np.ndarray | None = None) -> CompareWorker:
        """Start comparing ``methods`` (default: the ticked ones) on the shown pair with the
        options text ``options`` (default: the tab's) over the Pair panel's options, from
        ``T_query_ref_init`` (``[4, 4]``; default: PnP); returns the worker."""
        from nerfels_viz.viser_app.inputs import SolveBusy, check_keypoint_noise

        app, g = self.app, self.app.gui
        with self._lock:
            single = app.worker
            if single is not None and single.running:
                raise SolveBusy("a solve is running; compare when it has finished")
            if self.busy():
                raise SolveBusy(f"{self.busy()}; wait for it to finish")
            if app.pair is None:
                raise ConfigError("compare: no pair is shown; pick a pair first")
            methods = list(methods if methods is not None else self.checked())
            if len(methods) < 2:
                raise ConfigError(f"compare: tick two or more methods (got {', '.join(methods) or 'none'})")
            shared, own = parse_compare_options(g["compare_options"].value if options is None else options, methods)
            shared = {**app.gui_options(), **shared}
            context = dataclasses.replace(app.defaults.context, features=g["features"].value, options=shared,
                                          keypoint_noise_px=check_keypoint_noise(g["noise"].value),
                                          inversion_memo=app.inversion_memo)
            runs = prepare_compare(app.pair, MethodSpec(methods[0], context, T_query_ref_init), methods,
                                   options=run_options(shared, own, methods))
            for r in runs.values():
                if app.scene.radius is None and r.nerfel_radius is not None:
                    app.scene.radius = r.nerfel_radius
            self._clear()
            self._pair = app.pair
            T_start = next(r.spec.T_query_ref_init for r in runs.values() if r.spec.T_query_ref_init is not None)
            app._set_timeline(Timeline([], app.T_gt))  # the single run's camera would stand among the runs'
            init = app.nodes["/world/query_init"]
            init.wxyz, init.position = pose_to_viser(invert_pose(T_start))
            init.visible = True
            for j, m in enumerate(methods):
                self.nodes[m] = app.scene.query_frustum(f"{_NODE}{m}", run_colour(j))
            for m in app.methods:  # the boxes say what is compared, however it was asked for
                g[f"compare/{m}"].value = m in methods
            self._T_start = T_start
            self._seen = -1
            self.worker = CompareWorker(runs).start()
            g["compare_status"].content = f"comparing {', '.join(methods)} on {app.ref.name} -> {app.query.name} ..."
            return self.worker

    def _run_clicked(self) -> None:
        g = self.app.gui
        self.run(T_query_ref_init=self.app.gizmo_pose() if g["from_gizmo"].value else None)

    def inspect(self, method: str) -> None:
        """Load compared run ``method`` (finished) as the app's timeline, at its last step."""
        from nerfels.solve.events import Recorder
        from nerfels_viz.viser_app.inputs import SolveBusy

        w = self.worker
        if w is None or method not in w.workers:
            raise ConfigError(f"compare: no compared run {method!r} to show")
        if w.running:
            raise SolveBusy("a compare is running; show a run when it has finished")
        rec = Recorder(wants=w.workers[method].recorder.wants)
        rec.events = w.workers[method].events()
        self.app.load_history(rec)

    def stop(self) -> None:
        w = self.worker
        if w is not None and w.running:
            w.stop()
            w.join(timeout=5.0)

    def stop_work(self) -> None:
        """Stop a running compare at its solver's next event (returns at once)."""
        w = self.worker
        if w is not None and w.running:
            w.stop()

    # -- what is shown ------------------------------------------------------------------

    def _states(self) -> list[RunState]:
        w, T_gt = self.worker, self.app.T_gt
        out = []
        for j, (m, sw) in enumerate(w.workers.items()):
            error = None if sw.error is None else sw.error.strip().splitlines()[-1]
            out.append(RunState(m, run_colour(j), Timeline(sw.events(), T_gt), sw.result, error, sw.seconds))
        return out

    def refresh(self) -> None:
        """Rebuild the lockstep model from the worker's runs so far and show it."""
        with self._lock:
            w = self.worker
            if w is None:
                return
            ls = self.lockstep = Lockstep(self._states(), self._T_start, self.app.T_gt)
            slider = self.app.gui["compare_step"]
            follow = w.running or slider.value >= slider.max
            slider.max = max(ls.last, 0)
            slider.disabled = ls.last == 0 and not any(len(ls.iterations(m)) for m in ls.methods)
            self._plots(ls)
            self._table(ls)
            if follow and slider.value != ls.last:
                slider.value = ls.last  # its callback shows the iteration
            else:
                self.show(int(slider.value))
            g = self.app.gui
            if not w.running:
                g["compare_inspect"].options = tuple(w.runs)
                g["compare_inspect"].disabled = g["compare_show"].disabled = False
            status = g["compare_status"]
            if w.running:
                status.content = f"solving **{w.current}** ({list(w.runs).index(w.current) + 1}/{len(w.runs)}) ..." \
                    if w.current else "starting ..."
            else:
                status.content = f"compared {len(w.runs)} runs in {w.seconds:.1f} s (one set of matches, one start)"

    def _plots(self, ls: Lockstep) -> None:
        def colours(methods):
            return [css(ls.runs[m].colour) for m in methods]

        losses = {m: c for m in ls.methods if np.isfinite((c := ls.curve(m, "total"))[1]).any()}  # not pnp's
        x, ys = ls.aligned(losses)
        if len(x):
            self.plots["compare_loss"].set(x, ys, list(losses), colours(losses))
        errs = {m: e for m in ls.methods if (e := ls.error_curve(m)) is not None and len(e[0])}
        for key, j, scale in (("compare_t_err", 1, 100.0), ("compare_r_err", 2, 1.0)):
            x, ys = ls.aligned({m: (e[0], scale * e[j]) for m, e in errs.items()})
            # a linear chart needs finite curves (markers): a run from its first point on
            first = {m: e[0][0] for m, e in errs.items()}
            if len(x) and all(v == x[0] for v in first.values()):
                self.plots[key].set(x, ys, list(errs), colours(errs))

    def _table(self, ls: Lockstep) -> None:
        pair = self.app.pair
        final = ls.final_errors()
        self.table = {}
        lines = ["| run | status | start cm / deg | final cm / deg | iters | s |", "|---|---|---|---|---|---|"]
        start = pair.errors(self._T_start)
        for m, r in ls.runs.items():
            res = r.result
            status = "failed" if r.error else ("..." if res is None else res.status)
            its = ls.iterations(m)
            row = {"status": status, "final": final[m], "iterations": int(its[-1]) if len(its) else 0,
                   "seconds": r.seconds, "start": None}
            if res is not None and res.T_query_ref_init is not None:
                row["start"] = pair.errors(res.T_query_ref_init)
            elif res is not None and res.status == "ok":
                row["start"] = start
            self.table[m] = row

            def fmt(e):
                return "-" if e is None else f"{100 * e[0]:.2f} / {e[1]:.3f}"

            why = f" ({r.error or res.reason})" if (r.error or (res is not None and res.reason)) else ""
            seconds = f"{r.seconds:.1f}" if res is not None or r.error else ""
            swatch = f'<span style="color:{css(r.colour)}">&#9632;</span>'
            lines.append(f"| {swatch}&nbsp;{m} | {status}{why} | {fmt(row['start'])} | {fmt(row['final'])} | "
                         f"{row['iterations']} | {seconds} |")
        self.app.gui["compare_table"].content = "\n".join(lines)

    def show(self, s: int) -> None:
        """Show iteration ``s`` of every run: cameras, strips, plot markers, label."""
        with self._lock:
            ls = self.lockstep
            if ls is None:
                return
            app = self.app
            with app.server.atomic():
                for m, h in self.nodes.items():
                    T = ls.pose_at(m, s)
                    if T is not None and np.isfinite(T).all():
                        h.wxyz, h.position = pose_to_viser(invert_pose(T))
                        h.visible = True
                    else:
                        h.visible = False
                for plot in self.plots.values():
                    plot.mark(s)
                self._strips(ls, s)
                app.gui["compare_step_label"].content = f"iteration {s} of {ls.last}: " + ", ".join(
                    f"{m} at {ls.runs[m].timeline.steps[k].step}" if (k := ls.index_at(m, s)) is not None else
                    f"{m} -" for m in ls.methods)

    def _strips(self, ls: Lockstep, s: int) -> None:
        gui = self.app.gui
        views = {m: ls.patches_at(m, s) for m in ls.methods}
        names = sorted({n for v in views.values() for n in v})
        for name in names:
            rows = [(ls.runs[m].colour, views[m][name]) for m in ls.methods if name in views[m]]
            img = compare_strip(rows)
            label = f"Nerfel / patch {name}: " + ", ".join(m for m in ls.methods if name in views[m])
            key = f"compare_strip/{name}"
            h = gui.get(key)
            if h is None:
                with self.tab:
                    gui[key] = self.app.server.gui.add_image(img, label=label, format="png", order=LATE + 1 + name)
            else:
                h.image, h.label, h.visible = img, label, True
        for key, h in gui.items():
            if key.startswith("compare_strip/") and int(key.split("/")[1]) not in names:
                h.visible = False

    def _clear(self) -> None:
        """Forget the shown compare: its cameras, strips, plots and table."""
        for h in self.nodes.values():
            h.remove()
        self.nodes = {}
        self.lockstep = None
        self.table = {}
        for key, h in self.app.gui.items():
            if key.startswith("compare_strip/"):
                h.visible = False
        for plot in self.plots.values():
            plot.hide()
        g = self.app.gui
        g["compare_table"].content = g["compare_step_label"].content = ""
        g["compare_inspect"].disabled = g["compare_show"].disabled = True
        g["compare_step"].value = 0  # before its max: the value must stay in range
        g["compare_step"].max, g["compare_step"].disabled = 0, True

    # -- Panel hooks --------------------------------------------------------------------

    def on_timeline(self, tl, live: bool = False) -> None:
        with self._lock:
            if self.app.pair is not self._pair and self.lockstep is not None:  # another pair: its compare is gone
                self._clear()
                self._pair = None
            elif len(tl) and self.nodes:  # a single run is shown: step the compare's cameras out of its way
                for h in self.nodes.values():
                    h.visible = False

    def loop(self, closed: threading.Event) -> None:
        """Follow a running compare every ``POLL_S`` seconds, and show its end once."""
        while not closed.wait(POLL_S):
            w = self.worker
            if w is None or self._seen == -2:
                continue
            try:
                n, done = w.n_events(), not w.running
                if n != self._seen or done:
                    self.refresh()
                    self._seen = -2 if done else n
            except Exception as exc:  # never let the thread die silently
                self.app.gui["compare_status"].content = f"**error while updating:** {type(exc).__name__}: {exc}"
        self.stop()


__all__ = ["ComparePanel", "compare_strip", "parse_compare_options", "run_options"]
