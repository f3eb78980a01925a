"""Observer events: the only channel through which a solver's progress leaves the solver.

Every iterative stage (the joint PnP + photometric refinement ``refine`` of
``nerfels.solve.joint``, Adam or Levenberg-Marquardt; the Nerfel inversion ``inversion``,
one stage per Nerfel; the ``inerf``, ``dense`` and ``direct`` methods' own loops; a patch
source's own per-pair fitting) takes a sequence of observers and calls
``observer.on_event(event)`` with three kinds of typed, frozen, CPU-side (numpy,
detached from autograd) events:

``StageStart`` -- once, before the first step:
    ``stage`` (str, e.g. ``"refine"``), ``nerfel`` (int or None: which Nerfel a
    per-Nerfel stage works on), ``config`` (JSON-ready dict: the stage's frozen
    config), ``T_query_ref`` (``[..., 4, 4]`` float64, the initial pose(s)),
    ``info`` (JSON-ready dict: problem sizes such as ``n_points``, ``n_patches``,
    ``patch_shape``, ``image_size``, the patch model's name).

``StepState`` -- every ``emit_every`` steps, and always at the final step:
    ``stage``, ``nerfel``, ``step`` (int, 0 = the initial pose; step ``k`` is the
    state *before* update ``k``; the last step ``iters`` is the final pose),
    ``T_query_ref`` (``[..., 4, 4]``), ``losses`` (dict of floats, each term
    separately: ``reprojection`` in px^2 summed over keypoints, ``photometric`` the
    mean squared colour error (unweighted), ``total`` = reprojection +
    lambda_photo x photometric), ``lr`` (the learning rate of the update that follows
    this state; for the final step, the rate of the last update),
    ``reprojection_px`` (``[M]`` float64 pixel distance per keypoint, or None for
    stages without keypoints), ``patch_losses`` (``[P]`` float64 mean squared colour
    error per patch/Nerfel, NaN where its mask is empty), ``patch_counts`` (``[P]``
    int64 mask pixels per patch), ``damping`` / ``accepted`` (Levenberg-Marquardt
    only), ``level`` (coarse-to-fine runs only: the index into the stage config's
    ``blur_sigmas`` of the blur the step's loss was evaluated at), ``costs`` (the joint
    refinement: ``{"reprojection", "photometric"}``, the two terms of ``total`` after
    the weighting, i.e. under ``weighting=noise`` divided by the noise scales; they sum
    to ``total``), ``brightness`` (``[P, 2]`` float64 per-patch gain and bias of the
    affine brightness, ``affine_brightness=True`` or ``brightness=patch`` only), ``frame_brightness`` (``[C, 2]``
    float64: the gain and bias shared by every patch under ``brightness=frame``, C = 1,
    or per channel under ``frame-rgb``, C = 3), and the heavy fields,
    present only for observers that asked for them through their ``wants`` set (else
    None):

    - ``patches`` (``"patches"``): a ``PatchImages`` with, per patch ``p`` and patch
      sample ``(i, j)`` of the patch's ``h x w`` layout, ``uv [P, h, w, 2]`` the query
      pixel of the sample, ``rendered [P, h, w, 3]`` the patch model's colours,
      ``observed [P, h, w, 3]`` the query image sampled bilinearly at ``uv``,
      ``residual [P, h, w, 3]`` = rendered - observed (0 outside the mask) and
      ``mask [P, h, w]`` (bool) the samples that enter the loss.  Colours in [0, 1].
    - ``codes`` (``"codes"``): ``[P, D]`` float the current latent codes of patch
      models that have them (Nerfels); None for models without codes.

``StageEnd`` -- once, after the last step:
    ``stage``, ``nerfel``, ``T_query_ref`` (the returned pose(s)), ``seconds``
    (wall time of the stage), ``result`` (JSON-ready dict: ``status`` ``"ok"`` or
    ``"fallback"``, ``message``, ``iterations``, ``best_step``, ``loss_initial``,
    ``loss_final``, ...).

Two more events go only to observers that want ``"matches"`` (the whole event is the
heavy field; an observer without it never sees them):

``PnPMatches`` -- once per pair, after the PnP stage of a method built on PnP (the
``pnp`` method too), also when PnP failed:
    ``stage`` (``"pnp"``), ``kp_ref`` / ``kp_query`` (``[N_r, 2]`` / ``[N_q, 2]`` every
    detected keypoint), ``xy_ref`` / ``xy_query`` (``[M, 2]`` the tentative matches'
    pixels), ``valid`` (``[M]`` bool: the reference keypoint has a lifted depth),
    ``inliers`` (``[M]`` bool: PnP inliers), ``points_ref`` (``[M, 3]`` lifted
    reference-camera points, NaN where not valid), ``K_query`` (``[3, 3]``),
    ``T_query_ref`` (``[4, 4]`` PnP's pose, NaN when it failed), ``result``
    (JSON-ready: ``status``, ``reason``, ``n_matches``, ``n_inliers``, ``n_valid_depth``,
    ``seconds`` ``{"features", "pnp"}``; both 0.0 when a ``PnPMemo`` reused them).

``Selection`` -- once, when a refining method has chosen its patches' keypoints:
    ``stage`` (``"select"``), ``selected`` (``[K]`` int64 indices into the
    ``PnPMatches`` rows, best first: Nerfel / patch ``i`` of the later stages is
    keypoint ``selected[i]``), ``grid`` (``(columns, rows)``), ``n_select``,
    ``usable`` (``[M]`` bool: the matches the selection could pick).

An observer is any object with ``on_event(event)`` and, optionally, ``wants``
(a frozenset drawn from ``HEAVY_FIELDS``; absent = nothing heavy).  Building the
events costs nothing when no observer is attached (``Emitter.active`` is False and
the solver skips every conversion), and the heavy fields are copied out of the
forward pass the solver computes anyway, so asking for them never triggers an extra
rendering.

``Recorder`` keeps every event in memory and saves them to one ``.npz`` file (arrays
as npz entries, everything else as a JSON string entry), loadable with
``allow_pickle=False``, so a run can be replayed without re-solving::

    rec = Recorder(wants={"patches"})
    refine_pose(..., observers=[rec])
    rec.save("run.npz")
    again = Recorder.load("run.npz")
    again.history("refine", "total")   # [n_steps] float64, as emitted
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Protocol, Sequence, runtime_checkable

import numpy as np

from nerfels.atomic import atomic_write
from nerfels.errors import NUMPY_FILE_ERRORS, DatasetError
from nerfels.jsonio import dumps, jsonable, unjson_nonfinite

HEAVY_FIELDS = frozenset({"patches", "codes", "matches"})
"""Names an observer may put in its ``wants`` set."""

_FORMAT = "nerfels-events-v1"


def _frozen_array(a: Any, dtype=None) -> np.ndarray:
    """A read-only numpy copy (events must not change under an observer's feet)."""
    out = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class PatchImages:
    """Rendered and observed patches of one step (module docstring for the fields)."""

    uv: np.ndarray  # [P, h, w, 2]
    rendered: np.ndarray  # [P, h, w, 3]
    observed: np.ndarray  # [P, h, w, 3]
    residual: np.ndarray  # [P, h, w, 3]
    mask: np.ndarray  # [P, h, w] bool

    def __post_init__(self) -> None:
        P, h, w = self.mask.shape
        for name, last in (("uv", 2), ("rendered", 3), ("observed", 3), ("residual", 3)):
            shape = getattr(self, name).shape
            if shape != (P, h, w, last):
                raise ValueError(f"PatchImages.{name} must have shape {(P, h, w, last)}, got {shape}")


@dataclass(frozen=True, eq=False)
class StageStart:
    """A stage begins (module docstring for the fields)."""

    stage: str
    config: dict
    T_query_ref: np.ndarray  # [..., 4, 4]
    nerfel: int | None = None
    info: dict = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class StepState:
    """The solver's state at one step (module docstring for the fields)."""

    stage: str
    step: int
    T_query_ref: np.ndarray  # [..., 4, 4]
    losses: dict
    lr: float
    nerfel: int | None = None
    reprojection_px: np.ndarray | None = None  # [M]
    patch_losses: np.ndarray | None = None  # [P]
    patch_counts: np.ndarray | None = None  # [P]
    patches: PatchImages | None = None
    codes: np.ndarray | None = None  # [P, D]
    # Levenberg-Marquardt steps only (None for Adam): the damping mu of the step that
    # follows this state, and whether the step that led here was accepted.
    damping: float | None = None
    accepted: bool | None = None
    # Coarse-to-fine runs only (JointConfig.blur_sigmas; None otherwise): the index of
    # the blur level this step's loss was evaluated at.
    level: int | None = None
    # The joint refinement only: the terms of losses["total"] after the weighting (the
    # noise model's scales, lambda), and per-patch (gain, bias) under affine brightness.
    costs: dict | None = None
    brightness: np.ndarray | None = None  # [P, 2]
    # brightness=frame|frame-rgb (JointConfig.brightness): the (gain, bias) shared by every
    # patch, one row (frame) or one per channel (frame-rgb).
    frame_brightness: np.ndarray | None = None  # [C, 2]


@dataclass(frozen=True, eq=False)
class StageEnd:
    """A stage ends (module docstring for the fields)."""

    stage: str
    result: dict
    T_query_ref: np.ndarray  # [..., 4, 4]
    seconds: float
    nerfel: int | None = None


@dataclass(frozen=True, eq=False)
class PnPMatches:
    """The PnP stage's matches and inliers (module docstring; ``"matches"`` only)."""

    kp_ref: np.ndarray  # [N_r, 2]
    kp_query: np.ndarray  # [N_q, 2]
    xy_ref: np.ndarray  # [M, 2]
    xy_query: np.ndarray  # [M, 2]
    valid: np.ndarray  # [M] bool
    inliers: np.ndarray  # [M] bool
    points_ref: np.ndarray  # [M, 3]
    K_query: np.ndarray  # [3, 3]
    T_query_ref: np.ndarray  # [4, 4]
    result: dict
    stage: str = "pnp"
    nerfel: int | None = None

    def __post_init__(self) -> None:
        M = len(self.xy_ref)
        for name, shape in (("xy_query", (M, 2)), ("valid", (M,)), ("inliers", (M,)), ("points_ref", (M, 3)),
                            ("K_query", (3, 3)), ("T_query_ref", (4, 4))):
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"PnPMatches.{name} must have shape {shape}, got {np.shape(getattr(self, name))}")


