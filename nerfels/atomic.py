"""Atomic file writes: a reader sees the old file or the new one, never half of one.

Every artefact the project writes over a possibly good earlier one (results JSON, pairs
CSV, event histories, caches) goes through :func:`atomic_write`: the bytes go to a
temporary file in the target's folder (same filesystem, so the final rename is atomic),
are flushed to disk, get the permissions a plain ``open`` would give (``mkstemp``
creates files readable by their owner only), and then replace the target.  If writing
fails or is interrupted the target is untouched and the temporary file removed.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", **open_kwargs) -> Iterator[IO]:
    """``with atomic_write(path, "wb") as f: ...`` writes ``path`` atomically.

    ``mode`` is ``"w"`` (text; ``encoding`` defaults to UTF-8) or ``"wb"``; extra
    keyword arguments go to ``open`` (e.g. ``newline=""`` for CSV).
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    if mode == "w":
        open_kwargs.setdefault("encoding", "utf-8")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **open_kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        if exc.filename is None and exc.errno is not None:  # a write or fsync (a full disk): name the target
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
