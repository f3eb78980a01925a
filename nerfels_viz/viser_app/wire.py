"""A websocket client of the viser app that speaks viser's wire protocol, for
``nerfels bench view`` (a browser's share of the messages, a client flooding the server).

As viser's browser client does: the ``viser-v<version>`` subprotocol; client -> server
one msgpack message per binary frame, the first a ``ViewerCameraMessage`` (before it
the server drops the client's GUI events); server -> client frames of [u64 msgpack
size][u64 zstd size][zstd msgpack ``{"messages": [...]}``][binary buffers].

Run as a process of its own (``python -m nerfels_viz.viser_app.wire PORT MODE ...``),
so its decoding does not share the server's Python lock, as a browser would not:

- ``read``: read every message until stdin closes; print ``{"messages", "bytes"}``.
- ``press RUN_UUID STATUS_UUID``: press the Run button, then wait until the status
  markdown shows a finished run (``**ok**``, ``**failed**``, ...: a bold word other
  than ``busy`` / ``error`` after the press); print ``{"seconds"}`` from the press.
- ``flood UUID RATE MAX``: send ``RATE`` slider moves a second (values alternating
  between 0 and ``MAX``) to GUI element ``UUID`` until stdin closes, reading what the
  server sends meanwhile; print ``{"sent", "seconds"}``.
"""

from __future__ import annotations

import json
import sys
import threading
import time

CAMERA = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, 0.0, -1.0], "fov": 1.0,
          "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 640, "look_at": [0.0, 0.0, 1.0],
          "up_direction": [0.0, -1.0, 0.0]}


def decode(raw: bytes) -> list[dict]:
    """The messages of one server -> client frame (module docstring)."""
    import msgspec
    import zstandard

    n, c = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16:16 + c], max_output_size=n)
    return msgspec.msgpack.decode(inner)["messages"]


class WireClient:
    """One client: connects, sends the camera message, reads every frame in a thread
    (``messages`` counts them, ``on_message`` sees each decoded message)."""

    def __init__(self, port: int, on_message=None, timeout: float = 30.0):
        import viser
        from websockets.sync.client import connect

        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                          open_timeout=timeout, close_timeout=2, max_size=None)
        self.on_message = on_message
        self.messages = self.bytes = 0
        self.closed = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.send(CAMERA)

    def _read(self) -> None:
        try:
            for raw in self.ws:
                self.bytes += len(raw)
                for m in decode(raw):
                    self.messages += 1
                    if self.on_message is not None:
                        self.on_message(m)
        except Exception:  # the connection closed
            pass
        finally:
            self.closed.set()

    def send(self, message: dict) -> None:
        import msgspec

        self.ws.send(msgspec.msgpack.encode(message))

    def close(self) -> None:
        self.ws.close()
        self._reader.join(5)


def _status_of(uuid: str):
    """(a list the latest markdown of element ``uuid`` is appended to, the on_message)."""
    seen: list[str] = []

    def on_message(m: dict) -> None:
        if m.get("uuid") != uuid:
            return
        if m["type"] == "GuiMarkdownMessage":
            seen.append(m["props"]["_markdown"])
        elif m["type"] == "GuiUpdateMessage" and "_markdown" in m.get("updates", {}):
            seen.append(m["updates"]["_markdown"])

    return seen, on_message


def _finished(text: str) -> bool:
    return text.startswith("**") and not text.startswith(("**busy", "**error"))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    port, mode, rest = int(argv[0]), argv[1], argv[2:]
    if mode == "read":
        c = WireClient(port)
        sys.stdin.read()
        c.close()
        print(json.dumps({"messages": c.messages, "bytes": c.bytes}), flush=True)
    elif mode == "press":
        run_uuid, status_uuid = rest
        seen, on_message = _status_of(status_uuid)
        c = WireClient(port, on_message)
        time.sleep(1.0)  # the state's replay
        n = len(seen)
        t0 = time.perf_counter()
        c.send({"type": "GuiUpdateMessage", "uuid": run_uuid, "updates": {"value": True}})
        deadline = t0 + 1800
        while time.perf_counter() < deadline and not any(_finished(s) for s in seen[n:]):
            time.sleep(0.01)
        done = next((s for s in seen[n:] if _finished(s)), None)
        print(json.dumps({"seconds": time.perf_counter() - t0, "status": done}), flush=True)
        c.close()
    elif mode == "flood":
        uuid, rate, top = rest[0], float(rest[1]), int(rest[2])
        c = WireClient(port)
        stop = threading.Event()
        threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
        sent, t0 = 0, time.perf_counter()
        while not stop.is_set() and not c.closed.is_set():
            due = t0 + sent / rate
            wait = due - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            try:
                c.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": top if sent % 2 else 0}})
            except Exception:  # the server dropped the connection (e.g. a missed keepalive under load)
                break
            sent += 1
        seconds = time.perf_counter() - t0
        dropped = c.closed.is_set() and not stop.is_set()
        c.close()
        print(json.dumps({"sent": sent, "seconds": seconds, "dropped": dropped}), flush=True)
    else:
        print(f"unknown mode {mode!r}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
