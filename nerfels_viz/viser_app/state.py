"""The replay model of the viser app: a solver's event history as one step timeline.

Pure numpy, no viser: ``Timeline(events)`` turns the events of a solve (a ``Recorder``'s
``events``, live or loaded from ``.npz``) into one **global step index** across stages:
every ``StepState`` is one step, in the order emitted -- the inversion of Nerfel 0,
of Nerfel 1, ..., then the joint refinement.  For each global step ``k`` it answers
what the app shows:

- ``pose_at(k)``: the estimated ``T_query_ref`` (the refine step's pose; before the
  refinement, during the inversions, the initial PnP pose of the refine ``StageStart``
  when the history holds it, else None);
- ``nerfel_poses_at(k)``: ``T_ref_nerfel`` of each Nerfel known at ``k``: the result of
  every inversion that ended before ``k`` and, for the one being inverted, its best
  hypothesis (lowest per-hypothesis loss) at ``k``;
- ``hypotheses_at(k)``: the centres of the current inversion's hypotheses;
- ``patches_at(k)``: per Nerfel (or patch) the latest images at or before ``k``
  (inversion crops while it is inverted, query patches during the refinement);
- the loss / pose-error series for the plots and a one-line label of the step.

``PnPMatches`` and ``Selection`` events (observers that want ``"matches"``) are kept as
``matches`` and ``selection``; the StageEnds' seconds add up per stage in ``stage_seconds``.

Patch names follow ``nerfels_viz.rerun_sink``: the refine stage's patch ``p`` is the
``p``-th inverted Nerfel when every patch is an inverted Nerfel (method ``nerfels``),
else ``p`` itself (``planar``/``colour``: one patch per selected keypoint).

The app's "planar" column beside a Nerfel's rendering is the library's planar
prediction, ``nerfels.render.crops.planar_warp``, at the query pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.solve.events import PnPMatches, Selection, StageEnd, StageStart, StepState
from nerfels_viz.stages import INVERSION, REFINE  # noqa: F401 (re-exported: the viewer's stage names)


@dataclass(frozen=True, eq=False)
class PatchView:
    """The images of one Nerfel / patch at one step (colours in [0, 1]).

    Attributes:
        observed, rendered, residual: ``[h, w, 3]``; residual = rendered - observed.
        mask: ``[h, w]`` bool, the samples in the loss.
        uv: ``[h, w, 2]`` the pixels the samples sit at (query pixels in the refinement,
            crop pixels in an inversion).
        stage: ``"inversion"`` or ``"refine"`` (the stage the images come from).
        global_step: the global step they were emitted at.
    """

    observed: np.ndarray  # [h, w, 3]
    rendered: np.ndarray  # [h, w, 3]
    residual: np.ndarray  # [h, w, 3]
    mask: np.ndarray  # [h, w]
    uv: np.ndarray  # [h, w, 2]
    stage: str
    global_step: int


@dataclass(frozen=True, eq=False)
class TimelineStep:
    """One global step: which stage / Nerfel / stage step it is, and its event."""

    index: int
    stage: str
    nerfel: int | None
    step: int
    event: StepState


def _best(per: np.ndarray | None) -> int:
    """Index of the lowest finite per-hypothesis loss (0 when none is finite)."""
    if per is None or not np.isfinite(per).any():
        return 0
    return int(np.nanargmin(per))


class Timeline:
    """A solve's events as one global step index (module docstring).

    Args:
        events: ``StageStart`` / ``StepState`` / ``StageEnd`` in emission order.
        T_query_ref_gt: ``[4, 4]`` ground-truth pose, for the pose-error series.
    """

    def __init__(self, events, T_query_ref_gt: np.ndarray | None = None):
        self.T_query_ref_gt = None if T_query_ref_gt is None else np.asarray(T_query_ref_gt, np.float64)
        self.steps: list[TimelineStep] = []
        self.T_query_ref_init: np.ndarray | None = None  # [4, 4] refine StageStart pose
        self.T_query_ref_final: np.ndarray | None = None  # [4, 4] refine StageEnd pose
        self.inverted: list[int] = []  # Nerfels whose inversion ended, in order
        self.nerfel_final: dict[int, tuple[int, np.ndarray]] = {}  # i -> (ended before global step, T_ref_nerfel)
        self.nearest_code: dict[int, int] = {}  # i -> nearest training code (inversion StageEnd result)
        self.results: dict[str, dict] = {}  # stage (+ Nerfel) -> StageEnd result
        self.stage_starts: dict[str, StageStart] = {}
        self.matches: PnPMatches | None = None  # the PnP stage's matches (observers wanting "matches")
        self.selection: Selection | None = None  # the keypoints the method chose
        self.stage_seconds: dict[str, float] = {}  # stage -> seconds of its StageEnds ("inversion": "invert")
        self._patch_snap: list[dict] = []  # per global step: name -> global step of its latest images
        self._latest: dict = {}
        for event in events:
            self._add(event)

    # -- building ---------------------------------------------------------------------

    def extend(self, events) -> "Timeline":
        """Add the events emitted after those given so far (a running solve's new ones);
        returns this timeline.  ``Timeline(a + b)`` and ``Timeline(a).extend(b)`` are the
        same timeline: each event is added in order, so a live solve costs its new events
        only, not a rebuild of all of them."""
        for event in events:
            self._add(event)
        return self

    def _key(self, stage: str, nerfel: int | None) -> str:
        return stage if nerfel is None else f"{stage}/{nerfel}"

    def _add(self, event) -> None:
        if isinstance(event, StageStart):
            self.stage_starts[self._key(event.stage, event.nerfel)] = event
            if event.stage == REFINE:
                self.T_query_ref_init = np.asarray(event.T_query_ref, np.float64).reshape(4, 4)
        elif isinstance(event, PnPMatches):
            self.matches = event
        elif isinstance(event, Selection):
            self.selection = event
        elif isinstance(event, StageEnd):
            self.results[self._key(event.stage, event.nerfel)] = dict(event.result)
            name = "invert" if event.stage == INVERSION else event.stage
            if np.isfinite(event.seconds):
                self.stage_seconds[name] = self.stage_seconds.get(name, 0.0) + float(event.seconds)
            if event.stage == REFINE:
                self.T_query_ref_final = np.asarray(event.T_query_ref, np.float64).reshape(4, 4)
            elif event.stage == INVERSION and event.nerfel is not None:
                i = int(event.nerfel)
                if i not in self.inverted:
                    self.inverted.append(i)
                self.nerfel_final[i] = (len(self.steps), np.asarray(event.T_query_ref, np.float64).reshape(4, 4))
                code = event.result.get("nearest_code")
                if code is not None:
                    self.nearest_code[i] = int(code)
        elif isinstance(event, StepState):
            k = len(self.steps)
            self.steps.append(TimelineStep(k, event.stage, event.nerfel, int(event.step), event))
            if event.patches is not None:
                if event.stage == INVERSION:
                    self._latest[-1 if event.nerfel is None else int(event.nerfel)] = k
                else:
                    P = event.patches.mask.shape[0]
                    for p in range(P):
                        self._latest[self.patch_name(p, P)] = k
            self._patch_snap.append(dict(self._latest))
        else:
            raise TypeError(f"Timeline: not an event: {type(event).__name__}")

    def patch_name(self, p: int, n_patches: int) -> int:
        """The Nerfel index of the refine stage's patch ``p`` (module docstring)."""
        return self.inverted[p] if len(self.inverted) == n_patches else p

    # -- queries ----------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.steps)

    def _check(self, k: int) -> TimelineStep:
        if not 0 <= k < len(self.steps):
            raise IndexError(f"global step {k} outside the timeline's {len(self.steps)} steps")
        return self.steps[k]

    def pose_at(self, k: int) -> np.ndarray | None:
        """``[4, 4]`` estimated ``T_query_ref`` at global step ``k`` (module docstring)."""
        s = self._check(k)
        if s.stage == REFINE:
            return np.asarray(s.event.T_query_ref, np.float64).reshape(4, 4)
        if s.stage == INVERSION:
            return self.T_query_ref_init
        # another pose-valued stage: its pose when it is one
        T = np.asarray(s.event.T_query_ref, np.float64)
        return T.reshape(4, 4) if T.size == 16 else self.T_query_ref_init

    def nerfel_poses_at(self, k: int) -> dict[int, np.ndarray]:
        """``{i: [4, 4] T_ref_nerfel}`` of the Nerfels known at global step ``k``."""
        s = self._check(k)
        out = {i: T for i, (end, T) in self.nerfel_final.items() if end <= k}
        if s.stage == INVERSION and s.nerfel is not None:
            T = np.asarray(s.event.T_query_ref, np.float64).reshape(-1, 4, 4)
            out[int(s.nerfel)] = T[_best(s.event.patch_losses)]
        return out

    def hypotheses_at(self, k: int) -> np.ndarray | None:
        """``[H, 3]`` centres of the inversion hypotheses at ``k`` (None outside an inversion)."""
        s = self._check(k)
        if s.stage != INVERSION:
            return None
        return np.asarray(s.event.T_query_ref, np.float64).reshape(-1, 4, 4)[:, :3, 3]

    def patches_at(self, k: int) -> dict[int, PatchView]:
        """``{name: PatchView}``: each Nerfel's / patch's latest images at or before ``k``."""
        self._check(k)
        out = {}
        for name, j in self._patch_snap[k].items():
            e = self.steps[j].event
            pi = e.patches
            p = _best(e.patch_losses) if e.stage == INVERSION else self._patch_index(name, pi.mask.shape[0])
            out[name] = PatchView(pi.observed[p], pi.rendered[p], pi.residual[p], pi.mask[p], pi.uv[p], e.stage, j)
        return out

    def _patch_index(self, name: int, n_patches: int) -> int:
        return self.inverted.index(name) if len(self.inverted) == n_patches else name

    def pose_stage(self) -> str:
        """The stage whose steps move the query pose: ``refine`` when the run has it, else
        the first other stage with steps that is not a Nerfel's inversion (``dense``,
        ``direct``, ``inerf``); ``refine`` when there is none yet."""
        stages = [s.stage for s in self.steps if s.stage != INVERSION]
        return REFINE if REFINE in stages or not stages else stages[0]

    def series(self, stage: str, term: str, nerfel: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(``[n]`` stage steps, ``[n]`` float64 loss ``term``) of ``stage``'s steps (NaN where absent)."""
        steps = [s for s in self.steps if s.stage == stage and (nerfel is None or s.nerfel == nerfel)]
        x = np.array([s.step for s in steps], np.float64)
        y = np.array([float(s.event.losses.get(term, np.nan)) for s in steps], np.float64)
        return x, y

    def pose_errors(self, stage: str = REFINE) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(``[n]`` stage steps, ``[n]`` translation errors m, ``[n]`` rotation errors deg)
        of ``stage`` against the ground truth; None without one."""
        if self.T_query_ref_gt is None:
            return None
        steps = [s for s in self.steps if s.stage == stage]
        if not steps:
            return np.zeros(0), np.zeros(0), np.zeros(0)
        T = np.stack([np.asarray(s.event.T_query_ref, np.float64).reshape(4, 4) for s in steps])
        t, r = pose_errors_np(T, self.T_query_ref_gt[None])
        return np.array([s.step for s in steps], np.float64), np.atleast_1d(t), np.atleast_1d(r)

    def label(self, k: int) -> str:
        """One line naming global step ``k``: ``step k/last`` as the step slider counts
        (0 .. ``len - 1``), stage, Nerfel, stage step, losses and the query error (cm, deg)."""
        s = self._check(k)
        last = max(t.step for t in self.steps if t.stage == s.stage and t.nerfel == s.nerfel)
        who = "" if s.nerfel is None else f" of Nerfel {s.nerfel}"
        terms = ", ".join(f"{n} {v:.4g}" for n, v in s.event.losses.items())
        # the step slider's own numbers: its value k of 0 .. len - 1
        line = f"step {k}/{len(self) - 1}: {s.stage}{who}, iteration {s.step}/{last} ({terms})"
        T = self.pose_at(k)
        if self.T_query_ref_gt is not None and T is not None and np.isfinite(T).all():
            t, r = pose_errors_np(T, self.T_query_ref_gt)
            line += f"; query error {100 * t:.2f} cm, {r:.3f} deg"
        return line


__all__ = ["Timeline", "TimelineStep", "PatchView",
           "INVERSION", "REFINE"]
