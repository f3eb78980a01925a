"""``nerfels pairs``: select reference/query pairs of a sequence by their overlap."""

from __future__ import annotations

import argparse

from nerfels.cli._args import add_overwrite_argument

NAME = "pairs"
HELP = "Select frame pairs whose symmetric depth overlap lies in a range; write them as CSV."
EPILOG = """\
The overlap of two frames is the mean of the fraction of each frame's back-projected
depth that lands inside the other image (paper, supplementary), counting only points
whose depth agrees with the other frame's depth (--no-depth-check: count all).

DATASET may be a collection, a folder of sequences (a ScanNet scans_test/ export, a
folder of 7-Scenes scenes, several `nerfels synth` outputs): every scene is searched,
the CSV gets a leading scene column, and --max-pairs is per scene, each scene's draw
seeded from --seed and the scene's name (a line per scene says its count and seed).
An existing --out is kept (exit 1, before the search) unless --overwrite.

examples:
  nerfels pairs ../shared/data/7scenes-redkitchen --stride 5 --out pairs.csv
  nerfels pairs ../shared/data/hololens-000 --stride 2 --max-pairs 100 --seed 1 --out pairs.csv
  nerfels pairs DATASET --min-overlap 0.4 --max-overlap 0.6 --pixel-stride 4 --out pairs.csv
  nerfels pairs scans_test/ --stride 20 --max-pairs 30 --out pairs.csv     # a collection
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET",
                        help="sequence folder (7-Scenes, HoloLens, ScanNet, ...) or a folder of them")
    parser.add_argument("--out", required=True, metavar="CSV", help="pairs file to write (ref,query,overlap,rot_deg,trans_m)")
    parser.add_argument("--format", default=None, metavar="F", help="dataset format (default: detect from the folder)")
    parser.add_argument("--stride", type=int, default=10, metavar="K", help="scan every K-th frame (default 10)")
    parser.add_argument("--min-overlap", type=float, default=0.4, help="smallest overlap kept (default 0.4)")
    parser.add_argument("--max-overlap", type=float, default=0.8, help="largest overlap kept (default 0.8)")
    parser.add_argument("--max-pairs", type=int, default=None, metavar="N", help="keep N of the passing pairs at random")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the --max-pairs draw (default 0)")
    parser.add_argument("--no-depth-check", action="store_true", help="count occluded points too (the paper's plain overlap)")
    parser.add_argument("--combine", choices=("mean", "min"), default="mean",
                        help="join the two directions by their mean (the paper, default) or the stricter min")
    parser.add_argument("--pixel-stride", type=int, default=8, metavar="P", help="use every P-th pixel in each direction (default 8)")
    add_overwrite_argument(parser, "the --out CSV")


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from nerfels.data.collection import find_collection, scene_seed, search_collection_pairs
    from nerfels.data.pairs import OverlapConfig, check_pairs_output, search_pairs, write_pairs_csv
    from nerfels.errors import keep_existing

    start = time.perf_counter()
    check_pairs_output(args.out)  # before the search
    keep_existing("--out", args.out, overwrite=args.overwrite)
    config = OverlapConfig(
        pixel_stride=args.pixel_stride, depth_check=not args.no_depth_check, combine=args.combine
    )
    search = dict(stride=args.stride, min_overlap=args.min_overlap, max_overlap=args.max_overlap,
                  max_pairs=args.max_pairs, seed=args.seed, config=config)
    # A path that is no folder gets the sequence reader's own message.
    collection = find_collection(args.dataset, format=args.format) if Path(args.dataset).is_dir() else None
    if collection is None:
        from nerfels.data import open_sequence

        result = search_pairs(open_sequence(args.dataset, format=args.format), **search)
        write_pairs_csv(args.out, result.pairs)
        print(f"{_summary(result, args)} -> {args.out} ({time.perf_counter() - start:.1f} s)")
        return 0
    results = search_collection_pairs(collection, **search)
    pairs = [p for found in results.values() for p in found.pairs]
    write_pairs_csv(args.out, pairs)
    for name, found in results.items():
        print(f"{name}: {_summary(found, args)} (seed {scene_seed(args.seed, name)})")
    print(f"{len(pairs)} pairs from {len(results)} scenes -> {args.out} ({time.perf_counter() - start:.1f} s)")
    return 0


def _summary(result, args: argparse.Namespace) -> str:
    """One line: frames scanned, pairs tested / skipped / found / kept, median motion."""
    import numpy as np

    summary = (
        f"{len(result.frames)} frames scanned, {result.n_tested} pairs tested "
        f"({result.n_prefiltered} of {result.n_candidates} skipped by the frustum test), "
        f"{result.n_passed} found in [{args.min_overlap:g}, {args.max_overlap:g}]"
    )
    if len(result.pairs) != result.n_passed:
        summary += f", {len(result.pairs)} kept"
    if result.pairs:
        med = {k: float(np.median([getattr(p, k) for p in result.pairs])) for k in ("overlap", "rot_deg", "trans_m")}
        summary += f"; median overlap {med['overlap']:.2f}, rot {med['rot_deg']:.1f} deg, trans {med['trans_m']:.2f} m"
    return summary
