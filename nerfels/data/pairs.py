"""Frame overlap and the selection of reference/query pairs for evaluation.

The paper (supplementary, *Evaluation Settings*) picks pairs whose symmetric overlap lies
in ``[0.4, 0.8]``: back-project the reference frame's depth, project the 3D points into
the query, take the fraction that lands inside the query image; do the same from query
to reference; average the two.  We follow it and add two things:

- a **depth-consistency test** (``OverlapConfig.depth_check``, on by default): a point
  only counts when its projected depth agrees with the query's measured depth at that
  pixel, so that surfaces the query cannot see (occluded, or behind a wall) do not;
- **pixel subsampling** (``OverlapConfig.pixel_stride``): every ``P``-th pixel in each
  direction is back-projected, which changes the overlap by at most about ``P / W``.

``find_pairs`` scans every ``stride``-th frame of a sequence, back-projects each frame
once (a :class:`FrameView`), skips pairs that a conservative frustum test proves cannot
overlap, and keeps those in ``[min_overlap, max_overlap]`` as :class:`PairRecord`\\ s.
``write_pairs_csv`` / ``read_pairs_csv`` own the pairs file format
(``ref,query,overlap,rot_deg,trans_m``) that the evaluation harness reads; pairs of a
scene collection (``nerfels.data.collection``) add a leading ``scene`` column.

Shapes follow ``docs/conventions.md``: OpenCV camera axes, pixel centres at integer
coordinates (an image of width ``W`` spans ``u in [-0.5, W - 0.5)``), depth as z in
metres with 0 meaning invalid, ``T_query_ref = inv(T_world_query) @ T_world_ref``.
:func:`nerfels.data.reference.directional_overlap_reference` is the per-pixel loop that
:func:`directional_overlap` must equal.
"""

from __future__ import annotations

import csv
import errno
import io
import math
import os
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from nerfels.atomic import atomic_write
from nerfels.data.frame import Frame, Sequence
from nerfels.errors import ConfigError, DatasetError
from nerfels.geometry.numpy_ops import invert_pose, relative_pose, rotation_angle_deg

PAIRS_HEADER = ("ref", "query", "overlap", "rot_deg", "trans_m")
# The header of a collection's pairs: the scene (its name in the collection) first.
SCENE_PAIRS_HEADER = ("scene", *PAIRS_HEADER)

# A point counts as "in front of the camera" above this depth (metres): guards the
# division in the projection without excluding any real measurement.
_MIN_Z = 1e-6

# How the two directional overlaps become one number (OverlapConfig.combine).
_COMBINE = {"mean": lambda ab, ba: 0.5 * (ab + ba), "min": min}


def pair_seed(base_seed: int, ref_name: str, query_name: str) -> int:
    """Seed in ``[0, 2**32)`` for one ordered (reference, query) pair (the harness's and every
    method's per-pair randomness; ``nerfels.data.collection.scene_seed`` is a scene's)."""
    return zlib.crc32(f"{int(base_seed)}:{ref_name}:{query_name}".encode("utf-8"))


@dataclass(frozen=True)
class OverlapConfig:
    """How the overlap of two RGB-D frames is measured.

    Attributes:
        pixel_stride: back-project every ``pixel_stride``-th pixel in each direction
            (1 = every pixel).  The overlap changes by about ``pixel_stride / width``.
        depth_check: count a projected point only if its depth agrees with the other
            frame's measured depth at the pixel it lands on (excludes occluded points).
        rel_tol: relative depth tolerance of the check, as a fraction of the measured depth.
        abs_tol: absolute depth tolerance of the check, metres; a point passes when
            ``|z_projected - z_measured| <= max(abs_tol, rel_tol * z_measured)``.
        missing_depth_counts: with ``depth_check``, whether a point landing on a pixel
            without valid depth counts as visible (True) or not (False: its visibility
            cannot be confirmed).
        combine: how :func:`overlap` joins the two directions: ``"mean"`` (the paper's
            average) or ``"min"`` (stricter: both views must see that much of each other).
    """

    pixel_stride: int = 8
    depth_check: bool = True
    rel_tol: float = 0.05
    abs_tol: float = 0.05
    missing_depth_counts: bool = False
    combine: str = "mean"

    def __post_init__(self) -> None:
        if self.combine not in _COMBINE:
            raise ConfigError(f"OverlapConfig.combine must be one of {sorted(_COMBINE)}, found {self.combine!r}")
        if not isinstance(self.pixel_stride, (int, np.integer)) or self.pixel_stride < 1:
            raise ConfigError(f"OverlapConfig.pixel_stride must be an integer >= 1, found {self.pixel_stride!r}")
        for name in ("rel_tol", "abs_tol"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"OverlapConfig.{name} must be a finite number >= 0, found {value!r}")


