"""The wheel: built from the sources (``pip wheel --no-deps --no-build-isolation``), it
carries the demo and the shipped models as package data, and a copy installed outside
the checkout finds them through ``importlib.resources`` (``nerfels.resources``).

The installed copy is a ``pip install --target`` folder put first on ``PYTHONPATH`` of
a process whose working folder is outside the checkout, so neither the checkout nor
the editable install can answer an import: the test asserts that ``nerfels`` and
``nerfels_viz`` come from that folder, and so do the assets, the ``demo`` command (an
entry point of the wheel's metadata) and the shipped model, which loads.  The whole
demo from such an install takes a minute or more on two shared cores, longer than this
suite's budget allows: ``make wheel-demo`` runs it (docs/architecture.md).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "nerfels", "nerfels_viz", "assets")
"""What the build reads (a copy of it is built, so the checkout gets no build/ folder)."""


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            # symlinks=True: nerfels/assets stays the link to ../assets it is in the checkout
            shutil.copytree(path, src / name, symlinks=True, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(path, src / name)
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                           "-w", str(tmp / "dist"), str(src)], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (tmp / "build-output.txt").write_text(proc.stdout + proc.stderr)
    (found,) = (tmp / "dist").glob("nerfels-*.whl")
    return found


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """The wheel installed into a folder of its own (no dependencies: they are this venv's)."""
    target = tmp_path_factory.mktemp("site")
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--target",
                           str(target), str(wheel)], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return target


def test_the_wheel_carries_the_demo_and_the_models_and_no_tests(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        sizes = {i.filename: i.file_size for i in z.infolist()}
        entry_points = z.read(next(n for n in names if n.endswith(".dist-info/entry_points.txt"))).decode()
    for name in ("recipe.json", "pair.json", "pairs.csv", "model.pt", "model.json", "model-cpu-mlp.pt"):
        path = f"nerfels/assets/demo/{name}"
        assert path in names, path
        assert sizes[path] == (ROOT / "assets" / "demo" / name).stat().st_size, path  # the file, not a link
    for model in ("hololens-000", "7scenes-redkitchen"):
        assert f"nerfels/assets/models/{model}/model.pt" in names
    assert "nerfels/__init__.py" in names and "nerfels_viz/cli_demo.py" in names
    tops = {n.split("/")[0] for n in names}
    assert tops == {"nerfels", "nerfels_viz", wheel.name.split("-py3")[0] + ".dist-info"}, tops  # no tests/, runs/
    assert not [n for n in names if "/tests/" in n or n.startswith(("tests/", "runs/")) or "__pycache__" in n]
    assert "demo = nerfels_viz.cli_demo" in entry_points
    assert sum(sizes.values()) < 16 * 2**20


def test_the_build_warns_of_nothing_and_the_licence_is_an_spdx_expression(wheel):
    """``license = { text = "MIT" }`` made every build (``make install``'s editable one three
    times) print setuptools' 12-line "`project.license` as a TOML table is deprecated"
    (session 17): a new user's first screen of warnings."""
    output = (wheel.parent.parent / "build-output.txt").read_text()
    assert "Warning" not in output and "deprecated" not in output, output
    with zipfile.ZipFile(wheel) as z:
        metadata = z.read(next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))).decode()
    assert "License-Expression: MIT" in metadata.splitlines()


def test_an_install_outside_the_checkout_finds_its_assets_and_runs(installed, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "NERFELS_PROGRESS")}
    env["PYTHONPATH"] = str(installed)
    code = """if True:
        import json, sys
        import nerfels, nerfels_viz
        from nerfels.cli import _command_modules
        from nerfels.resources import shipped_models
        from nerfels_viz import cli_demo
        assets = cli_demo.load_assets()
        model = nerfels.load_model(shipped_models()["hololens-000"])
        print(json.dumps({"nerfels": nerfels.__file__, "viz": nerfels_viz.__file__, "assets": str(assets.root),
                          "pair": [assets.pair.ref, assets.pair.query],
                          "demo": [m.__file__ for m in _command_modules() if m.NAME == "demo"],
                          "models": {k: str(v) for k, v in shipped_models().items()},
                          "n_nerfels": int(model.codes.shape[0]),
                          "named": str(nerfels.context(model="hololens-000").model_path)}))
    """
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=elsewhere, env=env,
                          timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    inside = str(installed.resolve())
    for key in ("nerfels", "viz", "assets"):
        assert str(Path(got[key]).resolve()).startswith(inside), (key, got[key])
    assert got["demo"] and got["demo"][0].startswith(inside)
    assert set(got["models"]) == {"demo", "hololens-000", "7scenes-redkitchen"}
    assert all(p.startswith(inside) for p in got["models"].values())
    assert got["named"] == got["models"]["hololens-000"]  # `--model hololens-000` outside a checkout
    assert got["pair"] == ["frame-000010", "frame-000018"] and got["n_nerfels"] == 256
    # the console entry: the demo command of the installed copy, its help naming the shipped assets
    proc = subprocess.run([sys.executable, "-m", "nerfels.cli", "demo", "--help"], capture_output=True, text=True,
                          cwd=elsewhere, env=env, timeout=60)
    assert proc.returncode == 0 and "--headless" in proc.stdout, proc.stdout + proc.stderr
    # a copy installed without the package data: the demo says what is missing, in one line
    bare = tmp_path / "bare"
    shutil.copytree(installed, bare, ignore=shutil.ignore_patterns("assets"))
    proc = subprocess.run([sys.executable, "-m", "nerfels.cli", "demo", "--headless", "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, cwd=elsewhere, env={**env, "PYTHONPATH": str(bare)},
                          timeout=60)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"nerfels demo: error: {bare / 'nerfels' / 'assets'}: is missing: this installation of nerfels ships no "
        "assets (build the wheel from a checkout, where nerfels/assets links to assets/)"], proc.stderr
