"""``nerfels demo``: one pair of the embedded synthetic scene solved end to end with
Nerfels, recorded, and served in the viewer.

The repository ships the demo in ``assets/demo/`` (``assets/README.md``): the *recipe*
of a small synthetic room (``recipe.json``: the ``SynthConfig`` fields and a digest of
the rendered content), a decoder trained on that room (``model.pt``, ``model.json``,
``model.tsne.npy`` as ``nerfels train`` writes them), the room's pairs (``pairs.csv``)
and the demo pair (``pair.json``: frame names, features, method, options).  The scene
itself is not stored: ``write_synthetic_sequence`` renders it byte-identically from
the recipe in a few seconds, and the digest proves that it did (a renderer that no
longer reproduces the room the model was trained on is an error, not a silently worse
demo).

``nerfels demo`` then runs the pair with the ``nerfels`` method (features, PnP,
selection, inversion of the selected Nerfels, bake, joint refinement) with a
``Recorder`` (patches and codes) and a ``RerunSink`` attached, writes the recording and
the history, prints the PnP and final pose errors and the stage timings, and serves
the viser app with that run loaded.

Registered as a subcommand of the core CLI through the ``nerfels.commands`` entry point
(pyproject.toml), so the core never imports this package.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from nerfels_viz.cli_record import log_model_codes

if TYPE_CHECKING:
    from nerfels.data.synth import SynthConfig

NAME = "demo"
HELP = "Solve the embedded demo pair with Nerfels, write its recording (demo.rrd) and serve the viewer."
EPILOG = """\
Regenerates the demo scene from assets/demo/recipe.json into DIR/scene (reused when it
is already there and its content digest matches; a few seconds otherwise), solves the
pair of assets/demo/pair.json with the nerfels method and the model of assets/demo,
and writes into DIR: demo.rrd (the rerun recording: open it with `rerun demo.rrd`),
demo.npz (the Recorder history, for replay without re-solving) and demo.json (errors,
timings, steps).  Each is written to a temporary name and renamed when complete.
Then it serves the viser app with that run loaded and prints its URL (Ctrl-C stops
it); --headless stops after writing the files.

examples:
  nerfels demo                          # runs/demo/{scene,demo.rrd,demo.npz,demo.json}, then the viewer
  nerfels demo --headless --out /tmp/demo
  nerfels demo --record /tmp/run.rrd --port 8081 --host 0.0.0.0
  rerun runs/demo/demo.rrd              # review the recording later