@dataclass(frozen=True, eq=False)
class FrameView:
    """What the overlap needs of one frame, computed once per frame by :func:`frame_view`.

    Attributes:
        name: the frame's name.
        K: intrinsics ``[3, 3]`` of ``depth``.
        T_world_cam: camera-to-world pose ``[4, 4]``.
        depth: the full-resolution depth ``[H, W]`` (metres, 0 = invalid), looked up by
            the depth check when this frame is the target of a projection.
        points_cam: the subsampled valid pixels back-projected into this camera's
            coordinates, ``[M, 3]``.
        box_cam: axis-aligned bounds of ``points_cam`` as ``[2, 3]`` (min row, max row),
            used by the frustum pre-filter; None when ``M == 0``.
        pixel_stride: the ``OverlapConfig.pixel_stride`` the points were sampled with.
    """

    name: str
    K: np.ndarray  # [3, 3]
    T_world_cam: np.ndarray  # [4, 4]
    depth: np.ndarray  # [H, W]
    points_cam: np.ndarray  # [M, 3]
    box_cam: np.ndarray | None  # [2, 3]
    pixel_stride: int

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth.shape[1])


@dataclass(frozen=True)
class PairRecord:
    """One selected pair.

    Attributes:
        ref: reference frame name (the earlier of the two in the sequence).
        query: query frame name.
        overlap: symmetric overlap in ``[0, 1]``.
        rot_deg: rotation angle of the ground-truth ``T_query_ref``, degrees.
        trans_m: translation norm of the ground-truth ``T_query_ref``, metres (the
            distance between the two camera centres).
        scene: the scene of a collection the two frames belong to; None for a pair of
            a single sequence.
    """

    ref: str
    query: str
    overlap: float
    rot_deg: float
    trans_m: float
    scene: str | None = None


@dataclass(frozen=True)
class PairSearch:
    """The outcome of :func:`search_pairs`: the pairs and how many were looked at.

    Attributes:
        frames: names of the frames scanned (every ``stride``-th frame).
        n_candidates: unordered frame pairs among them.
        n_prefiltered: candidates the frustum pre-filter proved cannot overlap.
        n_tested: candidates whose overlap was computed.
        n_passed: pairs with overlap in ``[min_overlap, max_overlap]``.
        pairs: the selected pairs (all that passed, or ``max_pairs`` of them at random),
            sorted by reference then query position in the sequence.
    """

    frames: tuple[str, ...]
    n_candidates: int
    n_prefiltered: int
    n_tested: int
    n_passed: int
    pairs: tuple[PairRecord, ...]


# --------------------------------------------------------------------------- overlap


def _check_frame(frame: Frame) -> None:
    depth = np.asarray(frame.depth)
    if depth.ndim != 2:
        raise DatasetError(frame.name, f"depth must be [H, W], found shape {depth.shape}")
    if np.asarray(frame.K).shape != (3, 3) or np.asarray(frame.T_world_cam).shape != (4, 4):
        raise DatasetError(
            frame.name, f"K must be [3, 3] and T_world_cam [4, 4], found {np.shape(frame.K)} and {np.shape(frame.T_world_cam)}"
        )


