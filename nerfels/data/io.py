"""Shared reading and validation helpers for the RGB-D sequence readers.

Everything here raises :class:`~nerfels.errors.DatasetError` naming the file (and the
line, for text files) when the input is not what a reader expects, so that every
format reports bad input the same way.

The pieces:

* text: :func:`read_numbers`, :func:`read_matrix`, :func:`read_intrinsics`;
* validation: :func:`check_K`, :func:`check_pose` (via ``geometry.numpy_ops.is_rigid``);
* pose files: :func:`read_pose_file`, :func:`write_pose_file`, :func:`with_poses` (a sequence
  at other poses, ``nerfels mine --poses``);
* images: :func:`read_color`, :func:`read_depth_raw`, :func:`depth_to_metres`;
* registration: :func:`resample_depth` (fast, separable; its slow, obvious twin is
  :func:`nerfels.data.reference.resample_depth_reference`) moves a depth map into the
  colour camera when the two have different intrinsics;
* :func:`build_sequence` turns per-frame file lists into a lazy
  :class:`~nerfels.data.frame.Sequence`, checking the first frame at open time.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping, Sequence as TypingSequence

import cv2
import numpy as np

from nerfels.data.frame import Frame, Sequence
from nerfels.errors import ConfigError, DatasetError
from nerfels.geometry.numpy_ops import is_rigid

# Tolerance of the rigidity check on pose rotations: max |R^T R - I| and |det R - 1|.
# The 7-Scenes poses (KinectFusion output written with 7 significant digits) reach
# 4e-4 and 5e-4 respectively, so 1e-3 accepts real data and rejects real mistakes
# (a scaled pose, a transposed 3x4 block, a reflection).
RIGID_TOL = 1e-3


# ---------------------------------------------------------------------------- text


def read_numbers(path: Path, *, comment: str = "#") -> list[tuple[int, list[float]]]:
    """Parse a whitespace-separated text file of numbers.

    Blank lines and lines starting with ``comment`` are skipped.  Returns one
    ``(line_number, values)`` pair per remaining line (line numbers start at 1) so
    callers can name the line in their own checks.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "file is missing")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(path, f"cannot be read as text ({exc})") from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith(comment):
            continue
        values = []
        for token in stripped.replace(",", " ").split():
            try:
                values.append(float(token))
            except ValueError:
                raise DatasetError(path, f"line {lineno}: cannot parse {token!r} as a number") from None
        rows.append((lineno, values))
    return rows


def read_matrix(path: Path, rows: int, cols: int) -> np.ndarray:
    """Read a ``rows`` x ``cols`` matrix written as ``rows`` lines of ``cols`` numbers."""
    lines = read_numbers(path)
    if len(lines) != rows:
        raise DatasetError(path, f"expected {rows} lines of {cols} numbers, found {len(lines)} lines")
    for lineno, values in lines:
        if len(values) != cols:
            raise DatasetError(path, f"line {lineno}: expected {cols} numbers, found {len(values)}")
    return np.array([values for _, values in lines], dtype=np.float64)


def read_intrinsics(path: Path) -> np.ndarray:
    """Read a 3x3 intrinsics matrix, or the top-left 3x3 of a 4x4 one (ScanNet)."""
    lines = read_numbers(path)
    n = len(lines)
    if n not in (3, 4) or any(len(v) != n for _, v in lines):
        shape = " / ".join(str(len(v)) for _, v in lines) or "no numbers"
        raise DatasetError(path, f"expected a 3x3 or 4x4 intrinsics matrix, found rows of {shape}")
    K = np.array([v for _, v in lines], dtype=np.float64)[:3, :3]
    return check_K(K, path)


# ------------------------------------------------------------------------ validation


