"""``nerfels info``: what an RGB-D sequence folder holds, as text or one JSON object."""

from __future__ import annotations

import argparse

NAME = "info"
HELP = "Show an RGB-D sequence's format, frames, resolution, intrinsics, depth range and trajectory."
EPILOG = """\
DATASET may also be a collection (a folder of sequences, one or two levels down): one
line per scene, with the totals; --json gives {"collection": true, "scenes": [...]}.

examples:
  nerfels info ../shared/data/7scenes-redkitchen
  nerfels info scans_test/ --depth-samples 5
  nerfels info ../shared/data/hololens-000 --json
  nerfels info path/to/rgbd_dataset_freiburg1_xyz --format tum
"""

DEPTH_SAMPLES = 20


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="the sequence folder, or a folder of sequences")
    parser.add_argument(
        "--format",
        choices=["7scenes", "hololens", "scannet", "tum"],
        default=None,
        help="dataset format (default: detected from the folder's contents)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    parser.add_argument(
        "--depth-samples",
        type=int,
        default=DEPTH_SAMPLES,
        metavar="N",
        help=f"frames (evenly spaced) to decode for the depth range (default {DEPTH_SAMPLES})",
    )


def summarize(seq, depth_samples: int = DEPTH_SAMPLES) -> dict:
    """The facts ``info`` reports about a :class:`~nerfels.data.frame.Sequence`, JSON-ready.

    The depth range is the min / max of valid (> 0) depth over ``depth_samples``
    evenly spaced frames (all frames when there are fewer), after resampling to the
    colour camera.
    """
    import numpy as np
    from nerfels.progress import progress as progress_bar

    n = len(seq)
    picks = np.unique(np.linspace(0, n - 1, min(max(depth_samples, 1), n)).round().astype(int))
    lo, hi, valid, total = np.inf, -np.inf, 0, 0
    for i in progress_bar(picks, desc="depth range", unit="frame", leave=False, disable=len(picks) < 5):
        d = seq[int(i)].depth
        good = d[d > 0]
        total += d.size
        valid += good.size
        if good.size:
            lo, hi = min(lo, float(good.min())), max(hi, float(good.max()))
    return {
        "path": str(seq.root),
        "format": seq.format,
        "frames": n,
        "first": seq.names[0],
        "last": seq.names[-1],
        "width": seq.width,
        "height": seq.height,
        "K": np.asarray(seq.K).tolist(),
        "K_depth": None if seq.K_depth is None else np.asarray(seq.K_depth).tolist(),
        "depth_min_m": lo if valid else None,
        "depth_max_m": hi if valid else None,
        "depth_valid_fraction": valid / total if total else 0.0,
        "depth_frames_sampled": int(len(picks)),
        "trajectory_m": seq.trajectory_length(),
    }


def _fmt_K(K: list[list[float]]) -> str:
    return f"fx {K[0][0]:.3f}  fy {K[1][1]:.3f}  cx {K[0][2]:.3f}  cy {K[1][2]:.3f}"


def run(args: argparse.Namespace) -> int:
    from nerfels.data import open_sequence
    from nerfels.errors import ConfigError
    from nerfels.jsonio import dumps

    if args.depth_samples < 1:
        raise ConfigError(f"--depth-samples must be >= 1, found {args.depth_samples}")
    from nerfels.data.collection import find_collection

    collection = find_collection(args.dataset, args.format)
    if collection is not None:
        return _print_collection(collection, args)
    info = summarize(open_sequence(args.dataset, args.format), args.depth_samples)
    if args.json:
        print(dumps(info))
        return 0
    if info["depth_min_m"] is None:
        depth = "no valid depth"
    else:
        depth = f"{info['depth_min_m']:.3f} .. {info['depth_max_m']:.3f} m"
    lines = [
        ("dataset", info["path"]),
        ("format", info["format"]),
        ("frames", f"{info['frames']} ({info['first']} .. {info['last']})"),
        ("resolution", f"{info['width']} x {info['height']}"),
        ("intrinsics", _fmt_K(info["K"])),
    ]
    if info["K_depth"] is not None:
        lines.append(("depth intr.", _fmt_K(info["K_depth"]) + "  (depth resampled to the colour camera)"))
    lines += [
        (
            "depth range",
            f"{depth}, {100 * info['depth_valid_fraction']:.0f}% of pixels valid "
            f"(sampled over {info['depth_frames_sampled']} evenly spaced frames)",
        ),
        ("trajectory", f"{info['trajectory_m']:.3f} m (sum of distances between consecutive camera centres)"),
    ]
    for key, value in lines:
        print(f"{key:<12} {value}")
    return 0


def _print_collection(collection, args: argparse.Namespace) -> int:
    """``info`` of a collection: one summary per scene, and the totals."""
    from nerfels.jsonio import dumps

    scenes = [{"name": scene.name, **summarize(scene.open(), args.depth_samples)} for scene in collection.scenes]
    total = {"path": str(collection.root), "collection": True, "scenes_count": len(scenes),
             "frames": sum(s["frames"] for s in scenes),
             "trajectory_m": sum(s["trajectory_m"] for s in scenes), "scenes": scenes}
    if args.json:
        print(dumps(total))
        return 0
    print(f"collection {total['path']}: {len(scenes)} scenes, {total['frames']} frames, "
          f"{total['trajectory_m']:.3f} m of trajectory")
    width = max(len(s["name"]) for s in scenes)
    print(f"{'scene':<{width}}  format    frames  resolution  fx        depth range (m)  valid  trajectory")
    for s in scenes:
        depth = "no valid depth" if s["depth_min_m"] is None else f"{s['depth_min_m']:.2f} .. {s['depth_max_m']:.2f}"
        print(f"{s['name']:<{width}}  {s['format']:<8}  {s['frames']:>6}  {s['width']:>4} x {s['height']:<4}  "
              f"{s['K'][0][0]:<8.2f}  {depth:<15}  {100 * s['depth_valid_fraction']:>4.0f}%  {s['trajectory_m']:.3f} m")
    return 0
