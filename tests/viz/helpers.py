"""What the viewer tests share: a tiny synthetic sequence with exact poses, waiting
until the app's poll thread has shown a finished solve, solves whose length the test
sets rather than the machine's speed (``held_solves``, ``paced_solves``), clean signals
for a command run as a child process, and a command signalled once it is at work
(``signal_when_ready``; the basin's worker tests use it too)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable


def tiny_sequence(tmp_path_factory, name: str, frames: int = 3, width: int = 96, height: int = 72) -> Path:
    """A ``nerfels synth`` room of ``frames`` frames at ``width`` x ``height`` in a fresh folder."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp(name) / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=frames, width=width, height=height), progress=False)
    return root


SHOWN_S = 60.0  # the bound on the poll thread showing a finished solve (10 s was tight: module docstring)
HOLD_S = 120.0  # the bound on a held solve's wait, should a test never release it


def wait_shown(app, timeout: float = SHOWN_S) -> bool:
    """Whether the app's poll thread showed its finished solve within ``timeout`` s.

    A bound, not a time the test expects: after a redraw that cost ``c`` CPU seconds the
    poll thread waits ``c / LIVE_SHARE`` before the next (``controller``), so on a slow or
    loaded machine the end of a solve is shown seconds after it ended (10 s was too few)."""
    deadline = time.time() + timeout
    while app._seen != -2 and time.time() < deadline:
        time.sleep(0.05)
    return app._seen == -2


SOLVE_THREAD = "nerfels-solve"  # ``SolveWorker``'s thread: the app's solve and each run of a compare


@contextlib.contextmanager
def gated_solves(gate: Callable[[Any, Any], None]):
    """Within the block, every viewer solve thread (``SOLVE_THREAD``) calls ``gate(recorder,
    event)`` before its ``LiveRecorder`` keeps ``event`` (the app's and a compare's solves; a
    basin's starts run in the Basin panel's thread and are not gated).  The solve itself is
    the real one: only when its events are kept is up to the test.  Usable in a module fixture
    (its own ``MonkeyPatch``)."""
    import pytest

    from nerfels_viz.viser_app.worker import LiveRecorder

    on_event = LiveRecorder.on_event

    def gated(self, event) -> None:
        if threading.current_thread().name == SOLVE_THREAD:
            gate(self, event)
        on_event(self, event)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(LiveRecorder, "on_event", gated)
        yield


@contextlib.contextmanager
def held_solves(timeout: float = HOLD_S):
    """Solves held at their first event until the test sets the yielded ``threading.Event``
    (then they run on at full speed); set again on leaving the block.  For a check that
    needs a solve still running (a second Run refused, a client leaving mid-run): a solve
    of any number of iterations may end before the check on a fast machine (100 took 0.3 s
    on CI), a held one cannot."""
    release = threading.Event()
    try:
        with gated_solves(lambda _rec, _event: release.wait(timeout)):
            yield release
    finally:
        release.set()


@contextlib.contextmanager
def paced_solves(step_s: float = 0.005):
    """Solves that take at least ``step_s`` wall seconds per refinement step (``StepState``),
    however fast the machine: a solve of N steps lasts at least ``N * step_s``.  For checks
    of what a person sees during a solve (the slider following it, the live status line),
    which need the solve to outlast a few of the viewer's ``LIVE_MIN_S`` redraws.  The pause
    is a sleep: it uses no CPU, so the viewer's CPU-share rule (``LIVE_SOLVER_SHARE``) is
    not loosened by it."""
    from nerfels.solve.events import StepState

    def pace(_rec, event) -> None:
        if isinstance(event, StepState):
            time.sleep(step_s)

    with gated_solves(pace):
        yield


def default_signals() -> None:
    """``preexec_fn`` of a command a signal test runs: SIGINT, SIGTERM and SIGHUP at their
    defaults and unblocked, so the command meets the signals as from a shell, whatever an
    earlier test in this pytest process, or the way pytest itself was started (``nohup``
    ignores SIGHUP), left in its signal dispositions or mask (inherited across exec)."""
    signals = {signal.SIGINT, signal.SIGTERM} | ({signal.SIGHUP} if hasattr(signal, "SIGHUP") else set())
    for s in signals:
        signal.signal(s, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, signals)


REPO = Path(__file__).resolve().parents[2]


@dataclass
class Signalled:
    """What ``signal_when_ready`` saw: the exit status, the whole stderr, and what its
    ``at_signal`` / ``after_signal`` hooks returned."""

    rc: int
    err: str
    at_signal: Any = None
    after_signal: Any = None


def signal_when_ready(argv: list[str], sig: int, ready: Callable[[subprocess.Popen], bool], what: str,
                      timeout: float, settle: float = 0.0,
                      at_signal: Callable[[subprocess.Popen], Any] | None = None,
                      after_signal: Callable[[subprocess.Popen], Any] | None = None,
                      imports: tuple[str, ...] = ()) -> Signalled:
    """Run ``python -m nerfels.cli ARGV`` (this checkout's code; stdout dropped, signals
    at their defaults: ``default_signals``), wait until ``ready(proc)`` (the test fails,
    with its stderr, if the command ends first, and with "the {what} never started" after
    ``timeout`` s), sleep ``settle`` s, call ``at_signal(proc)``, send ``sig``, call
    ``after_signal(proc)`` and wait for the exit (``timeout`` s); the process is killed
    and reaped whatever happens.  ``imports``: modules the command imports first (the
    console script then runs as ``-m nerfels.cli`` does), e.g. a test's module that
    registers a method of its own."""
    head = (["-c", "".join(f"import {m}\n" for m in imports) + "from nerfels.cli import console\nconsole()\n"]
            if imports else ["-m", "nerfels.cli"])
    proc = subprocess.Popen([sys.executable, *head, *argv], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, preexec_fn=default_signals, cwd=REPO,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        deadline = time.monotonic() + timeout
        while not ready(proc):
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, f"the {what} never started"
            time.sleep(0.05)
        time.sleep(settle)
        seen = at_signal(proc) if at_signal is not None else None
        proc.send_signal(sig)
        later = after_signal(proc) if after_signal is not None else None
        rc = proc.wait(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return Signalled(rc=rc, err=proc.stderr.read(), at_signal=seen, after_signal=later)
