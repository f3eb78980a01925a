"""``nerfels eval``: run a pose-estimation method over every pair of a pairs file."""

from __future__ import annotations

import argparse

from nerfels.cli._args import (METHOD_DEVICE, MODEL_HELP, add_cache_arguments, add_device_argument,
                               add_no_reprojection, add_start_argument, add_threads_argument, device_arg, model_arg,
                               option_dict, parse_option, start_arg)
from nerfels.cli._ray import add_ray_arguments, ray_options
from nerfels.cli._signals import kept_records

NAME = "eval"
HELP = "Evaluate a method on the pairs of a sequence: results.json, table.md, curves.png."
EPILOG = """\
For each pair the estimated T_query_ref is compared with the ground truth
inv(T_world_query) @ T_world_ref (translation error in metres, rotation error in
degrees).  A failed pair counts as infinite error.  Rerunning with the same --out
resumes: pairs already in results.json are not rerun; a different configuration is
refused unless --overwrite (with --start FILE, a file whose content has changed since
the run began, by the sha256 its config records).  The model is identified by its
content too (model_sha256; its path is kept for information), so a saved run resumes
with the same model file from another checkout or folder, and another file under the
same path is refused.  Results do not depend on --workers
or --ray.

DATASET may be a collection (a folder of sequences) with a pairs file made on it
(`nerfels pairs COLLECTION`, a scene column): table.md gives the totals over all
scenes and one row per scene; --model may hold {scene} for per-scene models (as
`nerfels train-many` writes them).  --ray runs the pairs as Ray tasks, on a new local
instance or on a cluster (README: "Running on a Ray cluster"); frames are read by path
on each node, so the data must be at the same path there.

examples:
  nerfels pairs ../shared/data/hololens-000 --stride 2 --out pairs.csv
  nerfels eval ../shared/data/hololens-000 --pairs pairs.csv --method pnp --features sift --out runs/holo-sift
  nerfels eval DATASET --pairs pairs.csv --features gt --keypoint-noise 1.0 --seed 3 --out runs/gt-noise1
  nerfels eval DATASET --pairs pairs.csv --features sift --workers 4 --max-pairs 100 --out runs/quick
  nerfels eval DATASET --pairs pairs.csv --option ransac_px=8 --option solver=opencv --out runs/opencv
  nerfels eval DATASET --pairs pairs.csv --features disk --match-cache runs/matches --out runs/disk-pnp
  nerfels eval DATASET --pairs pairs.csv --features disk --match-cache runs/matches --method planar --out runs/disk-planar
  nerfels eval DATASET --pairs pairs.csv --method nerfels --model model.pt --no-reprojection --out runs/photo-only
  nerfels eval DATASET --pairs pairs.csv --method colour --option init_perturb_m=0.6 --out runs/far
  nerfels eval DATASET --pairs pairs.csv --method planar --start gt --option preset=noise \\
      --option reprojection=false --out runs/drift    # the photometric term's drift from the truth
  nerfels eval DATASET --pairs pairs.csv --method nerfels --model model.pt --start runs/direct/results.json \\
      --out runs/from-direct    # each pair started at another run's pose (missing or failed there: failed)
  nerfels eval DATASET --pairs pairs.csv --features sift --ray --out runs/ray-local
  nerfels eval scans_test/ --pairs scan-pairs.csv --method nerfels --model runs/many/{scene}/model.pt --ray auto --out runs/scannet
  nerfels compare runs/holo-sift runs/quick --out runs/compare
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET",
                        help="sequence folder (7-Scenes, HoloLens, ScanNet, TUM, synthetic), or a folder of them")
    parser.add_argument("--pairs", required=True, metavar="CSV", help="pairs file (ref,query,overlap,rot_deg,trans_m)")
    parser.add_argument("--method", default="pnp", help="registered method (default pnp)")
    parser.add_argument("--features", default="sift", help="feature preset: sift, disk, aliked+lightglue, gt (default sift)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder for results.json, table.md, curves.png")
    parser.add_argument("--max-pairs", type=int, default=None, metavar="N", help="evaluate only the first N pairs")
    parser.add_argument("--workers", type=int, default=1, metavar="N", help="processes to run pairs in (default 1)")
    parser.add_argument("--keypoint-noise", type=float, default=0.0, metavar="PX",
                        help="std (pixels) of noise on query keypoints, gt features only (default 0)")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="base seed; each pair derives its own (default 0)")
    parser.add_argument("--format", default=None, metavar="F", help="dataset format (default: detect)")
    parser.add_argument("--model", default=None, type=model_arg, metavar="PATH",
                        help=f"{MODEL_HELP}, for methods that need one ({{scene}} in it: each scene's own)")
    parser.add_argument("--intrinsics", default=None, metavar="FILE",
                        help="3x3 colour intrinsics (text) replacing the dataset's own")
    parser.add_argument("--depth-intrinsics", default=None, metavar="FILE",
                        help="3x3 depth-camera intrinsics (text): depth is resampled into the colour camera with "
                             "them (a depth-to-colour registration, e.g. scripts/depth_registration.py's K_depth)")
    parser.add_argument("--option", action="append", type=parse_option, default=[], metavar="KEY=VALUE",
                        help="method option (repeatable), e.g. --option ransac_px=8")
    add_no_reprojection(parser)
    add_start_argument(parser)
    add_device_argument(parser, METHOD_DEVICE + " (in every worker)")
    add_threads_argument(parser, "torch/OpenCV threads per worker (default 1; results are the same for any "
                                 "--workers at a fixed --threads)")
    add_cache_arguments(parser)
    parser.add_argument("--overwrite", action="store_true", help="discard results.json of a different configuration")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_ray_arguments(parser)


def kept(args: argparse.Namespace) -> str:
    """What an interrupted run kept: results.json holds every finished pair (the harness
    saves it after each), and the same command resumes from there."""
    from pathlib import Path

    return kept_records(Path(args.out) / "results.json", "pairs", "pairs",
                        "; rerun the same command to resume") or "nothing written"


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from nerfels.eval.harness import run_evaluation
    from nerfels.errors import ConfigError
    from nerfels.eval.report import format_table, scene_rows
    from nerfels.methods import MethodContext

    args.device = device_arg(args)  # before the pairs, the frames and the model
    ray = ray_options(args)
    if ray is not None and args.workers != 1:
        raise ConfigError("--ray and --workers exclude each other: Ray runs as many tasks as the cluster has CPUs")
    context = MethodContext(
        features=args.features,
        keypoint_noise_px=args.keypoint_noise,
        model_path=Path(args.model) if args.model else None,
        seed=args.seed,
        options=option_dict(args),
        device=args.device,
        start=start_arg(args, several_pairs=True),
    )
    open_kwargs = {}
    if args.intrinsics or args.depth_intrinsics:
        from nerfels.data.io import read_intrinsics

        for key, path in (("K", args.intrinsics), ("K_depth", args.depth_intrinsics)):
            if path:
                open_kwargs[key] = read_intrinsics(Path(path))
    results = run_evaluation(
        args.dataset,
        args.pairs,
        args.method,
        context,
        args.out,
        workers=args.workers,
        max_pairs=args.max_pairs,
        format=args.format,
        progress=not args.no_progress,
        overwrite=args.overwrite,
        threads_per_worker=args.threads,
        match_cache=args.match_cache,
        ray=ray,
        inversion_cache=args.inversion_cache,
        open_kwargs=open_kwargs or None,
    )
    print(format_table(scene_rows(results)))
    print(f"wrote {Path(args.out) / 'results.json'}, table.md and curves.png")
    return 0
