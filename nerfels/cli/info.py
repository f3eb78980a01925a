"""``nerfels info``: what an RGB-D sequence folder holds, as text or one JSON object."""

from __future__ import annotations

import argparse

NAME = "info"
HELP = "Show an RGB-D sequence's format, frames, resolution, intrinsics, depth range and trajectory."
EPILOG = """examples:
  nerfels info ../shared/data/7scenes-redkitchen
  nerfels info ../shared/data/hololens-000 --json
  nerfels info path/to/rgbd_dataset_freiburg1_xyz --format tum
"""

DEPTH_SAMPLES = 20


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="the sequence folder")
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
    from tqdm import tqdm

    n = len(seq)
    picks = np.unique(np.linspace(0, n - 1, min(max(depth_samples, 1), n)).round().astype(int))
    lo, hi, valid, total = np.inf, -np.inf, 0, 0
    for i in tqdm(picks, desc="depth range", unit="frame", leave=False, disable=len(picks) < 5):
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
