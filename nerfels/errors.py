"""Exceptions a user can act on: each names the file or field and what was expected."""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path


class NerfelsError(Exception):
    """Base class of every error this library raises on purpose."""


class DatasetError(NerfelsError, ValueError):
    """An RGB-D sequence on disk is missing, malformed or inconsistent.

    The message always starts with the offending path so that the user knows which
    file to look at.
    """

    def __init__(self, path: str | Path, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class ConfigError(NerfelsError, ValueError):
    """A configuration value or command-line argument is out of its valid range."""


NUMPY_FILE_ERRORS: tuple[type[BaseException], ...] = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile,
                                                       zlib.error)
"""What ``np.load`` and reading an ``.npz``'s members raise for a file that is not one:
unreadable (OSError), empty (EOFError), truncated or corrupt (``zipfile.BadZipFile``,
``zlib.error``), foreign (ValueError, KeyError).  A reader turns them into one
DatasetError naming the file."""



class OutputExistsError(ConfigError):
    """An output the user named already exists and was not to be replaced: every output
    that exists is kept unless the user said ``--overwrite`` (or ``--resume``, where a
    command continues its own output); STYLE principle 20.  Raised by :func:`keep_existing`
    before any expensive work."""


def keep_existing(flag: str, path: str | Path, *, overwrite: bool, inside: tuple[str, ...] | None = None,
                  how: str = "pass --overwrite to replace it") -> None:
    """The one check of every command that writes: :class:`OutputExistsError` (one line
    naming ``flag``, the path and ``how``) when ``path`` holds an output and ``overwrite``
    is false; nothing otherwise.

    ``inside=None``: ``path`` is the output itself, a file (it exists) or a folder (it
    exists and is not empty: an empty folder is the user's ``mkdir``, nothing to lose).
    ``inside=(names...)``: ``path`` is a folder the command writes those files into; only
    they count (``diagnose --out DIR`` keeps DIR's other files either way).  A path that
    is neither, or whose folder cannot be listed, is left to the write to report."""
    if overwrite:
        return
    p = Path(path)
    if inside is not None:
        found = [n for n in inside if (p / n).exists()] if p.is_dir() else []
        if found:
            verb, them = ("exists", "it") if len(found) == 1 else ("exist", "them")
            raise OutputExistsError(f"{flag} {path}: {', '.join(found)} {verb}; "
                                    f"{how.replace('replace it', f'replace {them}')}, or choose another {flag}")
        return
    if p.is_dir():
        try:
            empty = not any(p.iterdir())
        except OSError:
            return
        if not empty:
            raise OutputExistsError(f"{flag} {path} exists and is not empty; {how}, or choose another {flag}")
    elif p.exists() or p.is_symlink():
        raise OutputExistsError(f"{flag} {path} exists; {how}, or choose another {flag}")
