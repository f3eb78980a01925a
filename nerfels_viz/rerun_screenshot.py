"""A PNG of rerun's viewer showing a nerfels recording (``.rrd``), for the README.

    python -m nerfels_viz.rerun_screenshot RUN.rrd --out docs/figures/rerun-demo.png \\
        [--width 1600 --height 900] [--timeline refine_step] [--time 200]

Starts rerun's own viewer headless (``rerun --headless``: the native viewer painted
off-screen through wgpu, no window, no browser), opens the recording with its sent
blueprint, moves the time cursor to the end of the ``refine_step`` timeline (the final
pose and patches; ``--timeline`` / ``--time`` pick another), collapses the side, time
and top panels so the blueprint's views fill the picture (``--keep-panels`` leaves
them), and asks the viewer for screenshots (``rerun.experimental.ViewerClient``) until
two in a row are identical: chunks stream in on demand, so an early frame may still
show loading spinners.

Needs a wgpu adapter.  Without a GPU that is Mesa's software Vulkan driver lavapipe
(Debian package ``mesa-vulkan-drivers``); with Mesa's OpenGL only, rerun 0.41's
headless viewer panics with "Failed to get render context".  rerun's web viewer in
headless Chromium (SwiftShader WebGL2) was tried too and is not used: on a 2-core
machine the page's main thread did not answer WebDriver within 120 s.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nerfels.atomic import atomic_write
from nerfels.errors import ConfigError, DatasetError, NerfelsError

DEFAULT_TIMELINE = "refine_step"
"""The refinement's timeline (``rerun_sink.TIMELINES["refine"]``): its end is the final pose."""

PANELS_COLLAPSED = {
    "/blueprint_panel": ("PanelBlueprint", {"state": "Collapsed"}),
    "/selection_panel": ("PanelBlueprint", {"state": "Collapsed"}),
    # a collapsed time panel keeps the one-line bar that names the timeline and the time
    "/time_panel": ("TimePanelBlueprint", {"state": "Collapsed"}),
}
"""Blueprint entity -> (archetype, fields) that fold the viewer's panels away."""


@dataclass(frozen=True)
class ScreenshotConfig:
    """How to photograph a recording.

    Args:
        width, height: the viewer's size in logical points (= PNG pixels at scale 1).
        timeline: the timeline to put the cursor on; None: ``DEFAULT_TIMELINE`` when the
            recording has it, else the one the viewer picked.
        time: the time on it; None: the timeline's last time.
        collapse_panels: fold the blueprint, selection and time panels and hide the top bar.
        max_shots: how many screenshots to take at most while waiting for two equal ones.
        timeout_s: seconds to wait for the viewer to start and to load the recording.
        rerun: the ``rerun`` executable; None: the one beside this Python, else on PATH.
    """

    width: int = 1600
    height: int = 900
    timeline: str | None = None
    time: int | None = None
    collapse_panels: bool = True
    max_shots: int = 10
    timeout_s: float = 120.0
    rerun: str | None = None

    def __post_init__(self):
        for name in ("width", "height"):
            v = getattr(self, name)
            if not 64 <= v <= 8192:
                raise ConfigError(f"ScreenshotConfig.{name}={v}: expected 64..8192 pixels")
        if self.max_shots < 2:
            raise ConfigError(f"ScreenshotConfig.max_shots={self.max_shots}: expected >= 2 (two must agree)")
        if self.timeout_s <= 0:
            raise ConfigError(f"ScreenshotConfig.timeout_s={self.timeout_s}: expected > 0 seconds")


@dataclass(frozen=True)
class ScreenshotResult:
    """What was photographed: the PNG, its size, the time shown, and whether it settled."""

    path: Path
    width: int
    height: int
    timeline: str
    time: int
    shots: int  # screenshots taken
    settled: bool  # the last two were identical (nothing was still loading or animating)


