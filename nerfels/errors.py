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

