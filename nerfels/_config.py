"""Helpers shared by the frozen config dataclasses: field checks and (de)serialisation.

A field's bounds are declared with the field, by :func:`setting`, and checked by
:func:`check_fields` (``Config.__post_init__`` calls it); the first field out of its
bounds raises a ``ConfigError`` that names the class, the field, what was expected (in
words derived from the bounds) and what was found.  Float fields are checked first, by
one rule: never NaN, infinite only where the default is::

    iters: int = setting(60, integer=True, ge=1)   # "an integer >= 1"
    lr: float = setting(0.05, gt=0)                 # "> 0"

A rule that relates fields, or that bounds cannot say, is a ``(field, ok, expected)``
row of the class's own ``__post_init__``, checked after the fields' bounds::

    def __post_init__(self) -> None:
        check_fields(self, [("depth_max", self.depth_max > self.depth_min, "> depth_min")])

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
import numbers
import os
import sys
import types
import typing
from pathlib import Path
from typing import Any, ClassVar, Iterable, Mapping, TypeVar

from nerfels.errors import ConfigError, did_you_mean

C = TypeVar("C")

STORED = "nerfels.stored"
"""The ``dataclasses.field`` metadata key: ``False`` keeps a field out of
:func:`config_to_dict` and :func:`config_from_dict` (run-time state, not settings)."""


def stored_fields(cls_or_config: Any) -> list[dataclasses.Field]:
    """The fields of a config dataclass that :func:`config_to_dict` writes, in order."""
    return [f for f in dataclasses.fields(cls_or_config) if f.metadata.get(STORED, True)]


BOUNDS = "nerfels.bounds"
"""The ``dataclasses.field`` metadata key of a field's :class:`Bounds` (:func:`setting`)."""


@dataclasses.dataclass(frozen=True)
class Bounds:
    """What a config field may hold, and the words that say it.

    ``integer`` asks for an integer; ``ge``/``gt``/``le``/``lt`` bound the value (a bool
    is neither; a bound is written in the words as it is declared, ``0`` or ``0.0``); ``choices`` lists the values allowed; ``none`` also allows ``None``.  The
    words (:meth:`expected`) are ``"an integer in [1, 25]"``, ``">= 0 metres"``,
    ``"in (0, 180] degrees"``, ``"None or an integer >= 2"``, ``"one of a, b"``: the
    ``noun`` (default ``"an integer"`` for integers, none otherwise), the range, the
    ``unit``; ``text`` replaces all of them where a config says it otherwise.
    """

    integer: bool = False
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple | None = None
    none: bool = False
    noun: str | None = None
    unit: str = ""
    text: str | None = None

    def ok(self, value: Any) -> bool:
        """Whether ``value`` is within these bounds."""
        if value is None:
            return self.none
        if self.choices is not None:
            return value in self.choices
        if isinstance(value, bool) or (self.integer and not isinstance(value, numbers.Integral)):
            return False  # a bool is no number here
        try:
            return ((self.ge is None or value >= self.ge) and (self.gt is None or value > self.gt)
                    and (self.le is None or value <= self.le) and (self.lt is None or value < self.lt))
        except TypeError:  # a string where a number belongs
            return False

    def expected(self) -> str:
        """These bounds in words (the ``expected`` of the field's ``ConfigError``)."""
        if self.text is not None:
            words = self.text
        elif self.choices is not None:
            words = f"one of {', '.join(map(str, self.choices))}"
        else:
            low = ("[", self.ge) if self.ge is not None else ("(", self.gt) if self.gt is not None else None
            high = ("]", self.le) if self.le is not None else (")", self.lt) if self.lt is not None else None
            if low and high:
                span = f"in {low[0]}{low[1]}, {high[1]}{high[0]}"
            elif low:
                span = f"{'>=' if low[0] == '[' else '>'} {low[1]}"
            elif high:
                span = f"{'<=' if high[0] == ']' else '<'} {high[1]}"
            else:
                span = ""
            noun = self.noun if self.noun is not None else "an integer" if self.integer else ""
            words = " ".join(w for w in (noun, span, self.unit) if w)
        return f"None or {words}" if self.none else words


def setting(default: Any = dataclasses.MISSING, *, default_factory: Any = dataclasses.MISSING,
            metadata: Mapping[str, Any] | None = None, **bounds: Any) -> Any:
    """A config field with its :class:`Bounds` (keyword arguments ``integer``, ``ge``,
    ``gt``, ``le``, ``lt``, ``choices``, ``none``, ``noun``, ``unit``, ``text``), checked
    by :func:`check_fields`::

        grid: int = setting(5, integer=True, ge=1, le=25)
    """
    if "choices" in bounds:
        bounds["choices"] = tuple(bounds["choices"])
    return dataclasses.field(default=default, default_factory=default_factory,
                             metadata={**(metadata or {}), BOUNDS: Bounds(**bounds)})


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
        if isinstance(value, numbers.Real) and not isinstance(value, numbers.Integral):  # numpy floats too
            problem = float_problem(value, f.default)
            if problem:
                raise ConfigError(f"{type(config).__name__}.{f.name} must be {problem}, got {value!r}")


def check_fields(config: Any, checks: Iterable[tuple[str, bool, str]] = ()) -> None:
    """Raise ``ConfigError("Cls.field must be <expected>, got <value>")`` for the first
    field out of its bounds (:func:`setting`, in field order), else for the first
    ``(field, ok, expected)`` row of ``checks`` whose ``ok`` is false; all after the float
    fields' own check (:func:`check_floats`: never NaN, infinite only where the default is)."""
    check_floats(config)
    for f in dataclasses.fields(config):
        bounds = f.metadata.get(BOUNDS)
        value = getattr(config, f.name)
        if bounds is not None and not bounds.ok(value):
            near = did_you_mean(value, bounds.choices) if bounds.choices is not None and isinstance(value, str) else ""
            raise ConfigError(f"{type(config).__name__}.{f.name} must be {bounds.expected()}, got {value!r}{near}")
    for name, ok, expected in checks:
        if not ok:
            value = getattr(config, name)
            # a row's closed set, "one of a, b, c": its near miss too
            near = (did_you_mean(value, expected[len("one of "):].split(", "))
                    if isinstance(value, str) and expected.startswith("one of ") else "")
            raise ConfigError(f"{type(config).__name__}.{name} must be {expected}, got {value!r}{near}")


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

    def __post_init__(self) -> None:
        check_fields(self)  # a subclass with rules of its own calls check_fields with them

    @classmethod
    def preset(cls: type[C], name: str, **overrides: Any) -> C:
        """The preset ``name`` (``PRESETS``) with field ``overrides``; ConfigError naming
        the presets if ``name`` is none of them."""
        if name not in cls.PRESETS:
            raise ConfigError(f"unknown {cls.PRESET_KIND} preset {name!r}{did_you_mean(name, cls.PRESETS)}; "
                              f"expected one of {', '.join(cls.PRESETS)}")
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


__all__ = ["Config", "STORED", "BOUNDS", "Bounds", "setting", "stored_fields", "check_fields", "check_floats", "float_problem", "config_to_dict",
           "config_from_dict"]
