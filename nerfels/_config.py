"""Helpers shared by the frozen config dataclasses: field checks and (de)serialisation.

Every config checks its fields in ``__post_init__`` with one list of ``(field, ok,
expected)`` rows, and the first failing row raises a ``ConfigError`` that names the
class, the field, what was expected and what was found (float fields are checked
first, by one rule: never NaN, infinite only where the default is)::

    def __post_init__(self) -> None:
        check_fields(self, [
            ("iters", isinstance(self.iters, int) and self.iters >= 1, "an integer >= 1"),
            ("lr", self.lr > 0, "> 0"),
        ])

A config dataclass derives from :class:`Config` for ``replace``, ``to_dict``,
``from_dict`` and ``preset`` (named presets from its class-level ``PRESETS``).

Configs are stored (``torch.save``, JSON) as plain nested dicts: ``config_to_dict``
writes nested configs as dicts, tuples as lists and paths as strings; ``config_from_dict``
reads them back, rebuilding nested configs, tuples and paths from the field
annotations and refusing keys the class does not have.  A field marked
``field(..., metadata={STORED: False})`` holds run-time state (a cache, a live object)
and is neither written nor read (``MethodContext.matcher``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import sys
import types
import typing
from pathlib import Path
from typing import Any, ClassVar, Iterable, Mapping, TypeVar

from nerfels.errors import ConfigError

C = TypeVar("C")

STORED = "nerfels.stored"
"""The ``dataclasses.field`` metadata key: ``False`` keeps a field out of
:func:`config_to_dict` and :func:`config_from_dict` (run-time state, not settings)."""


def stored_fields(cls_or_config: Any) -> list[dataclasses.Field]:
    """The fields of a config dataclass that :func:`config_to_dict` writes, in order."""
    return [f for f in dataclasses.fields(cls_or_config) if f.metadata.get(STORED, True)]


def float_problem(value: float, default: Any) -> str | None:
    """What a float setting ``value`` must be instead, or None when it is fine.

    NaN is never a setting.  Infinity is one only for a field whose ``default`` is
    infinite, where it means "no limit" (``LiftConfig.max_depth``); anywhere else it
    would slip through a check such as ``ransac_px > 0`` and make a solver report
    nonsense as success.  The one rule behind ``--option`` values
    (``nerfels.methods.pnp.coerce_option``) and config fields (:func:`check_floats`).
    """
    if math.isnan(value):
        return "a number, not NaN"
    if math.isinf(value) and not (isinstance(default, float) and math.isinf(default)):
        return "finite"
    return None


def check_floats(config: Any) -> None:
    """Raise ``ConfigError("Cls.field must be finite, got inf")`` for the first float
    field of the dataclass ``config`` that :func:`float_problem` refuses."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if isinstance(value, float):
            problem = float_problem(value, f.default)
            if problem:
                raise ConfigError(f"{type(config).__name__}.{f.name} must be {problem}, got {value!r}")


def check_fields(config: Any, checks: Iterable[tuple[str, bool, str]]) -> None:
    """Raise ``ConfigError("Cls.field must be <expected>, got <value>")`` for the first
    ``(field, ok, expected)`` row of ``checks`` whose ``ok`` is false, after the float
    fields' own check (:func:`check_floats`: never NaN, infinite only where the default is)."""
    check_floats(config)
    for name, ok, expected in checks:
        if not ok:
            raise ConfigError(f"{type(config).__name__}.{name} must be {expected}, got {getattr(config, name)!r}")


