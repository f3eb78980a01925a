"""TUM RGB-D benchmark sequences.

Layout (``rgbd_dataset_freiburgN_...``)::

    rgb.txt            "timestamp filename" per line, '#' comments
    depth.txt          "timestamp filename" per line, '#' comments
    groundtruth.txt    "timestamp tx ty tz qx qy qz qw" per line (T_world_cam, scalar-last)
    rgb/*.png, depth/*.png   (the files the lists name; depth uint16, 5000 units per metre)

Association (as TUM's ``associate.py``): every (rgb, depth) pair whose timestamps
differ by at most ``tolerance`` (0.02 s) is a candidate; candidates are taken in
order of increasing difference, each timestamp used at most once.

Ground truth (motion capture, ~100 Hz) is **interpolated** at the colour timestamp:
linear in translation and slerp in rotation between the two samples around it, when
both lie within ``tolerance`` of it.  Otherwise (at the ends of the trajectory, or
next to a gap in the motion capture) the nearest sample is used if it lies within
``tolerance``; colour frames with neither are dropped with a warning.

Frames are named by their colour timestamp as written in ``rgb.txt``.

Intrinsics, first that applies: the ``K`` argument; a ``camera-intrinsics.txt`` (3x3)
in the folder; TUM's calibration of the freiburg camera named in the folder name
(``freiburg1/2/3``); else the ROS default (525, 525, 319.5, 239.5).  Images are used
as stored: TUM's fr1/fr2 lens distortion is not corrected.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from nerfels.data.frame import Sequence
from nerfels.data.io import RIGID_TOL, OpenRequest, DepthFormat, build_sequence, limit_frames, read_intrinsics
from nerfels.errors import DatasetError

NAME = "tum"
EXPECTS = "rgb.txt, depth.txt and groundtruth.txt (TUM RGB-D)"
DEPTH_FORMAT = DepthFormat(units_per_metre=5000.0)
TOLERANCE_S = 0.02
INTRINSICS_FILE = "camera-intrinsics.txt"

# TUM's published colour-camera calibrations (fx, fy, cx, cy).
FREIBURG_INTRINSICS = {
    1: (517.3, 516.5, 318.6, 255.3),
    2: (520.9, 521.0, 325.1, 249.7),
    3: (535.4, 539.2, 320.1, 247.6),
}
ROS_DEFAULT_INTRINSICS = (525.0, 525.0, 319.5, 239.5)


def detect(root: Path) -> bool:
    """True when the folder has ``rgb.txt`` and ``depth.txt``."""
    return (root / "rgb.txt").is_file() and (root / "depth.txt").is_file()


def _K(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:  # [3, 3]
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def default_intrinsics(root: Path) -> np.ndarray:  # [3, 3]
    """TUM's calibration for the camera named in the folder name, else the ROS default."""
    m = re.search(r"freiburg([123])", Path(root).resolve().name)
    return _K(*(FREIBURG_INTRINSICS[int(m.group(1))] if m else ROS_DEFAULT_INTRINSICS))


def _rows(path: Path):
    """``(line number, line, tokens)`` of each line of a TUM text file that is not blank or a
    ``#`` comment; DatasetError for a missing file."""
    if not path.is_file():
        raise DatasetError(path, f"file is missing (expected {EXPECTS})")
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        tokens = line.split()
        if tokens and not tokens[0].startswith("#"):
            yield lineno, line, tokens


def _read_list(path: Path) -> tuple[list[float], list[str], list[str]]:
    """``timestamp filename`` lines -> timestamps, their text as written, file names."""
    times, stamps, files = [], [], []
    for lineno, line, tokens in _rows(path):
        if len(tokens) != 2:
            raise DatasetError(path, f"line {lineno}: expected 'timestamp filename', found {line.strip()!r}")
        try:
            times.append(float(tokens[0]))
        except ValueError:
            raise DatasetError(path, f"line {lineno}: cannot parse timestamp {tokens[0]!r} as a number") from None
        stamps.append(tokens[0])
        files.append(tokens[1])
    if not times:
        raise DatasetError(path, "lists no images")
    return times, stamps, files


