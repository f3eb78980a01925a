"""A solver observer that writes a rerun recording (``.rrd``), headless.

``RerunSink`` owns its own ``rerun.RecordingStream`` (never rerun's global one) that
streams into a temporary file next to the target; ``close()`` sends the blueprint,
flushes and renames the file into place, so a failed run never leaves a half-written
recording over a good one (``abort()`` / an exception inside ``with`` discards it)::

    with RerunSink("run.rrd") as sink:
        sink.log_scene(ref, query, T_query_ref_gt=relative_pose(ref.T_world_cam, query.T_world_cam))
        method.estimate(ref, query, observers=[sink])

**Entity tree** (fixed; ``ENTITY_TREE`` lists it).  ``world`` is the *reference camera
frame* -- the frame the solver works in (OpenCV axes, ``ViewCoordinates.RDF``), so the
reference camera sits at the origin and a query camera at ``inv(T_query_ref)``:

- ``world/points``: the reference depth lifted to a coloured point cloud (subsampled to
  at most ``max_points``), static;
- ``world/ref``, ``world/query_gt``: ``Transform3D`` (static) with a child ``image``
  holding ``Pinhole`` + ``Image`` (and ``keypoints``, ``Points2D``, when matches are
  given); ``query_gt`` only with a ground truth;
- ``world/query_init``: the PnP pose (``StageStart`` of ``refine``), static, ``Pinhole``
  only; ``world/query_est``: the estimated query camera, one ``Transform3D`` per
  ``refine_step``, its ``image`` the query image and, with matches, ``image/reprojection``
  (``LineStrips2D`` from each query keypoint to its reference point projected at the
  current pose);
- ``world/ref/image/evidence/{inliers,outliers,no_depth}`` and
  ``world/query_est/image/evidence/{inliers,outliers,no_depth}``: the PnP stage's
  matches (``PnPMatches``, the sink wants ``"matches"``) on both images, static, coloured
  as ``nerfels_viz.evidence.COLOURS`` (inliers green, outliers red, no depth grey-blue;
  each its own entity, so each is toggled in the viewer); ``world/ref/image/evidence/grid``
  (the selection grid, ``LineStrips2D``) and ``.../evidence/chosen`` (the selected
  keypoints, labelled with their Nerfel / patch index), static, from ``Selection``;
  ``world/query_est/image/evidence/residuals``: per ``refine_step``, each PnP inlier's
  line from its observed query keypoint to its lifted point projected at the step's pose
  (inlier green); the ``log`` gets PnP's counts and, for a failed PnP, its reason (a
  compared run of a ``CompareSink`` draws its query's only: the reference is shared);
- ``world/nerfels/<i>``: Nerfel ``i``'s sphere at its recovered pose
  (``Ellipsoids3D`` with the radius given to ``log_scene``, else a point), static once
  its (first) inversion ends; ``world/nerfels/<i>/hypotheses``: the centres of the inversion's
  hypotheses per ``inversion_step``;
- ``nerfels/<p>/{observed,rendered,residual,mask}``: patch ``p`` of the ``refine``
  stage per ``refine_step`` (for the nerfels method ``p`` is the Nerfel's index -- the
  same ``i`` as its inversion -- for planar/colour the patch prediction of keypoint
  ``p``); ``nerfels/<i>/inversion/{observed,rendered,residual,
  mask}``: the best hypothesis' crop of Nerfel ``i``'s inversion per ``inversion_step``.
  Residuals are ``rendered - observed`` averaged over channels and drawn with a diverging
  map over the fixed range ``[-residual_range, residual_range]`` (the same colours at
  every step and in every run); pixels outside the mask are grey;
- ``plots/refine/...``: ``Scalars`` per ``refine_step``, one subtree per quantity so
  that each blueprint plot holds one unit (a px^2 sum of tens of thousands at the PnP
  pose no longer flattens a colour error of 0.01 or a learning rate of 0.001):

  - ``plots/refine/loss/<term>``: every loss term as emitted (``total``,
    ``reprojection``, ``photometric``) and ``loss/lambda_photometric`` = ``lambda_photo``
    x ``photometric`` (the stage's config), the term as it enters ``total``;
  - ``plots/refine/patch/<p>``: each patch's photometric error (mean squared colour),
    plotted beside ``loss/photometric``, its mean over all patches;
  - ``plots/refine/reprojection_px/{mean,median,max}``: the per-keypoint pixel
    distances at the step;
  - ``plots/refine/pose_error/{t_err_m,r_err_deg}`` (with a ground truth);
  - ``plots/refine/lr``: the learning rate;
  - ``plots/refine/cost/{reprojection,photometric}``: the total's two terms after the
    weighting (``StepState.costs``: under ``weighting=noise`` divided by the noise
    scales), when the solver emits them;
  - ``plots/refine/solver/{log10_damping,accepted}``: Levenberg-Marquardt's damping
    (log10) and whether the step that led here was accepted (1 or 0; none at step 0);
  - ``plots/refine/brightness/{gain,bias}/<p>``: each patch's affine brightness gain
    and bias (``affine_brightness=true`` or ``brightness=patch``);
  - ``plots/refine/frame_brightness/{gain,bias}/<channel>``: the frame's shared gain and
    bias (``brightness=frame``: ``all``; ``frame-rgb``: ``R``, ``G``, ``B``);

  each series carries a static ``SeriesLines`` with its legend name (logged once, with
  its first value).  Other iterative stages use ``plots/<stage>/`` the same way.
  ``plots/inversion/<i>/<term>`` and ``plots/inversion/<i>/hypothesis/<h>`` per
  ``inversion_step``;
- ``codes/tsne``: the model's t-SNE of its training codes (``log_codes``, static 2D
  points labelled by training index), ``codes/tsne/recovered``: each recovered Nerfel's
  nearest training code;
- where the pose information is (``log_information``, at a few refine steps chosen by
  the caller: ``nerfels record`` logs the first, middle and last), on ``refine_step``:
  ``world/query_est/image/pull`` (each patch's pull, ``Arrows2D``: the image motion its
  own shift would cause, lengthened by the gain in its label), ``world/information/<term>``
  (``reprojection``, ``photometric``, ``joint``: the 3-sigma ellipsoid of the query
  camera centre, ``Ellipsoids3D``), ``information/slices/<axis>`` (each term's cost
  along the twist axis ``rx`` ... ``tz`` normalised to its range, drawn as lines on a
  100 x 100 canvas with the truth, PnP and the step marked and the offsets' ends
  labelled) and ``information/summary`` (the answer in words, also in ``log``); the
  blueprint gives them a column of their own;
- ``log``: one ``TextLog`` per stage start and end, on the stage's step timeline: the
  start at the stage's first emitted step, the end at its last (step 0 for a stage that
  emitted none), so the log view lists them beside the data of the current time;
  refine entries are on ``refine_step``, each Nerfel's inversion entries on
  ``inversion_step``.  A fallback end is a ``WARN``, everything else ``INFO``.

Non-finite values (a patch whose mask is empty at a step) are not logged, so such a
series has no row at that step.  2D positions are shifted by +0.5 px and the principal
point likewise, because rerun puts the *corner* of pixel (0, 0) at the origin while
docs/conventions.md puts its centre there.

**Timelines**: ``refine_step`` and ``inversion_step`` (the events' ``step``; each
Nerfel's inversion starts again at 0 on its own entities).  The blueprint (3D view of
``world`` and the stage log; the refine plots "loss terms", "photometric per Nerfel",
"reprojection px", "t error (m)", "R error (deg)", "learning rate" in a grid, each a
``TimeSeriesView`` on its subtree of ``plots/refine``; the inversion plots, one tab per
Nerfel, with the codes' t-SNE; the first ``blueprint_patches`` patches as rows of
observed / rendered / residual / mask) is built in code and sent with the recording when
it is closed.  Static entities are logged once each (one static row per entity).  A sink dropped without ``close`` or
``abort`` leaves only its temporary ``.<name>.<pid>.<id>.tmp`` file, never ``path``.
A disk that fills during the recording stops it at the next row, or in ``close``, with
a one-line ``NerfelsError`` naming ``path`` (under ``ROOM_RESERVE`` free: the temporary
removed, ``path`` as it was; ``_check_room``); a row that overfills the disk at once
can wedge rerun's writer: ``close`` then gives up after ``FLUSH_TIMEOUT`` (``_give_up``).

Several runs of one pair in one recording: ``CompareSink`` (``nerfels record --method A
--method B``: run ``A``'s part of the tree under ``runs/A/``) and ``BasinSink``
(``nerfels basin --record``: each start of the grid under ``basin/t<i_t>_r<i_r>/k<k>/``,
its final pose and errors, the heat map ``basin/map``); the scene they share is logged
once at the top.
"""

from __future__ import annotations

import contextlib
import os
import uuid
import weakref
from pathlib import Path
from typing import Any

import numpy as np

from nerfels.data.frame import Frame

# rerun reports a dying file writer (a full disk) in its own log lines on stderr, with
# colour codes; the sink says it in one line naming the file (``_check_room``,
# ``_write_failed``).  Read when rerun is first imported; a RUST_LOG the user set wins.
os.environ.setdefault("RUST_LOG", "warn,re_log_encoding::rrd=off,re_sdk::recording_stream=off")
from nerfels.geometry.numpy_ops import invert_pose, pose_errors_np, transform_points_np
from nerfels.solve.events import PatchImages, PnPMatches, Selection, StageEnd, StageStart, StepState

