"""What the viewer tests share: a tiny synthetic sequence with exact poses, waiting
until the app's poll thread has shown a finished solve, clean signals for a command
run as a child process, and a command signalled once it is at work
(``signal_when_ready``; the basin's worker tests use it too)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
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


def wait_shown(app, timeout: float = 10.0) -> bool:
    """Whether the app's poll thread showed its finished solve within ``timeout`` s."""
    deadline = time.time() + timeout
    while app._seen != -2 and time.time() < deadline:
        time.sleep(0.05)
    return app._seen == -2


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
                      after_signal: Callable[[subprocess.Popen], Any] | None = None) -> Signalled:
    """Run ``python -m nerfels.cli ARGV`` (this checkout's code; stdout dropped, signals
    at their defaults: ``default_signals``), wait until ``ready(proc)`` (the test fails,
    with its stderr, if the command ends first, and with "the {what} never started" after
    ``timeout`` s), sleep ``settle`` s, call ``at_signal(proc)``, send ``sig``, call
    ``after_signal(proc)`` and wait for the exit (``timeout`` s); the process is killed
    and reaped whatever happens."""
    proc = subprocess.Popen([sys.executable, "-m", "nerfels.cli", *argv], stdout=subprocess.DEVNULL,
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