def _read_groundtruth(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """-> sorted timestamps ``[M]``, translations ``[M, 3]``, unit quaternions xyzw ``[M, 4]``."""
    rows = []
    for lineno, _, tokens in _rows(path):
        if len(tokens) != 8:
            raise DatasetError(path, f"line {lineno}: expected 8 numbers 'timestamp tx ty tz qx qy qz qw', found {len(tokens)}")
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            bad = next(t for t in tokens if not _is_float(t))
            raise DatasetError(path, f"line {lineno}: cannot parse {bad!r} as a number") from None
        if not np.isfinite(values).all():
            raise DatasetError(path, f"line {lineno}: pose contains nan/inf")
        norm = float(np.linalg.norm(values[4:]))
        if abs(norm - 1) > RIGID_TOL:
            raise DatasetError(path, f"line {lineno}: quaternion norm is {norm:.6f}, expected 1 (tolerance {RIGID_TOL:g})")
        rows.append(values)
    if not rows:
        raise DatasetError(path, "contains no poses")
    gt = np.array(rows, dtype=np.float64)
    gt = gt[np.argsort(gt[:, 0], kind="stable")]
    return gt[:, 0], gt[:, 1:4], gt[:, 4:] / np.linalg.norm(gt[:, 4:], axis=1, keepdims=True)


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def associate(a: np.ndarray, b: np.ndarray, tolerance: float) -> list[tuple[int, int]]:  # a: [A], b: [B]
    """Match timestamps one-to-one, greedily by increasing difference, within ``tolerance``.

    Returns ``(i, j)`` index pairs sorted by ``i``.  Same result as TUM's
    ``associate.py`` with zero offset.
    """
    order = np.argsort(b, kind="stable")
    b_sorted = b[order]
    candidates = []
    for i, t in enumerate(a):
        lo = np.searchsorted(b_sorted, t - tolerance, side="left")
        hi = np.searchsorted(b_sorted, t + tolerance, side="right")
        for k in range(lo, hi):
            candidates.append((abs(t - b_sorted[k]), i, int(order[k])))
    candidates.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in candidates:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def interpolate_poses(
    t_query: np.ndarray,  # [Q]
    t_gt: np.ndarray,  # [M] sorted
    trans: np.ndarray,  # [M, 3]
    quat_xyzw: np.ndarray,  # [M, 4]
    tolerance: float,
) -> tuple[np.ndarray, np.ndarray]:  # [Q, 4, 4], [Q] bool
    """Ground-truth ``T_world_cam`` at ``t_query``; see the module docstring for the rule.

    Returns the poses and a mask of the queries that got one (others are identity).
    """
    T = np.tile(np.eye(4), (len(t_query), 1, 1))
    ok = np.zeros(len(t_query), dtype=bool)
    rotations = Rotation.from_quat(quat_xyzw)  # scipy's from_quat is scalar-last, like TUM
    hi = np.searchsorted(t_gt, t_query, side="left")  # t_gt[hi - 1] < t <= t_gt[hi]
    for q, (t, j) in enumerate(zip(t_query, hi)):
        after = j if j < len(t_gt) else None
        before = j - 1 if j > 0 else None
        if after is not None and t_gt[after] == t:
            R, p = rotations[after].as_matrix(), trans[after]
        elif (
            before is not None
            and after is not None
            and t - t_gt[before] <= tolerance
            and t_gt[after] - t <= tolerance
        ):
            w = (t - t_gt[before]) / (t_gt[after] - t_gt[before])
            p = (1 - w) * trans[before] + w * trans[after]
            # Slerp: R0 exp(w log(R0^-1 R1)), the constant-angular-velocity path.
            r0 = rotations[before]
            R = (r0 * Rotation.from_rotvec(w * (r0.inv() * rotations[after]).as_rotvec())).as_matrix()
        else:
            near = [k for k in (before, after) if k is not None and abs(t_gt[k] - t) <= tolerance]
            if not near:
                continue
            k = min(near, key=lambda k: abs(t_gt[k] - t))
            R, p = rotations[k].as_matrix(), trans[k]
        T[q, :3, :3], T[q, :3, 3] = R, p
        ok[q] = True
    return T, ok


def open_tum(root: Path, request: OpenRequest = OpenRequest(), tolerance: float = TOLERANCE_S) -> Sequence:
    """Open a TUM RGB-D sequence; see the module docstring for association and intrinsics.

    ``request.K_depth`` (default: the colour ``request.K``; TUM's depth is registered to colour)
    resamples depth when given and different.
    """
    root = Path(root)
    rgb_t, rgb_stamps, rgb_files = _read_list(root / "rgb.txt")
    depth_t, _, depth_files = _read_list(root / "depth.txt")
    gt_t, gt_trans, gt_quat = _read_groundtruth(root / "groundtruth.txt")

    pairs = associate(np.array(rgb_t), np.array(depth_t), tolerance)
    if not pairs:
        raise DatasetError(root / "depth.txt", f"no depth timestamp within {tolerance} s of any rgb.txt timestamp")
    rgb_idx = np.array([i for i, _ in pairs])
    poses, has_pose = interpolate_poses(np.array(rgb_t)[rgb_idx], gt_t, gt_trans, gt_quat, tolerance)
    dropped_depth = len(rgb_t) - len(pairs)
    dropped_gt = int((~has_pose).sum())
    if dropped_depth or dropped_gt:
        warnings.warn(
            f"{root}: using {int(has_pose.sum())} of {len(rgb_t)} colour frames: {dropped_depth} have no depth and "
            f"{dropped_gt} no ground truth within {tolerance} s",
            stacklevel=3,
        )
    keep = limit_frames([k for k in range(len(pairs)) if has_pose[k]], request.max_frames)
    if not keep:
        raise DatasetError(root / "groundtruth.txt", f"no ground-truth pose within {tolerance} s of any associated frame")

    color_paths, depth_paths = [], []
    for k in keep:
        i, j = pairs[k]
        for listing, name in ((root / "rgb.txt", rgb_files[i]), (root / "depth.txt", depth_files[j])):
            if not (root / name).is_file():
                raise DatasetError(root / name, f"file is missing (listed in {listing.name})")
        color_paths.append(root / rgb_files[i])
        depth_paths.append(root / depth_files[j])

    K = request.K
    if K is None:
        K = read_intrinsics(root / INTRINSICS_FILE) if (root / INTRINSICS_FILE).is_file() else default_intrinsics(root)
    return build_sequence(
        root,
        NAME,
        [rgb_stamps[pairs[k][0]] for k in keep],
        color_paths,
        depth_paths,
        poses[keep],
        K,
        request.K_depth,
        DEPTH_FORMAT,
    )
