"""Helpers shared by test packages (import as ``from tests.helpers import ...``): a real
full disk.  The fixture that mounts one is ``full_disk`` in ``tests/conftest.py``."""

from __future__ import annotations

import os
from pathlib import Path


def fill_disk(folder: Path, leave_bytes: int) -> None:
    """Fill ``folder``'s file system up to ``leave_bytes`` free (one file named filler)."""
    stat = os.statvfs(folder)
    with open(Path(folder) / "filler", "wb") as f:
        os.posix_fallocate(f.fileno(), 0, stat.f_bavail * stat.f_frsize - leave_bytes)
