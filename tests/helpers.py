"""Helpers shared by test packages (import as ``from tests.helpers import ...``): a real
full disk (the fixture that mounts one is ``full_disk`` in ``tests/conftest.py``), and a
script of ``scripts/`` imported as a module (``load_script``)."""

from __future__ import annotations

import os
from pathlib import Path


def fill_disk(folder: Path, leave_bytes: int) -> None:
    """Fill ``folder``'s file system up to ``leave_bytes`` free (one file named filler)."""
    stat = os.statvfs(folder)
    with open(Path(folder) / "filler", "wb") as f:
        os.posix_fallocate(f.fileno(), 0, stat.f_bavail * stat.f_frsize - leave_bytes)


def load_script(name: str):
    """``scripts/<name>.py`` imported as a module (the scripts are not a package), entered in
    ``sys.modules`` under ``name`` before it runs (a dataclass of the script looks its module
    up there)."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod
