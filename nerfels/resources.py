"""The files the package ships, found through ``importlib.resources``.

``nerfels/assets`` is the repository's ``assets/`` folder (a link to it in a checkout,
package data in a wheel: pyproject.toml's ``[tool.setuptools.package-data]``), so the
same lookup serves a checkout, an editable install and a wheel installed anywhere:

- ``demo/``: the demo's scene recipe, pair and decoder (``nerfels.data.demo``,
  ``nerfels demo``);
- ``models/<name>/model.pt``: the models trained on the shared sequences
  (``assets/README.md``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from nerfels.errors import ConfigError, DatasetError

PACKAGE = "nerfels"
ASSETS = "assets"
DEMO = "demo"
MODELS = "models"
MODEL_FILE = "model.pt"


def assets_dir() -> Path:
    """The shipped assets folder (``nerfels/assets``: ``demo/``, ``models/``), on disk.
    DatasetError when the installation lacks it (a wheel built without package data)
    or holds it in a zip archive."""
    root = resources.files(PACKAGE).joinpath(ASSETS)
    if not isinstance(root, Path):
        raise DatasetError(Path(str(root)), "is inside an archive: install nerfels unpacked (pip install) to use "
                                            "its shipped demo and models")
    if not (root / DEMO).is_dir():
        raise DatasetError(root, "is missing: this installation of nerfels ships no assets (build the wheel from "
                                 "a checkout, where nerfels/assets links to assets/)")
    return root.resolve()  # a checkout's link named as the folder it points to


def demo_assets_dir() -> Path:
    """The demo's folder (``assets/demo``: ``recipe.json``, ``pair.json``, ``model.pt``, ...)."""
    return assets_dir() / DEMO


def shipped_models() -> dict[str, Path]:
    """``{name: model file}`` of every shipped model: ``demo`` (the demo scene's decoder)
    and each ``models/<name>/model.pt``, by name."""
    root = assets_dir()
    found = {DEMO: root / DEMO / MODEL_FILE}
    for path in sorted((root / MODELS).glob(f"*/{MODEL_FILE}")):
        found[path.parent.name] = path
    return {name: path for name, path in found.items() if path.is_file()}


def shipped_model(name: str) -> Path:
    """The model file shipped as ``name`` (``shipped_models``); ConfigError listing the
    names when there is none."""
    models = shipped_models()
    if name not in models:
        raise ConfigError(f"no shipped model {name!r}; shipped: {', '.join(models) or 'none'}")
    return models[name]


def model_file(value: str | Path) -> Path:
    """``value`` as a model file's path; when nothing exists at that path and ``value``
    is a bare name (no folder) of a shipped model (``demo``, ``hololens-000``,
    ``7scenes-redkitchen``: :func:`shipped_models`), that model's file.  So ``--model
    demo`` works from a wheel installed anywhere, and a file of that name in the
    working folder still wins."""
    path = Path(value)
    if path.exists() or path.name != str(value):
        return path
    try:
        return shipped_models().get(str(value), path)
    except DatasetError:  # an installation without assets: the path, whose absence the loader reports
        return path


def shipped_names() -> str:
    """The shipped models' names for a message (``"demo, 7scenes-redkitchen, hololens-000"``),
    or ``"none"`` (an installation without assets)."""
    try:
        return ", ".join(shipped_models()) or "none"
    except DatasetError:
        return "none"


__all__ = ["assets_dir", "demo_assets_dir", "shipped_models", "shipped_model", "model_file", "shipped_names"]
