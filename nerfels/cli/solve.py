"""``nerfels solve``: one reference/query pair end to end, with errors, timings and losses."""

from __future__ import annotations

import argparse

from nerfels.cli._args import (METHOD_DEVICE, add_device_argument, add_method_arguments, add_no_reprojection,
                               add_overwrite_argument, add_threads_argument, check_output_file, device_arg,
                               method_spec)

NAME = "solve"
HELP = "Estimate the pose of one pair (default method nerfels) and report errors, stage timings and losses."
EPILOG = """\
Prints the initial (PnP) and final errors against the ground truth
inv(T_world_query) @ T_world_ref, seconds per stage and the loss terms of the joint
optimisation before and after; --start gt starts the refinement at the ground truth
(projected onto SE(3)) instead of PnP, so the final errors are the drift from the
truth, --start FILE at a 4x4 matrix (text or JSON) or a results.json's pose for the
pair; --json prints one JSON object instead (keys: ref, query, method, start,
status, reason, n_matches, n_inliers, errors {initial, final: {t_err_m,
r_err_deg}}, seconds, loss_initial, loss_final, T_query_ref,
T_query_ref_init, extras).  --save-history attaches a Recorder to every iterative
stage (Nerfel inversion, refinement), with patch images and codes, and saves it as
.npz for replay (nerfels view --history, nerfels record --history).  An existing
--record or --save-history file is kept (exit 1, before the pair is opened) unless
--overwrite.

examples:
  nerfels train out/room0 --out model.pt --minutes 30
  nerfels solve out/room0 --ref frame-000010 --query frame-000014 --model model.pt
  nerfels solve out/room0 --ref frame-000010 --query frame-000014 --model model.pt --json
  nerfels solve out/room0 --ref frame-000010 --query frame-000014 --method planar --option iters=100
  nerfels solve out/room0 --ref frame-000010 --query frame-000014 --model model.pt --save-history run.npz
  nerfels solve out/room0 --ref frame-000010 --query frame-000014 --model model.pt --option renderer=mlp
  nerfels solve out/room0 --ref frame-000010 --query frame-000014 --model model.pt --no-reprojection
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET",
                        help="sequence folder (7-Scenes, HoloLens, ScanNet, TUM, synthetic)")
    parser.add_argument("--ref", required=True, metavar="NAME", help="reference frame name (or index)")
    parser.add_argument("--query", required=True, metavar="NAME", help="query frame name (or index)")
    add_method_arguments(parser)
    add_no_reprojection(parser)
    parser.add_argument("--format", default=None, metavar="F", help="dataset format (default: detect)")
    add_threads_argument(parser, "torch threads (default 1: on shared cores two threads measured 4x slower; the "
                                 "Python API's nerfels.solve_pair(threads=1) default too, so both give the same "
                                 "figures)")
    add_device_argument(parser, METHOD_DEVICE)
    parser.add_argument("--save-history", default=None, metavar="FILE.npz",
                        help="record every solver step (inversion, refinement) to this file")
    parser.add_argument("--record", default=None, metavar="FILE.rrd",
                        help="also write a rerun recording of every solver step (nerfels_viz); open with `rerun FILE.rrd`")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    add_overwrite_argument(parser, "the --record and --save-history files")


def solve_pair(args: argparse.Namespace) -> dict:
    """Run the pair (``nerfels.pipeline``); the JSON-ready report (EPILOG for its keys)."""
    import numpy as np

    from nerfels.jsonio import jsonable
    from nerfels.pipeline import open_pair, prepare_pair
    from nerfels.solve.events import Recorder

    pair = open_pair(args.dataset, args.ref, args.query, format=args.format)
    run = prepare_pair(pair, method_spec(args))
    # With the patch images, codes and matches, so a replay (nerfels view --history,
    # nerfels record --history) shows the strips, the t-SNE marks and the evidence images.
    recorder = Recorder(wants={"patches", "codes", "matches"}) if args.save_history else None
    sink = None
    if args.record:
        # The recording sink is a plugin (nerfels_viz registers it): the core never imports it.
        from nerfels.cli import plugin_observer

        sink = plugin_observer("rerun")(args.record, overwrite=True)  # kept or not: checked before
        sink.log_scene(pair.ref, pair.query, T_query_ref_gt=pair.T_query_ref_gt, nerfel_radius=run.nerfel_radius)
    try:
        result = run.estimate(observers=[o for o in (recorder, sink) if o is not None])
    except BaseException:
        if sink is not None:
            sink.abort()  # never leave a half-written recording over a good one
        raise
    from nerfels.cli._signals import note_written

    if sink is not None:
        sink.close()
        note_written(args, args.record)
    if recorder is not None:
        recorder.set_pair(args.dataset, pair.ref.name, pair.query.name)  # a replay elsewhere is refused
        recorder.save(args.save_history, overwrite=True)  # checked before the pair was opened
        note_written(args, args.save_history)

    def errors(T):
        e = pair.errors(T)
        return None if e is None else {"t_err_m": e[0], "r_err_deg": e[1]}

    init = result.T_query_ref_init if result.T_query_ref_init is not None else result.T_query_ref
    return jsonable({
        "ref": pair.ref.name, "query": pair.query.name, "method": args.method, "features": args.features,
        "start": args.start, "status": result.status, "reason": result.reason, "n_matches": int(result.n_matches),
        "n_inliers": int(result.n_inliers),
        "errors": {"initial": errors(init), "final": errors(result.T_query_ref)},
        "seconds": {**result.seconds, "total": float(sum(result.seconds.values()))},
        "loss_initial": result.extras.get("loss_initial"), "loss_final": result.extras.get("loss_final"),
        "T_query_ref": None if result.T_query_ref is None else np.asarray(result.T_query_ref),
        "T_query_ref_init": None if result.T_query_ref_init is None else np.asarray(result.T_query_ref_init),
        "history": args.save_history, "extras": result.extras,
    })


def _num(value, spec: str) -> str:
    """``value`` formatted by ``spec``, or ``n/a`` where the report holds none (a JSON null:
    a figure that was not finite)."""
    return "n/a" if value is None else format(value, spec)


def format_report(rep: dict) -> str:
    """The text report of ``solve_pair``'s result."""
    lines = [f"{rep['method']} on {rep['ref']} -> {rep['query']} ({rep['features']}): {rep['status']}"
             + (f" ({rep['reason']})" if rep["reason"] else ""),
             f"  matches {rep['n_matches']}, inliers {rep['n_inliers']}"]
    start = {"pnp": "PnP", "gt": "truth"}.get(rep.get("start", "pnp"), "file")  # else a pose file's path
    for label, key in ((f"initial ({start})", "initial"), ("final", "final")):
        e = rep["errors"][key]
        if e is not None:
            lines.append(f"  {label:<14} t_err {_num(e['t_err_m'], '.4f')} m   r_err {_num(e['r_err_deg'], '.3f')} deg")
    lines.append("  seconds        " + "  ".join(f"{k} {v:.2f}" for k, v in rep["seconds"].items()))
    li, lf = rep["loss_initial"], rep["loss_final"]
    if li and lf:
        for term in li:
            lines.append(f"  loss {term:<13} {_num(li[term], '.6g')} -> {_num(lf.get(term), '.6g')}")
    ex = rep["extras"]
    for i, inv in enumerate(ex.get("inversion") or []):
        lines.append(f"  nerfel {i}: inversion loss {inv['loss_final']:.4f}, nearest training code "
                     f"{inv['nearest_code']} (L2 {inv['nearest_l2']:.3f}), {inv['seconds']:.2f} s")
    if rep["history"]:
        lines.append(f"  wrote {rep['history']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from nerfels.errors import keep_existing
    from nerfels.jsonio import dumps
    from nerfels.numerics import set_threads

    args.device = device_arg(args)  # before the frames and the model
    set_threads(args.threads, "--threads")
    # refused before the solve, not when the file is written after it
    for flag, value, suffix in (("--record", args.record, ".rrd"), ("--save-history", args.save_history, None)):
        if value is not None:
            check_output_file(value, flag, suffix)
            keep_existing(flag, value, overwrite=args.overwrite)
    rep = solve_pair(args)
    print(dumps(rep) if args.json else format_report(rep))
    return 0 if rep["status"] == "ok" else 1
