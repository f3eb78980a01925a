"""The viewer under load and misuse, on 127.0.0.1 only, every wait bounded.

Real websocket clients speak viser's wire protocol (as its browser client does: the
``viser-v<version>`` subprotocol; client -> server one msgpack message per binary
frame, the first a ``ViewerCameraMessage``, before which the server drops the
client's GUI events; server -> client frames of [u64 msgpack size][u64 zstd size]
[zstd msgpack {"messages": [...]}][binary buffers]).  Several clients at once all get the state and
its updates; two clients pressing Run together start one solve and the other is told
so in a notification of its own; a client closing mid-run leaves the solve to finish
and the server answering; garbage on the websocket drops that connection only; a
share-URL request opens no tunnel.  And bad input is refused before anything is
served: a port in use, an unknown option, method, frame or model file.
"""

from __future__ import annotations

import socket
import threading
import time
import urllib.request
from pathlib import Path

import msgspec
import numpy as np
import pytest
import viser
import zstandard
from websockets.sync.client import connect

from nerfels.cli import main
from nerfels.errors import ConfigError, DatasetError
from nerfels.solve.events import StageStart
from nerfels_viz.viser_app import ViewerApp
from nerfels_viz.viser_app import app as app_module
from nerfels_viz.viser_app.app import check_bind, exposure_warning
from tests.viz.helpers import held_solves

W, H = 96, 72
TIMEOUT = 20.0  # seconds: the bound on every wait below


def _decode(raw: bytes) -> list[dict]:
    """The messages of one server -> client frame (layout in the module docstring)."""
    n, c = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16:16 + c], max_output_size=n)
    return msgspec.msgpack.decode(inner)["messages"]


CAMERA = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, 0.0, -1.0], "fov": 1.0,
          "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 640, "look_at": [0.0, 0.0, 1.0],
          "up_direction": [0.0, -1.0, 0.0]}


class Client:
    """One websocket client of the app: a reader thread keeps every message it receives."""

    def __init__(self, port: int):
        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                          open_timeout=TIMEOUT, close_timeout=2)
        self.messages: list[dict] = []
        self._lock = threading.Lock()
        self.closed = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.send(CAMERA)  # the browser's first message: the server registers the client on it

    def _read(self) -> None:
        try:
            for raw in self.ws:
                with self._lock:
                    self.messages.extend(_decode(raw))
        except Exception:  # the connection closed (by us or the server)
            pass
        finally:
            self.closed.set()

    def snapshot(self) -> list[dict]:
        with self._lock:
            return list(self.messages)

    def wait_for(self, pred, timeout: float = TIMEOUT) -> bool:
        """Whether ``pred(messages)`` held within ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred(self.snapshot()):
                return True
            time.sleep(0.02)
        return False

    def synced(self) -> bool:
        """The replay of the server's state is complete."""
        return self.wait_for(lambda ms: any(m["type"] == "ReplayDoneMessage" for m in ms))

    def uuid(self, label: str) -> str:
        """The uuid of the GUI element labelled ``label`` (from the replayed state)."""
        found = [m["uuid"] for m in self.snapshot() if m["type"].startswith("Gui") and
                 isinstance(m.get("props"), dict) and m["props"].get("label") == label]
        assert len(found) == 1, (label, found)
        return found[0]

    def markdown(self, uuid: str) -> str | None:
        """The latest content this client was sent for markdown element ``uuid``."""
        content = None
        for m in self.snapshot():
            if m.get("uuid") != uuid:
                continue
            if m["type"] == "GuiMarkdownMessage":
                content = m["props"]["_markdown"]
            elif m["type"] == "GuiUpdateMessage" and "_markdown" in m["updates"]:
                content = m["updates"]["_markdown"]
        return content

    def notifications(self) -> list[str]:
        return [m["props"]["body"] for m in self.snapshot() if m["type"] == "NotificationShowMessage"]

    def send(self, message: dict) -> None:
        """One client -> server message, as the browser encodes it."""
        self.ws.send(msgspec.msgpack.encode(message))

    def press(self, uuid: str) -> None:
        self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": True}})

    def close(self) -> None:
        self.ws.close()
        self._reader.join(5)


