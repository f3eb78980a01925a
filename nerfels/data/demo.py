"""The demo scene: its recipe, pair and model as shipped (``assets/demo``), and the scene
rendered from the recipe, checked, and cached.

The project ships the demo in ``assets/demo/`` (``nerfels.resources``: package data of
an installed wheel, the repository's folder in a checkout): the *recipe* of a small
synthetic room (``recipe.json``: the ``SynthConfig`` fields and a digest of the
rendered content), a decoder trained on that room (``model.pt``, ``model.json``,
``model.tsne.npy`` as ``nerfels train`` writes them), the room's pairs (``pairs.csv``)
and the demo pair (``pair.json``: frame names, features, method, options).  The scene
itself is not stored: ``write_synthetic_sequence`` renders it byte-identically from
the recipe in a few seconds, and the digest proves that it did (a renderer that no
longer reproduces the room the model was trained on is an error, not a silently worse
demo)::

    assets = load_assets()                       # the shipped demo, read and checked
    scene, reused = ensure_scene(assets, "runs/demo/scene")
    demo_scene()                                  # the same, in one call: the scene folder

``nerfels demo`` (``nerfels_viz.cli_demo``) and the Python API (``nerfels.demo_scene``)
both start here.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from nerfels.data.synth import SynthConfig

DEFAULT_SCENE = Path("runs/demo/scene")
"""Where the demo scene is rendered by default (relative to the working folder), as
``nerfels demo``'s default ``--out runs/demo`` puts it."""

RECIPE_FILE, PAIR_FILE, MODEL_FILE, PAIRS_FILE = "recipe.json", "pair.json", "model.pt", "pairs.csv"
RECIPE_FORMAT = "nerfels.demo-recipe"
RECIPE_VERSION = 1
DIGEST_RULE = ("sha256 over the scene folder's files in name order except scene.json: each file's name, then for "
               ".png the decoded array's dtype, shape and pixel bytes (cv2.IMREAD_UNCHANGED), for any other file "
               "its bytes")
"""How ``content_sha256`` is computed: decoded PNG pixels rather than PNG bytes, so a
different zlib build cannot fail a scene whose every pixel, depth and pose is identical."""


@dataclass(frozen=True)
class DemoPair:
    """The pair the demo solves (``pair.json``).

    Attributes:
        ref, query: frame names in the demo scene.
        method: registered method (``nerfels``).
        features: feature preset.
        keypoint_noise_px: std of the noise on query keypoints (``gt`` features only).
        seed: the method's base seed.
        options: method options (``MethodContext.options``).
    """

    ref: str
    query: str
    method: str = "nerfels"
    features: str = "sift"
    keypoint_noise_px: float = 0.0
    seed: int = 0
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class DemoAssets:
    """The demo assets folder, read and checked (``load_assets``).

    Attributes:
        root: the folder.
        synth: the scene's ``SynthConfig``.
        generator_version: ``nerfels.data.synth.GENERATOR_VERSION`` the scene was made with.
        content_sha256: digest of the rendered scene (``DIGEST_RULE``).
        pair: the demo pair.
    """

    root: Path
    synth: "SynthConfig"
    generator_version: int
    content_sha256: str
    pair: DemoPair

    @property
    def model(self) -> Path:
        return self.root / MODEL_FILE

    @property
    def pairs_csv(self) -> Path:
        return self.root / PAIRS_FILE


