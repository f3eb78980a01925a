"""``nerfels view``: serve the viser browser app (``nerfels_viz.viser_app``) for a sequence.

Registered as a subcommand of the core CLI through the ``nerfels.commands`` entry point
(pyproject.toml), so the core never imports this package.
"""

from __future__ import annotations

import argparse

from nerfels.cli._args import MODEL_HELP, add_start_argument, model_arg, parse_option

NAME = "view"
HELP = "Serve a browser app to pick a pair, run a method and step through its inversion and refinement."
EPILOG = """\
Serves http://HOST:PORT (printed at start; Ctrl-C stops it).  In the page: pick a pair
(the --pairs CSV's dropdown; without one, the pairs nerfels pairs would choose, searched
in the background; two clicks on the trajectory's cameras; or frame names), a method,
a feature preset and the solver options, press Run;
the solve runs in a worker thread while the step slider (play/pause) walks through
the inversion of every Nerfel and then the joint refinement, moving the estimated
query camera, the Nerfel spheres and the per-Nerfel strips (observed | rendered |
planar | residual), beside the loss and pose-error plots and the code t-SNE
(MODEL.tsne.npy beside --model).  Drag the yellow gizmo on the query camera and tick
"Start from gizmo" to run again from that initial pose instead of PnP; a run that only
changes the refinement reuses the matches and PnP.  The Basin tab maps the pair's
convergence basin (as nerfels basin does) and replays any start.  --history
shows a saved event history (nerfels solve --save-history) without solving; it needs
--ref/--query, the pair it was solved on.

Ctrl-C, SIGTERM or SIGHUP stops a running solve at its next step, closes the server
and ends the process at once with 128 + the signal (130, 143, 129).

Under the pair list, the shown pair's ground truth against its matches, as nerfels truth
judges it ("truth disputed by the matches (chi2 184, 0.43° from their optimum)"): read
from --truth's truth.json where it holds the pair, else checked on demand.

Everything is checked before anything is served: the method, features, --option
values, --truth and --model (the default method is built once), the frames of --ref/--query
and of every pair in --pairs, --history, --host and --port.  A port in use is an
error (--port 0 picks a free one).  The app has no authentication: anyone who can
reach the port can see the sequence and start solves, so the default --host is
127.0.0.1; any other address prints the addresses bound and a warning.

examples:
  nerfels view out/room0 --model model.pt --pairs pairs.csv
  nerfels view ../shared/data/hololens-000 --method pnp          # the trajectory: click two cameras
  nerfels view out/room0 --model model.pt --ref frame-000010 --query frame-000014 --port 8081
  nerfels view out/room0 --method planar --features gt --ref 10 --query 14 --option iters=100
  nerfels solve out/room0 --ref 10 --query 14 --model model.pt --save-history run.npz
  nerfels view out/room0 --model model.pt --ref 10 --query 14 --history run.npz
  nerfels view out/room0 --model model.pt --host 0.0.0.0 --port 0
  nerfels truth ../shared/data/hololens-000 --pairs pairs.csv --out runs/truth
  nerfels view ../shared/data/hololens-000 --pairs pairs.csv --truth runs/truth/truth.json --method pnp
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="sequence folder (7-Scenes, HoloLens, ScanNet, TUM, "
                                                          "synthetic), or a folder of nerfels demo (its demo.json: the "
                                                          "demo's scene, pair, method and history)")
    parser.add_argument("--model", default=None, type=model_arg, metavar="MODEL.pt",
                        help=f"{MODEL_HELP} (needed by --method nerfels)")
    parser.add_argument("--pairs", default=None, metavar="PAIRS.csv", help="pairs CSV (nerfels pairs) for the pair "
                                                                          "dropdown")
    parser.add_argument("--ref", default=None, metavar="NAME", help="reference frame of the initial pair")
    parser.add_argument("--query", default=None, metavar="NAME", help="query frame of the initial pair")
    parser.add_argument("--truth", default=None, metavar="TRUTH.json",
                        help="a truth.json of nerfels truth: the pair panel shows each pair's verdict from it (pairs "
                             "it lacks are checked on demand from their matches)")
    parser.add_argument("--history", default=None, metavar="FILE.npz",
                        help="show this saved event history at start (needs --ref/--query)")
    parser.add_argument("--method", default="nerfels", help="the GUI's default method (default nerfels)")
    parser.add_argument("--features", default="sift", help="the GUI's default feature preset (default sift)")
    parser.add_argument("--keypoint-noise", type=float, default=0.0, metavar="PX",
                        help="the GUI's default std (px) of noise on query keypoints, gt features only (default 0)")
    parser.add_argument("--option", action="append", type=parse_option, default=[], metavar="KEY=VALUE",
                        help="default method option (repeatable), e.g. --option iters=100")
    add_start_argument(parser, files=False)
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1; 0.0.0.0 for "
                                                           "every interface, which exposes the app: no "
                                                           "authentication)")
    parser.add_argument("--port", type=int, default=8080, help="port (default 8080; in use: an error; 0 picks a "
                                                             "free one)")
    parser.add_argument("--threads", type=int, default=1, metavar="T", help="torch threads of a solve (default 1)")


def run(args: argparse.Namespace) -> int:
    import sys

    from nerfels.errors import ConfigError
    from nerfels_viz.viser_app import ViewerApp

    if not 0 <= args.port <= 65535:
        raise ConfigError(f"--port must be in 0..65535, got {args.port}")
    pairs = demo_arguments(args)
    if args.history is not None and (args.ref is None or args.query is None):
        raise ConfigError("--history needs --ref and --query (the pair it was solved on)")
    app = ViewerApp(args.dataset, model=args.model, pairs_csv=pairs, history=args.history, ref=args.ref,
                    query=args.query, method=args.method, features=args.features, options=dict(args.option),
                    host=args.host, port=args.port, threads=args.threads, keypoint_noise_px=args.keypoint_noise,
                    start=args.start, truth=args.truth)
    print(f"nerfels view: serving {app.url} (listening on {app.bind_text}; Ctrl-C to stop)", flush=True)
    if app.exposure_warning:
        print(f"nerfels view: warning: {app.exposure_warning}", file=sys.stderr, flush=True)
    app.wait()
    if app.interrupted_by is not None:
        # Closed (the solve stopped at its next event, the server down: ~0.1 s).  The viewer
        # has no file to finish, and the interpreter's teardown of torch alone takes seconds
        # on a loaded machine, so the process ends here with the shell's 128 + signal.
        import os

        from nerfels.cli._signals import interrupted

        print(f"nerfels view: {interrupted(app.interrupted_by)}; nothing written", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(128 + app.interrupted_by)
    return 0


def demo_arguments(args: argparse.Namespace):
    """``nerfels view DIR`` of a ``nerfels demo`` folder (DIR/demo.json): the dataset, pair,
    history, method, features, options and keypoint noise become the demo's, read with
    ``nerfels_viz.cli_demo.read_demo`` (its paths relative to DIR, so a moved folder
    replays), and the model and pairs the demo's unless given; returns the pairs CSV to
    use.  Any other DATASET: ``args`` as they are and ``--pairs``."""
    from pathlib import Path

    from nerfels.errors import ConfigError
    from nerfels_viz.cli_demo import DEMO_JSON, read_demo

    folder = Path(args.dataset)
    if not (folder / DEMO_JSON).is_file() or (folder / "camera-intrinsics.txt").exists():
        return args.pairs
    doc = read_demo(folder)
    if doc is None:
        raise ConfigError(f"{folder / DEMO_JSON}: not a demo summary (it must name its recording, history and scene)")
    for key in ("history", "scene"):
        if not doc[key].exists():
            raise ConfigError(f"{folder / DEMO_JSON}: its {key} {doc[key]} does not exist")
    args.dataset, args.history = str(doc["scene"]), str(doc["history"])
    args.ref, args.query = args.ref or doc["ref"], args.query or doc["query"]
    args.method, args.features = doc.get("method", args.method), doc.get("features", args.features)
    args.option = [*dict(doc.get("options") or {}).items(), *args.option]
    args.keypoint_noise = float(doc.get("keypoint_noise_px") or 0.0)
    pairs = args.pairs
    if args.model is None:
        if doc.get("model", "demo") == "demo":
            from nerfels.data.demo import load_assets

            assets = load_assets(None)
            args.model, pairs = assets.model, pairs if pairs is not None else assets.pairs_csv
        else:
            args.model = doc["model"]
    return pairs
