"""7-Scenes / 3DMatch / SUN3D frame folders.

Layout (one sequence folder)::

    frame-000000.color.jpg   (or .png)  colour, 8-bit
    frame-000000.depth.png              uint16 millimetres; 0 and 65535 invalid
    frame-000000.pose.txt               4x4 T_world_cam, 4 lines of 4 numbers
    camera-intrinsics.txt               3x3 K (here or in the parent folder, as 3DMatch does)

Other files (``frame-*.normal.npy``, ``scene.json``, ...) are ignored.  Frames are
named ``frame-XXXXXX`` and sorted by their number.

7-Scenes colour and depth are *not* registered: ``camera-intrinsics.txt`` holds the
depth camera's focal length (585) while the colour camera's is nearer 525.  Pass
``K`` (colour) and/or ``K_depth`` separately; when they differ, depth is resampled
into the colour camera (:func:`nerfels.data.io.resample_depth`, assuming a shared
centre).  Both default to ``camera-intrinsics.txt``.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from nerfels.data.frame import Sequence
from nerfels.data.io import (DepthFormat, OpenRequest, build_sequence, check_pose, limit_frames, read_intrinsics,
                             read_matrix)
from nerfels.errors import DatasetError

NAME = "7scenes"
EXPECTS = (
    "frame-XXXXXX.color.{jpg,png}, frame-XXXXXX.depth.png and frame-XXXXXX.pose.txt per frame, "
    "camera-intrinsics.txt (3x3) in the folder or its parent (7-Scenes, 3DMatch, SUN3D)"
)
INTRINSICS_FILE = "camera-intrinsics.txt"
DEPTH_FORMAT = DepthFormat(units_per_metre=1000.0, invalid=(0, 65535))

_COLOR = re.compile(r"^frame-(\d+)\.color\.(jpg|png)$")
_DEPTH = re.compile(r"^frame-(\d+)\.depth\.png$")
_POSE = re.compile(r"^frame-(\d+)\.pose\.txt$")


def detect(root: Path) -> bool:
    """True when the folder holds at least one ``frame-*.color.{jpg,png}``."""
    return any(_COLOR.match(p.name) for p in root.glob("frame-*.color.*"))


def _stem(path: Path) -> str:
    return path.name.split(".")[0]


def _find_intrinsics(root: Path) -> Path | None:
    for folder in (root, root.parent):
        if (folder / INTRINSICS_FILE).is_file():
            return folder / INTRINSICS_FILE
    return None


def open_sevenscenes(root: Path, request: OpenRequest = OpenRequest()) -> Sequence:
    """Open a 7-Scenes-style frame folder; see the module docstring for the layout."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(root, "folder is missing")
    colors: dict[str, Path] = {}  # frame name -> colour image
    for p in sorted(root.glob("frame-*.color.*")):
        # A frame with both .jpg and .png keeps the .jpg (sorted order puts it first).
        if _COLOR.match(p.name):
            colors.setdefault(_stem(p), p)
    if not colors:
        raise DatasetError(root, f"no frame-XXXXXX.color.{{jpg,png}} files (expected {EXPECTS})")

    # Counts must agree: every colour frame needs its depth and pose, and vice versa.
    depths = {_stem(p) for p in root.glob("frame-*.depth.png") if _DEPTH.match(p.name)}
    poses_found = {_stem(p) for p in root.glob("frame-*.pose.txt") if _POSE.match(p.name)}
    if not (depths == poses_found == set(colors)):
        odd = sorted((set(colors) ^ depths) | (set(colors) ^ poses_found))[0]
        lacking = [ext for ext, have in ((".color.jpg", colors), (".depth.png", depths), (".pose.txt", poses_found)) if odd not in have]
        raise DatasetError(
            root / f"{odd}{lacking[0]}",
            f"file is missing: {len(colors)} colour images, {len(depths)} depth images and "
            f"{len(poses_found)} pose files disagree (every frame needs all three)",
        )

    names = limit_frames(sorted(colors, key=lambda n: int(_COLOR.match(colors[n].name).group(1))), request.max_frames)
    depth_paths = [root / f"{n}.depth.png" for n in names]
    pose_paths = [root / f"{n}.pose.txt" for n in names]
    poses = np.stack([check_pose(read_matrix(p, 4, 4), p) for p in pose_paths])

    K_file = None
    if request.K is None or request.K_depth is None:
        path = _find_intrinsics(root)
        if path is None:
            raise DatasetError(
                root / INTRINSICS_FILE,
                "file is missing (also looked in the parent folder); write one or pass K and K_depth "
                "(7-Scenes' depth camera: fx = fy = 585, cx = 320, cy = 240)",
            )
        K_file = read_intrinsics(path)
    K_color = request.K if request.K is not None else K_file
    K_dep = request.K_depth if request.K_depth is not None else K_file
    return build_sequence(
        root, NAME, names, [colors[n] for n in names], depth_paths, poses, K_color, K_dep, DEPTH_FORMAT
    )