APPLICATION_ID = "nerfels"
TIMELINES = {"refine": "refine_step", "inversion": "inversion_step"}
"""Stage name -> the rerun timeline its steps go on (other stages: ``<stage>_step``)."""

ENTITY_TREE = (
    "world", "world/points", "world/ref", "world/ref/image", "world/query_gt", "world/query_gt/image",
    "world/query_init", "world/query_est", "world/query_est/image", "world/query_est/image/reprojection",
    "world/ref/image/evidence/inliers", "world/ref/image/evidence/outliers", "world/ref/image/evidence/no_depth",
    "world/ref/image/evidence/grid", "world/ref/image/evidence/chosen", "world/query_est/image/evidence/inliers",
    "world/query_est/image/evidence/outliers", "world/query_est/image/evidence/no_depth",
    "world/query_est/image/evidence/residuals",
    "world/nerfels/<i>", "world/nerfels/<i>/hypotheses",
    "nerfels/<p>/observed", "nerfels/<p>/rendered", "nerfels/<p>/residual", "nerfels/<p>/mask",
    "nerfels/<i>/inversion/observed", "nerfels/<i>/inversion/rendered", "nerfels/<i>/inversion/residual",
    "nerfels/<i>/inversion/mask",
    "plots/refine/loss/<term>", "plots/refine/loss/lambda_photometric", "plots/refine/patch/<p>",
    "plots/refine/reprojection_px/mean", "plots/refine/reprojection_px/median", "plots/refine/reprojection_px/max",
    "plots/refine/pose_error/t_err_m", "plots/refine/pose_error/r_err_deg", "plots/refine/lr",
    "plots/refine/cost/reprojection", "plots/refine/cost/photometric", "plots/refine/solver/log10_damping",
    "plots/refine/solver/accepted", "plots/refine/brightness/gain/<p>", "plots/refine/brightness/bias/<p>",
    "plots/refine/frame_brightness/gain/<channel>", "plots/refine/frame_brightness/bias/<channel>",
    "plots/inversion/<i>/<term>", "plots/inversion/<i>/hypothesis/<h>", "codes/tsne", "codes/tsne/recovered",
    "log", "world/query_est/image/pull", "world/information/<term>", "information/slices/<axis>",
    "information/summary",
)
"""The documented entity paths (module docstring); ``<i>``/``<p>``/``<h>``/``<term>`` are filled in."""

_MASKED_GREY = np.array([96, 96, 96], np.uint8)
ROOM_RESERVE = 64 << 10
"""Bytes that must stay free beside the temporary file while recording: below that the
disk filled during the recording, and the sink stops with a one-line ``NerfelsError``
(``RerunSink._check_room``) instead of letting rerun's writer run into it."""
FLUSH_TIMEOUT = 15.0
"""Seconds ``close`` waits for rerun to write what it holds (a RuntimeError past that:
a write failure, one line, the temporary removed)."""

SERIES_NAMES = {
    "loss/total": "total", "loss/reprojection": "reprojection (px^2)",
    "loss/lambda_photometric": "lambda x photometric", "loss/photometric": "photometric (all patches)",
    "reprojection_px/mean": "mean", "reprojection_px/median": "median", "reprojection_px/max": "max",
    "pose_error/t_err_m": "t error (m)", "pose_error/r_err_deg": "R error (deg)", "lr": "learning rate",
    "cost/reprojection": "reprojection (weighted)", "cost/photometric": "photometric (weighted)",
    "solver/log10_damping": "log10 damping", "solver/accepted": "step accepted",
}
"""Legend name of a series, by its path below ``plots/<stage>/`` (else the path's last part)."""


def timeline(stage: str) -> str:
    """The timeline of ``stage``'s steps (``TIMELINES``)."""
    return TIMELINES.get(stage, f"{stage}_step")


def residual_colours(residual: np.ndarray,  # [..., h, w, 3] rendered - observed
                     mask: np.ndarray,  # [..., h, w] bool
                     value_range: float) -> np.ndarray:
    """``[..., h, w, 3]`` uint8: the channel-mean residual on a blue-white-red map.

    ``-value_range`` is pure blue, 0 white, ``+value_range`` pure red (clipped beyond);
    pixels outside ``mask`` are grey.  The range is fixed by the caller, never taken
    from the data, so colours compare across steps.
    """
    if not value_range > 0:
        raise ValueError(f"residual range must be > 0, got {value_range}")
    s = np.clip(np.asarray(residual, np.float64).mean(-1) / value_range, -1.0, 1.0)  # [..., h, w]
    pos, neg = np.clip(s, 0, 1), np.clip(-s, 0, 1)
    # red channel fades only for negative values, blue only for positive, green for both
    rgb = np.stack([1 - neg, 1 - pos - neg, 1 - pos], -1)
    out = np.round(255 * rgb).astype(np.uint8)
    out[~np.asarray(mask, bool)] = _MASKED_GREY
    return out


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    """Colours in [0, 1] -> uint8 (NaN as black)."""
    return np.round(255 * np.clip(np.nan_to_num(np.asarray(rgb, np.float64)), 0, 1)).astype(np.uint8)


