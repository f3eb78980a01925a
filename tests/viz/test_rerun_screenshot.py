"""``nerfels_viz.rerun_screenshot``: the pure helpers (PNG size, timeline / time choice,
panel folding, argument checks) and one real headless rerun viewer photographing a tiny
recording whose colour depends on the time: red points at step 0, green at step 3, so
the PNG shows which time the cursor was put on.

The viewer test skips when no Vulkan driver is installed (without a GPU rerun's headless
viewer needs Mesa's lavapipe, Debian package ``mesa-vulkan-drivers``)."""

from __future__ import annotations

import glob
from types import SimpleNamespace

import cv2
import numpy as np
import psutil  # a dependency of rerun-sdk (psutil>=7.0), itself a hard one
import pytest
import rerun as rr

from nerfels.errors import ConfigError, DatasetError
from nerfels_viz.rerun_screenshot import (
    PANELS_COLLAPSED,
    ScreenshotConfig,
    collapse_panels,
    main,
    pick_time,
    png_size,
    take_screenshot,
)


def _timeline(name, start, end, kind="sequence"):
    return SimpleNamespace(name=name, time_type=kind, start=start, end=end)


def test_png_size_reads_ihdr():
    ok, buf = cv2.imencode(".png", np.zeros((37, 53, 3), np.uint8))
    assert ok
    assert png_size(buf.tobytes()) == (53, 37)
    with pytest.raises(ValueError, match="not a PNG"):
        png_size(b"GIF89a" + bytes(30))


def test_pick_time_defaults_and_errors():
    tls = [_timeline("inversion_step", 0, 30), _timeline("log_time", 10**18, 10**18 + 5, "timestamp"),
           _timeline("refine_step", 0, 200)]
    assert pick_time(tls, None, None) == ("refine_step", "sequence", 200)  # the final pose by default
    assert pick_time(tls, "inversion_step", 7) == ("inversion_step", "sequence", 7)
    # without refine_step: the first sequence timeline, at its end
    assert pick_time(tls[:2], None, None) == ("inversion_step", "sequence", 30)
    assert pick_time(tls[1:2], None, None) == ("log_time", "timestamp", 10**18 + 5)
    with pytest.raises(ConfigError, match="not in the recording"):
        pick_time(tls, "frame", None)
    with pytest.raises(ConfigError, match=r"outside timeline refine_step's range 0\.\.200"):
        pick_time(tls, "refine_step", 201)
    with pytest.raises(ConfigError, match="no timelines"):
        pick_time([], None, None)


def test_collapse_panels_merges_without_touching_the_input():
    bp = {"/time_panel": {"TimePanelBlueprint": {"play_state": "Playing"}},
          "/viewport": {"ViewportBlueprint": {"root_container": "abc"}}}
    out = collapse_panels(bp)
    assert out["/time_panel"]["TimePanelBlueprint"] == {"play_state": "Playing", "state": "Collapsed"}
    assert out["/blueprint_panel"] == {"PanelBlueprint": {"state": "Collapsed"}}
    assert out["/selection_panel"] == {"PanelBlueprint": {"state": "Collapsed"}}
    assert out["/viewport"] == bp["/viewport"]
    assert bp["/time_panel"]["TimePanelBlueprint"] == {"play_state": "Playing"}  # input unchanged
    assert set(PANELS_COLLAPSED) <= set(out)


def test_config_and_input_errors(tmp_path, capsys):
    with pytest.raises(ConfigError, match="width=10"):
        ScreenshotConfig(width=10)
    with pytest.raises(ConfigError, match="max_shots"):
        ScreenshotConfig(max_shots=1)
    with pytest.raises(DatasetError, match="no such recording"):
        take_screenshot(tmp_path / "missing.rrd", tmp_path / "x.png")
    bogus = tmp_path / "bogus.rrd"
    bogus.write_bytes(b"PK\x03\x04 not a recording")
    with pytest.raises(DatasetError, match="not a rerun recording"):
        take_screenshot(bogus, tmp_path / "x.png")
    assert main([str(tmp_path / "missing.rrd"), "--out", str(tmp_path / "x.png")]) == 2
    assert "no such recording" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def _vulkan_driver() -> bool:
    return bool(glob.glob("/usr/share/vulkan/icd.d/*.json") + glob.glob("/etc/vulkan/icd.d/*.json"))


def _colour_fraction(png_path, bgr) -> float:
    img = cv2.imread(str(png_path)).astype(int)
    return float((np.abs(img - np.array(bgr)).sum(-1) < 60).mean())


@pytest.mark.timeout(300)
@pytest.mark.skipif(not _vulkan_driver(), reason="no Vulkan driver: rerun's headless viewer needs one "
                                                 "(without a GPU: apt-get install mesa-vulkan-drivers)")