def config_to_dict(config: Any) -> dict:
    """The stored fields (:func:`stored_fields`) of a (nested) config dataclass as a plain
    dict: nested configs and mappings as new dicts, tuples as lists, paths as strings
    (what JSON would give back anyway)."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: plain(getattr(value, f.name)) for f in stored_fields(value)}
        if isinstance(value, Path):
            return os.fspath(value)
        if isinstance(value, (tuple, list)):
            return [plain(v) for v in value]
        if isinstance(value, Mapping):  # a copy: the dict must not alias the frozen config's field
            return {k: plain(v) for k, v in value.items()}
        return value

    return plain(config)


@functools.lru_cache(maxsize=None)
def _field_types(cls: type) -> dict[str, Any]:
    # get_type_hints resolves the string annotations of `from __future__ import annotations`
    try:
        return typing.get_type_hints(cls)
    except NameError:  # an annotation names a type imported only under TYPE_CHECKING
        pass
    space = vars(sys.modules[cls.__module__])
    hints = {}
    for f in dataclasses.fields(cls):
        try:
            hints[f.name] = eval(f.type, space) if isinstance(f.type, str) else f.type  # noqa: S307 - own source
        except NameError:
            hints[f.name] = Any  # only a run-time field's annotation can be unresolvable here
    return hints


def _is_path_type(t: Any) -> bool:
    """Whether annotation ``t`` is ``Path`` or ``Path | None``."""
    return t is Path or (typing.get_origin(t) in (typing.Union, types.UnionType) and Path in typing.get_args(t))


def config_from_dict(cls: type[C], d: Mapping[str, Any]) -> C:
    """``cls`` from a dict of :func:`config_to_dict` (missing fields take their defaults).

    A field annotated with a config dataclass is rebuilt from its dict, a ``tuple[...]``
    field from its list; a key that is no field of ``cls`` (at any depth) is a
    ``ConfigError`` naming it and the fields there are, and so is a missing field that
    has no default.
    """
    if not isinstance(d, Mapping):
        raise ConfigError(f"{cls.__name__} must be stored as a mapping of its fields, got {type(d).__name__}")
    names = [f.name for f in stored_fields(cls)]
    unknown = sorted(set(d) - set(names))
    if unknown:
        raise ConfigError(f"{cls.__name__} has no field {', '.join(unknown)}; its fields are {', '.join(sorted(names))}")
    required = [f.name for f in stored_fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    missing = [name for name in required if name not in d]
    if missing:
        raise ConfigError(f"{cls.__name__} is missing field {', '.join(missing)}")
    hints = _field_types(cls)
    kwargs = {}
    for name, value in d.items():
        t = hints[name]
        if dataclasses.is_dataclass(t) and isinstance(value, Mapping):
            value = config_from_dict(t, value)
        elif typing.get_origin(t) is tuple and isinstance(value, list):
            value = tuple(value)
        elif isinstance(value, str) and _is_path_type(t):
            value = Path(value)
        kwargs[name] = value
    return cls(**kwargs)


class Config:
    """Base of the frozen config dataclasses: what each of them offers, written once.

    A subclass sets ``PRESETS`` (name -> the fields that differ from the defaults; its
    first entry is listed first in errors) and ``PRESET_KIND`` (the word naming its
    presets in errors: ``"unknown decoder preset 'x'; expected one of paper, cpu"``).
    """

    PRESETS: ClassVar[Mapping[str, Mapping[str, Any]]] = {}
    PRESET_KIND: ClassVar[str] = "config"

    @classmethod
    def preset(cls: type[C], name: str, **overrides: Any) -> C:
        """The preset ``name`` (``PRESETS``) with field ``overrides``; ConfigError naming
        the presets if ``name`` is none of them."""
        if name not in cls.PRESETS:
            raise ConfigError(f"unknown {cls.PRESET_KIND} preset {name!r}; expected one of {', '.join(cls.PRESETS)}")
        return cls(**{**cls.PRESETS[name], **overrides})

    def replace(self: C, **changes: Any) -> C:
        """A copy with ``changes`` (checked again by ``__post_init__``)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """:func:`config_to_dict` of this config."""
        return config_to_dict(self)

    @classmethod
    def from_dict(cls: type[C], d: Mapping[str, Any]) -> C:
        """:func:`config_from_dict` into this class."""
        return config_from_dict(cls, d)


__all__ = ["Config", "STORED", "stored_fields", "check_fields", "check_floats", "float_problem", "config_to_dict",
           "config_from_dict"]
