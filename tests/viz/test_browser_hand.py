"""The viser app driven like a hand, in a real headless Chromium (Selenium): the yellow
gizmo is dragged by one of its arrows with real pointer events (press, move, release
at pixels projected from the browser's own camera), which ticks "Start from gizmo";
the **Run** button starts the refinement at the dragged pose; **Play** walks the step
slider through the run; a click on the slider's track selects a step, and the
estimated camera, the step label and every plot's marker show that step.

Skips when Chromium / chromedriver are absent, unless ``CI`` is set (``.ci/run``
installs them), where that is a failure."""

from __future__ import annotations

import time

import numpy as np
import pytest
import viser.transforms as vtf

from nerfels.geometry.numpy_ops import invert_pose
from nerfels.solve.events import StageStart
from nerfels_viz.viser_app import ViewerApp
from nerfels_viz.viser_app.browser import Browser
from nerfels_viz.viser_app.panels.markers import marker_x
from nerfels_viz.viser_app.scene import viser_to_pose

W, H = 96, 72
WINDOW = (1280, 800)
ITERS = 12


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("browser-hand") / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=3, width=W, height=H), progress=False)
    a = ViewerApp(root, ref="0", query="1", method="planar", features="gt", options={"preset": "paper", "iters": ITERS}, port=0)
    yield a
    a.close()


def _until(predicate, timeout: float, what: str) -> None:
    deadline = time.time() + timeout
    while not predicate():
        if time.time() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


class Hand:
    """Real pointer events on the page at pixels of the 3D scene, projected with the
    browser's own camera (OpenCV axes, ``P_world = R p_camera + t``, vertical ``fov``)."""

    def __init__(self, browser: Browser, camera):
        from selenium.webdriver.common.action_chains import ActionChains

        self.b, self.camera, self.chains = browser, camera, ActionChains
        self.canvas = browser.script("const r = document.querySelector('canvas').getBoundingClientRect();"
                                     "return [r.left, r.top, r.width, r.height];")

    def pixel(self, p_world: np.ndarray) -> np.ndarray:  # [3] -> [2] page pixels
        R, t = vtf.SO3(self.camera.wxyz).as_matrix(), self.camera.position
        x = R.T @ (np.asarray(p_world, float) - t)
        assert x[2] > 0, "behind the browser's camera"
        left, top, width, height = self.canvas
        f = (height / 2) / np.tan(self.camera.fov / 2)
        return np.array([left + width / 2 + f * x[0] / x[2], top + height / 2 + f * x[1] / x[2]])

    def drag(self, start: np.ndarray, delta: np.ndarray, steps: int = 4) -> None:
        """Press at page pixel ``start``, move by ``delta`` pixels in ``steps``, release."""
        body = self.b.driver.find_element("tag name", "body")
        w, h = self.b.script("return [document.body.clientWidth, document.body.clientHeight];")
        chain = self.chains(self.b.driver).move_to_element_with_offset(body, int(start[0] - w / 2),
                                                                       int(start[1] - h / 2)).click_and_hold()
        for _ in range(steps):
            chain = chain.move_by_offset(int(round(delta[0] / steps)), int(round(delta[1] / steps)))
        chain.release().perform()


def _button(b: Browser, text: str):
    return b.driver.find_element("xpath", f"//button[normalize-space()='{text}']")


