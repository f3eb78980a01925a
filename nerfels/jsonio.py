"""Strict JSON for every file and line the project writes: one converter, one writer.

Strict means what ``json.loads`` of any other language accepts: no ``NaN`` or
``Infinity`` tokens (``allow_nan=False``).  :func:`jsonable` turns the values the
project produces into plain JSON data -- numpy scalars and arrays to numbers and
lists, non-finite floats to ``None`` (a missing value is ``null``), paths to strings,
tuples to lists, dataclasses to dicts, keys to strings -- and anything else to its
``repr`` (a method's ``extras`` must not be able to kill a run or corrupt a file).
:func:`dumps` serialises through it; :func:`write_json` writes the text through
``nerfels.atomic.atomic_write``, after serialising, so a value that cannot be written
leaves the target untouched.

Files from before this module wrote non-finite floats as the strings ``'nan'``,
``'inf'``, ``'-inf'`` (event histories); their readers still accept them.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from nerfels.atomic import atomic_write


def jsonable(obj: Any) -> Any:
    """``obj`` as plain, strict-JSON-ready Python data (module docstring for the rules)."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return jsonable({f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)})
    if hasattr(obj, "item") and callable(obj.item):  # 0-d torch tensors and the like
        try:
            return jsonable(obj.item())
        except (TypeError, ValueError, RuntimeError):
            pass
    return repr(obj)


def dumps(obj: Any, *, convert: bool = True, **kwargs: Any) -> str:
    """Strict JSON text of ``obj`` (``kwargs`` go to ``json.dumps``: ``indent``,
    ``sort_keys``, ``separators``).

    With ``convert=False`` the value is not converted and must already be plain strict
    JSON data: ValueError on a non-finite float, TypeError on anything else.
    """
    return json.dumps(jsonable(obj) if convert else obj, allow_nan=False, **kwargs)


def write_json(path: str | Path, obj: Any, *, indent: int | None = 1, sort_keys: bool = False,
               convert: bool = True) -> None:
    """Write ``obj`` as strict JSON (and a final newline) to ``path``, atomically.

    The text is made before the file is opened, so a value :func:`dumps` refuses
    leaves ``path`` as it was (old or new, never half).  An existing ``path`` is
    replaced: this is the low-level writer (as ``open(path, "w")``); what a user asked for
    is checked by its caller first (``nerfels.errors.keep_existing``).
    """
    text = dumps(obj, convert=convert, indent=indent, sort_keys=sort_keys)
    with atomic_write(path) as f:
        f.write(text)
        f.write("\n")


def unjson_nonfinite(value: Any) -> Any:
    """The strings ``'nan'``, ``'inf'``, ``'-inf'`` (how old files spelled non-finite
    floats) back to floats, inside dicts and lists too; everything else unchanged."""
    if isinstance(value, dict):
        return {k: unjson_nonfinite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [unjson_nonfinite(v) for v in value]
    return float(value) if isinstance(value, str) and value in ("nan", "inf", "-inf") else value


__all__ = ["jsonable", "dumps", "write_json", "unjson_nonfinite"]