"""

ASSETS = Path(__file__).resolve().parents[1] / "assets" / "demo"
"""The demo assets of the repository this package is installed from (editable install)."""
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


def load_assets(root: str | Path = ASSETS) -> DemoAssets:
    """Read ``recipe.json`` and ``pair.json`` of ``root``; DatasetError naming the file
    and field when one is missing or malformed, or when the model file is absent."""
    from dataclasses import fields

    from nerfels.data.synth import SynthConfig
    from nerfels.errors import ConfigError, DatasetError

    root = Path(root)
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


def ensure_scene(assets: DemoAssets, folder: str | Path, progress: bool = True) -> tuple[Path, bool]:
    """The demo scene in ``folder``: (path, reused).  Reused when ``folder`` already
    holds a scene of the recipe's config whose digest matches; otherwise rendered from
    the recipe (replacing an earlier synthetic scene there).  NerfelsError when this
    code's renderer does not reproduce the recipe's content."""
    from dataclasses import asdict

    from nerfels.data.synth import GENERATOR_VERSION, SCENE_FILE, write_synthetic_sequence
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
        if (cached.get("config") == asdict(assets.synth) and cached.get("generator_version") == GENERATOR_VERSION
                and scene_digest(folder) == assets.content_sha256):
            return folder, True
    write_synthetic_sequence(folder, assets.synth, progress=progress)
    digest = scene_digest(folder)
    if digest != assets.content_sha256:
        raise NerfelsError(f"the scene rendered into {folder} from {assets.root / RECIPE_FILE} has content digest "
                           f"{digest[:12]}..., the recipe expects {assets.content_sha256[:12]}...: this code's "
                           f"synthetic renderer no longer reproduces the scene the demo model was trained on; "
                           f"{rebuild}")
    return folder, False


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/demo", metavar="DIR",
                        help="folder for the scene cache, recording, history and summary (default runs/demo)")
    parser.add_argument("--record", default=None, metavar="FILE.rrd",
                        help="recording to write (default DIR/demo.rrd); the history goes beside it as FILE.npz")
    parser.add_argument("--scene", default=None, metavar="SCENE_DIR",
                        help="where the demo scene is regenerated / reused (default DIR/scene)")
    parser.add_argument("--assets", default=str(ASSETS), metavar="ASSETS_DIR",
                        help="demo assets folder (default: the repository's assets/demo)")
    parser.add_argument("--headless", action="store_true", help="write the recording and exit; no viewer")
    parser.add_argument("--port", type=int, default=8080, help="viewer port (default 8080)")
    parser.add_argument("--host", default="127.0.0.1", help="viewer host (default 127.0.0.1)")
    parser.add_argument("--threads", type=int, default=1, metavar="T", help="torch threads (default 1)")
    parser.add_argument("--max-points", type=int, default=20000, metavar="N",
                        help="at most N reference depth points in the recording (default 20000)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from nerfels.numerics import pin_cpu_numerics

    # First, before torch and numpy load (they read it once): the same bits on any x86-64
    # machine, so the printed errors are the documented ones (nerfels/numerics.py).
    if not pin_cpu_numerics()["effective"]:
        print("note: torch or numpy was loaded before the demo pinned its CPU numerics (nerfels.numerics); "
              "the errors may differ from the documented ones")
    import time

    from nerfels.errors import ConfigError
    from nerfels.jsonio import jsonable, write_json
    from nerfels.methods import MethodContext
    from nerfels.numerics import set_threads
    from nerfels.pipeline import MethodSpec, open_pair, prepare_pair
    from nerfels.solve.events import Recorder
    from nerfels_viz.rerun_sink import RerunSink

    set_threads(args.threads, "--threads")
    if not 0 <= args.port <= 65535:
        raise ConfigError(f"--port must be in [0, 65535], got {args.port}")
    if args.max_points < 1:
        raise ConfigError(f"--max-points must be >= 1, got {args.max_points}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {args.out} exists and is not a folder")
    rrd = Path(args.record) if args.record else out / "demo.rrd"
    if rrd.suffix != ".rrd":
        raise ConfigError(f"--record must name a .rrd file, got {args.record!r}")
    assets = load_assets(args.assets)
    out.mkdir(parents=True, exist_ok=True)
    if not rrd.parent.is_dir():
        raise ConfigError(f"--record {args.record}: folder {rrd.parent} does not exist")
    history = rrd.with_suffix(".npz")
    demo = assets.pair

    t0 = time.perf_counter()
    scene, reused = ensure_scene(assets, Path(args.scene) if args.scene else out / "scene", progress=not args.quiet)
    seconds = {"scene": time.perf_counter() - t0}
    print(("reused" if reused else "rendered") + f" the demo scene in {scene} ({seconds['scene']:.1f} s)")
    pair = open_pair(scene, demo.ref, demo.query)
    ref, query = pair.ref, pair.query
    context = MethodContext(features=demo.features, keypoint_noise_px=demo.keypoint_noise_px,
                            model_path=assets.model, seed=demo.seed, options=dict(demo.options))
    t1 = time.perf_counter()
    # matched once: the recording's keypoints are those the method solves with
    run = prepare_pair(pair, MethodSpec(demo.method, context), match_once=True)
    seconds["match"] = time.perf_counter() - t1
    noise = f", {demo.keypoint_noise_px:g} px keypoint noise" if demo.keypoint_noise_px else ""
    print(f"solving {ref.name} -> {query.name} with {demo.method} ({demo.features} features{noise}) ...")

    recorder = Recorder(wants={"patches", "codes"})
    t1 = time.perf_counter()
    with RerunSink(rrd, max_points=args.max_points) as sink:
        sink.log_scene(ref, query, T_query_ref_gt=pair.T_query_ref_gt, matches=run.matches,
                       nerfel_radius=run.nerfel_radius)
        result = run.estimate(observers=[recorder, sink])
        log_model_codes(sink, assets.model, run.method, result)
    seconds["solve_and_record"] = time.perf_counter() - t1
    recorder.set_pair(scene, ref.name, query.name)
    recorder.save(history)  # atomic (nerfels.atomic)

    errors = {}
    for key, T in (("initial", result.T_query_ref_init), ("final", result.T_query_ref)):
        e = pair.errors(T)
        if e is not None:
            errors[key] = {"t_err_m": e[0], "r_err_deg": e[1]}
    summary = jsonable({
        "ref": ref.name, "query": query.name, "method": demo.method, "features": demo.features,
        "keypoint_noise_px": demo.keypoint_noise_px, "options": demo.options, "status": result.status,
        "reason": result.reason, "n_matches": int(result.n_matches), "n_inliers": int(result.n_inliers),
        "n_selected": result.extras.get("n_selected"), "n_inverted": len(result.extras.get("inversion") or []),
        "errors": errors, "stage_seconds": result.seconds, "seconds": seconds, "steps": dict(sink.steps),
        "T_query_ref": result.T_query_ref, "T_query_ref_init": result.T_query_ref_init,
        "T_query_ref_gt": pair.T_query_ref_gt,
        "recording": str(rrd), "history": str(history), "scene": str(scene),
    })
    write_json(out / "demo.json", summary)

    reason = f" ({result.reason})" if result.reason else ""
    print(f"{demo.method} on {ref.name} -> {query.name}: {result.status}{reason}; {result.n_matches} matches, "
          f"{result.n_inliers} PnP inliers")
    for key, label in (("initial", "initial (PnP)"), ("final", "final")):
        if key in errors:
            print(f"  {label:<14} t_err {errors[key]['t_err_m']:.4f} m   r_err {errors[key]['r_err_deg']:.3f} deg")
    print("  stage seconds  " + "  ".join(f"{k} {v:.2f}" for k, v in result.seconds.items())
          + f"  (matching {seconds['match']:.2f} s before; solve + record {seconds['solve_and_record']:.1f} s, "
            f"scene {seconds['scene']:.1f} s)")
    print("  steps          " + (", ".join(f"{k} {v}" for k, v in sorted(sink.steps.items())) or "none"))
    print(f"  wrote {rrd} (open with `rerun {rrd}`), {history}, {out / 'demo.json'}")
    if result.status != "ok":
        return 1
    if args.headless:
        return 0
    return _serve(args, scene, assets, recorder, ref.name, query.name)


def _serve(args: argparse.Namespace, scene: Path, assets: DemoAssets, recorder, ref: str, query: str) -> int:
    """Serve the viser app with the demo run (``recorder``'s events) loaded, until Ctrl-C."""
    from nerfels_viz.viser_app import ViewerApp

    pair = assets.pair
    app = ViewerApp(scene, model=assets.model, pairs_csv=assets.pairs_csv, history=recorder, ref=ref, query=query,
                    method=pair.method, features=pair.features, options=dict(pair.options), host=args.host,
                    port=args.port, threads=args.threads, keypoint_noise_px=pair.keypoint_noise_px)
    print(f"viewer: {app.url}  (the demo run is loaded; listening on {app.bind_text}; Ctrl-C stops the server)",
          flush=True)
    if app.exposure_warning:
        import sys

        print(f"nerfels demo: warning: {app.exposure_warning}", file=sys.stderr, flush=True)
    app.wait()
    return 0