def check_K(K: np.ndarray, source: str | Path) -> np.ndarray:  # [3, 3]
    """Validate a pinhole intrinsics matrix and return it as float64 ``[3, 3]``.

    Expected form ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` with ``fx, fy > 0``; zero
    skew is required because depth resampling and every camera model in nerfels
    assume it.  ``source`` names the file (or argument) in the error.
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise DatasetError(source, f"intrinsics must be 3x3, found shape {K.shape}")
    if not np.isfinite(K).all():
        raise DatasetError(source, f"intrinsics contain nan/inf: {K.tolist()}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise DatasetError(source, f"intrinsics need fx, fy > 0, found fx={K[0, 0]}, fy={K[1, 1]}")
    if K[0, 1] != 0 or K[1, 0] != 0 or not np.allclose(K[2], [0, 0, 1]):
        raise DatasetError(source, f"intrinsics must be [[fx,0,cx],[0,fy,cy],[0,0,1]] (zero skew), found {K.tolist()}")
    return K


def check_pose(T: np.ndarray, source: str | Path, where: str = "") -> np.ndarray:  # [4, 4]
    """Raise a DatasetError naming ``source`` unless ``T`` is rigid; return it as float64.

    Rigid means finite, last row ``[0, 0, 0, 1]``, ``max |R^T R - I|`` and
    ``|det R - 1|`` within :data:`RIGID_TOL` (so reflections and scaled rotations
    fail).  ``where`` prefixes the problem, e.g. ``"line 3: "``.
    """
    ok, reason = is_rigid(T, RIGID_TOL)
    if not ok:
        raise DatasetError(source, f"{where}pose is not a rigid transform: {reason}")
    return np.asarray(T, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class OpenRequest:
    """What ``open_sequence`` asks of a format's reader beside the folder (each reader's
    ``open_*(root, request)``): ``K`` / ``K_depth`` replace the format's own colour /
    depth intrinsics (``[3, 3]``, checked), ``max_frames`` keeps the first frames only."""

    K: np.ndarray | None = None
    K_depth: np.ndarray | None = None
    max_frames: int | None = None


def resolve_K(K: np.ndarray | None, what: str) -> np.ndarray | None:
    """Validate a user-supplied intrinsics argument (``what`` names it), passing None through."""
    if K is None:
        return None
    try:
        return check_K(K, what)
    except DatasetError as exc:
        raise ConfigError(str(exc)) from None


# ---------------------------------------------------------------------------- images


_JPEG_START, _JPEG_END = b"\xff\xd8\xff", b"\xff\xd9"
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# Where the end marker must lie: writers may pad a file (NULs, a trailer), but not by more.
_TAIL_BYTES = 1024


def check_complete(path: Path) -> None:
    """DatasetError naming ``path`` when a JPEG or PNG file is cut short.

    libjpeg decodes a truncated JPEG with a warning ("Premature end of JPEG file"),
    grey where the data stopped, and OpenCV returns that image as if it were whole;
    so the file must hold its end marker: a JPEG its end-of-image marker FFD9 (which
    cannot occur inside the entropy-coded data, where every FF byte is followed by 00
    or a restart marker D0-D7), a PNG its IEND chunk with the CRC, both within the
    last 1 KiB.  Reads 1 KiB of the file, not the image; other formats pass unchecked.
    """
    with open(path, "rb") as f:
        head = f.read(len(_PNG_SIGNATURE))
        size = f.seek(0, 2)
        f.seek(max(0, size - _TAIL_BYTES))
        tail = f.read()
    if head.startswith(_JPEG_START) and _JPEG_END not in tail:
        raise DatasetError(path, f"truncated JPEG: no end-of-image marker (FFD9) in its last bytes ({size} bytes in all)")
    if head == _PNG_SIGNATURE:
        i = tail.rfind(b"IEND")
        if i < 0 or i + 8 > len(tail):  # the chunk type and its 4-byte CRC
            raise DatasetError(path, f"truncated PNG: no IEND chunk at its end ({size} bytes in all)")


def _decode_image(path: Path, what: str, flags: int) -> np.ndarray:
    """``cv2.imread(path, flags)``; DatasetError naming ``what`` for a missing file, and
    for a truncated (:func:`check_complete`) or undecodable one."""
    if not path.is_file():
        raise DatasetError(path, f"{what} is missing")
    check_complete(path)
    image = cv2.imread(str(path), flags)
    if image is None:
        raise DatasetError(path, "cannot be decoded as an image")
    return image


def read_color(path: Path) -> np.ndarray:
    """Decode a colour image as uint8 RGB ``[H, W, 3]`` (grey images are expanded);
    DatasetError for a missing, truncated (:func:`check_complete`) or undecodable file."""
    bgr = _decode_image(Path(path), "colour image", cv2.IMREAD_COLOR)
    # OpenCV decodes to BGR; everything in nerfels is RGB.
    return np.ascontiguousarray(bgr[..., ::-1])


def read_depth_raw(path: Path) -> np.ndarray:
    """Decode a depth PNG as its raw uint16 values ``[H, W]``, refusing anything else
    (a truncated file too: :func:`check_complete`)."""
    path = Path(path)
    raw = _decode_image(path, "depth image", cv2.IMREAD_UNCHANGED)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        channels = 1 if raw.ndim == 2 else raw.shape[2]
        raise DatasetError(
            path, f"depth must be a single-channel 16-bit PNG, found {raw.dtype} with {channels} channel(s)"
        )
    return raw


def depth_to_metres(
    raw: np.ndarray,  # [H, W] uint16
    units_per_metre: float,
    invalid: TypingSequence[int] = (),
) -> np.ndarray:  # [H, W] float32
    """Convert raw depth to float32 metres: ``raw / units_per_metre``, 0 and ``invalid`` -> 0."""
    depth = raw.astype(np.float32) / np.float32(units_per_metre)
    for value in invalid:
        depth[raw == value] = 0.0
    return depth


# -------------------------------------------------------------------- registration


def _splat_ranges(n_src: int, n_dst: int, scale: float, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """For each destination index, the contiguous range of source indices splatting into it.

    Along one axis a source pixel ``s`` (covering ``[s - 0.5, s + 0.5]``) maps to the
    destination interval ``[scale (s - 0.5) + offset, scale (s + 0.5) + offset]``.
    It writes to every destination pixel whose centre lies in that interval
    (half-open, so neighbouring footprints never share a centre), and always to the
    pixel its own centre rounds to.  The first rule fills magnified areas without
    holes, the second keeps every source pixel when the map shrinks.

    Returns ``first, count`` ``[n_dst]``: destination ``d`` receives sources
    ``first[d] .. first[d] + count[d] - 1`` (``count`` 0: nothing lands there).
    """
    s = np.arange(n_src, dtype=np.float64)
    # Edges computed once so neighbours agree exactly on their shared boundary.
    edges = scale * (np.arange(n_src + 1, dtype=np.float64) - 0.5) + offset
    centre = np.floor(scale * s + offset + 0.5)
    start = np.minimum(np.ceil(edges[:-1]), centre)
    end = np.maximum(np.ceil(edges[1:]) - 1, centre)
    # start and end are non-decreasing in s, so the sources writing to d form the
    # range {s: end(s) >= d} ∩ {s: start(s) <= d}.
    d = np.arange(n_dst, dtype=np.float64)
    first = np.searchsorted(end, d, side="left")
    last = np.searchsorted(start, d, side="right") - 1
    return first, np.maximum(last - first + 1, 0)


def resample_depth(
    depth: np.ndarray,  # [Hd, Wd] float32 metres, 0 = invalid
    K_depth: np.ndarray,  # [3, 3]
    K: np.ndarray,  # [3, 3]
    width: int,
    height: int,
) -> np.ndarray:  # [height, width] float32
    """Move a depth map into a colour camera that shares its centre and orientation.

    Each valid depth pixel is back-projected with ``K_depth`` and projected with ``K``
    (nearest-neighbour forward warp).  Because the two cameras share a centre, a
    point keeps its z, and the warp is the per-axis affine map
    ``u_c = (fx_c / fx_d) (u_d - cx_d) + cx_c`` (same for v).  Every depth pixel is
    splatted onto the colour pixels whose centres its footprint covers (plus the one
    its centre lands on), and where several land on one colour pixel the **nearest**
    (smallest depth) wins, a z-buffer, so thin foreground structures survive a
    downscale and magnified depth has no holes.  Colour pixels outside the depth
    camera's view get 0.

    Because the footprints are rectangles, the z-buffer minimum over a rectangle of
    sources is the minimum over rows of the minimum over columns: the warp runs as two
    1-D passes.  :func:`nerfels.data.reference.resample_depth_reference` is the per-pixel loop it must
    equal.
    """
    Hd, Wd = depth.shape
    ax, bx = K[0, 0] / K_depth[0, 0], K[0, 2] - K[0, 0] / K_depth[0, 0] * K_depth[0, 2]
    ay, by = K[1, 1] / K_depth[1, 1], K[1, 2] - K[1, 1] / K_depth[1, 1] * K_depth[1, 2]
    z = np.where(depth > 0, depth, np.inf).astype(np.float32)  # invalid never wins the min

    first, count = _splat_ranges(Wd, width, ax, bx)
    cols = np.full((Hd, width), np.inf, dtype=np.float32)  # [Hd, width]
    for k in range(int(count.max(initial=0))):
        sel = count > k
        cols[:, sel] = np.minimum(cols[:, sel], z[:, first[sel] + k])

    first, count = _splat_ranges(Hd, height, ay, by)
    out = np.full((height, width), np.inf, dtype=np.float32)  # [height, width]
    for k in range(int(count.max(initial=0))):
        sel = count > k
        out[sel] = np.minimum(out[sel], cols[first[sel] + k])
    out[np.isinf(out)] = 0.0
    return out


# ------------------------------------------------------------------------- sequence


@dataclass(frozen=True)
class DepthFormat:
    """How a format stores depth: ``raw / units_per_metre`` metres, ``invalid`` raw values -> 0."""

    units_per_metre: float = 1000.0
    invalid: tuple[int, ...] = ()


def build_sequence(
    root: Path,
    format: str,
    names: TypingSequence[str],
    color_paths: TypingSequence[Path],
    depth_paths: TypingSequence[Path],
    poses: np.ndarray,  # [N, 4, 4] T_world_cam
    K: np.ndarray,  # [3, 3] colour intrinsics
    K_depth: np.ndarray | None,  # [3, 3] depth intrinsics, None = same as K
    depth_format: DepthFormat,
) -> Sequence:
    """Assemble a lazy :class:`Sequence` from per-frame file lists.

    Decodes the first frame now so wrong sizes or a non-16-bit depth fail at open time;
    every later frame is checked against the first when it is loaded.  Depth is
    resampled into the colour camera (:func:`resample_depth`) when ``K_depth``
    differs from ``K`` or the depth image has another size than the colour image.
    """
    n = len(names)
    if n == 0:
        raise DatasetError(root, "no frames found")
    if not (len(color_paths) == len(depth_paths) == len(poses) == n):
        raise DatasetError(
            root, f"{n} names, {len(color_paths)} colour, {len(depth_paths)} depth images and {len(poses)} poses"
        )
    rgb0 = read_color(color_paths[0])
    depth0 = read_depth_raw(depth_paths[0])
    height, width = rgb0.shape[:2]
    depth_hw = depth0.shape
    separate = K_depth is not None and not np.array_equal(K_depth, K)
    if not separate and depth_hw != (height, width):
        raise DatasetError(
            depth_paths[0],
            f"depth is {depth_hw[1]}x{depth_hw[0]} but colour {color_paths[0].name} is {width}x{height}; "
            "with one set of intrinsics they must match (give separate depth intrinsics to resample)",
        )
    K_depth_used = K_depth if (separate or depth_hw != (height, width)) else None
    color_paths, depth_paths = list(color_paths), list(depth_paths)

    def load_frame(i: int) -> Frame:
        rgb = read_color(color_paths[i])
        if rgb.shape[:2] != (height, width):
            raise DatasetError(
                color_paths[i], f"colour is {rgb.shape[1]}x{rgb.shape[0]}, expected {width}x{height} like the first frame"
            )
        raw = read_depth_raw(depth_paths[i])
        if raw.shape != depth_hw:
            raise DatasetError(
                depth_paths[i], f"depth is {raw.shape[1]}x{raw.shape[0]}, expected {depth_hw[1]}x{depth_hw[0]} like the first frame"
            )
        depth = depth_to_metres(raw, depth_format.units_per_metre, depth_format.invalid)
        if K_depth_used is not None:
            depth = resample_depth(depth, K_depth_used, K, width, height)
        return Frame(
            name=names[i],
            rgb=rgb,
            depth=depth,
            K=K.copy(),
            T_world_cam=poses[i].copy(),
            K_depth=None if K_depth_used is None else K_depth_used.copy(),
        )

    return Sequence(
        root=Path(root),
        format=format,
        names=tuple(names),
        K=K,
        poses=np.asarray(poses, dtype=np.float64),
        width=int(width),
        height=int(height),
        load_frame=load_frame,
        K_depth=K_depth_used,
    )


def limit_frames(items: list, max_frames: int | None) -> list:
    """The first ``max_frames`` items (all when None); ConfigError unless it is >= 1."""
    if max_frames is None:
        return items
    if int(max_frames) < 1:
        raise ConfigError(f"max_frames must be >= 1, found {max_frames}")
    return items[: int(max_frames)]

# ---------------------------------------------------------------------- pose files
# A named pose file: one ``T_world_cam`` per frame, overriding a sequence's own poses.
# Text, one frame a line (``#`` starts a comment line):
#
#     frame-000000  r00 r01 r02 tx  r10 r11 r12 ty  r20 r21 r22 tz  0 0 0 1
#
# A frame is named, never numbered, so a file cannot shift by a line against the sequence
# it corrects.  ``nerfels mine --poses FILE`` mines with these poses in place of the
# sequence's (``--replace-crops MINED`` keeps MINED's Nerfels and re-cuts its crops at
# them); :func:`with_poses` is the override itself.

HEADER = "# T_world_cam, row-major 4 x 4: NAME followed by 16 numbers"


def read_pose_file(path: str | Path) -> dict[str, np.ndarray]:
    """``{frame name: T_world_cam [4, 4] float64}`` from a pose file (module docstring).

    DatasetError naming the file, the line and the frame when a line does not hold a
    name and 16 finite numbers, a pose is not rigid, or a frame is named twice.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "pose file is missing")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(path, f"cannot be read as text ({exc})") from None
    poses: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        name, values = tokens[0], tokens[1:]
        where = f"line {lineno} (frame {name}): "
        if len(values) != 16:
            raise DatasetError(path, f"{where}expected a name and 16 numbers (a row-major 4x4), found {len(values)} numbers")
        try:
            T = np.array([float(v) for v in values], np.float64).reshape(4, 4)
        except ValueError:
            raise DatasetError(path, f"{where}a value is not a number") from None
        if not np.isfinite(T).all():
            raise DatasetError(path, f"{where}pose is not finite")
        if name in poses:
            raise DatasetError(path, f"{where}frame is named twice")
        poses[name] = check_pose(T, path, where=where)
    if not poses:
        raise DatasetError(path, "pose file holds no pose")
    return poses


