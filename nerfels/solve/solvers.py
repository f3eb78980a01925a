"""The registry of solvers (``nerfels.solve.problem``): names to factories.

A solver is registered under a name with ``@register_solver(name)`` on a factory
``factory(config) -> Solver`` (``config``: the ``JointConfig``, whose fields it reads;
a ``Solver`` subclass taking the config is one), so ``JointConfig(solver=name)``,
``--option solver=name`` and the viewer's Solver field select it.  The project's own
solvers are one module each, named in ``_BUILTIN_SOLVERS`` and imported on first use
(docs/architecture.md, "Adding a solver").  This module imports neither numpy nor
torch: the config check and the viewer's first screen read the names from here.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable

from nerfels.errors import ConfigError

NEEDS = ("gradient", "jacobian")  # what a solver asks of Problem.objective (Solver.needs)

# Built-in solvers: name -> the module that registers it (imported on first use).
_BUILTIN_SOLVERS = {
    "adam": "nerfels.solve.problem",
    "lm": "nerfels.solve.problem",
}
_SOLVER_FACTORIES: dict[str, Callable[[Any], Any]] = {}


def register_solver(name: str) -> Callable:
    """Decorator: ``factory(config) -> Solver`` registered under ``name`` (module docstring)."""
    if not (isinstance(name, str) and name and name == name.strip()):
        raise ConfigError(f"register_solver: a solver name must be a non-empty string, got {name!r}")

    def deco(factory: Callable[[Any], Any]) -> Callable[[Any], Any]:
        _SOLVER_FACTORIES[name] = factory
        return factory

    return deco


def available_solvers() -> tuple[str, ...]:
    """The built-in solvers, then any registered since, in registration order."""
    return tuple(dict.fromkeys([*_BUILTIN_SOLVERS, *_SOLVER_FACTORIES]))


def make_solver(name: str, config: Any):
    """The solver ``name`` built for ``config``; a ConfigError naming the known ones."""
    if name not in _SOLVER_FACTORIES and name in _BUILTIN_SOLVERS:
        importlib.import_module(_BUILTIN_SOLVERS[name])
    factory = _SOLVER_FACTORIES.get(name)
    if factory is None:
        raise ConfigError(f"solver must be one of {', '.join(available_solvers())}, got {name!r}")
    solver = factory(config)
    if getattr(solver, "needs", None) not in NEEDS:
        raise ConfigError(f"solver {name!r}: needs must be one of {', '.join(NEEDS)}, "
                          f"got {getattr(solver, 'needs', None)!r}")
    return solver


__all__ = ["NEEDS", "available_solvers", "make_solver", "register_solver"]
