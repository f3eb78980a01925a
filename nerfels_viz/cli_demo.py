"""``nerfels demo``: one pair of the embedded synthetic scene solved end to end with
Nerfels, recorded, and served in the viewer.

The project ships the demo in ``assets/demo/`` (``assets/README.md``; package data of
an installed wheel, found through ``nerfels.resources``): the *recipe* of a small
synthetic room, a decoder trained on it, its pairs and the demo pair.  The scene is
rendered from the recipe and checked against its digest by ``nerfels.data.demo``
(``load_assets``, ``ensure_scene``), which this command shares with the Python API
(``nerfels.demo_scene``).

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
from pathlib import Path

from typing import TYPE_CHECKING

from nerfels_viz.cli_record import log_model_codes

if TYPE_CHECKING:
    from nerfels.data.demo import DemoAssets

_FROM_CORE = ("DIGEST_RULE", "MODEL_FILE", "PAIR_FILE", "PAIRS_FILE", "RECIPE_FILE", "RECIPE_FORMAT", "RECIPE_VERSION",
              "DemoAssets", "DemoPair", "ensure_scene", "load_assets", "scene_digest", "write_recipe")
"""The demo's assets and scene live in the core (``nerfels.data.demo``: the Python API
renders the scene too); these names of it are read here too (scripts/make_demo_assets.sh,
the tests), on first use: the CLI imports this module to list its commands, before the
demo pins its numerics, so it must not load numpy."""


def __getattr__(name: str):
    if name in _FROM_CORE:
        from nerfels.data import demo

        return getattr(demo, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

NAME = "demo"
HELP = "Solve the embedded demo pair with Nerfels, write its recording (demo.rrd) and serve the viewer."
EPILOG = """\
Regenerates the demo scene from assets/demo/recipe.json into DIR/scene (reused when it
is already there and its content digest matches; a few seconds otherwise), solves the
pair of assets/demo/pair.json with the nerfels method and the model of assets/demo,
and writes into DIR: demo.rrd (the rerun recording: open it with `rerun demo.rrd`),
demo.npz (the Recorder history, for replay without re-solving) and demo.json (errors,
timings, steps; the recording, history, scene and model it names are relative to DIR,
the file's own folder, so DIR can be moved or copied: `nerfels view DIR` replays the run
from there).  Each is written to a temporary name and renamed when complete.
A rerun replaces the files of the previous demo that DIR/demo.json names (the demo is
rerun as it is, `make demo`: its outputs come from the shipped recipe and model with
pinned numerics, the same poses and errors each time, only the recording's ids and the
timings new); any other existing file at those paths, and a --scene folder that is not
the demo scene, is kept (exit 1, before the solve) unless --overwrite.
Then it serves the viser app with that run loaded and prints its URL (Ctrl-C stops
it); --headless stops after writing the files.

examples:
  nerfels demo                          # runs/demo/{scene,demo.rrd,demo.npz,demo.json}, then the viewer
  nerfels demo --headless --out /tmp/demo
  nerfels demo --record /tmp/run.rrd --port 8081 --host 0.0.0.0
  rerun runs/demo/demo.rrd              # review the recording later
  nerfels view runs/demo                # replay the run in the viewer, without solving again
"""



def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/demo", metavar="DIR",
                        help="folder for the scene cache, recording, history and summary (default runs/demo)")
    parser.add_argument("--record", default=None, metavar="FILE.rrd",
                        help="recording to write (default DIR/demo.rrd); the history goes beside it as FILE.npz")
    parser.add_argument("--scene", default=None, metavar="SCENE_DIR",
                        help="where the demo scene is regenerated / reused (default DIR/scene)")
    parser.add_argument("--assets", default=None, metavar="ASSETS_DIR",
                        help="demo assets folder (default: the shipped assets/demo, nerfels.resources)")
    parser.add_argument("--headless", action="store_true", help="write the recording and exit; no viewer")
    parser.add_argument("--port", type=int, default=8080, help="viewer port (default 8080)")
    parser.add_argument("--host", default="127.0.0.1", help="viewer host (default 127.0.0.1)")
    parser.add_argument("--threads", type=int, default=1, metavar="T", help="torch threads (default 1)")
    parser.add_argument("--max-points", type=int, default=20000, metavar="N",
                        help="at most N reference depth points in the recording (default 20000)")
    parser.add_argument("--quiet", action="store_true", help="no progress (the scene's rendering, the solve's stages)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace existing files at the outputs' paths and a --scene folder that is not the demo "
                             "scene (a previous demo's own files, which DIR/demo.json names, are replaced either way)")


DEMO_JSON = "demo.json"
PATHS = ("recording", "history", "scene")
"""The keys of ``demo.json`` that name files (and the scene folder)."""
PATHS_RULE = "relative to this file's folder"
"""``demo.json``'s ``paths`` (since session 19): its ``recording``, ``history``, ``scene``
and a ``model`` path are relative to the folder that holds the file, so a demo folder
moved or copied elsewhere still names its own files (before, they were relative to the
working folder of the run, and meant nothing from anywhere else).  A file without the
key is read as it was written: relative to the working folder."""


def demo_paths(out: Path, **paths: Path) -> dict:
    """The ``demo.json`` entries for ``paths`` (``recording=...``), each relative to
    ``out``, the file's folder (``..`` where it lies outside it), and ``paths``: the rule."""
    import os

    base = out.resolve()
    return {**{k: os.path.relpath(Path(p).resolve(), base) for k, p in paths.items()}, "paths": PATHS_RULE}


