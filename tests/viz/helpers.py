"""What the viewer tests share: a tiny synthetic sequence with exact poses, waiting
until the app's poll thread has shown a finished solve, and clean signals for a command
run as a child process."""

from __future__ import annotations

import signal
import time
from pathlib import Path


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
    """``preexec_fn`` of a command a signal test runs: SIGINT and SIGTERM at their defaults
    and unblocked, so the command meets the signals as from a shell, whatever an earlier
    test in this pytest process left in its signal dispositions or mask (inherited across
    exec)."""
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
