"""The viewer's run loop under load (issues 21, 24, 25): the live timeline is the same as
a rebuilt one, the step slider follows a running solve from its first step, live
redraws keep to their rate, a client's flood of slider moves is coalesced and cannot
keep another client's Run from finishing, the misuse suite's checks hold while a solve
runs, Stop ends a solve, a basin (within its start) and a compare, SIGINT and SIGTERM
end a serving ``nerfels view`` with a solve running, and a garbage websocket frame is
one log line.

Every wait is bounded; the times themselves (Stop and signal latency, the Run under a
flood against a quiet one) are measured by ``nerfels bench view``, not asserted here
beyond generous bounds."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from nerfels.solve.events import Recorder
from nerfels_viz.viser_app import ViewerApp
from nerfels_viz.viser_app.controller import LIVE_MIN_S, Coalescer
from nerfels_viz.viser_app.panels.basin import BasinPanel
from nerfels_viz.viser_app.panels.compare import ComparePanel
from nerfels_viz.viser_app.state import Timeline
from tests.viz.helpers import default_signals, paced_solves, tiny_sequence, wait_shown
from tests.viz.test_viewer_misuse import GARBAGE, Client, _get, _registered, _status_uuid, _wait

W, H = 96, 72
TIMEOUT = 60.0
LONG = 10000  # refinement iterations (the bound of methods.pnp.SIZE_BOUNDS): far longer than any test
# (40 CPU s here, 96 x 72; each such test stops it explicitly, within seconds of its start)
PACE_S = 0.005  # seconds per refinement step at least (paced_solves): 400 steps last 2 s or more


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory) -> Path:
    return tiny_sequence(tmp_path_factory, "viewer-load", 3, W, H)


@pytest.fixture(scope="module")
def app(seq_path):
    # preset=paper: the paper's Adam runs all its iterations (the default LM stops when converged),
    # which the streaming and Stop tests below need
    a = ViewerApp(seq_path, ref="0", query="1", method="planar", features="gt", options={"preset": "paper", "iters": 12},
                  port=0)
    yield a
    a.close()


def _markdowns(messages: list[dict], uuid: str) -> list[str]:
    """Every content ``messages`` set markdown element ``uuid`` to, in order."""
    out = []
    for m in messages:
        if m.get("uuid") == uuid and m["type"] == "GuiMarkdownMessage":
            out.append(m["props"]["_markdown"])
        elif m.get("uuid") == uuid and m["type"] == "GuiUpdateMessage" and "_markdown" in m["updates"]:
            out.append(m["updates"]["_markdown"])
    return out


def _idle(app) -> bool:
    return app.worker is None or (not app.worker.running and app._seen == -2)


def test_an_extended_timeline_is_the_rebuilt_one(app):
    rec = Recorder(wants={"patches", "matches"})
    from nerfels.pipeline import prepare_pair

    prepare_pair(app.pair, app.run_spec(options={"preset": "paper", "iters": "7"})).estimate(observers=[rec])
    events = rec.events
    whole = Timeline(events, app.T_gt)
    for cut in (0, 1, len(events) // 2, len(events) - 1):
        grown = Timeline(events[:cut], app.T_gt).extend(events[cut:])
        assert len(grown) == len(whole) == 8
        assert grown.stage_seconds == whole.stage_seconds and grown.inverted == whole.inverted
        for k in range(len(whole)):
            assert grown.label(k) == whole.label(k)
            np.testing.assert_array_equal(grown.pose_at(k), whole.pose_at(k))
            a, b = grown.patches_at(k), whole.patches_at(k)
            assert a.keys() == b.keys()
            for name in a:
                np.testing.assert_array_equal(a[name].rendered, b[name].rendered)
                assert a[name].global_step == b[name].global_step
        for term in ("total", "photometric"):
            np.testing.assert_array_equal(grown.series("refine", term)[1], whole.series("refine", term)[1])


def test_a_run_press_during_another_elements_call_is_neither_queued_behind_it_nor_replaced():
    """Through ``Controller.guarded`` (its key per GUI element) and a real ``Coalescer``: while
    one client's slider call is held in flight, another client's Run press runs at once, and
    the flood's next move (pending behind the held call) replaces nothing of Run's.  Under one
    key for every element the press waited behind the slider and the next move replaced it:
    Run never ran (session 16's plant, missed while the flood test only timed presses).
    Events, no timing: the slider call is held until the test releases it."""
    import types

    from nerfels_viz.viser_app.controller import Controller

    host = types.SimpleNamespace(coalescer=Coalescer(min_interval=0.0), _guarded=lambda fn, event=None: fn())

    def event(uuid: str, client: str):
        return types.SimpleNamespace(client=client, target=types.SimpleNamespace(_impl=types.SimpleNamespace(uuid=uuid)))

    entered, release, calls = threading.Event(), threading.Event(), []

    def slider(v: int):
        calls.append(("slider", v))
        if v == 0:
            entered.set()
            release.wait(TIMEOUT)

    flood = threading.Thread(target=Controller.guarded, args=(host, lambda: slider(0), event("slider", "A")),
                             daemon=True)
    flood.start()
    assert entered.wait(TIMEOUT)
    Controller.guarded(host, lambda: calls.append(("run", 0)), event("run", "B"))
    assert ("run", 0) in calls  # ran in the press's own call, the slider's still held
    Controller.guarded(host, lambda: slider(1), event("slider", "A"))  # the flood goes on: pending
    release.set()
    flood.join(TIMEOUT)
    assert not flood.is_alive()
    assert calls == [("slider", 0), ("run", 0), ("slider", 1)]  # each element's latest, Run once


def test_the_coalescer_runs_the_latest_request_one_at_a_time():
    c = Coalescer(min_interval=0.02, share=0.5)
    ran: list[int] = []
    inside = threading.Semaphore(1)
    overlap = []

    def work(v: int):
        if not inside.acquire(blocking=False):
            overlap.append(v)
            return
        try:
            time.sleep(0.01)
            ran.append(v)
        finally:
            inside.release()

    # as viser calls a client's callbacks: each message's on a thread of a pool
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=32) as pool:
        futures = [pool.submit(c.submit, "slider", lambda v=i: work(v)) for i in range(1000)]
        for f in futures:
            f.result(TIMEOUT)
    assert _wait(lambda: "slider" not in c._running, 10)
    assert not overlap  # never two calls of one element at once
    assert 1 <= len(ran) <= 200 and c.calls == len(ran)  # 1000 requests, a few calls
    assert c.dropped + c.calls == 1000  # each request ran or was replaced by a later one
    # the latest request is never lost: one made after the flood runs, last
    c.submit("slider", lambda: work(5000))
    assert ran[-1] == 5000 and c.calls == len(ran)
    # another element is not held up by the first: it runs in its caller at once
    assert c.submit("button", lambda: ran.append(-1)) is True and ran[-1] == -1


def test_the_step_slider_follows_a_running_solve_from_its_first_step(app):
    assert _wait(lambda: _idle(app), TIMEOUT)
    seen: list[tuple[int, int]] = []  # (slider value, slider max) while the solve runs
    with paced_solves(PACE_S):  # at least 2 s, on any machine: 400 steps took 1.6 CPU s here, less on CI
        w = app.run(options={"preset": "paper", "iters": "400"})
        while w.running:
            with app._lock:  # between two looks of the poll thread
                seen.append((int(app.gui["step"].value), int(app.gui["step"].max)))
            time.sleep(0.01)
    assert wait_shown(app, TIMEOUT)
    assert w.error is None and w.result.status == "ok"
    n = len(app.timeline)
    assert n == len([e for e in w.recorder.events if type(e).__name__ == "StepState"]) == 401
    live = sorted({v for v, m in seen if v > 0})
    assert len(live) >= 3  # the slider moved while the solve ran ...
    assert all(v == m for v, m in seen)  # ... always to the latest step shown (Follow the solve)
    assert app.gui["step"].value == n - 1  # the last step, once it ended
    assert app.first_shown is not None and app.first_shown < w.started + w.seconds  # shown before the end
    # at most one live redraw every LIVE_MIN_S (and far fewer than the steps)
    assert 1 <= app.live_redraws <= w.seconds / LIVE_MIN_S + 2 and app.live_redraws < n / 2
    assert "**ok**" in app.gui["status"].content and "stages: " in app.gui["status"].content
    assert "refine" in app.gui["status"].content.split("stages: ")[1]


def test_the_status_line_names_the_running_stage_and_the_stages_done(app):
    assert _wait(lambda: _idle(app), TIMEOUT)
    lines: list[str] = []
    with paced_solves(PACE_S):  # a few live status lines on any machine, as above
        w = app.run(options={"preset": "paper", "iters": "400"})
        while w.running:
            lines.append(app.gui["status"].content)
            time.sleep(0.02)
    assert wait_shown(app, TIMEOUT)
    live = [s for s in lines if "iteration" in s]
    assert live, lines[:3]
    assert all(s.startswith(f"solving {app.ref.name} -> {app.query.name} with planar (gt) from PnP: ")
               for s in live)
    assert any("refine, iteration" in s and "done: features" in s and "pnp" in s for s in live)


def test_two_clients_one_flooding_the_slider_the_other_runs(app):
    """A client moving the step slider 1000 times a second; another presses Run: its solve
    ends ok and it is sent the end, the flood's callbacks are coalesced."""
    assert _wait(lambda: _idle(app), TIMEOUT)
    app.gui["options"].value = "preset=paper, iters=300"
    flooder, runner = Client(app.port), Client(app.port)
    stop = threading.Event()
    sent = [0]

    def flood():
        step = flooder.uuid("Step")
        t0 = time.perf_counter()
        while not stop.is_set():
            wait = t0 + sent[0] / 1000.0 - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            flooder.send({"type": "GuiUpdateMessage", "uuid": step, "updates": {"value": sent[0] % 2}})
            sent[0] += 1

    try:
        assert flooder.synced() and runner.synced() and _registered(app, 2)
        calls0, dropped0 = app.coalescer.calls, app.coalescer.dropped
        t = threading.Thread(target=flood, daemon=True)
        t.start()
        time.sleep(0.5)
        before = app.worker
        pressed = len(runner.snapshot())
        runner.press(runner.uuid("Run"))
        assert _wait(lambda: app.worker is not before, TIMEOUT)  # the press reached the server
        w = app.worker
        status = _status_uuid(app)
        # the runner is told of its own solve (the status line held the last run's "**ok**" before):
        # among the contents it was sent after its press, not only the latest (a fast machine may
        # have ended the solve, and sent its "**ok**", before the runner looks)
        assert runner.wait_for(lambda ms: any(text.startswith("solving")
                                              for text in _markdowns(ms[pressed:], status)), TIMEOUT)
        assert w.join(120)
        assert runner.wait_for(lambda _ms: "**ok**" in (runner.markdown(status) or ""), TIMEOUT), \
            runner.markdown(status)
        stop.set()
        t.join(TIMEOUT)
        assert w.error is None and w.result.status == "ok" and len(w.recorder) > 300
        assert sent[0] > 400  # the flood ran through the solve
        calls, dropped = app.coalescer.calls - calls0, app.coalescer.dropped - dropped0
        assert calls < sent[0] / 4 and dropped > 0  # coalesced: a fraction of the moves were redrawn
        assert _get(app.url) == 200
        assert not runner.closed.is_set()  # (the flooder may be dropped: a missed keepalive under load)
    finally:
        stop.set()
        flooder.close()
        runner.close()
        app.gui["options"].value = "preset=paper, iters=12"
        assert _wait(lambda: _idle(app), TIMEOUT)


def test_the_misuse_checks_hold_while_a_solve_runs(app, caplog):
    """Garbage frames, a share-URL request and bad values while a long solve runs: each
    garbage connection is dropped with one log line, the solve goes on, the honest
    client keeps getting updates, and bad values start nothing."""
    assert _wait(lambda: _idle(app), TIMEOUT)
    caplog.set_level(logging.ERROR, logger="websockets.server")
    w = app.run(options={"preset": "paper", "iters": str(LONG)})
    watcher = Client(app.port)
    try:
        assert watcher.synced()
        for payload in GARBAGE:
            c = Client(app.port)
            try:
                assert c.synced()
                c.ws.send(payload)
                c.closed.wait(0.5)
            finally:
                c.close()
            assert _get(app.url) == 200, payload
        c = Client(app.port)
        try:
            assert c.synced()
            c.send({"type": "ShareUrlRequest"})
            for label, value in (("Keypoint noise (px)", -3.0), ("Options", "nope=1")):
                c.send({"type": "GuiUpdateMessage", "uuid": c.uuid(label), "updates": {"value": value}})
            c.press(c.uuid("Run"))  # refused: a solve is running
            assert c.wait_for(lambda _ms: any("already running" in n for n in c.notifications()))
        finally:
            c.close()
        assert app.server._share_tunnel is None
        assert w.running and app.worker is w and not watcher.closed.is_set()
        n = len(w.recorder)
        assert _wait(lambda: len(w.recorder) > n + 5)  # the solve goes on
        status = _status_uuid(app)
        assert watcher.wait_for(lambda _ms: "solving" in (watcher.markdown(status) or "")
                                and "iteration" in (watcher.markdown(status) or ""))
    finally:
        watcher.close()
        app.stop_solve()
        assert w.join(TIMEOUT) and w.stopped
        assert wait_shown(app, TIMEOUT)
        app.gui["noise"].value, app.gui["options"].value = 0.0, "preset=paper, iters=12"
    records = [r for r in caplog.records if r.name == "websockets.server" and r.levelno >= logging.ERROR]
    assert len(records) >= 6  # the frames viser cannot decode
    for r in records:
        assert r.exc_info is None and "\n" not in r.getMessage()
        assert r.getMessage().startswith("nerfels view: dropped a websocket connection from 127.0.0.1:")


def test_stop_ends_a_solve_and_says_so(app):
    assert _wait(lambda: _idle(app), TIMEOUT)
    c = Client(app.port)
    try:
        assert c.synced() and _registered(app, 1)
        app.gui["options"].value = f"preset=paper, iters={LONG}"
        before = app.worker
        c.press(c.uuid("Run"))  # (a press soon after another waits its turn in the Coalescer)
        assert _wait(lambda: app.worker is not before and len(app.worker.recorder) > 5)
        w = app.worker
        t0 = time.perf_counter()
        c.press(app.gui["stop"]._impl.uuid)  # the controls' Stop (the Basin tab has its own)
        assert w.join(TIMEOUT)
        stopped_in = time.perf_counter() - t0
        assert w.stopped and w.error is None and w.result is None
        assert wait_shown(app, TIMEOUT)
        status = app.gui["status"].content
        assert status.startswith("**stopped** after") and "(refine)" in status
        assert 0 < len(app.timeline) < LONG and stopped_in < TIMEOUT
    finally:
        c.close()
        app.gui["options"].value = "preset=paper, iters=12"


def test_stop_ends_a_basin_within_its_start(app):
    assert _wait(lambda: _idle(app), TIMEOUT)
    from nerfels.eval.basin import BasinConfig

    panel = next(p for p in app.panels if isinstance(p, BasinPanel))
    panel.start(BasinConfig(grid=1, max_t_m=0.01, max_r_deg=1.0, per_cell=2),
                options={"preset": "paper", "iters": str(LONG)})
    assert _wait(lambda: panel.job is not None)  # its PnP done: the first start is solving
    time.sleep(0.5)
    app.stop_solve()  # the controls' Stop
    assert panel.wait(TIMEOUT)
    assert app.gui["basin_status"].content.startswith("**stopped**: 0/2 starts")
    assert panel.runs == []  # the stopped start is not recorded as a run


def test_stop_ends_a_compare(app):
    assert _wait(lambda: _idle(app), TIMEOUT)
    panel = next(p for p in app.panels if isinstance(p, ComparePanel))
    worker = panel.run(["planar", "colour"], options=f"preset=paper, iters={LONG}")
    assert _wait(lambda: worker.n_events() > 5)
    app.stop_solve()
    assert worker.join(TIMEOUT)
    first = worker.workers["planar"]
    assert first.stopped and first.result is None
    assert not worker.workers["colour"].running and len(worker.workers["colour"].recorder) == 0  # skipped


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_ends_a_serving_viewer_with_a_solve_running(seq_path, sig):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parents[2])] +
                                                      [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep)
                                                       if p]))
    proc = subprocess.Popen([sys.executable, "-m", "nerfels.cli", "view", str(seq_path), "--ref", "0", "--query",
                             "1", "--method", "planar", "--features", "gt", "--option", "preset=paper", "--option", f"iters={LONG}",
                             "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=default_signals)
    try:
        line = ""
        for _ in range(50):  # viser's banner first
            line = proc.stdout.readline()
            if not line or "serving http://127.0.0.1:" in line:
                break
        assert "serving http://127.0.0.1:" in line, line
        port = int(line.split("serving http://127.0.0.1:")[1].split()[0])
        c = Client(port)
        try:
            assert c.synced()
            status = next(m["uuid"] for m in c.snapshot() if m["type"] == "GuiMarkdownMessage"
                          and m["props"]["_markdown"].startswith("pick a pair and press"))
            c.press(c.uuid("Run"))
            assert c.wait_for(lambda _ms: "iteration" in (c.markdown(status) or ""), TIMEOUT)  # solving
        finally:
            c.close()
        t0 = time.perf_counter()
        proc.send_signal(sig)
        rc = proc.wait(TIMEOUT)
        took = time.perf_counter() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    err = proc.stderr.read()
    assert rc == 128 + sig, (rc, err)
    assert "Traceback" not in err, err
    assert took < TIMEOUT
