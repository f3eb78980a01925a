"""``KEY=VALUE`` method options, derived from the config dataclasses' own fields.

A method's options are the fields of its configs (``JointConfig``, ``SelectionConfig``,
``PnPConfig``, ``LiftConfig`` with ``lift_``, ``ConfidenceConfig`` with ``accept_``,
``InerfConfig``, ``DenseConfig``, ``DirectConfig``, ``SplatConfig``) plus a patch
source's ``defaults``: :func:`config_options` reads a dataclass's fields (name, default,
annotated type) once, and :func:`parse_option` converts a value -- a string as typed on a
command line, or already a number -- to the field's type:

- ``bool``: ``true/false``, ``1/0``, ``yes/no``, ``on/off``;
- ``int`` (a float that is a whole number is taken), ``float`` (never NaN; infinite only
  where the default is, ``nerfels._config.float_problem``), ``str``;
- ``tuple[T, ...]`` / ``tuple[T, T]``: items separated by commas, spaces, ``+`` or ``/``,
  or an ``x`` between digits (``"4,2,1,0"``, ``"8x6"``, ``"17 42"``; ``""`` is the empty
  tuple), each converted as ``T``, the length checked for a fixed-length tuple.

Every size option is bounded by :data:`SIZE_BOUNDS` before anything is allocated; the
config's own ``__post_init__`` checks the rest when it is built.  A wrong value is one
``ConfigError`` line naming the method, the option, what was expected and what was given.
"""

from __future__ import annotations

import dataclasses
import re
import typing
from dataclasses import dataclass
from typing import Any

from nerfels._config import STORED, float_problem
from nerfels.errors import ConfigError

# Upper bounds on the size options, checked before anything is allocated: each far above
# every preset (in brackets) and below what exhausts this project's 24 GiB machines
# (100000 inversion hypotheses did; a bake grid's memory grows as resolution^3 per Nerfel,
# a refinement's history by ~0.6 MB per step in the viewer).
SIZE_BOUNDS: dict[str, tuple[int, str]] = {
    "inversion_hypotheses": (64, "hypotheses per Nerfel [1-8]"),
    "inversion_crop_size": (256, "reference crop side in pixels [32; paper 80]"),
    "inversion_texture_res": (256, "test-time texture side [32]"),
    "inversion_texture_iters": (10000, "test-time texture fit steps [10]"),
    "inversion_rays": (65536, "rays per inversion step [512-1536]"),
    "inversion_coarse": (512, "samples per ray [12-64]"),
    "inversion_fine": (512, "samples per ray [0-128]"),
    "inversion_iters": (10000, "inversion steps [16-300]"),
    "bake_resolution": (128, "bake grid vertices per axis [32]"),
    "render_coarse": (512, "samples per ray [24-64]"),
    "render_fine": (512, "samples per ray [0-128]"),
    "patch_size": (128, "patch side in pixels [16]"),
    "iters": (10000, "refinement steps [200; paper synthetic 1000]"),
    # each patch is rendered and differenced every step: strategy=coverage with 100000 (a
    # centre every half pixel) ran past 3 minutes at iters=2 (session 15's probe)
    "n_select": (128, "patches per reference image [6; up to 48 in the studies]"),
    "batch_rays": (65536, "iNeRF rays per step [512-1024]"),
    # a Gaussian's kernel grows with sigma: query_blur_px=1e6 hung for over 10 minutes
    "query_blur_px": (64, "query blur in pixels [0-2]"),
    "blur_sigmas": (64, "coarse-to-fine blur in pixels [4, 2, 1, 0]"),
    # each regrid round is a whole solve (nerfels.solve.regrid.REGRID_MAX)
    "regrid": (20, "outer rounds re-choosing the patches' pixels [0; 3-5 in the studies]"),
}


# What a value past its bound costs, where it is time rather than memory (the measured cases
# above: the cost of a patch count or a blur is minutes of solving, not an allocation).
SIZE_COSTS: dict[str, str] = {
    "n_select": "more patches take minutes a solve: each is rendered and differenced every step",
    "query_blur_px": "larger blurs take minutes: the Gaussian kernel grows with sigma",
    "blur_sigmas": "larger blurs take minutes: the Gaussian kernel grows with sigma",
    "regrid": "each round is a whole solve",
}


def size_problem(name: str, value: Any) -> str | None:
    """Why the size option ``name`` = ``value`` is refused (over :data:`SIZE_BOUNDS`), or None:
    the bound, what the option sizes, and what more would cost (:data:`SIZE_COSTS`, else memory)."""
    bound = SIZE_BOUNDS.get(name)
    if bound is None or not isinstance(value, (int, float)) or isinstance(value, bool) or value <= bound[0]:
        return None
    return f"at most {bound[0]} ({bound[1]}; {SIZE_COSTS.get(name, 'larger sizes exhaust memory')})"


@dataclass(frozen=True)
class ConfigOption:
    """One option: ``name`` as typed (a prefix included), the config ``field`` it sets,
    its ``default`` and its annotated ``kind`` (``bool``, ``int``, ``float``, ``str`` or a
    ``tuple[...]`` of those)."""

    name: str
    field: str
    default: Any
    kind: Any