def png_size(png: bytes) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk; ValueError if ``png`` is not a PNG."""
    if len(png) < 24 or png[:8] != b"\x89PNG\r\n\x1a\n" or png[12:16] != b"IHDR":
        raise ValueError(f"not a PNG ({len(png)} bytes, starts {png[:8]!r})")
    w, h = struct.unpack(">II", png[16:24])
    return int(w), int(h)


def find_rerun(explicit: str | None = None) -> str:
    """The ``rerun`` CLI: ``explicit``, else the one installed beside this Python
    (rerun-sdk's console script), else the first on PATH."""
    if explicit is not None:
        if not (Path(explicit).is_file() or shutil.which(explicit)):
            raise ConfigError(f"--rerun {explicit}: no such executable")
        return explicit
    beside = Path(sys.executable).with_name("rerun")
    if beside.is_file():
        return str(beside)
    found = shutil.which("rerun")
    if found is None:
        raise NerfelsError("the rerun CLI is not installed (pip package rerun-sdk, which nerfels[viz] pulls in)")
    return found


def pick_time(timelines: list[Any], timeline: str | None, time_: int | None) -> tuple[str, str, int]:
    """(timeline name, its time type, time) to show.

    Args:
        timelines: the recording's timelines, each with ``name``, ``time_type``, ``start``,
            ``end`` (``ViewerState.recordings[i].timelines``).
        timeline: wanted name, or None for ``DEFAULT_TIMELINE`` if present, else the first
            sequence timeline, else the first one.
        time_: wanted time (must lie in the timeline's range), or None for its end.
    """
    if not timelines:
        raise ConfigError("the recording has no timelines (nothing was logged on one)")
    by_name = {t.name: t for t in timelines}
    if timeline is None:
        seq = [t for t in timelines if t.time_type == "sequence"]
        chosen = by_name.get(DEFAULT_TIMELINE) or (seq[0] if seq else timelines[0])
    elif timeline in by_name:
        chosen = by_name[timeline]
    else:
        raise ConfigError(f"--timeline {timeline}: not in the recording; it has {sorted(by_name)}")
    if time_ is None:
        time_ = int(chosen.end)
    elif not int(chosen.start) <= time_ <= int(chosen.end):
        raise ConfigError(f"--time {time_}: outside timeline {chosen.name}'s range {chosen.start}..{chosen.end}")
    return chosen.name, chosen.time_type, int(time_)


def collapse_panels(blueprint: dict[str, dict]) -> dict[str, dict]:
    """A copy of a blueprint (``ViewerClient.get_blueprint().blueprint``: entity path ->
    archetype -> field -> value) with ``PANELS_COLLAPSED`` merged in, other fields kept."""
    out = {path: {arch: dict(fields) for arch, fields in archs.items()} for path, archs in blueprint.items()}
    for path, (arch, fields) in PANELS_COLLAPSED.items():
        out.setdefault(path, {}).setdefault(arch, {}).update(fields)
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _HeadlessViewer:
    """``rerun --headless`` on a free local port, with its log in a temporary folder."""

    def __init__(self, rerun: str, width: int, height: int):
        self._tmp = tempfile.TemporaryDirectory(prefix="nerfels-rerun-")
        tmp = Path(self._tmp.name)
        runtime = tmp / "xdg"  # winit / wgpu want a private XDG_RUNTIME_DIR, else they print errors
        runtime.mkdir(mode=0o700)
        self.log_path = tmp / "viewer.log"
        self.port = _free_port()
        self.url = f"rerun+http://127.0.0.1:{self.port}/proxy"
        cmd = [rerun, "--headless", "--bind", "127.0.0.1", "--port", str(self.port), "--hide-welcome-screen",
               "--window-size", f"{width}x{height}", "--threads", "1"]  # one thread: the CPU is shared
        env = {**os.environ, "XDG_RUNTIME_DIR": str(runtime)}
        self._log = open(self.log_path, "wb")
        # its own session: rerun-sdk's ``rerun`` script is a Python wrapper that starts the real
        # binary as a child, so stopping only the wrapper would leave the viewer running
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     env=env, start_new_session=True)

    def log_tail(self, n: int = 15) -> str:
        lines = self.log_path.read_text(errors="replace").splitlines()
        # drop the Rust backtrace frames; the panic message and warnings are what helps
        keep = [ln for ln in lines if not ln.lstrip()[:1].isdigit() and not ln.lstrip().startswith("at ")]
        return "\n".join(keep[-n:])

    def wait_for(self, ready, deadline: float, doing: str, late: str, period: float):
        """Call ``ready()`` every ``period`` s until it returns something true, and return that;
        the viewer's exit (``doing``: what it was doing, e.g. "while loading X") or the
        monotonic ``deadline`` (``late``: the message) raises its ``failure``."""
        while not (got := ready()):
            if self.proc.poll() is not None:
                raise self.failure(f"exited with status {self.proc.returncode} {doing}")
            if time.monotonic() > deadline:
                raise self.failure(late)
            time.sleep(period)
        return got

    def failure(self, what: str) -> NerfelsError:
        tail = self.log_tail()
        hint = ""
        if "No graphics adapter" in tail or "render context" in tail:
            hint = ("\nno usable wgpu adapter: without a GPU install Mesa's software Vulkan driver "
                    "(Debian: apt-get install mesa-vulkan-drivers)")
        return NerfelsError(f"rerun headless viewer: {what}\n--- viewer log (last lines) ---\n{tail}{hint}")

    def _signal_group(self, sig: int) -> None:
        try:
            os.killpg(self.proc.pid, sig)  # the wrapper and the viewer binary it started
        except ProcessLookupError:
            pass

    def _group_alive(self) -> bool:
        try:
            os.killpg(self.proc.pid, 0)
            return True
        except ProcessLookupError:
            return False

    def members(self) -> list[int]:
        """Pids of the viewer's process group (the wrapper and the binary it started) that
        are still running, zombies left out (an orphan's zombie waits for whoever reaps it)."""
        import psutil  # a dependency of rerun-sdk

        found = []
        for p in psutil.process_iter(["status"]):
            try:
                if os.getpgid(p.pid) == self.proc.pid and p.info["status"] != psutil.STATUS_ZOMBIE:
                    found.append(p.pid)
            except (ProcessLookupError, PermissionError, psutil.Error):
                continue
        return found

    def close(self) -> None:
        """Stop the wrapper and the viewer (SIGTERM, then SIGKILL after 10 s), and return once
        neither runs any more (a SIGKILLed viewer on a loaded machine takes a while to end:
        before, close returned while it was still exiting)."""
        self._signal_group(signal.SIGTERM)
        deadline = time.monotonic() + 10
        while self._group_alive() and self.members() and time.monotonic() < deadline:
            self.proc.poll()  # reap the wrapper, else its zombie keeps the group alive
            time.sleep(0.1)
        if self.members():
            self._signal_group(signal.SIGKILL)
        self.proc.wait(5)
        deadline = time.monotonic() + 30
        while self.members() and time.monotonic() < deadline:
            time.sleep(0.1)
        self._log.close()
        self._tmp.cleanup()