@dataclass(frozen=True, eq=False)
class Selection:
    """The keypoints a refining method chose (module docstring; ``"matches"`` only)."""

    selected: np.ndarray  # [K] int64 into the PnPMatches rows
    usable: np.ndarray  # [M] bool
    grid: tuple
    n_select: int
    stage: str = "select"
    nerfel: int | None = None
    centres_ref: np.ndarray | None = None  # [C, 2] reference pixels of chosen centres that are no match (coverage)


MATCH_EVENTS = (PnPMatches, Selection)
"""The events only observers that want ``"matches"`` receive."""

Event = StageStart | StepState | StageEnd | PnPMatches | Selection
_KINDS: dict[str, type] = {"StageStart": StageStart, "StepState": StepState, "StageEnd": StageEnd,
                           "PnPMatches": PnPMatches, "Selection": Selection}


@runtime_checkable
class Observer(Protocol):
    """Receives a stage's events.  May define ``wants`` (subset of ``HEAVY_FIELDS``)."""

    def on_event(self, event: Event) -> None: ...


def observer_wants(observer: Any) -> frozenset[str]:
    """The heavy fields ``observer`` asked for; ValueError naming an unknown one."""
    wants = frozenset(getattr(observer, "wants", frozenset()) or ())
    unknown = wants - HEAVY_FIELDS
    if unknown:
        raise ValueError(
            f"observer {type(observer).__name__} wants unknown field(s) {sorted(unknown)}; "
            f"known heavy fields: {sorted(HEAVY_FIELDS)}"
        )
    return wants


