"""A real headless Chromium (driven with Selenium, ``viser_app.browser``) loads the viser
app (``nerfels_viz.viser_app``) showing a recorded planar solve: the GUI's pair / run /
step controls are in the page, and a screenshot shows a rendered 3D scene -- the
canvas between the two panels varies with the scene nodes shown and is near-uniform
once they are hidden.

Skips when Chromium / chromedriver are absent, unless ``CI`` is set (``.ci/run``
installs them), where that is a failure."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from nerfels_viz.viser_app import ViewerApp
from nerfels_viz.viser_app.browser import Browser

W, H = 96, 72
WINDOW = (1280, 800)


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from nerfels.data.readers import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence
    from nerfels.methods import MethodContext, get_method
    from nerfels.solve.events import Recorder

    root = tmp_path_factory.mktemp("browser") / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=3, width=W, height=H), progress=False)
    seq = open_sequence(root)
    rec = Recorder(wants={"patches"})
    res = get_method("planar", MethodContext(features="gt", options={"iters": 10})).estimate(seq[0], seq[1], [rec])
    assert res.status == "ok", res.reason
    a = ViewerApp(root, history=rec, ref="0", query="1", method="planar", features="gt", port=0)
    yield a
    a.close()


def _canvas_region(png: bytes) -> tuple[np.ndarray, np.ndarray]:
    """(whole screenshot, the 3D view between the left panel and the right control panel) as RGB."""
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    h, w = img.shape[:2]
    # left panel docked at 360 px, control panel about 330 px wide on the right; skip the
    # axes widget in the bottom-left corner of the view
    return img, img[40: int(0.8 * h), 400: w - 360]


def _distinct(a: np.ndarray) -> int:
    return len(np.unique(a.reshape(-1, 3), axis=0))


def test_page_renders_the_scene_and_the_controls(app, browser_tools, tmp_path):
    t0 = time.perf_counter()
    with Browser(*WINDOW) as b:
        b.open(app.url)
        b.wait_for_text(["Reference", "Query", "Run", "Step", "Play", "Method", "Features"], timeout=30)
        dom = b.source()
        for label in ("Pair", "Reference", "Query", "Method", "Features", "Run", "Step", "Play", "Nerfels"):
            assert label in dom, label
        assert "frame-000000" in b.script(
            "return Array.from(document.querySelectorAll('input')).map(e => e.value).join(' ');")
        assert b.script("return document.querySelectorAll('canvas').length;") >= 1
        assert b.script("return arguments[0] + arguments[1];", 40, 2) == 42  # arguments pass through
        with pytest.raises(TimeoutError, match=r"lacks \['no such text 91'\] after 0.5 s"):
            b.wait_for_text(["Run", "no such text 91"], timeout=0.5)
        # let the scene's messages arrive and the software renderer draw: on a loaded
        # machine 3 s was not always enough, so wait until the 3D view has settled
        shown, prev = None, -1
        for k in range(8):
            time.sleep(3.0 if k == 0 else 1.5)
            shown = b.screenshot(tmp_path / "shown.png")
            n = _distinct(_canvas_region(shown)[1])
            if n == prev:
                break
            prev = n
        trajectories = [p.trajectory for p in app.panels if getattr(p, "trajectory", None) is not None]
        with app.server.atomic():
            for h in app.nodes.values():
                h.visible = False
            for t in trajectories:  # the first screen's frustums and points are scene nodes too
                t.set_visible(False)
        time.sleep(2.0)
        hidden = b.screenshot(tmp_path / "hidden.png")
        for name in ("/world/points", "/world/ref", "/world/query_gt"):
            app.nodes[name].visible = True
        for t in trajectories:
            t.set_visible(True)
    img, view = _canvas_region(shown)
    _, view_hidden = _canvas_region(hidden)
    assert img.shape[1] == WINDOW[0]
    # not blank: many colours in the whole page and in the 3D view, which the scene nodes make
    assert img.std() > 20 and _distinct(img) > 500
    assert view.std() > 15 and _distinct(view) > 300, (view.std(), _distinct(view))
    assert view_hidden.std() < 0.5 * view.std() and _distinct(view_hidden) < _distinct(view) / 4, (
        view_hidden.std(), _distinct(view_hidden))
    assert time.perf_counter() - t0 < 60