def take_screenshot(rrd: str | Path, out: str | Path, config: ScreenshotConfig = ScreenshotConfig(),
                    progress=print) -> ScreenshotResult:
    """Open ``rrd`` in a headless rerun viewer and write its screenshot to ``out`` (PNG).

    Raises DatasetError if ``rrd`` is missing or not a rerun recording, ConfigError for a
    timeline or time the recording lacks, NerfelsError if the viewer cannot start or paint
    (the message carries the viewer's log).
    """
    from rerun.experimental import ViewerClient

    rrd, out = Path(rrd).resolve(), Path(out)
    if not rrd.is_file():
        raise DatasetError(rrd, "no such recording (expected an .rrd written by nerfels record / nerfels demo)")
    with open(rrd, "rb") as f:
        magic = f.read(4)
    if magic not in (b"RRF2", b"RRF1", b"RRF0"):  # rerun's file header
        raise DatasetError(rrd, f"not a rerun recording (starts {magic!r}, expected b'RRF2')")
    viewer = _HeadlessViewer(find_rerun(config.rerun), config.width, config.height)
    try:
        deadline = time.monotonic() + config.timeout_s
        while True:  # the gRPC server answers once the viewer is up (connecting earlier raises)
            if viewer.proc.poll() is not None:
                raise viewer.failure(f"exited with status {viewer.proc.returncode} while starting")
            try:
                client = ViewerClient.connect(viewer.url)
                client.get_state()
                break
            except (ConnectionError, TimeoutError, RuntimeError):
                if time.monotonic() > deadline:
                    raise viewer.failure(f"did not answer within {config.timeout_s:.0f} s") from None
                time.sleep(0.5)
        opened = client.open(str(rrd))
        if not opened.store_ids:
            raise DatasetError(rrd, "rerun opened no recording from this file")
        store = opened.store_ids[0]

        def recording(state):  # this file's recording in the viewer's state, None before it shows
            return next((r for r in state.recordings if r.store_id == store), None)

        def loaded():
            state = client.get_state()
            rec = recording(state)
            return rec if not state.loading and rec is not None and rec.timelines else None

        # `open` returns after ~10 s at most; poll until the file is read
        rec = viewer.wait_for(loaded, deadline, f"while loading {rrd}",
                              f"{rrd} still loading after {config.timeout_s:.0f} s", period=0.5)
        name, kind, t = pick_time(rec.timelines, config.timeline, config.time)
        if config.collapse_panels:
            bp = client.get_blueprint(store_id=store)
            client.set_blueprint(collapse_panels(bp.blueprint), store_id=store)
            client.run_command("ui.toggle_top_panel")  # a fresh viewer shows it
        import numpy as np  # the SDK takes nanoseconds as numpy datetime / timedelta

        when = {"sequence": {"sequence": t}, "duration": {"duration": np.timedelta64(t, "ns")},
                "timestamp": {"timestamp": np.datetime64(t, "ns")}}[kind]
        client.set_time(name, play_state="paused", recording=store, **when)
        def at_cursor():
            rec = recording(client.get_state())
            return rec is not None and (rec.current_timeline, rec.current_time) == (name, t)

        # the cursor where it was asked before any shot counts (the viewer takes commands asynchronously)
        viewer.wait_for(at_cursor, deadline, f"while moving to {name} = {t}",
                        f"the time cursor did not reach {name} = {t} within {config.timeout_s:.0f} s", period=0.1)
        progress(f"viewer up, {rrd.name} loaded; showing {name} = {t}")

        previous, png, shots, settled = None, None, 0, False
        while shots < config.max_shots:
            shots += 1
            try:
                png = client.take_screenshot()  # blocks until painted (15 s at most)
            except (TimeoutError, RuntimeError) as exc:  # the first frames compile shaders on a CPU rasteriser
                if viewer.proc.poll() is not None:
                    raise viewer.failure(f"exited with status {viewer.proc.returncode} while painting") from None
                progress(f"  shot {shots}: {type(exc).__name__}: {str(exc)[:80]}; retrying")
                continue
            progress(f"  shot {shots}: {len(png)} bytes")
            if png == previous:  # same pixels twice: everything needed has streamed in
                settled = True
                break
            previous = png
            time.sleep(1.0)  # let on-demand chunks arrive between shots
        if png is None:
            raise viewer.failure(f"no screenshot in {shots} tries")
        w, h = png_size(png)
        out.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(out, "wb") as f:  # a README never links a half-written PNG
            f.write(png)
        return ScreenshotResult(out, w, h, name, t, shots, settled)
    finally:
        viewer.close()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                epilog="example: python -m nerfels_viz.rerun_screenshot runs/demo/demo.rrd "
                                       "--out docs/figures/rerun-demo.png")
    p.add_argument("rrd", help="the recording (nerfels record / nerfels demo)")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--width", type=int, default=1600, help="viewer width in pixels (default 1600)")
    p.add_argument("--height", type=int, default=900, help="viewer height in pixels (default 900)")
    p.add_argument("--timeline", default=None, help=f"timeline to show (default {DEFAULT_TIMELINE} if present)")
    p.add_argument("--time", type=int, default=None, help="time on it (default: its last)")
    p.add_argument("--keep-panels", action="store_true", help="keep the blueprint / selection / time panels open")
    p.add_argument("--max-shots", type=int, default=10, help="screenshots to try while waiting for two equal")
    p.add_argument("--timeout", type=float, default=120.0, help="seconds to start the viewer and load the file")
    p.add_argument("--rerun", default=None, help="the rerun executable (default: beside this Python, else PATH)")
    a = p.parse_args(argv)
    try:
        cfg = ScreenshotConfig(width=a.width, height=a.height, timeline=a.timeline, time=a.time,
                               collapse_panels=not a.keep_panels, max_shots=a.max_shots, timeout_s=a.timeout,
                               rerun=a.rerun)
        t0 = time.perf_counter()
        r = take_screenshot(a.rrd, a.out, cfg)
    except NerfelsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    note = "" if r.settled else f" (not settled after {r.shots} shots: the last one is kept)"
    print(f"wrote {r.path} ({r.width}x{r.height}, {r.timeline} = {r.time}, {r.shots} shots, "
          f"{time.perf_counter() - t0:.1f} s){note}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