def depth_points(frame: Frame, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """(``[N, 3]`` points in the camera frame, ``[N, 3]`` uint8 colours) of the valid
    depth pixels on a regular grid, ``N <= max_points``.

    Pixel centres are at integer coordinates (docs/conventions.md): ``X = z K^-1 [u, v, 1]``.
    """
    H, W = frame.depth.shape
    stride = max(1, int(np.ceil(np.sqrt(H * W / max(1, max_points)))))
    v, u = np.mgrid[0:H:stride, 0:W:stride]
    z = frame.depth[v, u].astype(np.float64)
    ok = np.isfinite(z) & (z > 0)
    u, v, z = u[ok], v[ok], z[ok]
    K = np.asarray(frame.K, np.float64)
    x = (u - K[0, 2] - K[0, 1] * (v - K[1, 2]) / K[1, 1]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    pts = np.stack([x * z, y * z, z], -1)
    return pts[:max_points], frame.rgb[v, u][:max_points]


def _check_gt(T_query_ref_gt: np.ndarray | None) -> np.ndarray | None:  # [4, 4]
    """The ground truth as float64 ``[4, 4]``, or None; ValueError when not finite [4, 4]."""
    if T_query_ref_gt is None:
        return None
    T_gt = np.asarray(T_query_ref_gt, np.float64)
    if T_gt.shape != (4, 4) or not np.isfinite(T_gt).all():
        raise ValueError(f"T_query_ref_gt must be a finite [4, 4] pose, got shape {T_gt.shape}")
    return T_gt


def _depth_at(depth: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """``[M]`` depth at the nearest pixel of each ``xy [M, 2]`` (NaN outside / invalid)."""
    H, W = depth.shape
    u, v = np.round(xy[:, 0]).astype(int), np.round(xy[:, 1]).astype(int)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    z = np.full(len(xy), np.nan)
    z[inside] = depth[v[inside], u[inside]]
    z[~(z > 0)] = np.nan
    return z


class _Recording:
    """``with`` support for a recording sink: ``close()`` (publish ``path``) when the block
    ends normally, ``abort()`` (leave ``path`` as it was) when it raises."""

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


class RerunSink(_Recording):
    """Observer writing every event of a solve into a rerun recording (module docstring).

    Args:
        path: the ``.rrd`` to write (replaced atomically by ``close``).
        application_id: rerun application id (``"nerfels"``).
        recording_id: rerun recording id (default: a fresh UUID).
        max_points: at most this many reference depth points in ``world/points``.
        residual_range: the fixed colour range of the residual images (colours in [0, 1]).
        patches: ask the solvers for ``PatchImages`` (``wants = {"patches"}``) and log them.
        matches: ask the methods for ``PnPMatches`` / ``Selection`` (``"matches"``) and
            log the evidence entities (off for a basin's many starts).
        blueprint_patches: how many patches get their own row in the blueprint.
        batch_scalars: keep the ``Scalars`` series in memory and send each as one
            column when the sink closes (``send_columns``): the same rows at a fraction
            of the per-step cost (a basin's many runs in one file, ``BasinSink``); the
            file is only published at ``close`` anyway.
        overwrite: replace an existing ``path`` at ``close``; without it an existing
            file is kept (``nerfels.errors.OutputExistsError`` here, before anything is
            recorded), as every command keeps its outputs without ``--overwrite``.
    """

    def __init__(self, path: str | Path, *, application_id: str = APPLICATION_ID, recording_id: str | None = None,
                 max_points: int = 20000, residual_range: float = 0.25, patches: bool = True,
                 blueprint_patches: int = 6, parent: "RerunSink | None" = None, root: str = "",
                 label: str | None = None, camera_colour: tuple[int, int, int] = (255, 140, 0),
                 batch_scalars: bool = False, matches: bool = True, overwrite: bool = False):
        import rerun as rr

        from nerfels.errors import keep_existing

        if parent is None:  # a CompareSink's runs share their parent's file, checked once
            keep_existing("path", path, overwrite=overwrite, how="pass overwrite=True to replace it")

        if not residual_range > 0:
            raise ValueError(f"residual_range must be > 0, got {residual_range}")
        if max_points < 1:
            raise ValueError(f"max_points must be >= 1, got {max_points}")
        self.path = Path(path)
        self.max_points, self.residual_range = int(max_points), float(residual_range)
        self.blueprint_patches = int(blueprint_patches)
        self.wants = frozenset(({"patches"} if patches else set()) | ({"matches"} if matches else set()))
        self.rr = rr
        self.parent, self.root, self.label = parent, root.strip("/"), label
        self.camera_colour = tuple(camera_colour)
        if parent is None:
            self.tmp_path = self.path.with_name(f".{self.path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
            self.recording_id = recording_id or str(uuid.uuid4())
            self.rec = rr.RecordingStream(application_id=application_id, recording_id=self.recording_id)
        else:  # one run of a CompareSink: its parent's stream and file
            self.tmp_path, self.recording_id, self.rec = parent.tmp_path, parent.recording_id, parent.rec
        self.T_query_ref_gt: np.ndarray | None = None
        self.K_query: np.ndarray | None = None
        self._match_points: tuple[np.ndarray, np.ndarray] | None = None  # (points_ref [M, 3], xy_query [M, 2])
        self._inliers: tuple[np.ndarray, np.ndarray] | None = None  # PnPMatches' (points [N, 3], xy_query [N, 2])
        self.ref_size: tuple[int, int] | None = None  # (width, height) of the reference image
        self.nerfel_radius: float | None = None
        self.n_patches = 0  # patches seen in the refine stage
        self.nerfels_seen: set[int] = set()  # Nerfels seen in inversion stages
        # Nerfels whose inversion ended, in order: the refine stage's patch p is the p-th
        # of them (a keypoint whose crop could not be cut has no inversion and no patch)
        self.inverted: list[int] = []
        self.steps: dict[str, int] = {}  # StepStates logged per stage
        self.lambda_photo: dict[str, float] = {}  # stage -> lambda_photo of its config (StageStart)
        self._series: set[str] = set()  # series entities whose SeriesLines (legend name) is logged
        self._static: set[str] = set()  # entities logged as static, each once
        # (stage, nerfel) -> the StageStart text, logged at the stage's first step; then
        # the last step seen, where its StageEnd text goes
        self._stage_start: dict[tuple[str, int | None], str] = {}
        self._last_step: dict[tuple[str, int | None], int] = {}
        self.has_codes = False
        self.information_steps: list[int] = []  # refine steps given to log_information
        # (recorded entity, timeline) -> (steps, values) of the series kept for close
        # (batch_scalars); None: each value is logged as it comes
        self._columns: dict[tuple[str, str], tuple[list[int], list[float]]] | None = {} if batch_scalars else None
        self._time: tuple[str, int] | None = None  # (timeline, step) of the StepState being logged
        self._series_names: dict[str, str] = {}  # batched series -> legend name, logged by _send_columns
        self.series_colour: tuple[int, int, int] | None = None  # the batched series' colour (a basin start's verdict)
        self._closed = False
        # The file last, and removed again if anything stops the constructor after it exists
        # (a Ctrl-C while rerun starts its writer: the sink is never returned, so no ``with``
        # block would abort it; measured: `nerfels demo` interrupted then kept its temporary).
        created = True
        self._tmp_left: weakref.finalize | None = None
        try:
            if parent is None:
                # Created here first, so that a folder the user cannot write (read-only, not a
                # folder, full) is an OSError naming the path, not rerun's RuntimeError.
                try:
                    open(self.tmp_path, "xb").close()
                except OSError:
                    created = False  # its name is new: never another's file to remove
                    raise
                # A sink that is returned but never closed or aborted removes its temporary
                # when it is collected or the process ends: a Ctrl-C between this constructor's
                # return and ``__enter__`` (``with RerunSink(...) as sink``: no ``with`` block
                # has started, so none aborts it) kept the temporary before session 20.
                self._tmp_left = weakref.finalize(self, _unlink_left, self.tmp_path)
                try:
                    self.rec.save(self.tmp_path)  # before any log call: rerun streams from here on
                except RuntimeError as exc:
                    raise self._write_failed(exc) from None
            self._log_static("world", rr.ViewCoordinates.RDF)
        except BaseException:
            if parent is None and created:
                self.tmp_path.unlink(missing_ok=True)
            raise

    def entity(self, path: str) -> str:
        """The recorded entity path of ``path`` of the entity tree: ``<root>/<path>``
        for one run of a ``CompareSink``, ``path`` itself otherwise."""
        return f"{self.root}/{path}" if self.root else path

    def _log(self, entity: str, *archetypes) -> None:
        """Log ``entity`` (a path of the entity tree) at the stream's current time."""
        self._check_room()
        self.rec.log(self.entity(entity), *archetypes)

    def _log_static(self, entity: str, *archetypes) -> None:
        """Log ``entity``'s static data in one row (all archetypes together).  Static data
        is logged once: a second call for the same entity is a bug in the caller."""
        if entity in self._static:
            raise RuntimeError(f"RerunSink: static entity {entity!r} logged twice")
        self._static.add(entity)
        self._check_room()
        self.rec.log(self.entity(entity), *archetypes, static=True)

    def _check_room(self) -> None:
        """``NerfelsError`` naming ``path`` (the temporary file removed) once the disk of
        the temporary file has less than ``ROOM_RESERVE`` bytes free: the disk filled
        while recording.  Checked before every row (a ``statvfs``, about a microsecond),
        so that the solve stops at the next row instead of running on into a stream
        whose file writer has died (or is about to), and ``close`` has room for rerun's
        footer.  Rows rerun has buffered may still hit the full disk first: then the
        writer dies, free space is ~0 and the next row raises here all the same."""
        try:
            free = os.statvfs(self.tmp_path.parent)
        except OSError:  # the folder vanished: close's flush says so
            return
        free = free.f_bavail * free.f_frsize
        if free < ROOM_RESERVE:
            raise self._no_room(free)

    def _no_room(self, free: int) -> Exception:
        from nerfels.errors import NerfelsError

        self._closed = True  # no more rows; abort() now only discards the file
        top = self.parent or self
        top._closed = True
        top._give_up()
        return NerfelsError(f"{self.path}: no room left on the disk for the recording ({free} bytes free in "
                            f"{self.tmp_path.parent}, {ROOM_RESERVE} needed to go on); stopped, nothing written")

    # -- scene context ----------------------------------------------------------------

    def _camera(self, entity: str, frame: Frame, T_ref_cam: np.ndarray | None,  # [4, 4] or None
                image: bool, colour: tuple[int, int, int]) -> None:
        rr = self.rr
        if T_ref_cam is not None:
            self._log_static(entity, rr.Transform3D(translation=T_ref_cam[:3, 3], mat3x3=T_ref_cam[:3, :3]))
        K = np.asarray(frame.K, np.float64).copy()
        K[:2, 2] += 0.5  # rerun puts pixel (0, 0)'s corner at 0; ours has its centre there
        pinhole = rr.Pinhole(image_from_camera=K, resolution=[frame.width, frame.height],
                             camera_xyz=rr.ViewCoordinates.RDF, color=colour, image_plane_distance=0.2)
        self._log_static(f"{entity}/image", pinhole, *([rr.Image(frame.rgb)] if image else []))

    def log_scene(self, ref: Frame, query: Frame, T_query_ref_gt: np.ndarray | None = None,  # [4, 4]
                  matches: Any = None, nerfel_radius: float | None = None) -> None:
        """Log the static scene once, before solving: the reference depth as points, both
        cameras with their images, the ground-truth query camera (when given) and the
        matches' keypoints (a ``PairMatches``, optional).  ``nerfel_radius`` (metres) draws
        the Nerfels as spheres."""
        self.log_shared_scene(ref, query, T_query_ref_gt, matches)
        self.log_run_scene(ref, query, T_query_ref_gt, matches, nerfel_radius)

    def log_shared_scene(self, ref: Frame, query: Frame, T_query_ref_gt: np.ndarray | None = None,  # [4, 4]
                         matches: Any = None) -> None:
        """The part of ``log_scene`` every run of a pair shares: the reference depth, the
        reference and ground-truth cameras, their keypoints."""
        rr = self.rr
        self.ref_size = (int(ref.width), int(ref.height))
        pts, cols = depth_points(ref, self.max_points)
        self._log_static("world/points", rr.Points3D(pts, colors=cols, radii=rr.Radius.ui_points(1.5)))
        self._camera("world/ref", ref, np.eye(4), True, (80, 160, 255))
        T_gt = _check_gt(T_query_ref_gt)
        if T_gt is not None:
            self._camera("world/query_gt", query, invert_pose(T_gt), True, (60, 200, 60))
        if matches is not None:
            xy_ref, xy_query = np.asarray(matches.xy_ref, np.float64), np.asarray(matches.xy_query, np.float64)
            self._log_static("world/ref/image/keypoints", rr.Points2D(xy_ref + 0.5, colors=(80, 160, 255)))
            if T_gt is not None:
                self._log_static("world/query_gt/image/keypoints", rr.Points2D(xy_query + 0.5, colors=(60, 200, 60)))

    def log_run_scene(self, ref: Frame, query: Frame, T_query_ref_gt: np.ndarray | None = None,  # [4, 4]
                      matches: Any = None, nerfel_radius: float | None = None, image: bool = True) -> None:
        """The part of ``log_scene`` that is this run's: the estimated query camera (with
        the query image unless ``image`` is False) and its keypoints, and what the step
        logging needs (ground truth, matches' reference points, the Nerfel radius)."""
        rr = self.rr
        self.K_query = np.asarray(query.K, np.float64)
        self._camera("world/query_est", query, None, image, self.camera_colour)
        self.T_query_ref_gt = _check_gt(T_query_ref_gt)
        if matches is not None:
            xy_ref, xy_query = np.asarray(matches.xy_ref, np.float64), np.asarray(matches.xy_query, np.float64)
            self._log_static("world/query_est/image/keypoints", rr.Points2D(xy_query + 0.5, colors=self.camera_colour))
            # reference points of the matches (depth at the keypoint) for the reprojection lines
            z = _depth_at(ref.depth, xy_ref)
            ok = np.isfinite(z)
            K = np.asarray(ref.K, np.float64)
            ray = np.linalg.solve(K, np.concatenate([xy_ref[ok], np.ones((ok.sum(), 1))], 1).T).T
            self._match_points = (ray * z[ok, None], xy_query[ok])
        if nerfel_radius is not None:
            if not nerfel_radius > 0:
                raise ValueError(f"nerfel_radius must be > 0 metres, got {nerfel_radius}")
            self.nerfel_radius = float(nerfel_radius)

    def log_start_camera(self, T_query_ref: np.ndarray,  # [4, 4] the pose the refinement starts from
                         image_size: Any = None) -> None:
        """``world/query_init`` (static): the start pose, and with ``image_size`` (w, h)
        and a query camera from ``log_scene`` its frustum.  Logged once: the first call
        wins (the first refine stage's ``StageStart``, or a basin start logged before it
        solves)."""
        if "world/query_init" in self._static:
            return
        T_ref_query = invert_pose(np.asarray(T_query_ref, np.float64))
        self._log_static("world/query_init", self.rr.Transform3D(translation=T_ref_query[:3, 3],
                                                                 mat3x3=T_ref_query[:3, :3]))
        w, h = (list(image_size) if image_size is not None else [None, None])[:2]
        if self.K_query is not None and w is not None:
            K = self.K_query.copy()
            K[:2, 2] += 0.5
            self._log_static("world/query_init/image", self.rr.Pinhole(
                image_from_camera=K, resolution=[w, h], camera_xyz=self.rr.ViewCoordinates.RDF,
                color=(200, 60, 200), image_plane_distance=0.15))

    def log_codes(self, xy_tsne: np.ndarray,  # [N, 2] t-SNE of the model's training codes
                  nearest: dict[int, int] | None = None) -> None:
        """Log ``codes/tsne`` (static): the training codes' t-SNE coordinates
        (``model.tsne.npy`` from ``nerfels train``) and, with ``nearest`` (Nerfel ``i`` ->
        index of its nearest training code), the recovered Nerfels at those codes."""
        rr = self.rr
        xy = np.asarray(xy_tsne, np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2 or not np.isfinite(xy).all():
            raise ValueError(f"t-SNE coordinates must be a finite [N, 2] array, got shape {xy.shape}")
        self._log_static("codes/tsne", rr.Points2D(xy, labels=[str(n) for n in range(len(xy))], show_labels=False,
                                                   colors=(150, 150, 150), radii=rr.Radius.ui_points(4.0)))
        if nearest:
            bad = {i: c for i, c in nearest.items() if not 0 <= int(c) < len(xy)}
            if bad:
                raise ValueError(f"nearest training codes {bad} are outside the {len(xy)} t-SNE points")
            items = sorted(nearest.items())
            self._log_static("codes/tsne/recovered", rr.Points2D(
                xy[[int(c) for _, c in items]], labels=[f"nerfel {i} ~ {c}" for i, c in items],
                colors=(255, 200, 0), radii=rr.Radius.ui_points(7.0)))
        self.has_codes = True

    # -- events -----------------------------------------------------------------------

    def on_event(self, event) -> None:
        if self._closed:
            raise RuntimeError(f"RerunSink for {self.path} is closed")
        if isinstance(event, StepState):
            key = (event.stage, event.nerfel)
            self.rec.set_time(timeline(event.stage), sequence=int(event.step))
            self._time = (timeline(event.stage), int(event.step))
            if key in self._stage_start:  # the stage's first step: its start goes here
                self._log("log", self.rr.TextLog(self._stage_start.pop(key), level="INFO"))
            self._last_step[key] = int(event.step)
            if event.stage == "inversion":
                self._inversion_step(event)
            else:
                self._refine_step(event)
            self.steps[event.stage] = self.steps.get(event.stage, 0) + 1
        elif isinstance(event, PnPMatches):
            self._pnp_matches(event)
        elif isinstance(event, Selection):
            self._selection(event)
        elif isinstance(event, StageStart):
            self.rec.reset_time()
            key = (event.stage, event.nerfel)
            self._stage_start[key] = f"{event.stage}{self._who(event)} start: {event.info}"
            self._last_step.pop(key, None)
            lam = (event.config.get("joint") or event.config).get("lambda_photo") if event.config else None
            if lam is not None and np.isfinite(lam):
                self.lambda_photo[event.stage] = float(lam)
            if event.stage == "refine":  # the first: the PnP pose
                self.log_start_camera(event.T_query_ref, event.info.get("image_size"))
        elif isinstance(event, StageEnd):
            key = (event.stage, event.nerfel)
            # the end goes at the stage's last step (step 0, with its start, when it emitted none)
            self.rec.reset_time()
            self.rec.set_time(timeline(event.stage), sequence=self._last_step.pop(key, 0))
            if key in self._stage_start:
                self._log("log", self.rr.TextLog(self._stage_start.pop(key), level="INFO"))
            status = event.result.get("status")
            self._log("log", self.rr.TextLog(
                f"{event.stage}{self._who(event)} end after {event.seconds:.2f} s: {status} "
                f"{event.result.get('message', '')}".rstrip(), level="INFO" if status in (None, "ok") else "WARN"))
            self.rec.reset_time()
            if event.stage == "inversion" and event.nerfel is not None:
                if int(event.nerfel) not in self.inverted:
                    self.inverted.append(int(event.nerfel))
                self._nerfel_sphere(int(event.nerfel), np.asarray(event.T_query_ref, np.float64))
        else:
            raise TypeError(f"RerunSink: not an event: {type(event).__name__}")

    def _pnp_matches(self, m: PnPMatches) -> None:
        """The PnP stage's matches on both images (module docstring), static."""
        from nerfels_viz.evidence import COLOURS

        rr = self.rr
        self.rec.reset_time()
        classes = {"inliers": m.inliers, "outliers": m.valid & ~m.inliers, "no_depth": ~m.valid}
        for name, which in classes.items():
            colour = COLOURS["inlier" if name == "inliers" else "outlier" if name == "outliers" else name]
            # a compared run (a parent's) has no reference camera of its own: its query's only
            cams = (("world/ref", m.xy_ref),) * (self.parent is None) + (("world/query_est", m.xy_query),)
            for cam, xy in cams:
                entity = f"{cam}/image/evidence/{name}"
                if entity not in self._static:
                    self._log_static(entity, rr.Points2D(np.asarray(xy, np.float64)[which] + 0.5, colors=colour,
                                                         radii=rr.Radius.ui_points(3.0)))
        self._inliers = (np.asarray(m.points_ref)[m.inliers], np.asarray(m.xy_query)[m.inliers])
        self._last_xy_ref = np.asarray(m.xy_ref, np.float64)
        if self.K_query is None:
            self.K_query = np.asarray(m.K_query, np.float64)
        r = m.result
        ok = r.get("status") == "ok"
        self._log("log", rr.TextLog(
            f"pnp: {r.get('n_matches')} matches, {r.get('n_valid_depth')} with depth, {r.get('n_inliers')} inliers"
            + ("" if ok else f"; failed: {r.get('reason', '')}"), level="INFO" if ok else "WARN"))

    def _selection(self, sel: Selection) -> None:
        """The selection grid and the chosen keypoints on the reference image, static."""
        from nerfels_viz.evidence import COLOURS

        rr = self.rr
        if self.parent is not None:  # a compared run: no reference camera of its own
            return
        size = self.ref_size
        m_xy = getattr(self, "_last_xy_ref", None)
        if size is not None and "world/ref/image/evidence/grid" not in self._static:
            W, H = size
            cols, rows = sel.grid
            strips = [[[c * W / cols, 0.0], [c * W / cols, float(H)]] for c in range(1, cols)]
            strips += [[[0.0, r * H / rows], [float(W), r * H / rows]] for r in range(1, rows)]
            self._log_static("world/ref/image/evidence/grid", rr.LineStrips2D(strips, colors=COLOURS["grid"]))
        if m_xy is not None and "world/ref/image/evidence/chosen" not in self._static:
            idx = np.asarray(sel.selected, np.int64)
            centres = np.zeros((0, 2)) if sel.centres_ref is None else np.asarray(sel.centres_ref, np.float64)
            xy = np.concatenate([m_xy[idx].reshape(-1, 2), centres.reshape(-1, 2)])  # a coverage centre is no match
            self._log_static("world/ref/image/evidence/chosen", rr.Points2D(
                xy + 0.5, colors=COLOURS["chosen"], radii=rr.Radius.ui_points(8.0),
                labels=[str(i) for i in range(len(xy))]))

    @staticmethod
    def _who(event) -> str:
        return "" if event.nerfel is None else f" (Nerfel {event.nerfel})"

    def _scalars(self, prefix: str, values: dict[str, float], names: dict[str, str] | None = None) -> None:
        """``Scalars`` at ``prefix/<name>`` for each finite value; a series' first value
        comes with its static ``SeriesLines`` (legend name: ``names``, else
        ``SERIES_NAMES`` by the path below ``plots/<stage>/``, else ``<name>``)."""
        for name, value in values.items():
            if value is None or not np.isfinite(value):
                continue
            entity = f"{prefix}/{name}"
            if entity not in self._series:
                self._series.add(entity)
                below = entity.split("/", 2)[-1]  # below plots/<stage>/
                label = (names or {}).get(name) or SERIES_NAMES.get(below, name)
                name = f"{self.label}: {label}" if self.label else label
                if self._columns is not None:  # batched: its legend goes with its column (a basin start's
                    self._series_names[entity] = name  # colour is known when it has finished)
                else:
                    colour = {"colors": [self.camera_colour]} if self.parent is not None and below in OVERLAID else {}
                    self._log_static(entity, self.rr.SeriesLines(names=name, **colour))
            if self._columns is None:
                self._log(entity, self.rr.Scalars(float(value)))
            else:  # sent as one column at close (_send_columns), at this step
                steps, vals = self._columns.setdefault((self.entity(entity), self._time[0]), ([], []))
                steps.append(self._time[1])
                vals.append(float(value))

    def _patch_images(self, prefix: str, patches: PatchImages, index: int) -> None:
        rr = self.rr
        self._log(f"{prefix}/observed", rr.Image(to_uint8(patches.observed[index])))
        self._log(f"{prefix}/rendered", rr.Image(to_uint8(patches.rendered[index])))
        self._log(f"{prefix}/residual", rr.Image(residual_colours(patches.residual[index], patches.mask[index],
                                                                     self.residual_range)))
        self._log(f"{prefix}/mask", rr.Image(patches.mask[index].astype(np.uint8) * 255))

    def patch_name(self, p: int, n_patches: int) -> int:
        """The ``nerfels/<i>`` index of the refine stage's patch ``p``: the Nerfel it
        renders when every patch is an inverted Nerfel, else ``p`` itself."""
        return self.inverted[p] if len(self.inverted) == n_patches else p

    def _refine_step(self, s: StepState) -> None:
        rr = self.rr
        base = f"plots/{s.stage}"
        losses = dict(s.losses)
        lam = self.lambda_photo.get(s.stage)
        if lam is not None and losses.get("photometric") is not None:
            losses["lambda_photometric"] = lam * float(losses["photometric"])  # as it enters total
        self._scalars(f"{base}/loss", losses)
        self._scalars(base, {"lr": s.lr})
        T = np.asarray(s.T_query_ref, np.float64)
        if s.patch_losses is not None:
            P = len(s.patch_losses)
            self.n_patches = max(self.n_patches, P)
            nerfels = len(self.inverted) == P  # patch p renders inverted Nerfel patch_name(p)
            names = {str(self.patch_name(p, P)): f"{'nerfel' if nerfels else 'patch'} {self.patch_name(p, P)}"
                     for p in range(P)}
            self._scalars(f"{base}/patch", {str(self.patch_name(p, P)): v for p, v in enumerate(s.patch_losses)},
                          names)
        if s.costs:
            self._scalars(f"{base}/cost", s.costs)
        if s.damping is not None:
            self._scalars(f"{base}/solver", {"log10_damping": float(np.log10(s.damping)),
                                             "accepted": None if s.accepted is None else float(s.accepted)})
        if s.brightness is not None:
            P = len(s.brightness)
            for j, kind in enumerate(("gain", "bias")):
                self._scalars(f"{base}/brightness/{kind}", {str(self.patch_name(p, P)): float(s.brightness[p, j])
                                                            for p in range(P)})
        fb = getattr(s, "frame_brightness", None)
        if fb is not None:  # brightness=frame (one row, "all") or frame-rgb (R, G, B)
            names = ("all",) if len(fb) == 1 else ("R", "G", "B")
            for j, kind in enumerate(("gain", "bias")):
                self._scalars(f"{base}/frame_brightness/{kind}", {n: float(fb[c, j]) for c, n in enumerate(names)})
        px = None if s.reprojection_px is None else np.asarray(s.reprojection_px, np.float64)
        if px is not None and np.isfinite(px).any():
            px = px[np.isfinite(px)]
            self._scalars(f"{base}/reprojection_px", {"mean": float(px.mean()), "median": float(np.median(px)),
                                                      "max": float(px.max())})
        if self.T_query_ref_gt is not None and np.isfinite(T).all():
            t_err, r_err = pose_errors_np(T, self.T_query_ref_gt)
            self._scalars(f"{base}/pose_error", {"t_err_m": float(t_err), "r_err_deg": float(r_err)})
        if s.stage == "refine" and np.isfinite(T).all():
            T_ref_query = invert_pose(T)
            self._log("world/query_est", rr.Transform3D(translation=T_ref_query[:3, 3], mat3x3=T_ref_query[:3, :3]))
            if self._match_points is not None and self.K_query is not None:
                X, xy = self._match_points
                p = transform_points_np(T, X) @ self.K_query.T
                front = p[:, 2] > 1e-9
                proj = p[front, :2] / p[front, 2:]
                strips = np.stack([xy[front], proj], 1) + 0.5  # [M, 2, 2]
                self._log("world/query_est/image/reprojection", rr.LineStrips2D(strips, colors=(255, 60, 60)))
            if self._inliers is not None and self.K_query is not None and len(self._inliers[0]):
                from nerfels_viz.evidence import COLOURS

                X, xy = self._inliers
                p = transform_points_np(T, X) @ self.K_query.T
                front = p[:, 2] > 1e-9
                proj = p[front, :2] / p[front, 2:]
                self._log("world/query_est/image/evidence/residuals",
                          rr.LineStrips2D(np.stack([xy[front], proj], 1) + 0.5, colors=COLOURS["inlier"]))
        if s.patches is not None:
            P = s.patches.mask.shape[0]
            for p in range(P):
                self._patch_images(f"nerfels/{self.patch_name(p, P)}", s.patches, p)

    def _inversion_step(self, s: StepState) -> None:
        rr = self.rr
        i = -1 if s.nerfel is None else int(s.nerfel)
        self.nerfels_seen.add(i)
        base = f"plots/inversion/{i}"
        self._scalars(base, s.losses)
        per = s.patch_losses
        if per is not None:
            self._scalars(f"{base}/hypothesis", {str(h): v for h, v in enumerate(per)},
                          {str(h): f"hypothesis {h}" for h in range(len(per))})
        T = np.asarray(s.T_query_ref, np.float64).reshape(-1, 4, 4)  # [H, 4, 4] T_ref_nerfel hypotheses
        self._log(f"world/nerfels/{i}/hypotheses", rr.Points3D(T[:, :3, 3], colors=(255, 200, 0),
                                                                   radii=rr.Radius.ui_points(4.0)))
        if s.patches is not None:
            best = 0
            if per is not None and np.isfinite(per).any():
                best = int(np.nanargmin(per))
            self._patch_images(f"nerfels/{i}/inversion", s.patches, best)

    def _nerfel_sphere(self, i: int, T_ref_nerfel: np.ndarray) -> None:
        rr = self.rr
        self.nerfels_seen.add(i)
        if f"world/nerfels/{i}" in self._static:  # static once: a Nerfel inverted again keeps its first pose
            return
        T = T_ref_nerfel.reshape(4, 4)
        if self.nerfel_radius is not None:
            from scipy.spatial.transform import Rotation

            q = Rotation.from_matrix(T[:3, :3]).as_quat()  # xyzw, rerun's order
            self._log_static(f"world/nerfels/{i}", rr.Ellipsoids3D(
                centers=[T[:3, 3]], half_sizes=[[self.nerfel_radius] * 3], quaternions=[q], colors=(255, 200, 0),
                labels=[str(i)], fill_mode=rr.components.FillMode.MajorWireframe))
        else:
            self._log_static(f"world/nerfels/{i}", rr.Points3D([T[:3, 3]], colors=(255, 200, 0), labels=[str(i)],
                                                               radii=rr.Radius.ui_points(6.0)))
        self.nerfels_seen.add(i)

    def log_information(self, step: int, si, k_sigma: float = 3.0) -> None:
        """Log where the pose information is at refine step ``step`` (a
        ``nerfels_viz.information.StepInformation`` at that step's pose), on
        ``refine_step``: each patch's pull (``world/query_est/image/pull``, ``Arrows2D``
        from the anchor, lengthened by the gain ``pull_image`` picks, labelled), the
        ``k_sigma`` ellipsoids of the query camera centre per term
        (``world/information/<term>``, ``Ellipsoids3D``), the cost slices as line plots
        (``information/slices/<axis>``: ``LineStrips2D`` per term and per mark on a
        100 x 100 canvas, the offsets' ends labelled) and the answer in words
        (``information/summary`` and the ``log``)."""
        from scipy.spatial.transform import Rotation

        from nerfels_viz.information import (PATCH_COLOURS, TERM_COLOURS, TERMS, normalised, pull_image, summary)

        rr = self.rr
        self.rec.reset_time()
        self.rec.set_time(timeline("refine"), sequence=int(step))
        if si.uv is not None and len(si.uv):
            width = self.ref_size[0] if self.ref_size else 340
            _, gain = pull_image(np.zeros((2, width, 3), np.uint8), si.uv, si.pull, width)
            P = len(si.uv)
            self._log("world/query_est/image/pull", rr.Arrows2D(
                origins=np.asarray(si.uv) + 0.5, vectors=gain * np.nan_to_num(np.asarray(si.pull)),
                colors=[PATCH_COLOURS[p % len(PATCH_COLOURS)] for p in range(P)],
                labels=[f"{p}: {np.hypot(*np.nan_to_num(si.pull[p])):.2g} px (x{gain:.3g})" for p in range(P)],
                radii=rr.Radius.ui_points(2.0)))
        for term in TERMS:
            e = si.ellipsoids.get(term)
            if e is None:
                self._log(f"world/information/{term}", rr.Clear(recursive=False))
                continue
            half, R = e
            self._log(f"world/information/{term}", rr.Ellipsoids3D(
                centers=[si.centre], half_sizes=[k_sigma * half], quaternions=[Rotation.from_matrix(R).as_quat()],
                colors=TERM_COLOURS[term], labels=[f"{term} {k_sigma:g} sigma"],
                fill_mode=rr.components.FillMode.MajorWireframe))
        if si.slices:
            marks = {"gt": (60, 200, 60), "pnp": (200, 60, 200), "current": (255, 140, 0)}
            for j, axis in enumerate(("rx", "ry", "rz", "tx", "ty", "tz")):
                x = np.asarray(si.offsets_r_deg if j < 3 else si.offsets_t_m, np.float64)
                u = 100 * (x - x[0]) / (x[-1] - x[0])
                strips, colours, labels = [], [], []
                for term in ("reprojection", "photometric", "total"):
                    if term in si.slices:
                        y = normalised(si.slices[term][j])
                        ok = np.isfinite(y)
                        strips.append(np.stack([u[ok], 100 * (1 - y[ok])], -1))
                        colours.append(TERM_COLOURS[term])
                        labels.append(term)
                for name, c in marks.items():
                    if name in si.marks:
                        um = 100 * (float(si.marks[name][j]) - x[0]) / (x[-1] - x[0])
                        strips.append(np.array([[um, -4.0], [um, 104.0]]))
                        colours.append(c)
                        labels.append({"gt": "truth", "pnp": "PnP", "current": "this step"}[name])
                unit = "deg" if j < 3 else "m"
                # the legend as labelled points under the plot (a strip's own label sits on its middle)
                key = [[0, 108], [100, 108]] + [[50 * (n % 3), 118 + 10 * (n // 3)] for n in range(len(labels))]
                self._log(f"information/slices/{axis}", rr.LineStrips2D(strips, colors=colours, labels=labels,
                                                                         show_labels=False,
                                                                         radii=rr.Radius.ui_points(1.5)),
                          rr.Points2D(key, labels=[f"{x[0]:.3g} {unit}", f"{x[-1]:.3g} {unit}"] + labels,
                                      colors=[(200, 200, 200)] * 2 + colours, show_labels=True,
                                      radii=rr.Radius.ui_points(3.0)))
        words = summary(si)
        self._log("information/summary", rr.TextLog(f"refine step {step}: {words}", level="INFO"))
        self._log("log", rr.TextLog(f"information at refine step {step}: {words}", level="INFO"))
        self.information_steps.append(int(step))
        self.rec.reset_time()

    # -- blueprint and file -----------------------------------------------------------

    def _has_series(self, prefix: str) -> bool:
        """Whether any series was logged below ``prefix`` (an entity path without ``/``)."""
        return any(e.startswith(prefix + "/") or e == prefix for e in self._series)

    def _refine_plots(self, stage: str = "refine", prefix: str = "") -> list:
        """One ``TimeSeriesView`` per quantity of ``plots/<stage>`` that was logged (a
        view's contents are one unit, so no series flattens another), each named
        ``prefix`` + its title."""
        import rerun.blueprint as rrb

        base = "/" + self.entity(f"plots/{stage}")
        legend = rrb.PlotLegend(corner=rrb.Corner2D.RightTop)
        specs = [  # (subtree, name, contents)
            ("loss", "loss terms", ["+ $origin/**", "- $origin/photometric"]),
            ("patch", "photometric per Nerfel" if self.inverted else "photometric per patch",
             ["+ $origin/**", f"+ {base}/loss/photometric"]),
            ("reprojection_px", "reprojection px", ["+ $origin/**"]),
            ("pose_error/t_err_m", "t error (m)", ["+ $origin"]),
            ("pose_error/r_err_deg", "R error (deg)", ["+ $origin"]),
            ("lr", "learning rate", ["+ $origin"]),
            ("cost", "costs after weighting", ["+ $origin/**"]),
            ("solver/log10_damping", "LM damping (log10)", ["+ $origin"]),
            ("solver/accepted", "LM step accepted", ["+ $origin"]),
            ("brightness/gain", "brightness gain per patch", ["+ $origin/**"]),
            ("brightness/bias", "brightness bias per patch", ["+ $origin/**"]),
            ("frame_brightness/gain", "shared brightness gain", ["+ $origin/**"]),
            ("frame_brightness/bias", "shared brightness bias", ["+ $origin/**"]),
        ]
        return [rrb.TimeSeriesView(origin=f"{base}/{sub}", contents=contents, name=prefix + name, plot_legend=legend)
                for sub, name, contents in specs if self._has_series(f"plots/{stage}/{sub}")]

    def _patch_rows(self) -> list:
        """The first ``blueprint_patches`` patches as rows of observed / rendered /
        residual / mask views."""
        import rerun.blueprint as rrb

        names = [self.patch_name(p, self.n_patches) for p in range(self.n_patches)] or sorted(self.nerfels_seen)
        # short titles: four views share a narrow column
        kinds = {"observed": "obs", "rendered": "ren", "residual": "res", "mask": "mask"}
        return [rrb.Horizontal(*(rrb.Spatial2DView(origin=self.entity(f"nerfels/{p}/{kind}"), name=f"{p} {short}")
                                 for kind, short in kinds.items()))
                for p in names[: self.blueprint_patches]]

    def _information_views(self):
        """The "information" column (``log_information``): the query image with the pulls,
        the six cost slices, the words; None when nothing was logged."""
        import rerun.blueprint as rrb

        if not self.information_steps:
            return None
        slices = [rrb.Spatial2DView(origin=self.entity(f"information/slices/{a}"), name=f"{a} ({u})")
                  for a, u in zip(("rx", "ry", "rz", "tx", "ty", "tz"), ("deg",) * 3 + ("m",) * 3)]
        return rrb.Vertical(rrb.Spatial2DView(origin=self.entity("world/query_est/image"), name="query: patch pulls"),
                            rrb.Grid(*slices, grid_columns=3, name="cost slices"),
                            rrb.TextLogView(origin=self.entity("information"), name="information"),
                            row_shares=[3, 3, 1], name="information")

    def blueprint(self):
        """The view layout (module docstring): the 3D scene over the stage log; the refine
        plots in a grid over the inversion plots (a tab per Nerfel) and the t-SNE; the
        first ``blueprint_patches`` patches as rows of observed / rendered / residual /
        mask."""
        import rerun.blueprint as rrb

        left = rrb.Vertical(rrb.Spatial3DView(origin="world", name="scene"),
                            rrb.TextLogView(origin="log", name="stages"), row_shares=[4, 1])
        columns, shares = [left], [5.0]
        middle = []
        refine = self._refine_plots()
        if refine:
            middle.append(rrb.Grid(*refine, grid_columns=2, name="refine"))
        # the t-SNE (static) first: the inversion plots are empty on the refine_step timeline
        tabs = [rrb.Spatial2DView(origin="codes/tsne", name="codes t-SNE")] if self.has_codes else []
        tabs += [rrb.TimeSeriesView(origin=f"plots/inversion/{i}", name=f"inversion {i}",
                                    plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightTop))
                 for i in sorted(self.nerfels_seen)[: self.blueprint_patches]]
        if tabs:
            middle.append(rrb.Tabs(*tabs, active_tab=0))
        if middle:
            columns.append(rrb.Vertical(*middle, row_shares=[3, 1.2] if len(middle) == 2 else None))
            shares.append(4.0)
        rows = self._patch_rows()
        if rows:
            columns.append(rrb.Vertical(*rows))
            shares.append(3.8)
        info = self._information_views()
        if info is not None:
            columns.append(info)
            shares.append(4.0)
        shares[0] = 4.2 if rows else shares[0]
        return rrb.Blueprint(rrb.Horizontal(*columns, column_shares=shares), collapse_panels=False)

    def close(self, layout=None) -> Path:
        """Send the blueprint (``layout()`` when given, else ``blueprint()``), flush, and
        move the recording to ``path``; returns it.  A run of a ``CompareSink`` only stops
        taking events (the compare sink owns the file)."""
        if self._closed:
            return self.path
        self._closed = True
        if self.parent is not None:
            self._send_columns()
            return self.path
        from nerfels.errors import NerfelsError

        try:
            self._send_columns()
            self._check_room()  # room for the blueprint and rerun's footer
            self.rec.send_blueprint((layout or self.blueprint)(), make_active=True, make_default=True)
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT)
            self.rec.disconnect()  # closes the file (writes rerun's footer)
            # rerun's writer can meet the full disk inside flush / disconnect and say so
            # only in its log: the file is then cut where the disk filled (free ~0), and
            # must not replace a good one
            self._check_room()
        except RuntimeError as exc:  # rerun's file writer died (a full or vanished disk), or timed out
            raise self._write_failed(exc) from None
        except NerfelsError:  # _check_room: no room, already given up (never disconnected)
            raise
        except BaseException:
            self._discard()
            raise
        os.replace(self.tmp_path, self.path)
        self._tmp_left.detach()  # published: no temporary left to remove
        return self.path

    def _write_failed(self, exc: BaseException) -> Exception:
        """The one-line error of a recording rerun could not write (the temporary file
        removed first, ``path`` left as it was)."""
        import shutil

        from nerfels.errors import NerfelsError

        try:
            full = shutil.disk_usage(self.tmp_path.parent).free < (4 << 20)  # measured before the unlink frees it
        except OSError:
            full = False
        self._give_up()
        return NerfelsError(f"{self.path}: the recording could not be written ({exc})"
                            + ("; the disk is full" if full else ""))

    def _send_columns(self) -> None:
        """Send the series kept by ``batch_scalars``, one column each, with their legends
        (in ``series_colour`` when it is set)."""
        rr = self.rr
        colour = {} if self.series_colour is None else {"colors": [self.series_colour]}
        for entity, name in self._series_names.items():
            self._log_static(entity, rr.SeriesLines(names=name, **colour))
        self._series_names = {}
        for (entity, tl), (steps, values) in (self._columns or {}).items():
            self.rec.send_columns(entity, indexes=[rr.TimeColumn(tl, sequence=steps)],
                                  columns=rr.Scalars.columns(scalars=values))
        self._columns = None if self._columns is None else {}

    def abort(self) -> None:
        """Stop recording and delete the temporary file; ``path`` is left as it was."""
        if self._closed:
            return
        self._closed = True
        self._columns = None if self._columns is None else {}  # dropped, never sent
        if self.parent is not None:
            return
        self._discard()

    def _discard(self) -> None:
        """Stop the stream and delete the temporary file."""
        try:
            self.rec.disconnect()
        finally:
            self.tmp_path.unlink(missing_ok=True)

    def _give_up(self) -> None:
        """After a write failure (a full disk): delete the temporary file and leave the
        stream as it is.  rerun's file writer that meets a full disk can wedge (rerun
        0.41, reproduced on a tmpfs: ``flush`` times out, and ``disconnect`` and the
        interpreter's exit then wait for it forever), so the stream is never flushed or
        disconnected again, rerun's at-exit flush is unregistered, the stream is kept
        alive for the rest of the process (``_abandon``: its ``__del__`` would disconnect
        it, at the interpreter's exit or whenever it is collected, and wait forever) and
        ``nerfels``' console script ends without the interpreter's finalisation
        (``skip_finalisation``).  A library caller's process then exits as it would have,
        its own exit status kept."""
        from nerfels.cli import skip_finalisation

        self._closed = True
        self.tmp_path.unlink(missing_ok=True)
        self.rr.unregister_shutdown()
        _abandon(self.rec)
        skip_finalisation()


def _unlink_left(path: Path) -> None:
    """A recording's temporary file removed, if it is still there (``RerunSink``'s finaliser)."""
    path.unlink(missing_ok=True)


_ABANDONED: set[int] = set()  # ids of the recording streams _abandon has kept alive


def _abandon(rec: Any) -> None:
    """Keep a wedged ``rr.RecordingStream`` alive until the process ends, never collected.

    Its ``__del__`` (a collection of the last reference, or the interpreter's finalisation
    clearing the modules) disconnects it, which waits on the wedged writer forever; once
    it is collected its native stream is an orphan that the next ``RecordingStream`` to be
    collected disconnects, with the same wait.  So one reference is taken that nothing
    drops (``Py_IncRef``): neither runs, and the writer's thread ends with the process.
    Once per stream (a compare or basin recording's runs share their owner's)."""
    import ctypes

    if id(rec) in _ABANDONED:
        return
    _ABANDONED.add(id(rec))
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(rec))


RUN_COLOURS = ((228, 26, 28), (0, 170, 190), (130, 70, 210), (150, 95, 40), (255, 110, 180), (20, 40, 150),
               (110, 130, 0), (90, 90, 90), (0, 120, 80), (180, 0, 90))
"""The colour of each run of a ``CompareSink``, in order: its estimated camera and its
curves in the plots of all runs (the viewer's Compare palette,
``viser_app.compare.RUN_COLOURS``: distinct from each other and from the cameras' key)."""
OVERLAID = ("loss/total", "pose_error/t_err_m", "pose_error/r_err_deg")
"""The series a ``CompareSink`` overlays for all runs (below ``plots/<stage>/``): drawn in
the run's colour."""
COMPARE_PATCH_ROWS = 3  # patch rows per run in a compare recording's blueprint


class _MultiRunRecording(_Recording):
    """A recording of several runs: ``main`` (the owning ``RerunSink``, shared scene) and
    ``runs`` (one sink per run under its own entity root); the subclass's ``blueprint``
    property lays them out."""

    main: RerunSink
    runs: dict[str, RerunSink]

    def close(self) -> Path:
        """Send the blueprint (``blueprint``) and move the recording to ``path``."""
        for sink in self.runs.values():
            sink.close()
        return self.main.close(layout=self.blueprint)

    def abort(self) -> None:
        """Discard the recording; ``path`` is left as it was."""
        for sink in self.runs.values():
            sink.abort()
        self.main.abort()


class CompareSink(_MultiRunRecording):
    """One recording of several runs of one pair, side by side.

    The shared scene (``world/points``, ``world/ref``, ``world/query_gt``, the reference
    keypoints) is logged once by an owning ``RerunSink``; run ``name``'s own entities
    (its ``world/query_init``, ``world/query_est``, ``world/nerfels``, ``nerfels/``,
    ``plots/``, ``codes/``, ``log``) go under ``runs/<name>/`` (``RerunSink.entity``), on
    the same ``refine_step`` / ``inversion_step`` timelines, its camera in its own colour
    (``RUN_COLOURS``) and its series' legends prefixed with its name.  ``close`` sends a
    blueprint with the 3D scene of all runs, their stage logs and the loss and pose error
    of all runs overlaid in the first column (each run's curve in its colour), then one
    column per run under a tab named by its method (its refine plots, each titled
    ``<method>: ...``, over its first ``COMPARE_PATCH_ROWS`` patch rows, the plots
    given most of the height), and moves the file into place as ``RerunSink.close`` does::

        with CompareSink("cmp.rrd", ["nerfels", "planar"]) as sink:
            sink.log_scene(ref, query, T_query_ref_gt=T_gt, matches=matches)
            for name, method in methods.items():
                method.estimate(ref, query, observers=[sink.run(name)])
    """

    def __init__(self, path: str | Path, names: list[str], **kwargs: Any):
        if not names or len(set(names)) != len(names):
            raise ValueError(f"CompareSink needs distinct run names, got {names}")
        bad = [n for n in names if not n or "/" in n]
        if bad:
            raise ValueError(f"run names must be non-empty and without '/', got {bad}")
        self.main = RerunSink(path, **kwargs)
        self.path = self.main.path
        self.runs = {n: RerunSink(path, parent=self.main, root=f"runs/{n}", label=n,
                                  camera_colour=RUN_COLOURS[k % len(RUN_COLOURS)],
                                  **{k2: v for k2, v in kwargs.items() if k2 not in ("application_id", "recording_id")})
                     for k, n in enumerate(names)}

    def run(self, name: str) -> RerunSink:
        """The observer of run ``name`` (its entities under ``runs/<name>/``)."""
        return self.runs[name]

    def log_scene(self, ref: Frame, query: Frame, T_query_ref_gt: np.ndarray | None = None,  # [4, 4]
                  matches: Any = None, nerfel_radius: dict[str, float | None] | None = None) -> None:
        """The shared scene once, then each run's part (``RerunSink.log_run_scene``);
        ``nerfel_radius`` maps a run to its Nerfel radius (metres)."""
        self.main.log_shared_scene(ref, query, T_query_ref_gt, matches)
        for name, sink in self.runs.items():
            sink.log_run_scene(ref, query, T_query_ref_gt, matches, (nerfel_radius or {}).get(name))

    @property
    def steps(self) -> dict[str, dict[str, int]]:
        """Steps logged per run and stage."""
        return {n: dict(s.steps) for n, s in self.runs.items()}

    def blueprint(self):
        """The side-by-side layout (class docstring)."""
        import rerun.blueprint as rrb

        legend = rrb.PlotLegend(corner=rrb.Corner2D.RightTop)
        names = list(self.runs)
        overlays = [rrb.TimeSeriesView(origin="/", name=f"{title}, all runs", plot_legend=legend,
                                       contents=[f"+ /runs/{n}/plots/refine/{sub}" for n in names])
                    for sub, title in (("loss/total", "total loss"), ("pose_error/t_err_m", "t error (m)"),
                                       ("pose_error/r_err_deg", "R error (deg)"))
                    if any(s._has_series(f"plots/refine/{sub}") for s in self.runs.values())]
        scene = rrb.Spatial3DView(origin="/", name="scene", contents=["+ /world/**"] + [f"+ /runs/{n}/world/**"
                                                                                       for n in names])
        log = rrb.TextLogView(origin="/", name="stages", contents=[f"+ /runs/{n}/log" for n in names])
        columns = [rrb.Vertical(scene, log, *overlays, row_shares=[4, 1] + [1.5] * len(overlays))]
        for n, sink in self.runs.items():
            parts, shares = [], []
            plots = sink._refine_plots(prefix=f"{n}: ")
            if plots:
                # the plots get most of the column's height: with the patch rows at equal
                # shares they were squeezed to their title bars
                parts.append(rrb.Grid(*plots, grid_columns=2, name=f"{n} refine"))
                shares.append(2.0 * ((len(plots) + 1) // 2))
            rows = sink._patch_rows()[:COMPARE_PATCH_ROWS]
            parts += rows
            shares += [1.0] * len(rows)
            if parts:  # a one-tab Tabs container: its tab names the run's column
                columns.append(rrb.Tabs(rrb.Vertical(*parts, row_shares=shares, name=n), name=n))
        return rrb.Blueprint(rrb.Horizontal(*columns), collapse_panels=False)


CONVERGED_COLOURS = {True: (40, 220, 90), False: (230, 50, 50)}
"""A basin start's final camera: converged (green) or not (red)."""


def basin_root(i_t: int, i_r: int, k: int) -> str:
    """The entity subtree of start ``k`` of basin cell ``(i_t, i_r)``: ``basin/t<i_t>_r<i_r>/k<k>``."""
    return f"basin/t{int(i_t)}_r{int(i_r)}/k{int(k)}"


class BasinSink(_MultiRunRecording):
    """One recording of a convergence-basin grid (``nerfels basin --record``).

    The shared scene (``world/points``, ``world/ref``, ``world/query_gt``, the reference
    keypoints) and the grid's centre, the start every perturbation moves (``world/query_start``,
    static: PnP's pose, the truth or a start file's, as ``nerfels basin --start`` chose), are
    logged once by an owning ``RerunSink``.  Start ``k`` of cell ``(i_t, i_r)`` is a run
    under ``basin/t<i_t>_r<i_r>/k<k>/`` (``basin_root``; ``start`` gives its observer):
    its start camera ``world/query_init`` (the perturbed pose, logged before it solves),
    its estimated camera ``world/query_est`` and its curves ``plots/refine/...`` (loss
    terms, pose error, ...) on the shared ``refine_step`` timeline, every start from step
    0, its stage log ``log``; when it ends (``finish``), ``world/query_final``: its
    ``basin.json`` record as ``AnyValues`` (``t_err_m``, ``r_err_deg``, ``converged``,
    ``status``, ``reason``, ``seconds``, ``t_init_m``, ``r_init_deg``) with, for a finite
    final pose, that pose and its frustum, green when it converged, red when not
    (``CONVERGED_COLOURS``).  ``basin/map`` (static) is the heat map of the document
    given to ``log_map`` (``nerfels.eval.basin.basin_image``).

    No patch images, no query image per start and no reprojection lines: a 5 x 5 x 3 grid
    is 75 runs of a few hundred steps, and those would make the file gigabytes.  The
    blueprint shows the 3D scene of every start over the stage log, then the map over
    the translation error, rotation error and total loss of every start overlaid::

        with BasinSink("basin.rrd") as sink:
            sink.log_scene(ref, query, T_query_ref_gt=T_gt, T_query_ref_start=T_start)
            for record in solve_starts(starts, lambda s: method_at(s).estimate(
                    ref, query, observers=[sink.start(s)]), T_gt, config):
                sink.finish(record)
            sink.log_map(basin_document(...))
    """

    def __init__(self, path: str | Path, **kwargs: Any):
        self.main = RerunSink(path, patches=False, **kwargs)
        self.path = self.main.path
        self.runs: dict[str, RerunSink] = {}  # basin_root -> its run's sink, in start order
        self._scene: tuple | None = None  # (ref, query, T_query_ref_gt, nerfel_radius) for every start

    def log_scene(self, ref: Frame, query: Frame, T_query_ref_gt: np.ndarray | None = None,  # [4, 4]
                  T_query_ref_start: np.ndarray | None = None,  # [4, 4] the grid's centre
                  matches: Any = None, nerfel_radius: float | None = None) -> None:
        """The shared scene once (``RerunSink.log_shared_scene``) and the grid's centre
        ``world/query_start`` (recordings before session 11 named it ``world/query_pnp``,
        whatever the start); every start's run gets ``T_query_ref_gt`` (its pose error
        curves) and ``nerfel_radius``."""
        self.main.log_shared_scene(ref, query, T_query_ref_gt, matches)
        if T_query_ref_start is not None:
            T_ref_query = invert_pose(np.asarray(T_query_ref_start, np.float64))
            self.main._camera("world/query_start", query, T_ref_query, False, (240, 240, 240))
        self._scene = (ref, query, T_query_ref_gt, nerfel_radius)

    def start(self, start) -> RerunSink:
        """The observer of one start (a ``nerfels.eval.basin.BasinStart``): a run under its
        ``basin_root``, its start camera logged."""
        if self._scene is None:
            raise RuntimeError("BasinSink.start before log_scene")
        root = basin_root(start.i_t, start.i_r, start.k)
        if root in self.runs:
            raise RuntimeError(f"BasinSink: start {root} logged twice")
        ref, query, T_gt, radius = self._scene
        sink = RerunSink(self.path, parent=self.main, root=root, patches=False, matches=False, batch_scalars=True,
                         label=f"t {100 * start.t_init_m:.3g} cm, r {start.r_init_deg:.3g} deg, #{start.k}")
        sink.log_run_scene(ref, query, T_gt, None, radius, image=False)
        sink.log_start_camera(start.T_query_ref_init, (query.width, query.height))
        self.runs[root] = sink
        return sink

    def finish(self, record: dict) -> None:
        """Log a finished start's ``basin.json`` record (``nerfels.eval.basin.run_record``)
        as its ``world/query_final`` (class docstring); its run takes no more events."""
        rr = self.main.rr
        sink = self.runs[basin_root(*record["cell"], record["k"])]
        values = {k: record[k] for k in ("t_init_m", "r_init_deg", "t_err_m", "r_err_deg", "converged", "status",
                                         "reason", "seconds") if record.get(k) is not None}
        parts = [rr.AnyValues(**values)]
        T = None if record.get("T_query_ref") is None else np.asarray(record["T_query_ref"], np.float64)
        if T is not None and np.isfinite(T).all():
            T_ref_query = invert_pose(T)
            parts.append(rr.Transform3D(translation=T_ref_query[:3, 3], mat3x3=T_ref_query[:3, :3]))
        sink._log_static("world/query_final", *parts)
        # the verdict of the start in words: a run can end "ok" far from the truth
        t_err, r_err = record.get("t_err_m"), record.get("r_err_deg")
        where = "" if t_err is None else f" at {100 * t_err:.2f} cm, {r_err:.3f} deg from the ground truth"
        verdict = "converged" if record.get("converged") else ("failed" if record.get("status") != "ok" else "diverged")
        sink._log("log", rr.TextLog(
            f"start cell {tuple(record['cell'])} k {record['k']} ({100 * record['t_init_m']:.3g} cm, "
            f"{record['r_init_deg']:.3g} deg): {verdict}{where} (solver status {record.get('status')})"
            + (f": {record['reason']}" if record.get("reason") else ""),
            level="INFO" if record.get("converged") else "WARN"))
        if len(parts) == 2:  # a frustum only where there is a pose to place it at
            query = self._scene[1]
            K = np.asarray(query.K, np.float64).copy()
            K[:2, 2] += 0.5
            sink._log_static("world/query_final/image", rr.Pinhole(
                image_from_camera=K, resolution=[query.width, query.height], camera_xyz=rr.ViewCoordinates.RDF,
                color=CONVERGED_COLOURS[bool(record["converged"])], image_plane_distance=0.15))
        sink.series_colour = CONVERGED_COLOURS[bool(record.get("converged"))]  # its curves: green or red
        sink.close()

    def log_map(self, doc: dict) -> None:
        """``basin/map`` (static, once): the heat map of ``doc`` (a ``basin_document``)."""
        from nerfels.eval.basin import basin_image

        self.main._log_static("basin/map", self.main.rr.Image(basin_image(doc)))

    def blueprint(self):
        """The layout (class docstring)."""
        import rerun.blueprint as rrb

        legend = rrb.PlotLegend(corner=rrb.Corner2D.RightTop)
        scene = rrb.Spatial3DView(origin="/", name="scene", contents=["+ /world/**", "+ /basin/**", "- /basin/map"])
        log = rrb.TextLogView(origin="/", name="stages", contents=["+ /basin/**"])
        right = [rrb.Spatial2DView(origin="basin/map", name="share converged")]
        right += [rrb.TimeSeriesView(origin="/", name=f"{title}, every start", plot_legend=legend,
                                     contents=[f"+ /{root}/plots/refine/{sub}" for root in self.runs])
                  for sub, title in (("pose_error/t_err_m", "t error (m)"), ("pose_error/r_err_deg", "R error (deg)"),
                                     ("loss/total", "total loss"))
                  if any(s._has_series(f"plots/refine/{sub}") for s in self.runs.values())]
        # the map gets most of its column: at a third of it its labels were too small to read
        return rrb.Blueprint(rrb.Horizontal(rrb.Vertical(scene, log, row_shares=[4, 1]),
                                            rrb.Vertical(*right, row_shares=[6] + [1.5] * (len(right) - 1)),
                                            column_shares=[1, 1.2]),
                             collapse_panels=False)


def replay(events, sink: RerunSink) -> int:
    """Feed recorded events (``Recorder.events``) to ``sink``; the number fed."""
    n = 0
    for event in events:
        sink.on_event(event)
        n += 1
    return n


__all__ = ["RerunSink", "CompareSink", "BasinSink", "basin_root", "RUN_COLOURS", "CONVERGED_COLOURS", "replay", "residual_colours", "depth_points", "timeline", "TIMELINES", "ENTITY_TREE",
           "APPLICATION_ID", "to_uint8"]
