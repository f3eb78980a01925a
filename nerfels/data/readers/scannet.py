"""ScanNet sequences as exported by ScanNet's SensReader.

Layout::

    color/N.jpg                      colour (1296x968 in ScanNet)
    depth/N.png                      uint16 millimetres (640x480 in ScanNet); 0 invalid
    pose/N.txt                       4x4 T_world_cam (4 lines of 4 numbers)
    intrinsic/intrinsic_color.txt    4x4, top-left 3x3 is the colour K
    intrinsic/intrinsic_depth.txt    4x4, top-left 3x3 is the depth K

Frames are named ``N`` and sorted numerically.  ScanNet marks frames where tracking
failed with a pose of ``-inf``/``nan``; those frames are skipped with a warning that
names them.  Depth is resampled to the colour camera (colour resolution) using the
two intrinsics (:func:`nerfels.data.io.resample_depth`, which assumes the sensors
share a centre; ScanNet's extrinsic_*.txt files are identity).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from nerfels.data.frame import Sequence
from nerfels.data.io import (DepthFormat, OpenRequest, build_sequence, check_pose, limit_frames, read_intrinsics,
                             read_matrix)
from nerfels.errors import DatasetError

NAME = "scannet"
EXPECTS = (
    "color/N.jpg, depth/N.png, pose/N.txt and intrinsic/intrinsic_color.txt + intrinsic_depth.txt "
    "(ScanNet SensReader export)"
)
DEPTH_FORMAT = DepthFormat(units_per_metre=1000.0)


def detect(root: Path) -> bool:
    """True when the folder has ``color/`` and ``pose/`` folders."""
    return (root / "color").is_dir() and (root / "pose").is_dir()


def _numbered(folder: Path, suffix: str) -> dict[int, Path]:
    """Files ``N<suffix>`` in ``folder`` keyed by the integer N (other names ignored)."""
    return {int(p.stem): p for p in folder.glob(f"*{suffix}") if p.stem.isdigit()}


def open_scannet(root: Path, request: OpenRequest = OpenRequest()) -> Sequence:
    """Open a ScanNet SensReader export; see the module docstring for the layout.

    ``request.K`` / ``request.K_depth`` replace ``intrinsic_color.txt`` / ``intrinsic_depth.txt``.
    """
    root = Path(root)
    for sub in ("color", "depth", "pose"):
        if not (root / sub).is_dir():
            raise DatasetError(root / sub, f"folder is missing (expected {EXPECTS})")
    colors = _numbered(root / "color", ".jpg")
    depths = _numbered(root / "depth", ".png")
    poses_found = _numbered(root / "pose", ".txt")
    if not colors:
        raise DatasetError(root / "color", "no N.jpg colour images")
    if not (set(colors) == set(depths) == set(poses_found)):
        odd = min((set(colors) ^ set(depths)) | (set(colors) ^ set(poses_found)))
        lacking = [f"{sub}/{odd}{ext}" for sub, ext, have in (("color", ".jpg", colors), ("depth", ".png", depths), ("pose", ".txt", poses_found)) if odd not in have]
        raise DatasetError(
            root / lacking[0],
            f"file is missing: {len(colors)} colour images, {len(depths)} depth images and {len(poses_found)} "
            "pose files disagree (every frame needs all three)",
        )

    ids, poses, skipped = [], [], []
    for i in sorted(colors):
        T = read_matrix(poses_found[i], 4, 4)
        if not np.isfinite(T).all():
            skipped.append(i)  # tracking failure, by ScanNet's own convention
            continue
        check_pose(T, poses_found[i])
        ids.append(i)
        poses.append(T)
        if request.max_frames is not None and len(ids) >= request.max_frames:
            break
    if skipped:
        shown = ", ".join(map(str, skipped[:10])) + (", ..." if len(skipped) > 10 else "")
        warnings.warn(f"{root}: skipped {len(skipped)} frame(s) whose pose has inf/nan: {shown}", stacklevel=3)
    if not ids:
        raise DatasetError(root / "pose", "every pose contains inf/nan; no usable frames")
    ids = limit_frames(ids, request.max_frames)

    intr = root / "intrinsic"
    K_color = request.K if request.K is not None else read_intrinsics(intr / "intrinsic_color.txt")
    K_dep = request.K_depth if request.K_depth is not None else read_intrinsics(intr / "intrinsic_depth.txt")
    return build_sequence(
        root,
        NAME,
        [str(i) for i in ids],
        [colors[i] for i in ids],
        [depths[i] for i in ids],
        np.stack(poses[: len(ids)]),
        K_color,
        K_dep,
        DEPTH_FORMAT,
    )