def config_options(cls: type, prefix: str = "", exclude: tuple[str, ...] = ()) -> dict[str, ConfigOption]:
    """``{option name: ConfigOption}`` of the dataclass ``cls``: every stored field but
    ``exclude`` and nested configs, named ``prefix + field``."""
    hints = typing.get_type_hints(cls)
    out: dict[str, ConfigOption] = {}
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        if f.name in exclude or f.metadata.get(STORED, True) is False or dataclasses.is_dataclass(kind):
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        out[prefix + f.name] = ConfigOption(prefix + f.name, f.name, default, kind)
    return out


def value_options(defaults: dict[str, Any]) -> dict[str, ConfigOption]:
    """Options of a plain ``{name: default}`` table (a patch source's ``defaults``), each of
    its default's type."""
    return {k: ConfigOption(k, k, d, type(d) if not isinstance(d, tuple) else tuple[type(d[0]) if d else int, ...])
            for k, d in defaults.items()}


def _is_boolean(value: Any) -> bool:
    """``value`` is a Python or numpy boolean (numpy not imported for it)."""
    return isinstance(value, bool) or (type(value).__module__ == "numpy" and type(value).__name__ in ("bool", "bool_"))


def coerce_option(name: str, value: Any, default: Any, method: str = "pnp") -> Any:
    """``value`` converted to the type of the field's ``default`` (strings from argv allowed);
    ``method`` names the method in the error message.  A float is never NaN, and infinite
    only where the default is (``nerfels._config.float_problem``)."""
    try:
        if isinstance(default, bool):
            if isinstance(value, str):
                low = value.strip().lower()
                if low in ("1", "true", "yes", "on"):
                    return True
                if low in ("0", "false", "no", "off"):
                    return False
                raise ValueError(value)
            # a number is a boolean only as 0 or 1 (Python's bool(2.5) is True)
            if not _is_boolean(value) and value not in (0, 1):
                raise ValueError(value)
            return bool(value)
        if _is_boolean(value):  # not a number, though Python counts True as 1
            raise ValueError(value)
        if isinstance(default, int):
            f = float(value)
            if f != int(f):
                raise ValueError(value)
            out = int(f)
        elif isinstance(default, float):
            out = float(value)
        else:
            return str(value)
    except (TypeError, ValueError, OverflowError):
        kind = {bool: "true or false", int: "an integer", float: "a number"}.get(type(default), "a string")
        raise ConfigError(f"{method} option {name!r}: expected {kind}, got {value!r}") from None
    problem = size_problem(name, out)
    if problem:
        raise ConfigError(f"{method} option {name!r}: must be {problem}, got {value!r}")
    if isinstance(out, int):
        return out
    problem = float_problem(out, default)
    if problem:
        raise ConfigError(f"{method} option {name!r}: must be {problem}, got {value!r}")
    return out


_ITEM_SPLIT = re.compile(r"[\s,+/]+|(?<=\d)x(?=\d)")
_SAMPLE = {float: "0.5", int: "3", bool: "true", str: "a"}


def parse_option(option: ConfigOption, value: Any, method: str) -> Any:
    """``value`` as ``option``'s field type (module docstring); ConfigError naming
    ``method`` and the option."""
    kind = option.kind
    if typing.get_origin(kind) is not tuple:
        scalar = {bool: False, int: 0, float: 0.0}.get(kind)
        default = option.default if scalar is None or type(option.default) is kind else scalar
        return coerce_option(option.name, value, default, method)
    args = typing.get_args(kind)
    item = args[0]
    fixed = None if len(args) == 2 and args[1] is Ellipsis else len(args)
    if isinstance(value, str):
        items = [t for t in _ITEM_SPLIT.split(value.strip()) if t]
    elif isinstance(value, (list, tuple)):
        items = list(value)
    else:
        items = [value]
    like = ("x" if fixed == 2 and item is int else ",").join([_SAMPLE.get(item, "a")] * (fixed or 2))
    expected = (f"{fixed} {item.__name__}s" if fixed else f"{item.__name__}s") + f" such as {like!r}"
    if fixed is not None and len(items) != fixed:
        raise ConfigError(f"{method} option {option.name!r}: expected {expected}, got {value!r}")
    item_default = {bool: False, int: 0, float: 0.0}.get(item, "")
    try:
        return tuple(coerce_option(option.name, v, item_default, method) for v in items)
    except ConfigError as exc:
        raise ConfigError(f"{exc} (in {value!r}; expected {expected})") from None


def parse_options(options: dict[str, Any], table: dict[str, ConfigOption], method: str
                  ) -> tuple[dict[str, Any], dict[str, Any]]:
    """``({field: value} of the options in ``table``, the rest untouched)``."""
    kw: dict[str, Any] = {}
    rest: dict[str, Any] = {}
    for key, value in options.items():
        if key in table:
            kw[table[key].field] = parse_option(table[key], value, method)
        else:
            rest[key] = value
    return kw, rest


__all__ = ["ConfigOption", "SIZE_BOUNDS", "SIZE_COSTS", "coerce_option", "config_options", "parse_option",
           "parse_options", "size_problem", "value_options"]