class Emitter:
    """What a solver holds to talk to its observers.

    ``active`` is False without observers: the solver then builds no events at all.
    ``wants(name)`` says whether any observer asked for a heavy field, so the solver
    copies it out only then; ``emit`` strips heavy fields an observer did not ask for.
    """

    def __init__(self, observers: Sequence[Any] = (), emit_every: int = 1):
        if not (isinstance(emit_every, int) and emit_every >= 1):
            raise ValueError(f"emit_every must be an integer >= 1, got {emit_every!r}")
        self.observers = tuple(observers)
        for obs in self.observers:
            if not callable(getattr(obs, "on_event", None)):
                raise TypeError(f"observer {obs!r} has no on_event(event) method")
        self._wants = [observer_wants(o) for o in self.observers]
        self.union = frozenset().union(*self._wants) if self._wants else frozenset()
        self.emit_every = emit_every
        self.active = bool(self.observers)

    def wants(self, name: str) -> bool:
        return name in self.union

    def due(self, step: int, last: bool = False) -> bool:
        """Whether step ``step`` is emitted (every ``emit_every``-th, and the last)."""
        return self.active and (last or step % self.emit_every == 0)

    def emit(self, event: Event) -> None:
        for obs, wants in zip(self.observers, self._wants):
            if isinstance(event, MATCH_EVENTS):
                if "matches" in wants:
                    obs.on_event(event)
            elif isinstance(event, StepState) and (
                (event.patches is not None and "patches" not in wants)
                or (event.codes is not None and "codes" not in wants)
            ):
                obs.on_event(dataclasses.replace(
                    event,
                    patches=event.patches if "patches" in wants else None,
                    codes=event.codes if "codes" in wants else None,
                ))
            else:
                obs.on_event(event)