def test_headless_viewer_shows_the_chosen_time(tmp_path, monkeypatch):
    """Each screenshot is a settled one (two equal shots in a row, taken once the viewer's
    cursor is at the time asked) and shows that time's colour only; both viewers this test
    started (its own process groups: another run's viewer of the same size on a shared
    machine is not this test's) have ended when ``take_screenshot`` returns.  Session 19 saw
    it fail once under load: the 6-shot cap accepted an unsettled last shot and the test did
    not ask, the cursor was not waited for, ``close`` returned while a SIGKILLed viewer was
    still ending, any 480x320 headless viewer on the machine counted, and 120 s bounded two
    viewers' starts on a loaded 2-core machine (session 20)."""
    import rerun.blueprint as rrb

    from nerfels_viz import rerun_screenshot

    started = []
    real = rerun_screenshot._HeadlessViewer.__init__

    def spy(self, *a, **k):  # the real viewer; its process group noted
        real(self, *a, **k)
        started.append(self)

    monkeypatch.setattr(rerun_screenshot._HeadlessViewer, "__init__", spy)

    rrd = tmp_path / "tiny.rrd"
    rec = rr.RecordingStream("nerfels-test-screenshot")
    rec.save(str(rrd))
    g = np.stack(np.meshgrid(np.linspace(-1, 1, 12), np.linspace(-1, 1, 12)), -1).reshape(-1, 2)
    pts = np.concatenate([g, np.zeros((len(g), 1))], 1)  # [144, 3] a flat grid facing the camera
    for step, colour in ((0, (255, 0, 0)), (3, (0, 255, 0))):
        rec.set_time("refine_step", sequence=step)
        rec.log("world/points", rr.Points3D(pts, colors=colour, radii=0.09))
    rec.send_blueprint(rrb.Blueprint(rrb.Spatial3DView(origin="world", name="scene"), collapse_panels=True),
                       make_active=True, make_default=True)
    rec.flush()
    rec.disconnect()

    cfg = ScreenshotConfig(width=480, height=320, max_shots=30, timeout_s=120)
    end = take_screenshot(rrd, tmp_path / "end.png", cfg, progress=lambda *_: None)
    assert (end.width, end.height, end.timeline, end.time, end.settled) == (480, 320, "refine_step", 3, True)
    assert png_size((tmp_path / "end.png").read_bytes()) == (480, 320)
    green, red = _colour_fraction(end.path, (0, 255, 0)), _colour_fraction(end.path, (0, 0, 255))
    assert green > 0.01 and red == 0.0, (green, red)  # the step-3 points, not the step-0 ones

    start = take_screenshot(rrd, tmp_path / "start.png", ScreenshotConfig(**{**cfg.__dict__, "time": 0}),
                            progress=lambda *_: None)
    assert (start.time, start.settled) == (0, True)
    green, red = _colour_fraction(start.path, (0, 255, 0)), _colour_fraction(start.path, (0, 0, 255))
    assert red > 0.01 and green == 0.0, (green, red)
    assert len(started) == 2
    assert _viewers([v.proc.pid for v in started]) == []  # both viewers (the wrapper and its binary) were stopped


def _viewers(groups: list[int]) -> list[int]:
    """Pids of running (not zombie) processes in the process groups ``groups``: the headless
    viewers this test started (each in a session of its own)."""
    import os

    found = []
    for p in psutil.process_iter(["status"]):
        try:
            if os.getpgid(p.pid) in groups and p.info["status"] != psutil.STATUS_ZOMBIE:
                found.append(p.pid)
        except (ProcessLookupError, PermissionError, psutil.Error):
            continue
    return found


def test_waiting_on_the_viewer_returns_what_was_ready_or_names_the_exit_or_the_deadline(tmp_path):
    """``_HeadlessViewer.wait_for`` (the loading and time-cursor waits of ``take_screenshot``):
    it returns the first true value ``ready`` gives, after polling; a viewer that exited fails
    with its status and what it was doing; one still running past the deadline fails with the
    late message; each failure carries the viewer's log."""
    import subprocess
    import sys
    import time

    from nerfels.errors import NerfelsError
    from nerfels_viz.rerun_screenshot import _HeadlessViewer

    viewer = object.__new__(_HeadlessViewer)  # its waits alone: no rerun started
    viewer.log_path = tmp_path / "viewer.log"
    viewer.log_path.write_text("the viewer's last words\n")
    viewer.proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        answers = iter([None, 0, "", {"rec": 1}])
        assert viewer.wait_for(lambda: next(answers), time.monotonic() + 30, "while x", "late", 0.01) == {"rec": 1}
        with pytest.raises(NerfelsError, match=r"still loading(.|\n)*the viewer's last words"):
            viewer.wait_for(lambda: None, time.monotonic() + 0.05, "while x", "still loading", 0.01)
    finally:
        viewer.proc.kill()
        viewer.proc.wait()
    with pytest.raises(NerfelsError, match=r"exited with status -9 while loading a.rrd(.|\n)*last words"):
        viewer.wait_for(lambda: None, time.monotonic() + 30, "while loading a.rrd", "late", 0.01)
