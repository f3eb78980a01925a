"""``nerfels record``: one pair solved with a rerun recording sink attached, or a saved
event history (``nerfels solve --save-history``) converted into a rerun recording.

Registered as a subcommand of the core CLI through the ``nerfels.commands`` entry point
(pyproject.toml), so the core never imports this package.
"""

from __future__ import annotations

import argparse

from nerfels.cli._args import add_method_arguments, add_overwrite_argument, method_spec

NAME = "record"
RECORDING_HEADROOM = 1 << 20
"""Bytes ``record`` writes (and removes) beside ``--out`` before it solves: less room is
refused then, in one line, not after the solve.  Rerun's header is a few bytes; the
scene (reference points, images) is logged first; whole recordings measured: a 96x72
synthetic pair's `pnp` run 0.25 MB, a 160x120 pair's `planar` run 1.6 MB."""
HELP = "Solve one pair and write a rerun recording (.rrd) of every solver step, or convert a saved history."
EPILOG = """\
Writes a .rrd (open it with `rerun run.rrd`; no viewer is started here): the scene
(reference depth as points, reference / ground-truth / PnP / estimated query cameras,
Nerfel spheres), per-patch observed, rendered, residual and mask images, and every
loss term and the pose error per step, on the timelines refine_step and
inversion_step (nerfels_viz.rerun_sink documents the entity tree).  The file is
written to a temporary name and renamed when complete, so a failed run leaves any
earlier recording in place; an existing --out is kept (exit 1, before the
solve) unless --overwrite.  With --history FILE.npz the recorded events are replayed
instead of solving; DATASET with --ref/--query then adds the scene.

examples:
  nerfels record out/room0 --ref frame-000010 --query frame-000014 --model model.pt --out run.rrd
  nerfels record out/room0 --ref 10 --query 14 --method planar --option iters=100 --out planar.rrd
  nerfels solve out/room0 --ref 10 --query 14 --model model.pt --save-history run.npz
  nerfels record --history run.npz --out run.rrd
  nerfels record out/room0 --ref 10 --query 14 --history run.npz --out run.rrd
  nerfels record out/room0 --ref 10 --query 14 --model model.pt --method nerfels --method planar --out cmp.rrd

With several --method the runs are compared: each is logged under runs/<method>/ on
the shared timelines, all solving with the same matches (matched once) from the same
start (the first refining method's PnP pose; a `pnp` run is that pose), and the
blueprint puts them side by side (the scene and the overlaid loss and pose error of
all runs, then a column per run).
"""


def log_model_codes(sink, model_path, method, result):
    """Log the model's t-SNE (``MODEL.tsne.npy``, written by ``nerfels train``) with each
    recovered Nerfel's nearest training code; the file used, or None when there is none."""
    from pathlib import Path

    from nerfels.train.tsne import read_tsne

    if model_path is None or getattr(method, "model", None) is None:
        return None
    xy = read_tsne(model_path, len(method.model.codes))
    if xy is None:
        return None
    inv = result.extras.get("inversion") or []
    nearest = None
    if len(inv) == len(sink.inverted):  # extras["inversion"] lists the inverted Nerfels in order
        nearest = {i: int(r["nearest_code"]) for i, r in zip(sink.inverted, inv) if r.get("nearest_code") is not None}
    sink.log_codes(xy, nearest)
    return Path(model_path).with_suffix(".tsne.npy")


class InformationSteps:
    """An observer keeping the refine stage's step poses (``{step: T_query_ref}``, the last
    refinement's), for ``log_information``."""

    def __init__(self):
        self.poses: dict[int, object] = {}

    def on_event(self, event) -> None:
        from nerfels.solve.events import StageStart, StepState

        if isinstance(event, StageStart) and event.stage == "refine":
            self.poses = {}
        elif isinstance(event, StepState) and event.stage == "refine":
            self.poses[int(event.step)] = event.T_query_ref


def information_steps(steps: list[int], n: int) -> list[int]:
    """``n`` of ``steps`` (sorted), evenly spread, the first and the last among them."""
    steps = sorted(steps)
    if n <= 0 or not steps:
        return []
    if n >= len(steps):
        return steps
    if n == 1:
        return [steps[-1]]
    import numpy as np

    return sorted({steps[int(round(i))] for i in np.linspace(0, len(steps) - 1, n)})


