"""The layering of docs/architecture.md, checked by import-linter (``.importlinter``).

Every import counts, including those inside functions: a lazy import that runs back
up a layer is still a dependency.  The second test proves the contracts can fail, so
the first one is not passing on a configuration that checks nothing.
"""

from __future__ import annotations

import configparser
from pathlib import Path

from importlinter.cli import lint_imports

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / ".importlinter"


def test_import_contracts_are_kept():
    assert lint_imports(config_filename=str(CONFIG), no_cache=True, no_logo=True) == 0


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