def _status_uuid(app: ViewerApp) -> str:
    """The status line's uuid (the one GUI element the clients' messages cannot find by label)."""
    return app.gui["status"]._impl.uuid


def _registered(app: ViewerApp, n: int) -> bool:
    """Whether the server holds ``n`` registered clients (each had its camera message handled)."""
    return _wait(lambda: len(app.server.get_clients()) == n)


def _get(url: str) -> int:
    with urllib.request.urlopen(url, timeout=10) as r:
        r.read()
        return r.status


def _wait(cond, timeout: float = TIMEOUT) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return False


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory) -> Path:
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("misuse") / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=4, width=W, height=H), progress=False)
    return root


@pytest.fixture(scope="module")
def app(seq_path):
    a = ViewerApp(seq_path, ref="0", query="1", method="planar", features="gt", options={"preset": "paper", "iters": 12}, port=0)
    yield a
    a.close()


@pytest.fixture
def held():
    """A solve's length set by the test, not by the machine's speed: the solve thread waits at
    its first event until the test sets the returned event, then runs on (``held_solves``).
    (A 100-iteration solve took 0.3 s on a fast CI machine: both presses landed after it.)"""
    with held_solves() as release:
        yield release


_RESETS = [0]


def reset_status(app: ViewerApp, *clients: Client) -> None:
    """Set the status line to a fresh text and wait until every client in ``clients`` shows it.
    A client's messages arrive in order, so whatever status it shows after this came after
    the reset: without the wait, a client still showing the last error (the reset not yet
    received) passed the next check at once, and the next press ran after the test had
    moved on (a full solve's "**ok**" then overwrote the next test's status line)."""
    _RESETS[0] += 1
    text = f"reset {_RESETS[0]}"
    app._status(text)
    status = _status_uuid(app)
    for c in clients:
        assert c.wait_for(lambda _ms, c=c: c.markdown(status) == text), c.markdown(status)


def applied(have, want) -> bool:
    """Whether a GUI element holds the value a client sent (NaN included): the server has
    applied it, so a press sent after it is handled with it.  (A fixed sleep between the two
    was a guess at the server's speed: on a slow machine the press can be handled first.)"""
    if isinstance(want, float) and np.isnan(want):
        return isinstance(have, float) and bool(np.isnan(have))
    return have == want


def _finished(app: ViewerApp) -> bool:
    """The poll thread has shown the last run (``_seen == -2``) or there was none."""
    return app.worker is None or (not app.worker.running and app._seen == -2)


