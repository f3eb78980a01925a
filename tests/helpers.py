"""Helpers shared by test packages (import as ``from tests.helpers import ...``): a real
full disk (the fixture that mounts one is ``full_disk`` in ``tests/conftest.py``), a
script of ``scripts/`` imported as a module (``load_script``), the tiny mined room that
the training, inversion and ``nerfels``-method tests share (``tiny_room``), and torch's
intra-op thread count set for a block and restored after it (``torch_threads``)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """torch's intra-op thread count is ``n`` inside the block and what it was before
    after it (also when the block raises)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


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


def tiny_room(base: Path):
    """``(sequence folder, MinedSet)``: the 12-frame 160 x 120 synthetic room and its mined
    set (12 x 12 crops, at most 16 Nerfels 0.3 m apart), made once under ``base / "tiny_room"``
    (~2.5 CPU s) and reused by every later call with the same ``base`` (``mine_dataset``
    finds its own result).  ``tests/methods/conftest.py``'s model, ``tests/train``'s
    ``tiny_mined`` and ``tests/solve/test_inversion.py`` made the same room three times."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence
    from nerfels.mining import MiningConfig, mine_dataset

    root = Path(base) / "tiny_room"
    seq, done = root / "seq", root / "seq.done"
    if not done.exists():
        write_synthetic_sequence(seq, SynthConfig(frames=12, width=160, height=120), progress=False)
        done.touch()
    mined, _ = mine_dataset(seq, root / "mined", MiningConfig(crop_size=12, max_nerfels=16, min_spacing=0.3),
                            progress=False)
    return seq, mined
