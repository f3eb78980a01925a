"""``nerfels mine``: mine Nerfels (3D keypoints, canonical frames, crops) from an RGB-D sequence."""

from __future__ import annotations

import argparse

from nerfels.cli._args import add_overwrite_argument
from nerfels.cli._mining import add_mining_arguments, mining_config_from_args

NAME = "mine"
HELP = "Mine Nerfels from a sequence with depth and ground-truth poses into MINED.npz + MINED.json."
EPILOG = """\
Keypoints of every frame are associated into 3D keypoints with the ground-truth depth
and poses; those seen in more than t_f frames from a wide spread of directions become
Nerfels (t_f chosen so that about --target-fraction of the 3D keypoints pass, as in the
paper), each with a canonical frame and one crop per observing frame.  Running again
with the same settings reuses MINED.npz (the settings' hash is in MINED.json);
a set mined with other settings is kept (exit 1, before mining) unless --overwrite.

examples:
  nerfels mine ../shared/data/hololens-000 --out mined/hololens --max-frames 60
  nerfels mine ../shared/data/7scenes-redkitchen --out mined/kitchen --crop-size 48 --max-nerfels 128
  nerfels mine synth/room --out mined/room --t-f 5 --paper
  nerfels mine ../shared/data/hololens-000 --out mined/holo-fixed --poses fixed.txt --replace-crops mined/holo.npz
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="sequence folder (7-Scenes, HoloLens, ScanNet, TUM, synth)")
    parser.add_argument("--out", required=True, metavar="MINED", help="output path; writes MINED.npz and MINED.json")
    parser.add_argument("--features", default="sift", metavar="PRESET", help="keypoint preset (default sift)")
    parser.add_argument("--format", default=None, metavar="F", help="dataset format (default: detect from the folder)")
    parser.add_argument("--max-frames", type=int, default=None, metavar="N", help="use only the first N frames")
    parser.add_argument("--paper", action="store_true",
                        help="start from the paper's settings (80 px crops, every observation, no cap) instead of the CPU default")
    parser.add_argument("--seed", type=int, default=None, help="seed of the validation split (default 0)")
    add_overwrite_argument(parser, "MINED, recomputed even with the same settings (which are otherwise reused; "
                                   "--force: the same, its older name)", "--force")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--poses", default=None, metavar="FILE",
                        help="mine with these frame poses (T_world_cam) in place of the sequence's: a text file, "
                        "one frame a line, NAME and a row-major 4x4 (nerfels.data.io); every frame used needs one")
    parser.add_argument("--replace-crops", default=None, metavar="MINED",
                        help="with --poses: keep MINED's Nerfels, crop rows and held-out split and cut its crops again "
                        "at the file's poses (a corrected truth; its mining settings, not this command's)")
    add_mining_arguments(parser)


def config_from_args(args: argparse.Namespace):
    """The :class:`MiningConfig` the arguments describe."""
    return mining_config_from_args(args, paper=args.paper, seed=args.seed)


def run(args: argparse.Namespace) -> int:
    import time

    from nerfels.mining import mine_dataset, mined_paths

    from nerfels.atomic import check_writable_folder

    start = time.perf_counter()
    config = config_from_args(args)
    npz, js = mined_paths(args.out)
    try:  # a folder to create under a file: said before the mining, not after it (an existing set may be reused)
        check_writable_folder(npz.parent, writable=False)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(npz)) from None
    mined, reused = mine_dataset(args.dataset, args.out, config, format=args.format, max_frames=args.max_frames,
                                 force=args.overwrite, progress=not args.quiet, overwrite=args.overwrite,
                                 flag="--out", poses_file=args.poses, replace=args.replace_crops)
    counts = mined.meta.get("counts", {})
    detail = ""
    if counts:
        detail = (f" from {counts['frames']} frames ({counts['keypoints_3d']} 3D keypoints, "
                  f"{counts['candidates']} seen in more than t_f = {mined.meta['t_f']} frames)")
    how = "reused" if reused else "mined"
    print(f"{how} {mined.summary()}{detail} -> {npz} + {js.name} ({time.perf_counter() - start:.1f} s)")
    return 0