def frame_view(frame: Frame, config: OverlapConfig = OverlapConfig()) -> FrameView:
    """Back-project a frame's subsampled valid depth into its camera coordinates.

    Pixels ``(u, v)`` with ``u = s // 2 + k s`` (``s = config.pixel_stride``), likewise
    ``v``, and finite depth ``> 0`` become ``(z (u - cx) / fx, z (v - cy) / fy, z)``.
    """
    _check_frame(frame)
    depth = np.asarray(frame.depth, dtype=np.float32)
    K = np.asarray(frame.K, dtype=np.float64)
    s = int(config.pixel_stride)
    v, u = np.mgrid[s // 2 : depth.shape[0] : s, s // 2 : depth.shape[1] : s]  # [h, w] each
    z = depth[v, u].astype(np.float64)
    valid = np.isfinite(z) & (z > 0)
    u, v, z = u[valid], v[valid], z[valid]  # [M]
    points = np.stack([z * (u - K[0, 2]) / K[0, 0], z * (v - K[1, 2]) / K[1, 1], z], axis=-1)  # [M, 3]
    box = np.stack([points.min(axis=0), points.max(axis=0)]) if len(points) else None
    return FrameView(
        name=frame.name,
        K=K,
        T_world_cam=np.asarray(frame.T_world_cam, dtype=np.float64),
        depth=depth,
        points_cam=points,
        box_cam=box,
        pixel_stride=s,
    )


def _as_view(frame: Frame | FrameView, config: OverlapConfig) -> FrameView:
    if not isinstance(frame, FrameView):
        return frame_view(frame, config)
    if frame.pixel_stride != config.pixel_stride:
        raise ConfigError(
            f"frame view {frame.name!r} was sampled with pixel_stride={frame.pixel_stride}, "
            f"but the config asks for pixel_stride={config.pixel_stride}"
        )
    return frame


def directional_overlap(
    frame_a: Frame | FrameView, frame_b: Frame | FrameView, config: OverlapConfig = OverlapConfig()
) -> float:
    """Fraction of ``frame_a``'s back-projected depth that ``frame_b`` sees.

    A point of ``a`` (see :func:`frame_view`) counts when, in ``b``'s camera, it lies in
    front (``z > 0``), projects inside ``b``'s image (``u in [-0.5, W - 0.5)``, likewise
    ``v``), and, with ``config.depth_check``, its depth ``z`` agrees with ``b``'s depth
    ``d`` at the nearest pixel: ``|z - d| <= max(abs_tol, rel_tol d)``.
    A frame without valid depth sees nothing and is seen by nothing: 0.0.

    Accepts frames or precomputed :class:`FrameView`\\ s (built with the same
    ``pixel_stride``, else ConfigError).
    """
    a, b = _as_view(frame_a, config), _as_view(frame_b, config)
    if len(a.points_cam) == 0:
        return 0.0
    T_b_a = invert_pose(b.T_world_cam) @ a.T_world_cam
    p = a.points_cam @ T_b_a[:3, :3].T + T_b_a[:3, 3]  # [M, 3] in b's camera
    z = p[:, 2]
    front = z > _MIN_Z
    # Only points in front are projected: the others would divide by ~0 or flip sign.
    zf = z[front]
    u = b.K[0, 0] * p[front, 0] / zf + b.K[0, 2]
    v = b.K[1, 1] * p[front, 1] / zf + b.K[1, 2]
    inside = (u >= -0.5) & (u < b.width - 0.5) & (v >= -0.5) & (v < b.height - 0.5)
    if not config.depth_check:
        return float(np.count_nonzero(inside)) / len(a.points_cam)
    # Nearest pixel centre: floor(x + 0.5) maps [-0.5, W - 0.5) onto 0..W-1.
    ui = np.floor(u[inside] + 0.5).astype(np.intp)
    vi = np.floor(v[inside] + 0.5).astype(np.intp)
    d = b.depth[vi, ui].astype(np.float64)
    z_in = zf[inside]
    measured = np.isfinite(d) & (d > 0)
    agree = measured & (np.abs(z_in - d) <= np.maximum(config.abs_tol, config.rel_tol * d))
    if config.missing_depth_counts:
        agree |= ~measured
    return float(np.count_nonzero(agree)) / len(a.points_cam)


def overlap(frame_a: Frame | FrameView, frame_b: Frame | FrameView, config: OverlapConfig = OverlapConfig()) -> float:
    """Symmetric overlap: the mean (paper, supplementary) or, with ``config.combine ==
    "min"``, the smaller of :func:`directional_overlap` ``a -> b`` and ``b -> a``."""
    a, b = _as_view(frame_a, config), _as_view(frame_b, config)
    return float(_COMBINE[config.combine](directional_overlap(a, b, config), directional_overlap(b, a, config)))


# ------------------------------------------------------------------ frustum pre-filter


def _frustum_normals(view: FrameView) -> np.ndarray:  # -> [5, 3]
    """Inward normals of the planes bounding what ``view`` counts as seen.

    A camera point ``p`` projects inside the image iff ``z > 0`` and ``n . p >= 0`` for
    the four side planes (all through the camera centre): e.g. ``u >= -0.5`` is
    ``x - x_min z >= 0`` with ``x_min = (-0.5 - cx) / fx``.
    """
    fx, fy, cx, cy = view.K[0, 0], view.K[1, 1], view.K[0, 2], view.K[1, 2]
    x_min, x_max = (-0.5 - cx) / fx, (view.width - 0.5 - cx) / fx
    y_min, y_max = (-0.5 - cy) / fy, (view.height - 0.5 - cy) / fy
    return np.array(
        [
            [0.0, 0.0, 1.0],
            [1.0, 0.0, -x_min],
            [-1.0, 0.0, x_max],
            [0.0, 1.0, -y_min],
            [0.0, -1.0, y_max],
        ]
    )


def _box_corners(box: np.ndarray) -> np.ndarray:  # [2, 3] -> [8, 3]
    idx = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    return box[idx, [0, 1, 2]]


def can_overlap(frame_a: FrameView, frame_b: FrameView, combine: str = "mean") -> bool:
    """Cheap test: False only if the pair's :func:`overlap` is certainly 0.

    Conservative by construction: ``a``'s points lie in the (convex) box ``a.box_cam``;
    if all eight corners of that box lie strictly outside one of ``b``'s frustum planes,
    so does every point of ``a``, so ``a -> b`` is exactly 0 (with or without the depth
    check).  The mean is 0 when that holds both ways, the min (``combine="min"``) when it
    holds either way.  A small margin keeps floating-point rounding from ever rejecting
    a pair the exact test would accept.
    """
    ab, ba = _may_see(frame_a, frame_b), _may_see(frame_b, frame_a)
    return (ab and ba) if combine == "min" else (ab or ba)


def _may_see(a: FrameView, b: FrameView) -> bool:
    if a.box_cam is None:
        return False
    T_b_a = invert_pose(b.T_world_cam) @ a.T_world_cam
    corners = _box_corners(a.box_cam) @ T_b_a[:3, :3].T + T_b_a[:3, 3]  # [8, 3] in b
    signed = corners @ _frustum_normals(b).T  # [8, 5]
    margin = 1e-6 * (1.0 + np.abs(corners).max())
    return bool(np.all(signed.max(axis=0) >= -margin))


# ------------------------------------------------------------------------ pair search


def relative_motion(T_world_ref: np.ndarray, T_world_query: np.ndarray) -> tuple[float, float]:
    """Rotation angle (degrees) and translation norm (metres) of ``T_query_ref``.

    ``T_query_ref = inv(T_world_query) @ T_world_ref``; the angle is its rotation's
    geodesic angle, the norm that of its translation (the camera-centre distance).
    """
    T = relative_pose(T_world_ref, T_world_query)
    return float(rotation_angle_deg(T[:3, :3])), float(np.linalg.norm(T[:3, 3]))


def search_pairs(
    sequence: Sequence,
    stride: int = 10,
    min_overlap: float = 0.4,
    max_overlap: float = 0.8,
    max_pairs: int | None = None,
    seed: int = 0,
    config: OverlapConfig = OverlapConfig(),
    progress: bool = True,
) -> PairSearch:
    """Find the pairs of every ``stride``-th frame with overlap in ``[min_overlap, max_overlap]``.

    Each scanned frame is loaded and back-projected once; every unordered pair
    ``(i, j), i < j`` is first put through :func:`can_overlap` (which never drops a pair
    that would pass; skipped when ``min_overlap == 0``), then measured with :func:`overlap`.  With ``max_pairs``, that
    many of the passing pairs are drawn at random with ``numpy.random.default_rng(seed)``.
    The result is sorted by sequence position of ``ref`` then ``query``.
    """
    from nerfels.progress import progress as progress_bar

    if not isinstance(stride, (int, np.integer)) or stride < 1:
        raise ConfigError(f"stride must be an integer >= 1, found {stride!r}")
    if not (0.0 <= min_overlap <= max_overlap <= 1.0):
        raise ConfigError(
            f"need 0 <= min_overlap <= max_overlap <= 1, found min_overlap={min_overlap}, max_overlap={max_overlap}"
        )
    if max_pairs is not None and (not isinstance(max_pairs, (int, np.integer)) or max_pairs < 1):
        raise ConfigError(f"max_pairs must be None or an integer >= 1, found {max_pairs!r}")

    indices = list(range(0, len(sequence), stride))
    views = [
        frame_view(sequence[i], config)
        for i in progress_bar(indices, desc="back-projecting", unit="frame", disable=not progress, leave=False)
    ]
    n = len(views)
    candidates = [(a, b) for a in range(n) for b in range(a + 1, n)]
    passed: list[PairRecord] = []
    n_prefiltered = 0
    # The pre-filter only proves "overlap == 0", which passes when min_overlap == 0.
    prefilter = min_overlap > 0.0
    combine = _COMBINE[config.combine]
    for a, b in progress_bar(candidates, desc="overlap", unit="pair", disable=not progress, leave=False):
        va, vb = views[a], views[b]
        if prefilter and not can_overlap(va, vb, config.combine):
            n_prefiltered += 1
            continue
        o_ab = directional_overlap(va, vb, config)
        # b -> a is at most 1, so the combined value is at most combine(o_ab, 1): when
        # that falls short of min_overlap, b -> a need not be computed.
        if combine(o_ab, 1.0) < min_overlap:
            continue
        value = float(combine(o_ab, directional_overlap(vb, va, config)))
        if min_overlap <= value <= max_overlap:
            rot, trans = relative_motion(va.T_world_cam, vb.T_world_cam)
            passed.append(PairRecord(sequence.names[indices[a]], sequence.names[indices[b]], value, rot, trans))

    chosen = passed
    if max_pairs is not None and max_pairs < len(passed):
        keep = np.random.default_rng(seed).choice(len(passed), size=max_pairs, replace=False)
        chosen = [passed[k] for k in sorted(keep)]  # `passed` is already in sequence order
    return PairSearch(
        frames=tuple(sequence.names[i] for i in indices),
        n_candidates=len(candidates),
        n_prefiltered=n_prefiltered,
        n_tested=len(candidates) - n_prefiltered,
        n_passed=len(passed),
        pairs=tuple(chosen),
    )


def find_pairs(sequence: Sequence, **options: Any) -> list[PairRecord]:
    """The pairs of :func:`search_pairs` (the same keyword arguments: ``stride``,
    ``min_overlap``, ``max_overlap``, ``max_pairs``, ``seed``, ``config``, ``progress``),
    as a list."""
    return list(search_pairs(sequence, **options).pairs)


# ---------------------------------------------------------------------------- CSV I/O


def check_pairs_output(path: str | Path) -> None:
    """A pairs file can be written at ``path``: its folder exists (DatasetError naming the
    file) and ``path`` is no folder (IsADirectoryError naming it).  ``nerfels pairs`` asks
    before its search, so a bad ``--out`` is not found only after the overlaps are computed."""
    path = Path(path)
    if not path.parent.is_dir():
        raise DatasetError(path, f"cannot write the pairs file: folder {path.parent} does not exist")
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(path))