def read_demo(out: Path) -> dict | None:
    """``out/demo.json`` with its :data:`PATHS` (and a ``model`` path) as resolved
    ``Path`` objects, by the rule the file says it follows (:data:`PATHS_RULE`; an older
    file's, relative to the working folder); None when ``out`` holds no readable demo
    summary.  What every reader of a demo folder uses (the demo's own rerun check,
    ``nerfels view DIR``)."""
    import json

    summary = Path(out) / DEMO_JSON
    try:
        doc = json.loads(summary.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or not all(isinstance(doc.get(k), str) for k in PATHS):
        return None
    base = summary.parent if doc.get("paths") == PATHS_RULE else Path.cwd()
    resolved = {k: (base / doc[k]).resolve() for k in PATHS}
    model = doc.get("model")
    if isinstance(model, str) and doc.get("paths") == PATHS_RULE and model != "demo":
        resolved["model"] = (base / model).resolve()
    return {**doc, **resolved}


def previous_demo(out: Path) -> set[Path]:
    """The files a previous ``nerfels demo`` wrote for DIR ``out`` (resolved): its
    ``demo.json`` and the recording and history it names (:func:`read_demo`); empty when
    ``out`` holds no readable demo summary."""
    doc = read_demo(out)
    if doc is None:
        return set()
    return {(Path(out) / DEMO_JSON).resolve(), doc["recording"], doc["history"]}


def run(args: argparse.Namespace) -> int:
    from nerfels.numerics import pin_cpu_numerics

    # First, before torch and numpy load (they read it once): the same bits on any x86-64
    # machine, so the printed errors are the documented ones (nerfels/numerics.py).
    if not pin_cpu_numerics()["effective"]:
        print("note: torch or numpy was loaded before the demo pinned its CPU numerics (nerfels.numerics); "
              "the errors may differ from the documented ones")
    import time

    from nerfels.cli._signals import note_written
    from nerfels.data.demo import ensure_scene, load_assets
    from nerfels.errors import ConfigError, keep_existing
    from nerfels.jsonio import jsonable, write_json
    from nerfels.methods import MethodContext
    from nerfels.numerics import set_threads
    from nerfels.pipeline import MethodSpec, open_pair, prepare_pair
    from nerfels.solve.events import Recorder, StageProgress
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
    history = rrd.with_suffix(".npz")
    own = previous_demo(out)  # a rerun replaces these (EPILOG says why)
    for flag, path in (("--record", rrd), ("--record", history), ("--out", out / "demo.json")):
        if path.resolve() not in own:
            keep_existing(flag, path, overwrite=args.overwrite)
    assets = load_assets(args.assets)
    out.mkdir(parents=True, exist_ok=True)
    if not rrd.parent.is_dir():
        raise ConfigError(f"--record {args.record}: folder {rrd.parent} does not exist")
    demo = assets.pair

    t0 = time.perf_counter()
    # DIR/scene is the demo's own cache; a --scene folder of the user's is kept without --overwrite
    scene, reused = ensure_scene(assets, Path(args.scene) if args.scene else out / "scene", progress=not args.quiet,
                                 keep="--scene" if args.scene and not args.overwrite else None)
    seconds = {"scene": time.perf_counter() - t0}
    note_written(args, f"the demo scene {scene}")  # a cache: kept (and reused) whatever happens next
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

    recorder = Recorder(wants={"patches", "codes", "matches"})  # matches: the viewer's Images tab
    t1 = time.perf_counter()
    with RerunSink(rrd, max_points=args.max_points, overwrite=True) as sink:  # checked above
        sink.log_scene(ref, query, T_query_ref_gt=pair.T_query_ref_gt, matches=run.matches,
                       nerfel_radius=run.nerfel_radius)
        shown = StageProgress(disable=args.quiet)  # tens of seconds: say how far it is
        try:
            result = run.estimate(observers=[recorder, sink, shown])
        finally:
            shown.close()
        log_model_codes(sink, assets.model, run.method, result)
    note_written(args, rrd)
    seconds["solve_and_record"] = time.perf_counter() - t1
    recorder.set_pair(scene, ref.name, query.name)
    recorder.save(history, overwrite=True)  # atomic (nerfels.atomic); checked above
    note_written(args, history)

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
        **demo_paths(out, recording=rrd, history=history, scene=scene),
        "model": "demo" if args.assets is None else demo_paths(out, model=assets.model)["model"],
    })
    write_json(out / "demo.json", summary)
    note_written(args, out / "demo.json")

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
