"""nerfels: camera pose estimation with Nerfels (Avraham et al., CVPR 2022 workshops).

Solve a pair in a few lines (from any folder, on the shipped demo; ``model="demo"`` is its
shipped model)::

    import nerfels

    pair = nerfels.open_pair(nerfels.demo_scene(), "frame-000010", "frame-000018")
    result = nerfels.solve_pair(pair, method="nerfels", model="demo")
    print(result.status, pair.errors(result.T_query_ref_init), pair.errors(result.T_query_ref))

The names below (``nerfels.api``, and the types they hand out) load on first use:
importing this package is cheap and has no side effects: it does not import torch,
numpy, viser or rerun, set global flags or install logging handlers.  Import the
sub-packages for more (``nerfels.geometry``, ``nerfels.data``, ...).
"""

import importlib

from nerfels._version import __version__  # noqa: F401  (the CLI imports it from there, not through this module)

_LAZY: dict[str, str] = {
    "open_pair": "nerfels.api",
    "solve_pair": "nerfels.api",
    "evaluate": "nerfels.api",
    "basin": "nerfels.api",
    "load_model": "nerfels.api",
    "available_methods": "nerfels.api",
    "register": "nerfels.api",
    "context": "nerfels.api",
    "demo_scene": "nerfels.api",
    "shipped_model": "nerfels.api",
    "Pair": "nerfels.pipeline",
    "PoseResult": "nerfels.methods",
    "MethodContext": "nerfels.methods",
    "Recorder": "nerfels.solve.events",
    "NerfelsError": "nerfels.errors",
}
"""Public name -> the module that defines it (imported by ``__getattr__`` when first used)."""

__all__ = list(_LAZY)

TYPE_CHECKING = False  # not typing's: importing typing would triple this package's import time
if TYPE_CHECKING:  # what static checkers and IDEs see
    from nerfels.api import (available_methods, basin, context, demo_scene, evaluate, load_model, open_pair,
                             register, shipped_model, solve_pair)
    from nerfels.errors import NerfelsError
    from nerfels.methods import MethodContext, PoseResult
    from nerfels.pipeline import Pair
    from nerfels.solve.events import Recorder


def __getattr__(name: str) -> object:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'nerfels' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # once: later lookups do not come back here
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
