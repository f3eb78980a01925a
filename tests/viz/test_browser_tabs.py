"""Every tab of the viewer in real headless Chromium (``viser_app.tabshots``), on a tiny
synthetic pair with a basin mapped, a compare of planar and colour, and an LM planar
run solved in the app: each tab's screenshot shows what it must (the verdict, legends,
the Pull tab's words), every chart has a curve, named legend entries and no tick label
cut by its edge, the images are drawn, and the statuses agree with the data (the basin's
converged count, the compare table's errors, the Pull tab's words).

Skips when Chromium / chromedriver are absent, unless ``CI`` is set."""

from __future__ import annotations

import base64
import io
import time

import numpy as np
import pytest
from PIL import Image

from nerfels_viz.viser_app import ViewerApp
from nerfels_viz.viser_app.tabshots import TABS, check_chart, decode_png, shoot_tabs
from tests.viz.helpers import tiny_sequence, wait_shown

W, H = 96, 72
LM = {"solver": "lm", "weighting": "noise", "iters": "8"}


def test_check_chart_sees_empty_and_clipped_charts():
    rgba = np.zeros((40, 60, 4), np.uint8)  # a transparent canvas over the white page
    over = [10, 2, 48, 30]
    assert check_chart(rgba, over) == (True, [])
    rgba[10:12, 15:50] = (228, 26, 28, 255)  # a curve
    assert check_chart(rgba, over) == (False, [])
    rgba[20:24, 0:4] = (20, 20, 20, 255)  # a tick label cut by the left edge
    rgba[0, 30:34] = (20, 20, 20, 255)  # and one by the top
    assert check_chart(rgba, over) == (False, ["left", "top"])
    rgba[0, 30:34, 3] = 40  # faint (mostly transparent) ink is no label
    assert check_chart(rgba, over) == (False, ["left"])
    png = io.BytesIO()
    Image.fromarray(rgba, "RGBA").save(png, format="PNG")
    url = "data:image/png;base64," + base64.b64encode(png.getvalue()).decode()
    np.testing.assert_array_equal(decode_png(url), rgba)


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    seq = tiny_sequence(tmp_path_factory, "browser-tabs", 3, W, H)
    a = ViewerApp(seq, ref="0", query="1", method="planar", features="gt", keypoint_noise_px=2.0, port=0)
    try:
        from nerfels_viz.viser_app.panels.basin import BasinPanel
        from nerfels_viz.viser_app.panels.compare import ComparePanel
        from nerfels_viz.viser_app.panels.information import InformationPanel

        basin = next(p for p in a.panels if isinstance(p, BasinPanel))
        g = a.gui
        g["basin_grid"].value, g["basin_max_t"].value, g["basin_max_r"].value = 2, 0.1, 4.0
        g["basin_per_cell"].value = 1
        g["options"].value = "iters=6"
        basin.start()
        assert basin.wait(120)
        compare = next(p for p in a.panels if isinstance(p, ComparePanel))
        compare.run(["planar", "colour"], options="iters=6")
        assert compare.worker.join(120)
        assert wait_shown(compare)
        g["options"].value = ""
        w = a.run(method="planar", options=LM)
        assert w.join(60) and w.error is None, w.error
        assert wait_shown(a)
        pull = next(p for p in a.panels if isinstance(p, InformationPanel))
        a.show_step(len(a.timeline) - 1)
        deadline = time.time() + 60
        while pull.complete is None and time.time() < deadline:
            time.sleep(0.1)
        assert pull.complete is not None
        yield a, basin, compare, pull
    finally:
        a.close()


@pytest.mark.timeout(1800)  # a loaded machine renders the software-WebGL page slowly (load 45: about 25 min)
def test_every_tab_shows_what_it_must(app, browser_tools, tmp_path):
    a, basin, compare, pull = app
    verdict_words = next(w for w in ("better than PnP", "worse than PnP", "than PnP") if w in a.gui["verdict"].content)
    ok = sum(r["converged"] for r in basin.runs)
    must = {
        "Images": [verdict_words, "inliers", "reference | query"],
        "Nerfels": ["observed | rendered | residual"],
        "Plots": ["refine loss", "estimate (cm)", "PnP (cm)"],
        "Solver": ["LM damping", "costs after weighting"],
        "Pull": ["photometric sigma", "vs keypoints", "patches pull", "arrows x", "cost slices"],
        "Codes": ["no t-SNE"],
        "Basin": [f"4/4 starts, {ok} converged", "share converged"],
        "Compare": ["planar", "colour", "final cm / deg"],
    }
    shots = {s.tab: s for s in shoot_tabs(a, tmp_path, must, size=(1100, 720), timeout=240)}
    assert list(shots) == list(TABS)
    problems = [p for s in shots.values() for p in s.problems()]
    assert not problems, "\n".join(problems)
    for tab, n in (("Plots", 3), ("Solver", 2), ("Pull", 6), ("Compare", 3)):
        assert len(shots[tab].plots) >= n, (tab, [p.title for p in shots[tab].plots])
    for tab in ("Images", "Nerfels", "Pull", "Basin", "Compare"):
        assert shots[tab].images, tab
    labels = {p.title: p.labels for p in shots["Pull"].plots}
    assert labels["rx (deg)"][:3] == ["reprojection", "photometric", "total"]
    assert {"truth", "PnP", "this step"} <= set(labels["tz (m)"])
    for s in shots.values():
        assert s.png.stat().st_size > 10_000, s.png
    # the statuses agree with the data
    assert f"{ok} converged" in a.gui["basin_status"].content
    for m, row in compare.table.items():
        e = row["final"]
        assert f"{100 * e[0]:.2f} / {e[1]:.3f}" in a.gui["compare_table"].content, m
    from nerfels_viz.information import summary

    assert summary(pull.complete) in a.gui["info_status"].content


def test_axis_size_fits_the_widest_tick_label():
    from nerfels_viz.viser_app.panels.markers import axis_size

    assert axis_size([np.array([0.5, 3.0, 25.0])]) == 56
    assert axis_size([np.array([100.0, 5068.0])], log=True) == 14 + 8 * len("10,000")  # the decade above
    assert axis_size([np.array([2e6])]) == 14 + 8 * len("2,000,000")
    assert axis_size([np.array([1e-7, 1.0])], log=True) == max(56, 14 + 8 * len("1e-07"))
    assert axis_size([np.array([0.0012, 0.5])]) == max(56, 14 + 8 * len("0.0012"))
    assert axis_size([np.array([np.nan])]) == 56