def test_several_clients_get_the_state_and_its_updates(app):
    n = 6
    clients: list[Client] = []
    threads = [threading.Thread(target=lambda: clients.append(Client(app.port))) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(TIMEOUT)
    try:
        assert len(clients) == n
        assert all(c.synced() for c in clients) and _registered(app, n)
        for c in clients:  # each was sent the whole page: the GUI and the scene
            c.uuid("Run")
            kinds = {m["type"] for m in c.snapshot()}
            assert {"PointCloudMessage", "CameraFrustumMessage", "GuiSliderMessage"} <= kinds
        status = _status_uuid(app)
        app._status("broadcast check 1234")
        assert all(c.wait_for(lambda _ms, c=c: c.markdown(status) == "broadcast check 1234") for c in clients)
        assert _get(app.url) == 200
    finally:
        for c in clients:
            c.close()
    assert _get(app.url) == 200


def test_two_clients_pressing_run_together_start_one_solve(app, held):
    assert _wait(lambda: _finished(app))
    app.gui["options"].value = "preset=paper, iters=100"  # held at its first event until both presses landed
    a, b = Client(app.port), Client(app.port)
    try:
        assert a.synced() and b.synced() and _registered(app, 2)
        run_a, run_b = a.uuid("Run"), b.uuid("Run")
        assert run_a == run_b
        go = threading.Barrier(2)

        def press(c: Client) -> None:
            go.wait(5)
            c.press(run_a)

        ts = [threading.Thread(target=press, args=(c,)) for c in (a, b)]
        for t in ts:
            t.start()
        for t in ts:
            t.join(5)
        # exactly one of the two is told a solve is running, in a notification of its own
        assert _wait(lambda: len(a.notifications()) + len(b.notifications()) >= 1)
        told = [c for c in (a, b) if c.notifications()]
        assert len(told) == 1 and len(told[0].notifications()) == 1
        assert "already running" in told[0].notifications()[0]
        worker = app.worker
        assert worker is not None
        status = _status_uuid(app)
        assert worker.running and "solving" in app.gui["status"].content  # the shared status still shows the solve
        held.set()
        assert worker.join(120) and worker.error is None and worker.result.status == "ok"
        starts = [e for e in worker.recorder.events if isinstance(e, StageStart) and e.stage == "refine"]
        assert len(starts) == 1 and app.worker is worker  # one solve, not two in a row
        assert _wait(lambda: _finished(app))
        assert all(c.wait_for(lambda _ms, c=c: "**ok**" in (c.markdown(status) or "")) for c in (a, b))
        # a client's messages arrive in order, and the refused press's notification was sent
        # before the held solve was released: a second, wrong one would have arrived by now
        assert [len(c.notifications()) for c in (a, b)] in ([1, 0], [0, 1])
    finally:
        a.close()
        b.close()
        app.gui["options"].value = "preset=paper, iters=12"


def test_a_client_closing_mid_run_leaves_the_server_up(app, held):
    assert _wait(lambda: _finished(app))
    app.gui["options"].value = "preset=paper, iters=100"
    c = Client(app.port)
    try:
        assert c.synced() and _registered(app, 1)
        c.press(c.uuid("Run"))
        assert _wait(lambda: app.worker is not None and app.worker.running)
        worker = app.worker
    finally:
        c.close()
        app.gui["options"].value = "preset=paper, iters=12"
    assert worker.running, "the solve ended before the client left: not a mid-run close"
    assert _get(app.url) == 200  # answers while the orphaned solve runs
    assert worker.running
    held.set()
    assert worker.join(120) and worker.error is None and worker.result.status == "ok"
    assert _wait(lambda: _finished(app))
    late = Client(app.port)  # a new client gets the finished run's state
    try:
        assert late.synced()
        assert "**ok**" in late.markdown(_status_uuid(app))
    finally:
        late.close()
    assert len(app.timeline) == 101


GARBAGE = [
    b"",
    b"\x00\xff\x13 not msgpack at all",
    msgspec.msgpack.encode(12345),
    msgspec.msgpack.encode({"no": "type"}),
    msgspec.msgpack.encode({"type": "NoSuchMessage", "x": 1}),
    msgspec.msgpack.encode({"type": "GuiUpdateMessage"}),  # fields missing
    msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": "no-such-uuid", "updates": {"value": 1}}),
    msgspec.msgpack.encode({"type": "SceneNodeUpdateMessage", "name": "/world/nope", "updates": {"x": [1, 2]}}),
    "a text frame",
]


def test_garbage_on_the_websocket_drops_only_that_connection(app):
    assert _wait(lambda: _finished(app))
    status_before = app.gui["status"].content
    watcher = Client(app.port)  # an honest client, connected throughout
    try:
        assert watcher.synced()
        for payload in GARBAGE:
            c = Client(app.port)
            try:
                assert c.synced()
                c.ws.send(payload)
                c.closed.wait(0.5)  # the server may drop it (a bad frame) or ignore the message
            finally:
                c.close()
            assert _get(app.url) == 200, payload
        # a share-URL request (any client may send one) opens no public tunnel
        c = Client(app.port)
        try:
            assert c.synced()
            c.send({"type": "ShareUrlRequest"})
            time.sleep(0.5)
            assert app.server._share_tunnel is None
            assert not any(m["type"] == "ShareUrlUpdated" and m["share_url"] for m in c.snapshot())
            theme = [m for m in c.snapshot() if m["type"] == "ThemeConfigurationMessage"]
            assert theme and theme[-1]["show_share_button"] is False
        finally:
            c.close()
        assert not watcher.closed.is_set()
        assert app.gui["status"].content == status_before
        assert app.worker is None or not app.worker.running
        # the watcher still gets updates
        app._status("still here 42")
        assert watcher.wait_for(lambda _ms: watcher.markdown(_status_uuid(app)) == "still here 42")
    finally:
        watcher.close()


def test_bad_values_from_a_client_become_an_error_line_not_a_solve(app):
    assert _wait(lambda: _finished(app))
    c = Client(app.port)
    try:
        assert c.synced() and _registered(app, 1)
        status, worker = _status_uuid(app), app.worker
        for label, key, value, expect in (("Keypoint noise (px)", "noise", -3.0, "keypoint_noise_px"),
                                          ("Keypoint noise (px)", "noise", float("nan"), "keypoint_noise_px"),
                                          ("Options", "options", "iters=abc", "iters"),
                                          ("Options", "options", "nope=1", "nope"),
                                          ("Reference", "ref", "no-such-frame", "no-such-frame")):
            c.send({"type": "GuiUpdateMessage", "uuid": c.uuid(label), "updates": {"value": value}})
            assert _wait(lambda: applied(app.gui[key].value, value)), (label, value)  # then the press
            c.press(c.uuid("Run"))
            assert c.wait_for(lambda _ms: expect in (c.markdown(status) or "") and "error" in c.markdown(status)), \
                (label, value, c.markdown(status))
            assert app.worker is worker, (label, value)  # nothing was started
            app.gui["noise"].value, app.gui["options"].value, app.gui["ref"].value = 0.0, "iters=12", "frame-000000"
            reset_status(app, c)
        assert _get(app.url) == 200
    finally:
        c.close()


def test_close_stops_a_running_solve(seq_path):
    a = ViewerApp(seq_path, ref="0", query="1", method="planar", features="gt", options={"preset": "paper", "iters": 10000},
                  port=0)  # the most steps a refinement takes (methods.pnp.SIZE_BOUNDS): far longer than the test
    try:
        w = a.run()
        assert _wait(lambda: len(w.recorder) > 3)  # inside the refinement
    finally:
        t0 = time.perf_counter()
        a.close()
    assert not w.running and w.stopped and w.error is None and w.result is None
    assert time.perf_counter() - t0 < 8.0
    n = len(w.recorder)
    time.sleep(0.3)
    assert len(w.recorder) == n  # no event after the stop


# ---- refused before anything is served ---------------------------------------------


@pytest.fixture()
def servers(monkeypatch) -> list:
    """The viser servers the app constructs during a test (a spy around the real class)."""
    made: list = []
    real = app_module._LocalViserServer.__init__

    def spy(self, *args, **kwargs):
        made.append(self)
        real(self, *args, **kwargs)

    monkeypatch.setattr(app_module._LocalViserServer, "__init__", spy)
    return made


def _listening() -> socket.socket:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s


def test_a_port_in_use_is_an_error_naming_it(seq_path, servers, capsys):
    with _listening() as busy:
        port = busy.getsockname()[1]
        with pytest.raises(ConfigError, match=rf"127\.0\.0\.1:{port} .*in use.*port 0"):
            ViewerApp(seq_path, method="planar", features="gt", port=port)
        code = main(["view", str(seq_path), "--method", "planar", "--features", "gt", "--port", str(port)])
        err = capsys.readouterr().err.strip()
        assert code == 1 and len(err.splitlines()) == 1 and f":{port}" in err and "in use" in err
        assert servers == []
        # were the check skipped, viser would serve on the next port: the app refuses that too
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(app_module, "check_bind", lambda host, p: ["127.0.0.1"])
            with pytest.raises(ConfigError, match=rf"port {port} .*taken"):
                ViewerApp(seq_path, method="planar", features="gt", port=port)
        assert len(servers) == 1
        with socket.socket() as probe:  # and that server was stopped
            probe.settimeout(2)
            assert probe.connect_ex(("127.0.0.1", servers[0].get_port())) != 0
        # port 0 still serves, on another port
        with ViewerApp(seq_path, method="planar", features="gt", port=0) as a:
            assert a.port not in (0, port) and a.bind == ["127.0.0.1"] and _get(a.url) == 200
            assert a.exposure_warning is None and a.bind_text == f"127.0.0.1:{a.port}"


@pytest.mark.parametrize("extra, expect", [
    (["--option", "nope=1"], "nope"),
    (["--option", "iters=abc"], "iters"),
    (["--method", "nope"], "unknown method"),
    (["--features", "nope"], "unknown feature preset"),
    (["--ref", "nope", "--query", "1"], "frame 'nope'"),
    (["--model", "missing.pt", "--method", "nerfels"], "missing.pt"),
    (["--keypoint-noise", "2", "--features", "sift"], "keypoint_noise_px"),
    (["--port", "70000"], "70000"),
    (["--host", "192.0.2.1"], "192.0.2.1"),  # TEST-NET: not an address of this machine
])
def test_cli_refuses_bad_input_before_serving(seq_path, servers, capsys, extra, expect):
    args = ["view", str(seq_path), "--method", "planar", "--features", "gt", "--port", "0", *extra]
    t0 = time.perf_counter()
    code = main(args)
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1 and err.startswith("nerfels view: error:"), err
    assert expect in err, err
    assert servers == [] and time.perf_counter() - t0 < 10.0


def test_a_pairs_csv_naming_a_missing_frame_is_refused(seq_path, tmp_path, servers):
    from nerfels.data.pairs import read_pairs_csv

    good = tmp_path / "pairs.csv"
    assert main(["pairs", str(seq_path), "--out", str(good), "--stride", "1", "--min-overlap", "0", "--max-overlap", "1"]) == 0
    pairs = read_pairs_csv(good)
    assert pairs
    text = good.read_text().splitlines()
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join([text[0], text[1].replace(pairs[0].query, "frame-999999")]) + "\n")
    with pytest.raises((ConfigError, DatasetError), match=r"bad\.csv.*frame-999999"):
        ViewerApp(seq_path, pairs_csv=bad, method="planar", features="gt", port=0)
    assert servers == []


