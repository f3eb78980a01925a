"""``nerfels basin``: the convergence basin of one pair, as basin.json and basin.png."""

from __future__ import annotations

import argparse

from nerfels.cli._args import add_method_arguments, add_overwrite_argument, add_threads_argument, method_spec
from nerfels.cli._signals import note_written

NAME = "basin"
HELP = "Map the convergence basin of one pair: starts perturbed over a grid of translation and rotation sizes."
EPILOG = """\
The pair is matched once and solved by PnP once; the PnP pose is then moved by every
cell's translation (0 .. --max-t metres) and rotation (0 .. --max-r degrees), --grid
sizes per axis, in --per-cell seeded directions (seed (--seed, i_t, i_r, k)), and the
method is run to the end from each start on those same matches (--start gt: the
ground truth, projected onto SE(3), is moved instead of the PnP pose, so the map is
the basin around the truth; --start FILE: that file's pose).  T_query_ref_start and
start_errors hold the centre whichever it is, and start says which (files written before
session 11 hold it under T_query_ref_pnp / pnp_errors; nerfels.eval.basin.basin_centre
reads either).  The nerfels method inverts and bakes its
Nerfels once, for the first start: nerfels.methods.memo's InversionMemo; the others
reuse them, bit for bit.  Writes
DIR/basin.json (strict JSON: method, pair, config, grid, share_converged [t][r],
complete, runs: t_init_m, r_init_deg, cell, k, seed, t_err_m, r_err_deg, converged,
status, reason, seconds, T_query_ref_init, T_query_ref) after every run, and
DIR/basin.png (the share that converged per cell: final error within --converged-t
metres and --converged-r degrees of the ground truth).  Ctrl-C keeps the finished
runs (complete: false) and draws them.  An existing DIR/basin.json or basin.png, or
--record file, is kept (exit 1, before the first start) unless --overwrite.

With --workers N the first start runs here (the nerfels method inverts and bakes its
Nerfels for it) and the others on N spawned processes, each given the frames, the
matches, the PnP pose and the Nerfels once, --threads torch threads each; the runs are
those of --workers 1 pose for pose (runs stays in start order; each run names its cell
and k), basin.json is written after every run, and Ctrl-C or SIGTERM kills the workers
at once.  Each worker costs its start-up (imports, the model: about 2 CPU s), so it
pays on a grid of more than a few starts per worker with a core free for each.

With --record FILE.rrd a rerun recording is written too (nerfels_viz; open it with
`rerun FILE.rrd`): the shared scene and the grid's centre (world/query_start: PnP's pose,
the truth or the --start file's; world/query_pnp before session 11), every start's
run under basin/t<i_t>_r<i_r>/k<k>/ (its start camera world/query_init, its estimated
camera and curves plots/refine/... on the refine_step timeline, its stage log, and
world/query_final: the final pose with its basin.json errors, green when it converged,
red when not) and the heat map as the image basin/map, with a blueprint.  No patch
images (a grid would make gigabytes); a run's seconds then include its logging.

examples:
  nerfels basin out/room0 --ref frame-000010 --query frame-000014 --method planar --features gt --out runs/basin
  nerfels basin out/room0 --ref 10 --query 14 --method planar --option solver=lm --option weighting=noise \\
      --grid 5 --max-t 0.2 --max-r 10 --per-cell 3 --out runs/basin-lm
  nerfels basin out/room0 --ref 10 --query 14 --method planar --grid 3 --per-cell 1 --out runs/basin \\
      --record runs/basin/basin.rrd
  nerfels basin room --ref frame-000010 --query frame-000018 --features sift-v1 --method nerfels \\
      --model assets/demo/model.pt --option inversion_crop_size=32 --workers 2 --out runs/basin-nerfels
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # No defaults here: BasinConfig's fill in what is not given (importing it at parser
    # build would load numpy and torch for every command's --help).
    parser.add_argument("dataset", metavar="DATASET", help="sequence folder (with ground-truth poses)")
    parser.add_argument("--ref", required=True, metavar="NAME", help="reference frame name (or index)")
    parser.add_argument("--query", required=True, metavar="NAME", help="query frame name (or index)")
    add_method_arguments(parser)
    parser.add_argument("--grid", type=int, metavar="N", help="sizes per axis (default BasinConfig.grid, 5)")
    parser.add_argument("--max-t", type=float, metavar="M",
                        help="largest translation perturbation, metres (default BasinConfig.max_t_m, 0.2)")
    parser.add_argument("--max-r", type=float, metavar="DEG",
                        help="largest rotation perturbation, degrees (default BasinConfig.max_r_deg, 10)")
    parser.add_argument("--per-cell", type=int, metavar="K", help="seeded starts per cell (default 3)")
    parser.add_argument("--converged-t", type=float, metavar="M",
                        help="converged: final translation error at most M metres (default 0.05)")
    parser.add_argument("--converged-r", type=float, metavar="DEG",
                        help="converged: final rotation error at most DEG degrees (default 1)")
    parser.add_argument("--format", default=None, metavar="F", help="dataset format (default: detect)")
    add_threads_argument(parser, "torch threads (default 1), in each worker process")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="processes to solve the starts in: the first start here (it inverts and bakes the "
                             "Nerfels once), the others in N spawned workers given the matches, PnP and Nerfels "
                             "(default 1; the runs do not depend on it; --record needs 1)")
    parser.add_argument("--out", required=True, metavar="DIR", help="folder for basin.json and basin.png")
    parser.add_argument("--record", default=None, metavar="FILE.rrd",
                        help="also write a rerun recording of every start's run and the map (nerfels_viz)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_overwrite_argument(parser, "DIR's basin.json and basin.png and the --record file")


def _config(args: argparse.Namespace):
    """The ``BasinConfig`` of the arguments; ConfigError naming the flag for a bad value."""
    from nerfels.errors import ConfigError
    from nerfels.eval.basin import BasinConfig

    flags = {"grid": "--grid", "max_t_m": "--max-t", "max_r_deg": "--max-r", "per_cell": "--per-cell",
             "seed": "--seed", "converged_t_m": "--converged-t", "converged_r_deg": "--converged-r"}
    given = {"grid": args.grid, "max_t_m": args.max_t, "max_r_deg": args.max_r, "per_cell": args.per_cell,
             "seed": args.seed, "converged_t_m": args.converged_t, "converged_r_deg": args.converged_r}
    try:
        return BasinConfig(**{k: v for k, v in given.items() if v is not None})
    except ConfigError as exc:
        text = str(exc)
        for field, flag in flags.items():  # "BasinConfig.grid must be ..." -> "--grid must be ..."
            text = text.replace(f"BasinConfig.{field} ", f"{flag} ")
        raise ConfigError(text) from None


def _workers(args: argparse.Namespace) -> int:
    """``--workers`` (default 1); ConfigError for a count below 1 or above 64, or more
    than 1 with --record (a recording observes every start in this process)."""
    from nerfels.errors import ConfigError

    if args.workers is None:
        return 1
    if not 1 <= args.workers <= 64:
        raise ConfigError(f"--workers must be an integer in [1, 64], got {args.workers}")
    if args.workers > 1 and args.record is not None:
        raise ConfigError(f"--record observes every start in this process: it needs --workers 1, "
                          f"got {args.workers}")
    return args.workers


def run(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

    import numpy as np
    from nerfels.progress import progress as progress_bar

    from nerfels.errors import ConfigError, keep_existing
    from nerfels.eval.basin import (BASIN_JSON, BASIN_PNG, StartSolver, basin_document, basin_starts,
                                    check_basin_options, map_starts, plot_basin, preload_figure)
    from nerfels.eval.pair_solver import _registering_module
    from nerfels.jsonio import write_json
    from nerfels.methods.memo import InversionMemo, PnPMemo
    from nerfels.numerics import set_threads
    from nerfels.pipeline import open_pair, start_pose

    config = _config(args)
    set_threads(args.threads, "--threads")
    workers = _workers(args)
    spec = method_spec(args)
    check_basin_options(spec.context.options, "nerfels basin", "--grid, --max-t, --max-r")
    # the Nerfels of the reference do not depend on the start: inverted and baked once
    spec = dataclasses.replace(spec, context=dataclasses.replace(spec.context, inversion_memo=InversionMemo()))
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {args.out}: not a folder")
    keep_existing("--out", args.out, overwrite=args.overwrite, inside=(BASIN_JSON, BASIN_PNG))
    if args.record is not None:
        keep_existing("--record", args.record, overwrite=args.overwrite)
    sink_factory = None
    if args.record is not None:
        rrd = Path(args.record)
        if rrd.suffix != ".rrd":
            raise ConfigError(f"--record must name a .rrd file, got {args.record!r}")
        if rrd.is_dir():  # refused before the map, not when it is written
            raise ConfigError(f"--record {args.record}: is a folder; name the .rrd file to write")
        if not (rrd.parent.is_dir() or rrd.parent.resolve() == out.resolve()):
            raise ConfigError(f"--record {args.record}: folder {rrd.parent} does not exist")
        # The recording sink is a plugin (nerfels_viz registers it): the core never imports it.
        from nerfels.cli import plugin_observer

        sink_factory = plugin_observer("rerun-basin")

    pair = open_pair(args.dataset, args.ref, args.query, format=args.format)
    if pair.T_query_ref_gt is None:
        raise ConfigError(f"{args.dataset}: pair {pair.ref.name} -> {pair.query.name} has no ground-truth pose; "
                          f"a basin needs one to judge convergence")
    # Matched and solved once: every start's method is built on this PnPMemo, so all
    # start from the matches and PnP its first solve computes (with the pair's seed).
    memo = PnPMemo()
    # the grid's centre (PnP, or --start gt's truth)
    T_start = start_pose(pair, spec, memo=memo)
    starts = basin_starts(T_start, config)
    about = {"ref": pair.ref.name, "query": pair.query.name, "features": args.features, "start": args.start,
             "options": dict(spec.context.options), "T_query_ref_gt": pair.T_query_ref_gt, "T_query_ref_start": T_start,
             "start_errors": dict(zip(("t_err_m", "r_err_deg"), pair.errors(T_start)))}

    out.mkdir(parents=True, exist_ok=True)
    runs: list[dict] = []
    complete = False
    sink = None

    def write() -> dict:
        doc = basin_document(args.method, config, runs, complete, **about)
        write_json(out / BASIN_JSON, doc)
        return doc

    # one method per start, built at its pose, on the matches computed once (a worker
    # gets this solver with the matches, PnP and, after the first start, the Nerfels)
    solver = StartSolver(args.method, dataclasses.replace(spec.context, pnp_memo=memo), pair.ref, pair.query,
                         _registering_module(args.method) if workers > 1 else None)
    bar = progress_bar(total=len(starts), desc=f"basin {args.method}", unit="run", disable=args.no_progress)

    def on_run(done: list[dict], record: dict) -> None:
        runs[:] = done
        if sink is not None:
            sink.finish(record)
        bar.set_postfix(converged=f"{sum(r['converged'] for r in runs)}/{len(runs)}")
        bar.update(1)
        write()

    try:
        if sink_factory is not None:
            sink = sink_factory(args.record, overwrite=True)  # kept or not: checked before the map
            sink.log_scene(pair.ref, pair.query, T_query_ref_gt=pair.T_query_ref_gt, T_query_ref_start=T_start,
                           matches=memo.matches)
        preload_figure()  # so that an interrupted map draws its finished runs at once
        observe = None if sink is None else (lambda start: solver(start, [sink.start(start)]))
        map_starts(starts, solver, pair.T_query_ref_gt, config, workers=workers, threads=args.threads,
                   on_run=on_run, solve=observe)
        complete = True
    finally:
        bar.close()
        # Ctrl-C (or an error) keeps the finished runs: basin.json says complete: false
        # (and so does the recording's map; a start cut short has no query_final).
        try:
            if runs:
                doc = write()
                note_written(args, f"{out / BASIN_JSON} ({len(runs)} finished runs"
                             + ("" if complete else ", complete: false") + ")")
                plot_basin(doc, out / BASIN_PNG)
                note_written(args, out / BASIN_PNG)
                if sink is not None:
                    sink.log_map(doc)
                    sink.close()
                    note_written(args, args.record)
        finally:
            if sink is not None:
                sink.abort()  # after close a no-op; else no run finished or writing failed: an earlier file stays
    secs = [r["seconds"] for r in runs]
    print(f"{args.method} on {pair.ref.name} -> {pair.query.name}: {sum(r['converged'] for r in runs)} of "
          f"{len(runs)} starts converged (<= {100 * config.converged_t_m:g} cm, <= {config.converged_r_deg:g} deg); "
          f"{sum(secs):.1f} s solving, {np.median(secs):.2f} s median per start\n  wrote {out / BASIN_JSON}, "
          f"{out / BASIN_PNG}" + (f", {args.record}" if sink is not None else ""))
    return 0
