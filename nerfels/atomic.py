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
import errno
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def _temporary(path: Path, mode: str, **open_kwargs) -> Iterator[tuple[IO, str]]:
    """``(file, name)`` of a new temporary file beside ``path``; when the block ends it is
    flushed to disk and given a plain ``open``'s permissions.  If writing fails it is
    removed again (an OSError of a write or fsync, a full disk, then names ``path``)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **open_kwargs) as f:
            yield f, tmp
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        if exc.filename is None and exc.errno is not None:  # a write or fsync (a full disk): name the target
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _replace(tmp: str, path: Path) -> None:
    try:
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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
    with _temporary(path, mode, **open_kwargs) as (f, tmp):
        yield f
    _replace(tmp, path)


def _temporary_bytes(path: Path, data: bytes) -> str:
    """``data`` in a flushed temporary file beside ``path`` (``_temporary``); its name."""
    with _temporary(path, "wb") as (f, tmp):
        f.write(data)
    return tmp


def atomic_write_files(files: "list[tuple[str | Path, bytes]]") -> None:
    """Write several files that belong together (a model and its report): every file's
    bytes go to a temporary beside it first, and only when all of them are written are
    they renamed over their targets, in the order given.  A write that fails (a full
    disk) leaves every target as it was and no temporary behind.  The renames are not
    one atomic step: a reader that must see the files agree checks a shared mark in them
    (``nerfels.train.checkpoint`` puts one id in ``model.pt`` and ``model.json``) and
    should be given the files in the order in which a half-renamed set reads as
    mismatched."""
    written: list[tuple[str, Path]] = []
    try:
        for path, data in files:
            written.append((_temporary_bytes(Path(path), data), Path(path)))
    except BaseException:
        for tmp, _ in written:
            Path(tmp).unlink(missing_ok=True)
        raise
    for i, (tmp, path) in enumerate(written):
        try:
            os.replace(tmp, path)
        except BaseException:
            for later, _ in written[i:]:
                Path(later).unlink(missing_ok=True)
            raise


def check_room(path: str | Path, nbytes: int) -> None:
    """OSError naming ``path`` (a file about to be written) when ``nbytes`` cannot be
    written beside it: its folder is read-only, not writable by this user, or the disk
    has less room (a full disk).  ``nbytes`` go to a temporary that is flushed to disk and
    removed: a command whose output is written last (a recording streamed while a pair is
    solved) checks it before the work, not after."""
    os.unlink(_temporary_bytes(Path(path), bytes(nbytes)))


def check_writable_folder(path: str | Path, *, writable: bool = True) -> None:
    """OSError naming ``path`` (as ``nerfels.cli.file_problem`` words it) when a folder
    could not be created or written there: its nearest existing ancestor is not a
    folder, is on a read-only file system or not writable by this user (``writable=False``:
    the first only, for an output that may be reused instead of written).  Checked before
    any pair, so that a cache folder the user cannot write is one line, not every pair
    failed with a PermissionError (issue 24's probe, session 8)."""
    p = Path(path)
    base = p
    while not base.exists() and base.parent != base:
        base = base.parent
    if not base.is_dir():
        raise OSError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(path))
    if not writable:
        return
    if os.statvfs(base).f_flag & os.ST_RDONLY:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
    if not os.access(base, os.W_OK | os.X_OK):
        raise OSError(errno.EACCES, os.strerror(errno.EACCES), str(path))