def _read_json(path: Path) -> dict:
    from nerfels.errors import DatasetError

    try:
        obj = json.loads(path.read_text())
    except FileNotFoundError:
        raise DatasetError(path, "is missing: the demo assets live in the repository's assets/demo "
                                 "(pass --assets DIR for another copy)") from None
    except (OSError, ValueError) as exc:
        raise DatasetError(path, f"is not readable JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise DatasetError(path, f"expected a JSON object, found {type(obj).__name__}")
    return obj


def load_assets(root: str | Path | None = None) -> DemoAssets:
    """Read ``recipe.json`` and ``pair.json`` of ``root`` (default: the shipped demo,
    ``nerfels.resources.demo_assets_dir``); DatasetError naming the file and field when
    one is missing or malformed, or when the model file is absent."""
    from dataclasses import fields

    from nerfels.data.synth import SynthConfig
    from nerfels.errors import ConfigError, DatasetError
    from nerfels.resources import demo_assets_dir

    root = demo_assets_dir() if root is None else Path(root)
    recipe_path = root / RECIPE_FILE
    recipe = _read_json(recipe_path)
    if recipe.get("format") != RECIPE_FORMAT or recipe.get("version") != RECIPE_VERSION:
        raise DatasetError(recipe_path, f"expected format {RECIPE_FORMAT!r} version {RECIPE_VERSION}, found "
                                        f"{recipe.get('format')!r} version {recipe.get('version')!r}")
    names = {f.name for f in fields(SynthConfig)}
    cfg = recipe.get("synth_config")
    if not isinstance(cfg, dict) or set(cfg) != names:
        raise DatasetError(recipe_path, f"field 'synth_config' must hold exactly the SynthConfig fields "
                                        f"{sorted(names)}, found {sorted(cfg) if isinstance(cfg, dict) else cfg!r}")
    try:
        synth = SynthConfig(**cfg)
    except ConfigError as exc:
        raise DatasetError(recipe_path, f"field 'synth_config': {exc}") from None
    digest = recipe.get("content_sha256")
    if not (isinstance(digest, str) and len(digest) == 64):
        raise DatasetError(recipe_path, f"field 'content_sha256' must be a 64-digit hex digest, found {digest!r}")
    if not isinstance(recipe.get("generator_version"), int):
        raise DatasetError(recipe_path, f"field 'generator_version' must be an integer, "
                                        f"found {recipe.get('generator_version')!r}")

    pair_path = root / PAIR_FILE
    raw = _read_json(pair_path)
    known = {f.name for f in fields(DemoPair)}
    given = {k: v for k, v in raw.items() if k in known}
    missing = {"ref", "query"} - set(given)
    if missing:
        raise DatasetError(pair_path, f"missing field(s) {sorted(missing)} (the frame names of the demo pair)")
    if not isinstance(given.get("options", {}), dict):
        raise DatasetError(pair_path, f"field 'options' must be an object, found {given['options']!r}")
    try:
        pair = DemoPair(**{**given, "keypoint_noise_px": float(given.get("keypoint_noise_px", 0.0)),
                           "seed": int(given.get("seed", 0))})
    except (TypeError, ValueError) as exc:
        raise DatasetError(pair_path, f"malformed demo pair ({exc})") from None
    if not (root / MODEL_FILE).is_file():
        raise DatasetError(root / MODEL_FILE, "is missing: the demo model ships with the repository (assets/demo)")
    return DemoAssets(root=root, synth=synth, generator_version=int(recipe["generator_version"]),
                      content_sha256=digest, pair=pair)


def scene_digest(folder: str | Path) -> str:
    """The content digest of a synthetic scene folder (``DIGEST_RULE``)."""
    import hashlib

    import cv2

    from nerfels.data.synth import SCENE_FILE
    from nerfels.errors import DatasetError

    folder = Path(folder)
    h = hashlib.sha256()
    for path in sorted(p for p in folder.iterdir() if p.is_file() and p.name != SCENE_FILE):
        h.update(path.name.encode() + b"\0")
        if path.suffix == ".png":
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise DatasetError(path, "could not be decoded as an image")
            h.update(f"{img.dtype.str}{img.shape}".encode() + img.tobytes())
        else:
            h.update(path.read_bytes())
    return h.hexdigest()


def write_recipe(scene: str | Path, out: str | Path) -> dict:
    """Write the recipe of the synthetic scene folder ``scene`` (made by ``nerfels synth``)
    to ``out`` atomically; returns it.  ``scripts/make_demo_assets.sh`` calls this."""
    from nerfels.data.synth import GENERATOR, SCENE_FILE
    from nerfels.errors import DatasetError
    from nerfels.jsonio import write_json

    scene = Path(scene)
    info = _read_json(scene / SCENE_FILE)
    if info.get("generator") != GENERATOR:
        raise DatasetError(scene / SCENE_FILE, f"was not written by {GENERATOR} (generator {info.get('generator')!r})")
    recipe = {"format": RECIPE_FORMAT, "version": RECIPE_VERSION, "generator": GENERATOR,
              "generator_version": info["generator_version"], "synth_config": info["config"],
              "frames": info["frames"], "content_sha256": scene_digest(scene), "content_rule": DIGEST_RULE}
    write_json(out, recipe)
    return recipe


def ensure_scene(assets: DemoAssets, folder: str | Path, progress: bool = True, *,
                 keep: str | None = None) -> tuple[Path, bool]:
    """The demo scene in ``folder``: (path, reused).  Reused when ``folder`` already
    holds a scene of the recipe's config whose digest matches; otherwise rendered from
    the recipe (replacing an earlier synthetic scene there).  NerfelsError when this
    code's renderer does not reproduce the recipe's content.  ``keep``: the flag that
    named ``folder`` (``"--scene"``) when a non-empty folder that is not the demo scene
    must be kept, not replaced (``nerfels.errors.OutputExistsError``; ``nerfels demo
    --scene DIR`` without ``--overwrite``)."""
    from dataclasses import asdict

    from nerfels.data.synth import GENERATOR_VERSION, SCENE_FILE, _is_synth_output, write_synthetic_sequence
    from nerfels.errors import NerfelsError

    folder = Path(folder)
    rebuild = "rebuild the assets with RETRAIN=1 bash scripts/make_demo_assets.sh (a new model for the new scene)"
    if assets.generator_version != GENERATOR_VERSION:
        raise NerfelsError(f"{assets.root / RECIPE_FILE}: the demo scene was made by synthetic generator version "
                           f"{assets.generator_version}, this code is version {GENERATOR_VERSION}, so it cannot "
                           f"reproduce the scene the demo model was trained on; {rebuild}")
    if (folder / SCENE_FILE).is_file():
        try:
            cached = json.loads((folder / SCENE_FILE).read_text())
        except (OSError, ValueError):
            cached = {}
        # A scene.json written before SynthConfig.supersample existed was point-sampled (1).
        cached_config = {"supersample": 1, **cached["config"]} if isinstance(cached.get("config"), dict) else None
        if (cached_config == asdict(assets.synth) and cached.get("generator_version") == GENERATOR_VERSION
                and scene_digest(folder) == assets.content_sha256):
            return folder, True
    if keep is not None:
        from nerfels.errors import keep_existing

        flag = "--overwrite" if keep.startswith("--") else "overwrite=True"  # a command's flag, or the API's keyword
        keep_existing(keep, folder, overwrite=False, how=f"it is not the demo scene; pass {flag} to replace it")
    # a stale scene of this generator (the cache's own, or the one `keep` let through) is
    # rendered over; anything else is kept (the writer's OutputExistsError names the folder)
    write_synthetic_sequence(folder, assets.synth, progress=progress, overwrite=_is_synth_output(folder))
    digest = scene_digest(folder)
    if digest != assets.content_sha256:
        raise NerfelsError(f"the scene rendered into {folder} from {assets.root / RECIPE_FILE} has content digest "
                           f"{digest[:12]}..., the recipe expects {assets.content_sha256[:12]}...: this code's "
                           f"synthetic renderer no longer reproduces the scene the demo model was trained on; "
                           f"{rebuild}")
    return folder, False


def demo_scene(folder: str | Path = DEFAULT_SCENE, progress: bool = False, *, overwrite: bool = False) -> Path:
    """The folder of the demo scene, rendered from the shipped recipe into ``folder``
    (default ``runs/demo/scene`` under the working folder, where ``nerfels demo`` puts it)
    unless it is already there with the recipe's digest (``ensure_scene``).  A non-empty
    ``folder`` that is not the demo scene (another synthetic scene, a user's files) is
    kept (``nerfels.errors.OutputExistsError``) unless ``overwrite``, as ``nerfels demo
    --scene`` keeps it without ``--overwrite``."""
    return ensure_scene(load_assets(), folder, progress=progress, keep=None if overwrite else "folder")[0]


__all__ = ["RECIPE_FILE", "PAIR_FILE", "MODEL_FILE", "PAIRS_FILE", "RECIPE_FORMAT", "RECIPE_VERSION", "DIGEST_RULE",
           "DEFAULT_SCENE", "DemoPair", "DemoAssets", "load_assets", "scene_digest", "write_recipe", "ensure_scene",
           "demo_scene"]
