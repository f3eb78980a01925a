"""Package-level contracts: light imports, the console script and its help texts."""

import subprocess
import sys

import pytest

from nerfels.cli import _command_modules, build_parser, main


def test_import_nerfels_pulls_no_visualisation_and_no_heavy_modules():
    code = (
        "import sys, nerfels, nerfels.cli;"
        "bad = [m for m in ('viser', 'rerun', 'torch', 'cv2', 'nerfels_viz') if m in sys.modules];"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"import nerfels / nerfels.cli imported {out}"


def test_core_never_imports_viz():
    # Every module of the core, imported, must not bring in viser or rerun.
    code = (
        "import sys, pkgutil, importlib, nerfels;"
        "[importlib.import_module(m.name) for m in pkgutil.walk_packages(nerfels.__path__, 'nerfels.') if not m.name.endswith('__main__')];"
        "print(','.join(m for m in ('viser', 'rerun', 'nerfels_viz') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""


def test_every_subcommand_has_help_with_examples(capsys):
    mods = _command_modules()
    assert mods, "no subcommands registered"
    for mod in mods:
        assert mod.HELP and "nerfels " + mod.NAME in (mod.EPILOG or ""), f"{mod.NAME}: EPILOG needs an example"
        with pytest.raises(SystemExit) as exc:
            main([mod.NAME, "--help"])
        assert exc.value.code == 0
        assert "example" in capsys.readouterr().out.lower()


def test_no_command_prints_usage(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out
    assert build_parser().prog == "nerfels"


def test_visualisation_plugs_in_through_entry_points():
    """nerfels_viz adds `record` and the rerun observer by entry points, not by core imports."""
    from nerfels.cli import plugin_observer
    from nerfels.errors import NerfelsError

    names = {m.NAME: m for m in _command_modules()}
    assert names["record"].__name__ == "nerfels_viz.cli_record"
    assert plugin_observer("rerun").__name__ == "RerunSink"
    with pytest.raises(NerfelsError, match="no 'nope' observer"):
        plugin_observer("nope")
