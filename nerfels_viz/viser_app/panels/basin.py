"""Tab "Basin": the convergence basin of the shown pair, live, and any start replayed.

**Run basin** maps the basin of the shown pair with the method, features, noise and
options of the controls (``Controller.run_spec``, ``gui_options``) exactly as ``nerfels
basin`` does (``nerfels.eval.basin``: the PnP pose moved over a grid of translation and
rotation sizes, ``per_cell`` seeded directions each, every start run to the end on the
same matches), in the panel's own thread (``loop``), so the page keeps answering;
meanwhile the app refuses other solves and pair changes (``busy``).  The
app's ``PnPMemo`` gives every start the matches and PnP of the pair computed once (or
by the last **Run**).  The heat map (share converged per cell, ``basin_image``) is
redrawn as runs finish; **Stop** (here or the controls') ends the map within the run in progress, at
its solver's next event.

Below the map one row of buttons per rotation size (largest on top, as in the map),
one button per translation size: clicking a cell replays start **Start in cell** of
that cell in the 3D view, its history (poses and losses, recorded without patches)
on the step slider, the gizmo at its start (``Controller.load_history``).

``runs`` holds the ``basin.json`` records of the last map in grid order
(``run_record``: start, errors, ``converged``), ``histories`` the ``Recorder`` of each
start by ``(i_t, i_r, k)``.  GUI names (``app.gui``): ``basin_grid``, ``basin_max_t``,
``basin_max_r``, ``basin_per_cell``, ``basin_run``, ``basin_stop``, ``basin_status``,
``basin_map`` (once a run finished), ``basin_k``, ``basin_row/<i_r>``.
"""

from __future__ import annotations

import dataclasses
import threading
import time

import viser

from nerfels_viz.viser_app.panels.base import Panel

REDRAW_S = 0.5  # at most two heat-map redraws a second while a map fills
MAP_SIZE_PX = (340, 300)


def _labels(values, fmt) -> list[str]:
    """Button labels of ``values``, made unique (a button group needs distinct labels)."""
    out: list[str] = []
    for i, v in enumerate(values):
        text = fmt(v)
        out.append(text if text not in out else f"{text} #{i}")
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class _Job:
    """What one basin map was asked for."""

    pair: object  # nerfels.pipeline.Pair
    spec: object  # nerfels.pipeline.MethodSpec
    config: object  # nerfels.eval.basin.BasinConfig


