"""README screenshots of the viser app: solve (or load) one pair, serve it, photograph it.

    python -m nerfels_viz.viser_app.screenshots runs/results/synth-s0 \\
        --model runs/train/synth-cpu/model.pt --ref frame-000000 --query frame-000004 \\
        --features sift --out docs/figures

writes ``OUT/viser-app.png`` (the last refine step: frustums, point cloud, Nerfel
spheres, the per-Nerfel strips) and ``OUT/viser-inversion.png`` (a step in the middle
of the second Nerfel's inversion: its hypotheses and crops), with headless Chromium
driven by Selenium (``nerfels_viz.viser_app.browser``).  ``--history run.npz`` shows a saved history
instead of solving; ``--save-history`` keeps the solve's.

``--compare nerfels,planar,colour,pnp`` photographs the Compare tab instead: those
methods on the pair (one set of matches, one start; ``--compare-options`` as the tab
takes them, e.g. ``nerfels.inversion_crop_size=32``), the lockstep slider at
``--compare-iteration`` (default: the middle), into ``OUT/viser-compare.png``.

``--basin`` photographs the Basin tab instead: the pair's basin mapped with the method
and ``--options`` of the controls over ``--basin-grid`` sizes per axis up to
``--basin-max-t`` metres and ``--basin-max-r`` degrees, ``--basin-per-cell`` starts
each, then start 0 of cell ``--basin-cell I_T,I_R`` (default: the largest of both)
replayed at its last step, into ``OUT/viser-basin.png``.

``--tabs`` photographs every tab of the dock instead, each checked for what it must show
(``tabshots``: the verdict, legends, curves in every chart, no clipped tick labels, the
Pull tab's words): the pair's basin mapped in the Basin tab (``--basin-grid`` ...), the
``--compare`` methods (default ``planar,colour``) compared, then the pair solved with
``--method`` and its last step selected, into ``OUT/viser-tab-<tab>.png``; exit 1 when
a check fails.  ``make screenshots`` (``scripts/readme_screenshots.sh``) regenerates the
README's tab screenshots this way from the demo.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def main(argv=None) -> int:
    from nerfels.solve.events import Recorder
    from nerfels_viz.viser_app import ViewerApp
    from nerfels_viz.viser_app.browser import DISMISS_TOASTS, Browser
    from nerfels_viz.viser_app.state import INVERSION

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("dataset")
    p.add_argument("--model", default=None)
    p.add_argument("--ref", required=True)
    p.add_argument("--query", required=True)
    p.add_argument("--method", default="nerfels")
    p.add_argument("--features", default="sift")
    p.add_argument("--history", default=None, help="show this saved history instead of solving")
    p.add_argument("--save-history", default=None, help="save the solve's history here")
    p.add_argument("--out", default="docs/figures", help="folder for viser-app.png and viser-inversion.png")
    p.add_argument("--size", default="1600x1000", help="browser window WIDTHxHEIGHT")
    p.add_argument("--wait", type=float, default=6.0, help="seconds to let the page render")
    p.add_argument("--options", default="", help="the app's method options, KEY=VALUE, comma separated")
    p.add_argument("--compare", default=None, metavar="M1,M2,...", help="photograph a compare of these methods")
    p.add_argument("--compare-options", default="", help="the Compare tab's options (METHOD.KEY=VALUE for one)")
    p.add_argument("--compare-iteration", type=int, default=None, help="the compare slider's iteration")
    p.add_argument("--basin", action="store_true", help="photograph the Basin tab after mapping the pair's basin")
    p.add_argument("--basin-grid", type=int, default=5, help="the Basin tab's sizes per axis")
    p.add_argument("--basin-max-t", type=float, default=0.2, help="its largest translation (m)")
    p.add_argument("--basin-max-r", type=float, default=10.0, help="its largest rotation (deg)")
    p.add_argument("--basin-per-cell", type=int, default=1, help="its starts per cell")
    p.add_argument("--basin-cell", default=None, metavar="I_T,I_R", help="the cell whose start 0 is replayed")
    p.add_argument("--tabs", action="store_true", help="photograph and check every tab (basin, compare, then a run)")
    a = p.parse_args(argv)  # the app sets its threads (one: the default)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    w, h = (int(v) for v in a.size.lower().split("x"))

    from nerfels_viz.viser_app.controller import parse_options

    app = ViewerApp(a.dataset, model=a.model, history=a.history, ref=a.ref, query=a.query, method=a.method,
                    features=a.features, options=parse_options(a.options), port=0)
    try:
        if a.tabs:
            return tabs_shot(app, a, out, w, h)
        if a.compare:
            return compare_shot(app, a.compare.split(","), a.compare_options, a.compare_iteration, out, w, h, a.wait)
        if a.basin:
            return basin_shot(app, a, out, w, h)
        if a.history is None:
            t0 = time.perf_counter()
            worker = app.run()
            worker.join()
            if worker.error:
                raise SystemExit(f"solve failed:\n{worker.error}")
            while app._seen != -2:  # the poll thread shows the finished run
                time.sleep(0.1)
            print(f"solved in {time.perf_counter() - t0:.1f} s: {app.gui['status'].content}")
            if a.save_history:
                rec = Recorder(wants=worker.recorder.wants)
                rec.events = worker.events()
                rec.save(a.save_history, overwrite=True)  # a developer tool regenerating its outputs
        tl = app.timeline
        with Browser(w, h) as b:
            b.open(app.url)
            b.wait_for_text(["Run", "Step"], timeout=60)
            app.show_step(len(tl) - 1)
            time.sleep(a.wait)
            b.script(DISMISS_TOASTS)
            time.sleep(0.5)
            b.screenshot(out / "viser-app.png")
            inv = [s.index for s in tl.steps if s.stage == INVERSION]
            if inv:
                nerfels = sorted({tl.steps[k].nerfel for k in inv}, key=lambda i: tl.inverted.index(i)
                                 if i in tl.inverted else 1e9)
                second = [k for k in inv if tl.steps[k].nerfel == nerfels[min(1, len(nerfels) - 1)]]
                app.show_step(second[len(second) // 2])
                time.sleep(a.wait / 2)
                b.script(DISMISS_TOASTS)
                time.sleep(0.5)
                b.screenshot(out / "viser-inversion.png")
        print(f"wrote {out / 'viser-app.png'}" + (f" and {out / 'viser-inversion.png'}" if inv else ""))
    finally:
        app.close()
    return 0


def compare_shot(app, methods: list[str], options: str, iteration: int | None, out: Path, w: int, h: int,
                 wait: float) -> int:
    """Compare ``methods`` in ``app``'s Compare tab and photograph it (module docstring)."""
    from nerfels_viz.viser_app.panels.compare import ComparePanel

    panel = next(p for p in app.panels if isinstance(p, ComparePanel))
    t0 = time.perf_counter()
    worker = panel.run(methods, options=options)
    worker.join()
    while panel._seen != -2:  # the panel's loop shows the finished compare
        time.sleep(0.1)
    print(f"compared in {time.perf_counter() - t0:.1f} s:\n{app.gui['compare_table'].content}")
    ls = panel.lockstep
    app.gui["compare_step"].value = ls.last // 2 if iteration is None else iteration
    return _shoot_tab(app, "Compare", out / "viser-compare.png", w, h, wait)


