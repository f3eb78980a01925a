"""Registry of pose-estimation methods the evaluation harness can run by name.

Built-in methods live in modules of this package and are imported only when asked
for (``get_method("pnp")`` imports ``nerfels.methods.pnp``), so listing names is cheap.
A module registers its factory with ``@register("name")``.
"""

from __future__ import annotations

import importlib

from nerfels.errors import ConfigError, did_you_mean
from nerfels.methods.base import Method, MethodContext, MethodFactory, PoseResult

# name -> module that registers it.  Add a line here when a method module is added.
_BUILTIN_MODULES: dict[str, str] = {
    "pnp": "nerfels.methods.pnp",
    "colour": "nerfels.methods.colour",
    "planar": "nerfels.methods.planar",
    "nerfels": "nerfels.methods.nerfels",
    "simulated": "nerfels.methods.simulated",
    "nerfels-known": "nerfels.methods.known",
    "inerf": "nerfels.methods.inerf",
    "dense": "nerfels.methods.dense",
    "direct": "nerfels.methods.direct",
}

_FACTORIES: dict[str, MethodFactory] = {}


def register(name: str):
    """Class/function decorator: ``@register("pnp")`` over a ``MethodContext -> Method`` factory."""

    def deco(factory: MethodFactory) -> MethodFactory:
        _FACTORIES[name] = factory
        return factory

    return deco


def available_methods() -> list[str]:
    """Every method name, built-in or registered, sorted."""
    return sorted(set(_BUILTIN_MODULES) | set(_FACTORIES))


def is_builtin(name: str) -> bool:
    """Whether ``name`` is a method of this package (registered by importing its module,
    which ``get_factory`` does), as opposed to one registered by other code."""
    return name in _BUILTIN_MODULES


def get_factory(name: str) -> MethodFactory:
    """The ``MethodContext -> Method`` factory registered as ``name`` (importing its
    built-in module first); ConfigError listing the available names if unknown."""
    if name not in _FACTORIES and name in _BUILTIN_MODULES:
        importlib.import_module(_BUILTIN_MODULES[name])
    if name not in _FACTORIES:
        raise ConfigError(f"unknown method {name!r}{did_you_mean(name, available_methods())}; "
                          f"available: {', '.join(available_methods())}")
    return _FACTORIES[name]


def get_method(name: str, context: MethodContext) -> Method:
    """Build the method registered as ``name`` for ``context``; ConfigError if unknown."""
    return get_factory(name)(context)


__all__ = ["Method", "MethodContext", "PoseResult", "register", "get_method", "get_factory", "is_builtin",
           "available_methods"]