def test_drag_the_gizmo_run_play_and_pick_a_step_like_a_hand(app, browser_tools):
    t0 = time.perf_counter()
    g = app.gui
    with Browser(*WINDOW) as b:
        b.open(app.url)
        b.wait_for_text(["Run", "Step", "Play"], timeout=60)
        _until(lambda: len(app.server.get_clients()) == 1, 30, "the browser's connection")
        camera = next(iter(app.server.get_clients().values())).camera
        _until(lambda: camera.image_height > 0, 30, "the browser's camera")
        gizmo = app.nodes["/world/query_drag"]
        p0 = np.asarray(gizmo.position, float).copy()
        T0 = app.gizmo_pose()
        # look at the gizmo from 1.2 m, so that its arrows are tens of pixels long
        camera.position = p0 + np.array([0.3, -0.5, -1.0])
        camera.look_at = p0
        _until(lambda: np.allclose(camera.look_at, p0, atol=1e-6), 10, "the camera move")
        time.sleep(1.5)  # the software renderer draws the new view
        hand = Hand(b, camera)
        assert not g["from_gizmo"].value
        # press on the gizmo's x arrow a third of the way out, pull along it
        R = vtf.SO3(gizmo.wxyz).as_matrix()
        length = 0.8 * 0.12 * float(np.median(app.pair.ref.depth[app.pair.ref.depth > 0]))  # Scene's gizmo scale
        on_arrow = hand.pixel(p0 + 0.35 * length * R[:, 0])
        along = hand.pixel(p0 + 0.55 * length * R[:, 0]) - on_arrow
        hand.drag(on_arrow, along)
        _until(lambda: g["from_gizmo"].value, 15, "the drag to end (Start from gizmo ticked)")
        moved = np.asarray(gizmo.position, float) - p0
        assert np.linalg.norm(moved) > 0.01, moved
        assert abs(moved @ R[:, 0]) > 0.9 * np.linalg.norm(moved)  # along the arrow pulled
        T_drag = app.gizmo_pose()
        assert not np.allclose(T_drag, T0)

        _button(b, "Run").click()
        _until(lambda: app.worker is not None and not app.worker.running and app._seen == -2, 60, "the solve")
        w = app.worker
        assert w.error is None and w.result.status == "ok"
        start = next(e for e in w.recorder.events if isinstance(e, StageStart) and e.stage == "refine")
        np.testing.assert_allclose(start.T_query_ref, T_drag, atol=1e-6)  # the run started where we dragged
        n = len(app.timeline)
        assert n == ITERS + 1 and g["step"].value == n - 1  # followed to the end

        # every value the slider takes, recorded as it is set (viser calls a server-side set's
        # callbacks synchronously): polling it missed the first steps on a loaded machine
        shown: list[int] = []
        record = g["step"].on_update(lambda _e: shown.append(int(g["step"].value)))
        steps_panel = next(p for p in app.panels if type(p).__name__ == "StepsPanel")
        try:
            _button(b, "Play").click()  # from the end: plays again from step 0
            _until(lambda: len(shown) >= n and not steps_panel.playing, 30, "Play to walk the slider to the end")
        except AssertionError as exc:
            raise AssertionError(f"{exc}; shown {shown}, playing {steps_panel.playing}, "
                                 f"label {g['play'].label}") from None
        finally:
            g["step"].remove_update_callback(record)
        # from step 0, one step at a time, to the last
        assert shown[0] == 0 and shown[-1] == n - 1, shown
        assert all(b - a in (0, 1) for a, b in zip(shown, shown[1:])), shown

        # a click on the step slider's track (the first slider: Steps) at a quarter of its width
        track = b.script("""
            const t = document.querySelector('[role=slider]').closest('.mantine-Slider-root')
                .querySelector('.mantine-Slider-track');
            t.scrollIntoView({block: 'center'}); return t;""")
        width = track.rect["width"]
        hand.chains(b.driver).move_to_element_with_offset(track, int(-0.25 * width), 0).click().perform()
        _until(lambda: abs(int(g["step"].value) - 0.25 * (n - 1)) <= 1.5, 10, "the slider to move")
        k = int(g["step"].value)
        est = app.nodes["/world/query_est"]
        np.testing.assert_allclose(viser_to_pose(est.wxyz, est.position), invert_pose(app.timeline.pose_at(k)),
                                   atol=1e-6)
        b.wait_for_text([f"step {k}/{n - 1}"], timeout=10)  # the label the page shows
        for key in ("loss", "pose_error"):  # every plot marks that step
            assert marker_x(app.gui[key].data) == app.timeline.steps[k].step == k, key
    assert time.perf_counter() - t0 < 120
