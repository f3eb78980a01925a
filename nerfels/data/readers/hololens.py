"""DeepVideoMVS HoloLens sequences.

Layout::

    images/NAME.png    colour, 8-bit (undistorted)
    depth/NAME.png     uint16 millimetres, same names and size as images/; 0 invalid
    poses.txt          one row-major flattened 4x4 T_world_cam per line, in sorted name order
    K.txt              3x3 K, shared by colour and depth

Frames are named by the image file stems and sorted by file name.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nerfels.data.frame import Sequence
from nerfels.data.io import (DepthFormat, OpenRequest, build_sequence, check_pose, limit_frames, read_intrinsics,
                             read_numbers)
from nerfels.errors import DatasetError

NAME = "hololens"
EXPECTS = "images/*.png, depth/*.png (same names), poses.txt (one flattened 4x4 per line) and K.txt (DeepVideoMVS)"
DEPTH_FORMAT = DepthFormat(units_per_metre=1000.0)


def detect(root: Path) -> bool:
    """True when the folder has an ``images/`` folder and a ``poses.txt``."""
    return (root / "images").is_dir() and (root / "poses.txt").is_file()


def open_hololens(root: Path, request: OpenRequest = OpenRequest()) -> Sequence:
    """Open a DeepVideoMVS HoloLens folder; see the module docstring for the layout.

    ``request.K`` replaces ``K.txt``; ``request.K_depth`` (default: the colour ``K``) resamples depth
    if the depth images were taken with other intrinsics.
    """
    root = Path(root)
    for sub in ("images", "depth"):
        if not (root / sub).is_dir():
            raise DatasetError(root / sub, f"folder is missing (expected {EXPECTS})")
    images = sorted((root / "images").glob("*.png"))
    if not images:
        raise DatasetError(root / "images", "no .png images")
    depth_names = {p.name for p in (root / "depth").glob("*.png")}
    missing = [p.name for p in images if p.name not in depth_names]
    if missing or len(depth_names) != len(images):
        first = root / "depth" / missing[0] if missing else root / "depth"
        raise DatasetError(
            first, f"{len(images)} colour images but {len(depth_names)} depth images; each images/NAME.png needs depth/NAME.png"
        )

    pose_file = root / "poses.txt"
    rows = read_numbers(pose_file)
    if len(rows) != len(images):
        raise DatasetError(pose_file, f"{len(rows)} poses but {len(images)} images in {root / 'images'}")
    for lineno, values in rows:
        if len(values) != 16:
            raise DatasetError(pose_file, f"line {lineno}: expected 16 numbers (a flattened 4x4), found {len(values)}")
    poses = np.array([values for _, values in rows], dtype=np.float64).reshape(-1, 4, 4)
    for (lineno, _), T in zip(rows, poses):
        check_pose(T, pose_file, where=f"line {lineno}: ")

    keep = len(limit_frames(images, request.max_frames))
    images, poses = images[:keep], poses[:keep]
    K_color = request.K if request.K is not None else read_intrinsics(root / "K.txt")
    return build_sequence(
        root,
        NAME,
        [p.stem for p in images],
        images,
        [root / "depth" / p.name for p in images],
        poses,
        K_color,
        request.K_depth,
        DEPTH_FORMAT,
    )