def log_information(sink, capture, steps: InformationSteps, n: int, pair, matches, result,
                    fd_step: float | None = None) -> list[int]:
    """Log ``nerfels_viz.information.step_information`` at ``n`` of the run's refine steps
    (``information_steps``) into ``sink`` (``RerunSink.log_information``); ``[(step,
    the answer in words)]`` of the steps logged (none for a method without a joint
    refinement or a failed run).  ``fd_step``: the figures with the Jacobians as secants
    over that step (``step_information``)."""
    import numpy as np

    from nerfels_viz.information import step_information, summary

    if capture is None or capture.st is None or not steps.poses:
        return []
    problem, camera = capture.problem()
    T_pnp = np.asarray(capture.st.pnp_pose, np.float64)
    done = []
    for k in information_steps(list(steps.poses), n):
        T = np.asarray(steps.poses[k], np.float64).reshape(4, 4)
        if not np.isfinite(T).all():
            continue
        si = step_information(problem, camera, T, pair.T_query_ref_gt, T_pnp, fd_step=fd_step)
        sink.log_information(k, si)
        done.append((k, summary(si)))
    return done


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET", nargs="?", default=None,
                        help="sequence folder (needed unless --history is given)")
    parser.add_argument("--ref", default=None, metavar="NAME", help="reference frame name (or index)")
    parser.add_argument("--query", default=None, metavar="NAME", help="query frame name (or index)")
    add_method_arguments(parser, several_methods=True)
    parser.add_argument("--format", default=None, metavar="F", help="dataset format (default: detect)")
    parser.add_argument("--threads", type=int, default=1, metavar="T", help="torch threads (default 1)")
    parser.add_argument("--history", default=None, metavar="FILE.npz",
                        help="replay this saved event history instead of solving")
    parser.add_argument("--out", default="run.rrd", metavar="FILE.rrd", help="recording to write (default run.rrd)")
    add_overwrite_argument(parser, "the --out recording")
    parser.add_argument("--max-points", type=int, default=20000, metavar="N",
                        help="at most N reference depth points in the scene (default 20000)")
    parser.add_argument("--information", type=int, default=3, metavar="N",
                        help="log where the pose information is (each patch's pull, the camera centre's covariance "
                             "ellipsoids, the cost slices, in words) at N refine steps, the first and last among "
                             "them (default 3; 0: none; one run only)")
    parser.add_argument("--information-fd-step", type=float, default=None, metavar="H",
                        help="those figures with the Jacobians as secants over +-H (rad and m of the twist, "
                             "(0, 0.1]; e.g. 0.001: 1 mm), so that roughness finer than H is not counted as "
                             "information (default: off, the exact derivative)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from nerfels.atomic import check_room
    from nerfels.errors import ConfigError, keep_existing
    from nerfels.solve.joint import valid_fd_step
    from nerfels.numerics import set_threads
    from nerfels_viz.rerun_sink import RerunSink, replay

    set_threads(args.threads, "--threads")
    if args.max_points < 1:
        raise ConfigError(f"--max-points must be >= 1, got {args.max_points}")
    if args.information < 0:  # a silent "none" before
        raise ConfigError(f"--information must be an integer >= 0 (refine steps; 0: none), got {args.information}")
    h = getattr(args, "information_fd_step", None)
    if h is not None and not valid_fd_step(h):
        raise ConfigError(f"--information-fd-step must be in (0, 0.1] (rad / m of the twist), got {h!r}")
    out = Path(args.out)
    if out.suffix != ".rrd":
        raise ConfigError(f"--out must name a .rrd file, got {args.out!r}")
    if out.is_dir():  # refused before the solve, not when the recording is written
        raise ConfigError(f"--out {args.out}: is a folder; name the .rrd file to write")
    if not out.parent.is_dir():
        raise ConfigError(f"--out {args.out}: folder {out.parent} does not exist")
    keep_existing("--out", args.out, overwrite=args.overwrite)
    # a full or read-only disk fails here, in one line naming --out, not after the solve
    check_room(out, RECORDING_HEADROOM)
    have_pair = args.ref is not None and args.query is not None
    if args.history is None and (args.dataset is None or not have_pair):
        raise ConfigError("nerfels record needs DATASET --ref A --query B (to solve), or --history FILE.npz")
    if (args.ref is None) != (args.query is None):
        raise ConfigError("--ref and --query go together")
    if have_pair and args.dataset is None:
        raise ConfigError("--ref/--query need DATASET")
    methods = args.method or ["nerfels"]
    if len(set(methods)) != len(methods):
        raise ConfigError(f"--method: each method once, got {', '.join(methods)}")
    if len(methods) > 1 and args.history is not None:
        raise ConfigError("--history replays one run; it takes at most one --method")
    args.method = methods[0]  # what method_spec reads; a compare run builds the others from it

    pair = None
    if args.dataset is not None and have_pair:
        from nerfels.pipeline import open_pair

        pair = open_pair(args.dataset, args.ref, args.query, format=args.format)

    if args.history is not None:
        from nerfels.solve.events import Recorder

        recorder = Recorder.load(args.history)
        if pair is not None:
            recorder.check_pair(args.dataset, pair.ref.name, pair.query.name, args.history)
        elif args.dataset is not None and recorder.pair is not None:  # DATASET alone: its name is checked
            recorder.check_pair(args.dataset, recorder.pair["ref"], recorder.pair["query"], args.history)
        with RerunSink(out, max_points=args.max_points, overwrite=True) as sink:
            if pair is not None:
                sink.log_scene(pair.ref, pair.query, T_query_ref_gt=pair.T_query_ref_gt)
            n = replay(recorder.events, sink)
        steps = ", ".join(f"{k} {v}" for k, v in sorted(sink.steps.items())) or "none"
        print(f"replayed {n} events from {args.history} (steps: {steps}); wrote {out}")
        return 0

    if len(methods) > 1:
        return record_compare(args, pair, methods, out)

    from nerfels.pipeline import prepare_pair

    import dataclasses

    from nerfels.methods.stages import RefinementCapture

    spec = method_spec(args)
    capture = RefinementCapture() if args.information > 0 else None
    spec = dataclasses.replace(spec, context=dataclasses.replace(spec.context, refinement_capture=capture))
    # matched once: the recording's keypoints are exactly those the method solves with
    run = prepare_pair(pair, spec, match_once=True)
    with RerunSink(out, max_points=args.max_points, overwrite=True) as sink:
        sink.log_scene(pair.ref, pair.query, T_query_ref_gt=pair.T_query_ref_gt, matches=run.matches,
                       nerfel_radius=run.nerfel_radius)
        poses = InformationSteps()
        result = run.estimate(observers=[sink, poses])
        tsne = log_model_codes(sink, args.model, run.method, result)
        measured = log_information(sink, capture, poses, args.information, pair, run.matches, result,
                                   getattr(args, "information_fd_step", None))
    line = f"{args.method} on {pair.ref.name} -> {pair.query.name}: {result.status}" + (
        f" ({result.reason})" if result.reason else "")
    err = pair.errors(result.T_query_ref)
    if err is not None:
        line += f", t_err {err[0]:.4f} m, r_err {err[1]:.3f} deg"
    steps = ", ".join(f"{k} {v}" for k, v in sorted(sink.steps.items())) or "none"
    print(f"{line}\n  steps: {steps}" + (f"\n  codes/tsne from {tsne}" if tsne else "")
          + (f"\n  information at refine steps {', '.join(str(k) for k, _ in measured)}; at step "
             f"{measured[-1][0]}: {measured[-1][1]}" if measured else "")
          + f"\n  wrote {out}")
    return 0 if result.status == "ok" else 1


def record_compare(args: argparse.Namespace, pair, methods: list[str], out) -> int:
    """Solve ``pair`` with each of ``methods`` on one set of matches from one start and
    record them side by side (``CompareSink``); 0 when every run succeeded."""
    from nerfels.pipeline import prepare_compare
    from nerfels_viz.rerun_sink import CompareSink

    # one start for all: PnP once on the shared matches (a pnp run's own result is that pose)
    runs = prepare_compare(pair, method_spec(args), methods)
    matches = next(iter(runs.values())).matches
    lines, status = [], 0
    with CompareSink(out, methods, max_points=args.max_points, overwrite=True) as sink:
        sink.log_scene(pair.ref, pair.query, T_query_ref_gt=pair.T_query_ref_gt, matches=matches,
                       nerfel_radius={m: r.nerfel_radius for m, r in runs.items()})
        for m, run in runs.items():
            result = run.estimate(observers=[sink.run(m)])
            log_model_codes(sink.run(m), args.model, run.method, result)
            err = pair.errors(result.T_query_ref)
            lines.append(f"  {m}: {result.status}" + (f" ({result.reason})" if result.reason else "")
                         + (f", t_err {err[0]:.4f} m, r_err {err[1]:.3f} deg" if err is not None else "")
                         + f"; steps: {', '.join(f'{k} {v}' for k, v in sorted(sink.run(m).steps.items())) or 'none'}")
            status = status or int(result.status != "ok")
    print(f"{len(methods)} runs on {pair.ref.name} -> {pair.query.name}, one start:\n" + "\n".join(lines)
          + f"\n  wrote {out}")
    return status