def write_pose_file(path: str | Path, names: Iterable[str], poses: np.ndarray,  # [F, 4, 4] T_world_cam
                    comment: str = "") -> Path:
    """Write ``names`` and their ``poses`` as a pose file (every digit of a float64 kept,
    so :func:`read_pose_file` returns the same numbers); returns the path."""
    names, poses = [str(n) for n in names], np.asarray(poses, np.float64)
    if poses.shape != (len(names), 4, 4):
        raise ValueError(f"write_pose_file: {len(names)} names and poses of shape {poses.shape}")
    lines = [HEADER] + [f"# {c}" for c in comment.splitlines() if c]
    lines += [n + " " + " ".join(repr(float(x)) for x in T.ravel()) for n, T in zip(names, poses)]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def with_poses(sequence: Sequence, poses: Mapping[str, np.ndarray], source: str | Path,
               frames: Iterable[int] | None = None) -> Sequence:
    """``sequence`` with ``poses`` in place of its own (``Sequence.poses`` and every
    frame's ``T_world_cam``); frames the mapping does not name keep theirs.

    ``frames``: the frame indices that must have a pose (default: none, a partial
    override; ``nerfels mine --poses`` asks for every frame it uses).  DatasetError
    naming ``source`` and the frame when one of them has none, or when the mapping
    names a frame the sequence does not have.
    """
    unknown = [n for n in poses if n not in sequence.names]
    if unknown:
        raise DatasetError(source, f"frame {unknown[0]} is not a frame of {sequence.root} "
                           f"({len(unknown)} such; names look like {', '.join(sequence.names[:2])})")
    needed = () if frames is None else frames
    missing = [sequence.names[int(i)] for i in needed if sequence.names[int(i)] not in poses]
    if missing:
        raise DatasetError(source, f"no pose for frame {missing[0]} ({len(missing)} of the frames used have none)")
    new = np.asarray(sequence.poses, np.float64).copy()
    for name, T in poses.items():
        new[sequence.index(name)] = T
    load = sequence.load_frame

    def load_frame(i: int):
        return dataclasses.replace(load(i), T_world_cam=new[i].copy())

    return dataclasses.replace(sequence, poses=new, load_frame=load_frame)


def poses_digest(poses: Mapping[str, np.ndarray]) -> str:
    """SHA-256 of the names and values of ``poses`` (a mining cache's key)."""
    h = hashlib.sha256()
    for name in sorted(poses):
        h.update(name.encode())
        h.update(np.ascontiguousarray(poses[name], np.float64).tobytes())
    return h.hexdigest()
