"""Exceptions a user can act on: each names the file or field and what was expected."""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path
from typing import Iterable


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



class KeywordError(NerfelsError, TypeError):
    """A keyword argument a public function of ``nerfels.api`` does not take (a
    ``TypeError``, as Python's own, that names the near miss)."""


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


def near_misses(word: object, names: Iterable[object], n: int = 3) -> list[str]:
    """The names closest to ``word`` (``difflib.get_close_matches``, cutoff 0.6; a
    case-insensitive match first), best first, at most ``n``: a mistyped option, value,
    method or preset is one of these far more often than it is new."""
    import difflib

    text = str(word)
    pool = list(dict.fromkeys(str(x) for x in names))
    same_case = [x for x in pool if x.lower() == text.lower() and x != text]
    close = difflib.get_close_matches(text, pool, n=n, cutoff=0.6)
    if not close:  # a long option name mistyped near its end: compare lowercase, so case is no penalty
        lowered = {x.lower(): x for x in pool}
        close = [lowered[x] for x in difflib.get_close_matches(text.lower(), list(lowered), n=n, cutoff=0.6)]
    return list(dict.fromkeys(same_case + close))[:n]


def did_you_mean(word: object, names: Iterable[object], n: int = 3) -> str:
    """``" (did you mean 'n_select'?)"`` (or ``'a' or 'b'``, ``'a', 'b' or 'c'``) of
    :func:`near_misses`, to end the name's part of a one-line error; ``""`` when no name is
    close."""
    close = [repr(x) for x in near_misses(word, names, n)]
    if not close:
        return ""
    said = close[0] if len(close) == 1 else f"{', '.join(close[:-1])} or {close[-1]}"
    return f" (did you mean {said}?)"