def _shoot_tab(app, tab: str, png: Path, w: int, h: int, wait: float) -> int:
    """Open ``app`` in a ``w x h`` browser, click its ``tab``, wait ``wait`` seconds and
    photograph it into ``png``; 0."""
    from selenium.webdriver.common.by import By

    from nerfels_viz.viser_app.browser import DISMISS_TOASTS, Browser

    with Browser(w, h) as b:
        b.open(app.url)
        b.wait_for_text(["Run", tab], timeout=60)
        b.driver.find_elements(By.XPATH, f"//*[@role='tab'][normalize-space()='{tab}']")[0].click()
        time.sleep(wait)
        b.script(DISMISS_TOASTS)
        time.sleep(0.5)
        b.screenshot(png)
    print(f"wrote {png}")
    return 0


def basin_shot(app, a: argparse.Namespace, out: Path, w: int, h: int) -> int:
    """Map the shown pair's basin in ``app``'s Basin tab, replay one start and photograph
    the tab (module docstring)."""
    from nerfels_viz.viser_app.panels.basin import BasinPanel

    panel = next(p for p in app.panels if isinstance(p, BasinPanel))
    g = app.gui
    g["basin_grid"].value, g["basin_max_t"].value = a.basin_grid, a.basin_max_t
    g["basin_max_r"].value, g["basin_per_cell"].value = a.basin_max_r, a.basin_per_cell
    t0 = time.perf_counter()
    panel.start()  # the tab's fields, the controls' method and options, as its button does
    panel.wait()
    print(f"mapped in {time.perf_counter() - t0:.1f} s: {g['basin_status'].content}")
    if len(panel.runs) != a.basin_grid ** 2 * a.basin_per_cell:
        raise SystemExit(f"the basin did not finish: {g['basin_status'].content}")
    i_t, i_r = ((a.basin_grid - 1,) * 2 if a.basin_cell is None else (int(v) for v in a.basin_cell.split(",")))
    panel.replay(i_t, i_r, 0)
    app.show_step(len(app.timeline) - 1)
    print(g["status"].content)
    return _shoot_tab(app, "Basin", out / "viser-basin.png", w, h, a.wait)