def test_bind_addresses_and_the_exposure_warning():
    assert check_bind("127.0.0.1", 0) == ["127.0.0.1"]
    assert set(check_bind("localhost", 0)) <= {"127.0.0.1", "::1"}
    assert check_bind("0.0.0.0", 0) == ["0.0.0.0"]  # bound once, never listening
    with pytest.raises(ConfigError, match=r"192\.0\.2\.1:0"):
        check_bind("192.0.2.1", 0)
    assert exposure_warning(["127.0.0.1"], 8080) is None
    assert exposure_warning(["127.0.0.1", "::1"], 8080) is None
    for bind, where in ((["0.0.0.0"], "0.0.0.0:8080"), (["::"], "[::]:8080"), (["10.1.2.3"], "10.1.2.3:8080"),
                        (["127.0.0.1", "192.168.1.5"], "127.0.0.1:8080, 192.168.1.5:8080")):
        w = exposure_warning(bind, 8080)
        assert w is not None and where in w and "no authentication" in w, (bind, w)
    assert np.isfinite(app_module.check_keypoint_noise("1.5"))
    for bad in (-1, float("nan"), float("inf"), "abc", None):
        with pytest.raises(ConfigError, match="keypoint_noise_px"):
            app_module.check_keypoint_noise(bad)


def test_a_collection_pairs_csv_is_refused_as_eval_refuses_it(seq_path, tmp_path, servers):
    """Pairs with a scene column belong to a collection: the viewer shows one sequence."""
    from nerfels.data import open_sequence

    seq = open_sequence(seq_path)
    scened = tmp_path / "scene-pairs.csv"
    scened.write_text(f"scene,ref,query,overlap,rot_deg,trans_m\nroom0,{seq.names[0]},{seq.names[1]},0.5,1.0,0.1\n")
    with pytest.raises(ConfigError, match=r"scene-pairs\.csv: the pairs name scenes of a collection \(room0\)"):
        ViewerApp(seq_path, pairs_csv=scened, method="planar", features="gt", port=0)
    assert servers == []
