"""What the viewer tests share: a tiny synthetic sequence with exact poses, and waiting
until the app's poll thread has shown a finished solve."""

from __future__ import annotations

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