# ---- the recorder ------------------------------------------------------------------


def _dataset_name(dataset: str | Path) -> str:
    """A dataset's folder name: what a history's pair is checked by (a moved copy keeps it)."""
    return Path(dataset).resolve().name or str(dataset)


class Recorder:
    """An observer that keeps every event in memory; ``save``/``load`` to one ``.npz``.

    Args:
        wants: heavy fields to record (``{"patches", "codes"}``); default none.
    """

    def __init__(self, wants: Iterable[str] = ()):
        self.wants = frozenset(wants)
        observer_wants(self)  # validate
        self.events: list[Event] = []
        # what was solved: {"dataset": name, "dataset_path": path, "ref": name, "query": name}
        # (set by the driver that saves the history; None in histories written before it)
        self.pair: dict[str, str] | None = None

    def set_pair(self, dataset: str | Path, ref: str, query: str) -> None:
        """Say which pair of which dataset these events solved; saved with them, and
        checked by :meth:`check_pair` where the history is replayed."""
        self.pair = {"dataset": _dataset_name(dataset), "dataset_path": str(Path(dataset).resolve()),
                     "ref": str(ref), "query": str(query)}

    def check_pair(self, dataset: str | Path, ref: str, query: str, source: str | Path = "history") -> None:
        """ConfigError naming ``source`` when this history was solved on another pair or
        dataset (the dataset by its folder's name, so a moved copy still replays); a
        history that does not say (written before histories did) passes."""
        from nerfels.errors import ConfigError

        if self.pair is None:
            return
        here = {"dataset": _dataset_name(dataset), "ref": str(ref), "query": str(query)}
        theirs = {k: self.pair.get(k) for k in here}
        if theirs != here:
            raise ConfigError(f"{source}: solved on {theirs['dataset']} {theirs['ref']} -> {theirs['query']}, "
                              f"not {here['dataset']} {here['ref']} -> {here['query']}; replay it on its own pair")

    def on_event(self, event: Event) -> None:
        self.events.append(event)

    # -- queries ----------------------------------------------------------------------

    def steps(self, stage: str | None = None, nerfel: int | None = None) -> list[StepState]:
        """The recorded ``StepState``s, optionally of one stage (and Nerfel)."""
        return [e for e in self.events if isinstance(e, StepState) and (stage is None or e.stage == stage)
                and (nerfel is None or e.nerfel == nerfel)]

    def history(self, stage: str, term: str) -> np.ndarray:
        """``[n_steps]`` float64: loss ``term`` at every recorded step of ``stage``."""
        return np.array([s.losses[term] for s in self.steps(stage)], dtype=np.float64)

    def poses(self, stage: str) -> np.ndarray:
        """``[n_steps, ..., 4, 4]``: the recorded poses of ``stage``."""
        return np.stack([s.T_query_ref for s in self.steps(stage)])

    # -- persistence ------------------------------------------------------------------

    def save(self, path: str | Path, *, overwrite: bool = False) -> Path:
        """Write all events to ``path`` (``.npz``, atomically); returns the path written.

        An existing ``path`` is kept (``nerfels.errors.OutputExistsError``, before anything is
        written) unless ``overwrite``, as every command keeps its outputs without
        ``--overwrite`` (STYLE principle 20)."""
        from nerfels.errors import keep_existing

        path = Path(path)
        keep_existing("path", path, overwrite=overwrite, how="pass overwrite=True to replace it")
        arrays: dict[str, np.ndarray] = {}
        meta: list[dict] = []
        for i, event in enumerate(self.events):
            entry: dict[str, Any] = {"kind": type(event).__name__, "fields": {}, "arrays": []}
            for f in dataclasses.fields(event):
                value = getattr(event, f.name)
                if isinstance(value, np.ndarray):
                    arrays[f"{i}/{f.name}"] = value
                    entry["arrays"].append(f.name)
                elif isinstance(value, PatchImages):
                    for g in dataclasses.fields(PatchImages):
                        arrays[f"{i}/{f.name}/{g.name}"] = getattr(value, g.name)
                    entry["arrays"].append(f.name)
                    entry["patches"] = True
                else:
                    entry["fields"][f.name] = jsonable(value)
            meta.append(entry)
        header = {"format": _FORMAT, "wants": sorted(self.wants), "events": meta,
                  **({"pair": self.pair} if self.pair is not None else {})}
        arrays["__meta__"] = np.array(dumps(header))  # a unicode scalar: no pickle needed
        # Atomic, so an interrupted save never replaces a good history with half of one;
        # an open handle also keeps numpy from appending ".npz".
        with atomic_write(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        return path

    @staticmethod
    def load(path: str | Path) -> "Recorder":
        """Read a file written by ``save`` (no pickle); DatasetError if it is not one."""
        path = Path(path)
        if path.is_dir():
            raise DatasetError(path, "is a folder, expected an event history file (.npz)")
        if not path.is_file():
            raise DatasetError(path, "event history file is missing (write one with `nerfels solve ... "
                                     "--save-history FILE.npz`)")
        if path.stat().st_size == 0:
            raise DatasetError(path, "is empty, not a nerfels event recording")
        try:
            with np.load(path, allow_pickle=False) as data:
                header = json.loads(str(data["__meta__"]))
                arrays = {k: data[k] for k in data.files if k != "__meta__"}
        except NUMPY_FILE_ERRORS as exc:  # truncated, corrupt or foreign
            raise DatasetError(path, f"not a nerfels event recording ({type(exc).__name__}: {exc})") from None
        if not isinstance(header, dict):
            raise DatasetError(path, f"the header must be a JSON object, found {type(header).__name__}")
        try:
            return Recorder._from_header(header, arrays, path)
        except (TypeError, KeyError, AttributeError, ValueError) as exc:  # a malformed (hand-edited, foreign) file
            if isinstance(exc, DatasetError):
                raise
            raise DatasetError(path, f"malformed event recording ({type(exc).__name__}: {exc})") from None

    @staticmethod
    def _from_header(header: dict, arrays: dict, path: Path) -> "Recorder":
        """The recorder a checked header and its arrays describe (``load``)."""
        if header.get("format") != _FORMAT:
            raise DatasetError(path, f"format {header.get('format')!r}, expected {_FORMAT!r}")
        rec = Recorder(wants=header.get("wants", ()))
        pair = header.get("pair")
        if pair is not None:
            if not (isinstance(pair, dict) and all(isinstance(pair.get(k), str) for k in ("dataset", "ref", "query"))):
                raise DatasetError(path, "'pair' must hold the dataset, ref and query names")
            rec.pair = {k: str(v) for k, v in pair.items()}
        for i, entry in enumerate(header["events"]):
            cls = _KINDS.get(entry["kind"])
            if cls is None:
                raise DatasetError(path, f"event {i} has unknown kind {entry['kind']!r}")
            kw = dict(entry["fields"])
            for name in entry["arrays"]:
                if name == "patches":
                    kw[name] = PatchImages(**{g.name: _frozen_array(arrays[f"{i}/patches/{g.name}"])
                                              for g in dataclasses.fields(PatchImages)})
                else:
                    kw[name] = _frozen_array(arrays[f"{i}/{name}"])
            # Non-finite floats are null since strict JSON, 'nan'/'inf' strings before.
            for name in ("losses", "result", "costs"):
                if kw.get(name) is not None:
                    kw[name] = unjson_nonfinite(kw[name])
            for name in ("losses", "costs"):  # dicts of floats: null can only have been non-finite
                if kw.get(name) is not None:
                    kw[name] = {k: math.nan if v is None else v for k, v in kw[name].items()}
            if "grid" in kw and isinstance(kw["grid"], list):
                kw["grid"] = tuple(kw["grid"])
            for name in ("lr", "seconds"):
                if name in kw:
                    kw[name] = math.nan if kw[name] is None else float(kw[name])
            rec.events.append(cls(**kw))
        return rec


class StageProgress:
    """An observer showing a solve's progress on stderr (``nerfels.progress``: a redrawn bar
    on a terminal, a few whole lines in a log): the ``inversion`` stages counted in Nerfels
    (one per ``StageEnd``; how many is not known when the first starts), every other stage
    in steps out of its iteration budget when its config states one (``iters``, at the top or
    under ``joint``; a solver that stops early ends its bar short).  For commands whose one
    solve takes tens of seconds (``nerfels demo``); call :meth:`close` after the solve."""

    wants: frozenset[str] = frozenset()

    def __init__(self, *, disable: bool = False, file: Any = None) -> None:
        self.disable, self.file = disable, file
        self._bar: Any = None
        self._stage: str | None = None

    def on_event(self, event: Event) -> None:
        from nerfels.progress import progress

        if isinstance(event, StageStart) and event.stage != self._stage:
            self.close()
            per_nerfel = event.nerfel is not None
            iters = None if per_nerfel else _stage_iters(event.config)
            self._stage = event.stage
            self._bar = progress(total=None if iters is None else iters + 1, desc=event.stage,
                                 unit="nerfel" if per_nerfel else "step", disable=self.disable, file=self.file)
        elif self._bar is not None and getattr(event, "stage", None) == self._stage:
            if isinstance(event, StepState) and event.nerfel is None:
                self._bar.update(1)
            elif isinstance(event, StageEnd):
                if event.nerfel is not None:
                    self._bar.update(1)
                else:
                    self.close()

    def close(self) -> None:
        """End the bar of the stage shown (its last line)."""
        if self._bar is not None:
            self._bar.close()
        self._bar, self._stage = None, None


def _stage_iters(config: Any) -> int | None:
    """A stage's iteration budget from its config (``iters``, or ``joint.iters``), or None."""
    for holder in (config, config.get("joint") if isinstance(config, dict) else None):
        value = holder.get("iters") if isinstance(holder, dict) else None
        if isinstance(value, int) and not isinstance(value, bool) and value >= 0:
            return value
    return None


__all__ = [
    "HEAVY_FIELDS", "PatchImages", "StageStart", "StepState", "StageEnd", "PnPMatches", "Selection",
    "MATCH_EVENTS", "Event", "Observer", "Emitter",
    "Recorder", "StageProgress", "observer_wants",
]