def tabs_shot(app, a: argparse.Namespace, out: Path, w: int, h: int) -> int:
    """Map the basin, compare, solve, then photograph and check every tab (module
    docstring); 0 when every check passed."""
    from nerfels_viz.viser_app.panels.basin import BasinPanel
    from nerfels_viz.viser_app.panels.compare import ComparePanel
    from nerfels_viz.viser_app.panels.information import InformationPanel
    from nerfels_viz.viser_app.tabshots import shoot_tabs

    g = app.gui
    basin = next(p for p in app.panels if isinstance(p, BasinPanel))
    g["basin_grid"].value, g["basin_max_t"].value = a.basin_grid, a.basin_max_t
    g["basin_max_r"].value, g["basin_per_cell"].value = a.basin_max_r, a.basin_per_cell
    t0 = time.perf_counter()
    basin.start()
    basin.wait()
    print(f"basin in {time.perf_counter() - t0:.1f} s: {g['basin_status'].content}")
    compare = next(p for p in app.panels if isinstance(p, ComparePanel))
    t0 = time.perf_counter()
    compare.run((a.compare or "planar,colour").split(","), options=a.compare_options).join()
    while compare._seen != -2:
        time.sleep(0.1)
    print(f"compared in {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    worker = app.run()
    worker.join()
    if worker.error:
        raise SystemExit(f"solve failed:\n{worker.error}")
    while app._seen != -2:
        time.sleep(0.1)
    print(f"solved in {time.perf_counter() - t0:.1f} s: {g['status'].content}")
    pull = next(p for p in app.panels if isinstance(p, InformationPanel))
    app.show_step(len(app.timeline) - 1)
    t0 = time.perf_counter()
    while pull.complete is None and time.perf_counter() - t0 < 600:
        time.sleep(0.2)
    print(f"measured in {time.perf_counter() - t0:.1f} s: {g['info_status'].content}")
    must = {"Images": ["than PnP", "inliers"], "Plots": ["refine loss", "PnP (cm)"], "Pull": ["photometric sigma"],
            "Basin": ["converged", "share converged"], "Compare": ["final cm / deg"]}
    shots = shoot_tabs(app, out, must, size=(w, h), wait=a.wait, timeout=300)
    problems = [p for s in shots for p in s.problems()]
    for s in shots:
        print(f"wrote {s.png}: {len(s.plots)} charts, {len(s.images)} images")
    if problems:
        print("problems:\n  " + "\n  ".join(problems))
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