def write_pairs_csv(path: str | Path, pairs: Iterable[PairRecord]) -> None:
    """Write pairs as CSV (header ``ref,query,overlap,rot_deg,trans_m``, 4 decimals), with a
    leading ``scene`` column when the pairs have scenes (all of them must, or none).
    An existing ``path`` is replaced (a low-level writer: ``nerfels pairs`` keeps its
    ``--out`` without ``--overwrite`` before it calls this).

    Atomic: the rows go to a temporary file next to ``path`` that then replaces it, so a
    reader never sees half a file and an interrupted run leaves the old file intact.
    """
    path = Path(path)
    pairs = list(pairs)
    check_pairs_output(path)
    with_scene = [p.scene is not None for p in pairs]
    if any(with_scene) and not all(with_scene):
        raise ConfigError(f"{path}: pairs with and without a scene cannot share one pairs file")
    scenes = bool(pairs) and all(with_scene)
    with atomic_write(path, newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(SCENE_PAIRS_HEADER if scenes else PAIRS_HEADER)
        for p in pairs:
            row = [p.ref, p.query, f"{p.overlap:.4f}", f"{p.rot_deg:.4f}", f"{p.trans_m:.4f}"]
            writer.writerow([p.scene, *row] if scenes else row)


def _csv_rows(path: Path, data: bytes) -> list[tuple[int, list[str]]]:
    """``(line, fields)`` of the non-blank CSV rows of ``data``, the bytes of ``path``;
    DatasetError naming the file, and the byte and line, for bytes that are not UTF-8."""
    try:
        text = data.decode("utf-8-sig")  # a BOM (spreadsheet exports) is not part of the header
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise DatasetError(path, f"line {line}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                                 f"{exc.start}); save the pairs file as UTF-8") from None
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        return [(reader.line_num, row) for row in reader if any(c.strip() for c in row)]
    except csv.Error as exc:
        raise DatasetError(path, f"line {reader.line_num}: not a valid CSV row ({exc})") from None


def read_pairs_csv(path: str | Path) -> list[PairRecord]:
    """Read a pairs CSV written by :func:`write_pairs_csv`.

    Raises DatasetError naming the file and line for: a missing or empty file, a header
    other than ``ref,query,overlap,rot_deg,trans_m`` (or the same after ``scene,``), a
    row without exactly as many fields, an empty name (or scene), ``ref == query``, a
    number that does not parse or is not finite, ``overlap`` outside ``[0, 1]``,
    ``rot_deg`` outside ``[0, 180]``, a negative ``trans_m``, a pair listed twice (in
    the same scene), bytes that are not UTF-8 (the byte offset and line), or text the
    CSV reader refuses.  Blank lines and a UTF-8 byte-order mark are ignored.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "is a folder, not a pairs file" if path.is_dir() else "pairs file not found")
    rows = _csv_rows(path, path.read_bytes())
    expected = ",".join(PAIRS_HEADER)
    if not rows:
        raise DatasetError(path, f"empty pairs file; expected the header {expected}")
    line, header = rows[0]
    fields = tuple(h.strip() for h in header)
    if fields not in (PAIRS_HEADER, SCENE_PAIRS_HEADER):
        raise DatasetError(path, f"line {line}: expected the header {expected} (or scene,{expected}), "
                                 f"found {','.join(header)}")
    with_scene = fields == SCENE_PAIRS_HEADER
    expected = ",".join(fields)

    pairs: list[PairRecord] = []
    seen: dict[tuple[str | None, str, str], int] = {}
    for line, row in rows[1:]:
        if len(row) != len(fields):
            raise DatasetError(path, f"line {line}: expected {len(fields)} fields ({expected}), found {len(row)}: {row}")
        scene = row[0].strip() if with_scene else None
        if with_scene:
            if not scene:
                raise DatasetError(path, f"line {line}: empty scene name in {row}")
            row = row[1:]
        ref, query = row[0].strip(), row[1].strip()
        if not ref or not query:
            raise DatasetError(path, f"line {line}: empty frame name in {row}")
        if ref == query:
            raise DatasetError(path, f"line {line}: ref and query are the same frame {ref!r}")
        values = []
        for name, text in zip(PAIRS_HEADER[2:], row[2:]):
            try:
                value = float(text)
            except ValueError:
                raise DatasetError(path, f"line {line}: {name} must be a number, found {text!r}") from None
            if not math.isfinite(value):
                raise DatasetError(path, f"line {line}: {name} must be finite, found {text!r}")
            values.append(value)
        ov, rot, trans = values
        if not 0.0 <= ov <= 1.0:
            raise DatasetError(path, f"line {line}: overlap must be in [0, 1], found {ov}")
        if not 0.0 <= rot <= 180.0:
            raise DatasetError(path, f"line {line}: rot_deg must be in [0, 180], found {rot}")
        if trans < 0.0:
            raise DatasetError(path, f"line {line}: trans_m must be >= 0, found {trans}")
        key = (scene, ref, query)
        if key in seen:
            where = f" in scene {scene!r}" if with_scene else ""
            raise DatasetError(path, f"line {line}: pair ({ref}, {query}){where} repeats line {seen[key]}")
        seen[key] = line
        pairs.append(PairRecord(ref, query, ov, rot, trans, scene))
    return pairs
