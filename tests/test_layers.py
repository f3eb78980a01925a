"""The layering of docs/architecture.md, checked by import-linter (``.importlinter``).

Every import counts, including those inside functions: a lazy import that runs back
up a layer is still a dependency.  The second test proves the contracts can fail, so
the first one is not passing on a configuration that checks nothing.
"""

from __future__ import annotations

import configparser
import logging
from pathlib import Path

from importlinter.cli import lint_imports as _lint_imports

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / ".importlinter"


def lint_imports(**kwargs) -> int:
    """import-linter's ``lint_imports``, with the process's logging as it found it: its
    ``logging.config.dictConfig`` (``disable_existing_loggers`` left at True) disables every
    logger that exists, asyncio's among them, for the rest of the test run (the viewer's
    websocket tests then saw no asyncio record)."""
    manager = logging.Logger.manager
    before = {name: lg.disabled for name, lg in manager.loggerDict.items() if isinstance(lg, logging.Logger)}
    try:
        return _lint_imports(**kwargs)
    finally:
        for name, lg in manager.loggerDict.items():
            if isinstance(lg, logging.Logger):
                lg.disabled = before.get(name, lg.disabled)


def test_import_contracts_are_kept():
    logging.getLogger("asyncio")  # exists before the run, as in a whole test session
    assert lint_imports(config_filename=str(CONFIG), no_cache=True, no_logo=True) == 0
    assert not logging.getLogger("asyncio").disabled  # the other tests' logging as it was


def test_a_reversed_layer_breaks_the_contract(tmp_path):
    # The same contracts with two layers swapped: geometry above data must be reported.
    parser = configparser.ConfigParser()
    parser.read(CONFIG)
    layers = parser["importlinter:contract:layers"]["layers"].strip().splitlines()
    i, j = layers.index("data"), layers.index("geometry")
    layers[i], layers[j] = layers[j], layers[i]
    parser["importlinter:contract:layers"]["layers"] = "\n" + "\n".join(layers)
    swapped = tmp_path / "swapped.ini"
    with swapped.open("w") as f:
        parser.write(f)
    assert lint_imports(config_filename=str(swapped), no_cache=True, no_logo=True) == 1


def test_the_acyclic_contract_sees_a_circle(tmp_path):
    # Without its ignored imports (annotations under TYPE_CHECKING, which form circles
    # such as methods.base -> methods.stages -> methods.base) the contract must break:
    # it checks the packages' modules, not an empty set.
    parser = configparser.ConfigParser()
    parser.read(CONFIG)
    del parser["importlinter:contract:acyclic"]["ignored_imports"]
    del parser["importlinter:contract:layers"], parser["importlinter:contract:no-viz"]
    bare = tmp_path / "bare.ini"
    with bare.open("w") as f:
        parser.write(f)
    assert lint_imports(config_filename=str(bare), no_cache=True, no_logo=True) == 1