class BasinPanel(Panel):
    """The "Basin" tab (module docstring); ``loop`` runs the maps."""

    def __init__(self, app):
        from nerfels.eval.basin import BasinConfig

        super().__init__(app)
        gui, g = app.server.gui, app.gui
        d = BasinConfig()
        self.tab = app.dock.add_tab("Basin", viser.Icon.GRID_DOTS)
        self.runs: list[dict] = []
        self.histories: dict[tuple[int, int, int], object] = {}
        self.job: _Job | None = None  # the map shown (running or finished)
        self.running = threading.Event()
        self._asked: _Job | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._rows: list = []
        self._drawn = 0.0
        with self.tab:
            gui.add_markdown("The convergence basin of the shown pair with the method and options of the controls "
                             "(`nerfels basin`): starts moved from the PnP pose by each cell's translation and "
                             "rotation, each run to the end.  Click a cell to replay one of its starts.")
            g["basin_grid"] = gui.add_number("Sizes per axis", initial_value=d.grid, min=1, max=9, step=1)
            g["basin_max_t"] = gui.add_number("Largest translation (m)", initial_value=d.max_t_m, min=0.0, step=0.01)
            g["basin_max_r"] = gui.add_number("Largest rotation (deg)", initial_value=d.max_r_deg, min=0.0,
                                              max=180.0, step=0.5)
            g["basin_per_cell"] = gui.add_number("Starts per cell", initial_value=d.per_cell, min=1, max=20, step=1)
            g["basin_run"] = gui.add_button("Run basin", icon=viser.Icon.PLAYER_PLAY)
            g["basin_stop"] = gui.add_button("Stop", icon=viser.Icon.PLAYER_STOP, disabled=True)
            g["basin_status"] = gui.add_markdown("no basin yet")
            g["basin_k"] = gui.add_dropdown("Start in cell", ("0",), initial_value="0")
        g["basin_run"].on_click(lambda e: app.guarded(self.start, e))
        g["basin_stop"].on_click(lambda e: self.stop_work())

    # -- asking ---------------------------------------------------------------------

    def config(self):
        """The ``BasinConfig`` of the tab's fields (ConfigError naming the field's value)."""
        from nerfels.eval.basin import BasinConfig

        g = self.app.gui
        return BasinConfig(grid=int(g["basin_grid"].value), max_t_m=float(g["basin_max_t"].value),
                           max_r_deg=float(g["basin_max_r"].value), per_cell=int(g["basin_per_cell"].value))

    def start(self, config=None, **spec_overrides) -> None:
        """Map the basin of the shown pair (``config``: the tab's fields by default; the
        run's method, features, noise and options from the controls, or
        ``spec_overrides``: ``Controller.run_spec``'s arguments).  Returns at once; the
        panel's thread solves the starts.  ConfigError when nothing can be mapped."""
        from nerfels.errors import ConfigError
        from nerfels.eval.basin import check_basin_options

        from nerfels_viz.viser_app.inputs import SolveBusy

        app = self.app
        if self.running.is_set():
            raise ConfigError("a basin is being mapped; press Stop first")
        if app.worker is not None and app.worker.running:
            raise SolveBusy("a solve is running; map a basin when it has finished")
        app._refuse_if_busy("map a basin")  # another panel's solves (a compare)
        if app.pair is None:
            raise ConfigError("no pair is shown: pick a pair first")
        if app.pair.T_query_ref_gt is None:
            raise ConfigError(f"{app.pair.ref.name} -> {app.pair.query.name} has no ground-truth pose; a basin "
                              "needs one to judge convergence")
        config = self.config() if config is None else config
        if "options" not in spec_overrides:
            spec_overrides["options"] = app.gui_options()
        spec = app.run_spec(**spec_overrides)
        check_basin_options(spec.context.options)
        self._stop.clear()
        self.running.set()  # before the thread picks it up: a second press is refused at once
        self._asked = _Job(app.pair, spec, config)
        self._wake.set()

    def busy(self) -> str | None:
        """While a map is computed the app runs nothing else and keeps the pair (``Panel.busy``)."""
        return "a basin is being mapped (Stop in the Basin tab ends it)" if self.running.is_set() else None

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until no map is being computed; whether that happened within ``timeout``."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.running.is_set():
            if deadline is not None and time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    # -- the panel's thread ---------------------------------------------------------

    def loop(self, closed: threading.Event) -> None:
        """Run each asked map until the app closes."""
        while not closed.is_set():
            if not self._wake.wait(0.25):
                continue
            self._wake.clear()
            job, self._asked = self._asked, None
            if job is None:
                continue
            try:
                self._map(job, closed)
            except Exception as exc:  # shown, never a dead thread
                from nerfels.errors import NerfelsError

                what = str(exc) if isinstance(exc, NerfelsError) else f"{type(exc).__name__}: {exc}"
                self.app.gui["basin_status"].content = f"**basin failed:** {what}"
            finally:
                self.running.clear()
                self.app.gui["basin_stop"].disabled = True

    def _map(self, job: _Job, closed: threading.Event) -> None:
        from nerfels.eval.basin import basin_starts, solve_starts
        from nerfels.pipeline import build_method, start_pose
        from nerfels_viz.viser_app.worker import LiveRecorder, SolveStopped

        g, pair, config = self.app.gui, job.pair, job.config
        g["basin_stop"].disabled = False
        g["basin_status"].content = f"solving PnP of {pair.ref.name} -> {pair.query.name} ..."
        starts = basin_starts(start_pose(pair, job.spec), config)  # the memo: PnP once for every start
        with self._lock:
            self.job, self.runs, self.histories = job, [], {}
        self._build_cells(config)
        g["basin_k"].options = tuple(str(k) for k in range(config.per_cell))

        def solve(start):
            # poses and losses only (a replay needs no patches); Stop ends the start at its next event
            rec = LiveRecorder(wants=(), stop=self._stop)
            spec = dataclasses.replace(job.spec, T_query_ref_init=start.T_query_ref_init)
            result = build_method(spec).estimate(pair.ref, pair.query, observers=[rec])
            self.histories[(start.i_t, start.i_r, start.k)] = rec
            return result

        t0 = time.perf_counter()
        try:
            for record in solve_starts(starts, solve, pair.T_query_ref_gt, config):
                with self._lock:
                    self.runs.append(record)
                self._show(len(starts), time.perf_counter() - t0)
                if closed.is_set() or self._stop.is_set():
                    break
        except SolveStopped:  # Stop within a start: the starts done are kept, the one stopped is not
            pass
        self._show(len(starts), time.perf_counter() - t0, final=True)

    def stop_work(self) -> None:
        """Stop the map within the start in progress (at its solver's next event)."""
        if self.running.is_set():
            self._stop.set()

    # -- showing --------------------------------------------------------------------

    def document(self) -> dict:
        """The ``basin.json`` document of the map shown (``basin_document``)."""
        from nerfels.eval.basin import basin_document

        from nerfels.errors import ConfigError

        job = self.job
        if job is None:
            raise ConfigError("no basin has been mapped yet: press Run basin")
        with self._lock:
            runs = list(self.runs)
        n = job.config.grid ** 2 * job.config.per_cell
        return basin_document(job.spec.name, job.config, runs, len(runs) == n, ref=job.pair.ref.name,
                              query=job.pair.query.name, features=job.spec.context.features,
                              options=dict(job.spec.context.options))

    def _show(self, n_starts: int, seconds: float, final: bool = False) -> None:
        """The status line and, at most every ``REDRAW_S`` (always when ``final``), the map."""
        from nerfels.eval.basin import basin_image

        g = self.app.gui
        with self._lock:
            runs = list(self.runs)
        ok = sum(r["converged"] for r in runs)
        per = seconds / max(1, len(runs))
        state = "stopped" if final and len(runs) < n_starts else ("done" if final else "running")
        g["basin_status"].content = (f"**{state}**: {len(runs)}/{n_starts} starts, {ok} converged; "
                                     f"{seconds:.1f} s, {per:.2f} s per start")
        if not final and time.monotonic() - self._drawn < REDRAW_S:
            return
        self._drawn = time.monotonic()
        img = basin_image(self.document(), MAP_SIZE_PX, dpi=60)
        h = g.get("basin_map")
        if h is None:
            with self.tab:
                g["basin_map"] = self.app.server.gui.add_image(img, label="share converged", format="png",
                                                               order=g["basin_k"].order - 0.5)
        else:
            h.image = img

    def _build_cells(self, config) -> None:
        """One button group per rotation size (largest first), one button per translation size."""
        from nerfels.eval.basin import grid_magnitudes

        g = self.app.gui
        for h in self._rows:
            h.remove()
        for key in [k for k in g if k.startswith("basin_row/")]:
            del g[key]
        ts, rs = grid_magnitudes(config)
        labels = _labels(ts, lambda t: f"{100 * t:.3g} cm")
        self._rows = []
        with self.tab:
            for i_r in reversed(range(len(rs))):
                h = self.app.server.gui.add_button_group(f"{rs[i_r]:.3g} deg", labels)
                h.on_click(lambda e, i_r=i_r: self.app.guarded(
                    lambda: self.replay(labels.index(e.target.value), i_r), e))
                g[f"basin_row/{i_r}"] = h
                self._rows.append(h)

    def replay(self, i_t: int, i_r: int, k: int | None = None) -> None:
        """Show start ``k`` (default: **Start in cell**) of cell ``(i_t, i_r)`` in the 3D
        view and on the step slider; ConfigError when it has not run yet."""
        from nerfels.errors import ConfigError
        from nerfels_viz.viser_app.inputs import SolveBusy

        app, job = self.app, self.job
        k = int(app.gui["basin_k"].value) if k is None else int(k)
        rec = self.histories.get((i_t, i_r, k))
        record = next((r for r in list(self.runs) if r["cell"] == [i_t, i_r] and r["k"] == k), None)
        if rec is None or record is None:
            raise ConfigError(f"start {k} of cell ({i_t}, {i_r}) has not run yet")
        if app.worker is not None and app.worker.running:
            raise SolveBusy("a solve is running; replay a basin start when it has finished")
        pair = job.pair
        if app.pair is not None and (app.ref.name, app.query.name) == (pair.ref.name, pair.query.name):
            app.load_history(rec)
        else:  # the map's pair, shown again
            app.load_history(rec, ref=pair.ref.name, query=pair.query.name)
        err = (f"{100 * record['t_err_m']:.2f} cm, {record['r_err_deg']:.3f} deg" if record["t_err_m"] is not None
               else record["reason"] or record["status"])
        app.gui["status"].content = (
            f"basin start {k} of cell {100 * record['t_init_m']:.3g} cm, {record['r_init_deg']:.3g} deg: "
            f"{'converged' if record['converged'] else 'not converged'} ({err}) after {record['seconds']:.2f} s; "
            f"{len(app.timeline)} steps")


__all__ = ["BasinPanel"]
