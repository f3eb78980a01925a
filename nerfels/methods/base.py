"""The contract between the evaluation harness and a pose-estimation method.

A method is a registered name (``nerfels.methods.available_methods()``: ``pnp``; the
photometric refinements ``colour``, ``planar``, ``simulated``, ``nerfels``,
``nerfels-known``, one template with a patch source each, ``nerfels.methods.refine``;
``inerf``, ``dense``, ``direct``; and any registered by other code) whose factory
builds an object with one entry point,

    estimate(ref: Frame, query: Frame, observers=()) -> PoseResult

The harness knows nothing else about it: it hands over frames and stores the result.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Protocol, Sequence

import numpy as np

from nerfels._config import STORED, Config
from nerfels.data.frame import Frame
from nerfels.errors import ConfigError, DatasetError

if TYPE_CHECKING:  # stages.py and memo.py build on this module
    from nerfels.methods.memo import InversionMemo, PnPMemo
    from nerfels.methods.stages import MatcherStage, RefinementCapture


# MethodContext.start: the refining methods' starting poses (any other value: a pose file's path).
START_POSES = ("pnp", "gt")


@dataclass(frozen=True)
class MethodContext(Config):
    """What a method may know about the run besides the pair itself.

    Attributes:
        features: feature preset name (``sift``, ``disk``, ``aliked+lightglue``, ``gt``).
        keypoint_noise_px: std of Gaussian noise added to query keypoints (``gt`` only).
        model_path: a trained model file, for methods that need one.
        seed: base seed; the harness derives one per pair from it and the pair's names.
        options: method-specific options from the command line (name -> value).
        device: the torch device a method that renders a trained model (``nerfels``,
            ``nerfels-known``, ``inerf``) evaluates it on (``cpu``, ``cuda``, ``cuda:N``);
            matching, PnP and the pose solver stay on the CPU, and methods without a
            model ignore it.  Checked when such a method is built
            (``nerfels.render.device.check_device``).
        matcher: where a PnP-based method's matches come from
            (``nerfels.methods.stages.MatcherStage``: a given matcher); None: the
            feature preset itself.
        initial_pose: ``[4, 4]`` ``T_query_ref`` a refining method starts from instead of
            the PnP pose (``FixedInitialPose``); None: PnP.  ``pnp`` refuses one.
        pnp_memo: a ``nerfels.methods.memo.PnPMemo``, the one way matches and PnP are
            reused: a method's matches, and a refining method's PnP stage (matches,
            lifted points, PnP), are computed once per pair and settings (content
            keys) and reused by every method built with the same memo (the viewer
            changing a refinement option, a basin's starts, a compare's methods, a
            recording's keypoints), on disk too with its ``root`` (``eval
            --match-cache``); None: computed every run.  ``pnp`` reuses only matches.
        start: where a refining method starts (``START_POSES``): ``"pnp"`` (default,
            PnP's pose) or ``"gt"`` (the pair's ground truth ``inv(T_world_query) @
            T_world_ref`` projected onto SE(3), ``GroundTruthStart``: the errors are
            then the drift from the truth); any other value is a pose file's path
            (``FileStart``: a results.json's pose for the pair, or one 4x4 matrix, projected
            onto SE(3); ``nerfels.methods.pnp.read_start_file``); part of the run's config.  An
            ``initial_pose`` overrides it; ``pnp`` refuses ``"gt"``.
        refinement_capture: a ``nerfels.methods.stages.RefinementCapture`` the
            photometric methods wrap their refinement stage in (what the refinement was
            given: ``nerfels diagnose``); None: the stage alone.  Not in the config.
        inversion_memo: a ``nerfels.methods.memo.InversionMemo``: the ``nerfels``
            method's inverted Nerfels and their bake are computed once per reference
            crop, config and model and reused by every method built with the same memo
            (a basin's starts, the viewer's runs, a second query); None: every run
            inverts.  Other methods ignore it.

    ``matcher``, ``initial_pose``, ``pnp_memo``, ``inversion_memo`` and ``refinement_capture`` are consumed
    when the method is built (``nerfels.methods.pnp.make_pnp_stage``); they are not
    part of a run's written config nor of equality.  The other fields round-trip through ``to_dict`` /
    ``from_dict`` (the ``Config`` base; ``model_path`` as a string): a run's config
    (``nerfels.eval.harness.run_config``) is built from ``to_dict`` and every backend
    (this process, worker processes, Ray tasks) rebuilds the context with ``from_dict``,
    device included.
    """

    features: str = "sift"
    keypoint_noise_px: float = 0.0
    model_path: Path | None = None
    seed: int = 0
    options: dict[str, Any] = field(default_factory=dict)
    device: str = "cpu"
    matcher: MatcherStage | None = field(default=None, compare=False, metadata={STORED: False})
    initial_pose: np.ndarray | None = field(default=None, compare=False, metadata={STORED: False})  # [4, 4]
    pnp_memo: PnPMemo | None = field(default=None, compare=False, metadata={STORED: False})
    start: str = "pnp"
    refinement_capture: RefinementCapture | None = field(default=None, compare=False, metadata={STORED: False})
    inversion_memo: InversionMemo | None = field(default=None, compare=False, metadata={STORED: False})


def load_method_model(method: str, path: Path | None, load: Callable[[Path], Any], needs: str) -> Any:
    """``load(path)`` for a method that needs a trained model (``MethodContext.model_path``):
    ConfigError ``"the <method> method needs <needs>"`` when ``path`` is None, and the
    loader's DatasetError as a ConfigError naming the method, the file and the problem."""
    if path is None:
        raise ConfigError(f"the {method} method needs {needs}")
    try:
        return load(path)
    except DatasetError as exc:
        raise ConfigError(f"{method} method: model {exc.path}: {exc.problem}") from None


@dataclass(frozen=True, eq=False)
class PoseResult:
    """Outcome of one pair.

    Attributes:
        status: ``"ok"`` or ``"failed"``.  A failed result has ``T_query_ref = None``
            and a ``reason``; it is never a NaN pose.
        T_query_ref: estimated relative pose ``[4, 4]`` mapping reference-camera points
            to query-camera points.
        reason: why it failed (empty when ok).
        n_matches: tentative matches used.
        n_inliers: inliers of the final model.
        seconds: wall time per stage (``{"features": .., "pnp": .., ...}``).
        T_query_ref_init: the initial (PnP) pose for methods that refine one.
        extras: JSON-serialisable method-specific numbers (loss terms, ...).
        confidence: the PnP stage's confidence criteria
            (``nerfels.pose.confidence.PoseConfidence.to_dict``: inliers, inlier ratio,
            grid coverage, hull fraction, matches behind the camera, second-best margin),
            also for a pose that failed the test; None where none was measured.
    """

    status: str
    T_query_ref: np.ndarray | None = None  # [4, 4]
    reason: str = ""
    n_matches: int = 0
    n_inliers: int = 0
    seconds: dict[str, float] = field(default_factory=dict)
    T_query_ref_init: np.ndarray | None = None  # [4, 4]
    extras: dict[str, Any] = field(default_factory=dict)
    confidence: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.status not in ("ok", "failed"):
            raise ValueError(f"PoseResult.status must be 'ok' or 'failed', got {self.status!r}")
        if self.status == "ok":
            T = self.T_query_ref
            if T is None or np.shape(T) != (4, 4) or not np.all(np.isfinite(T)):
                raise ValueError("PoseResult with status 'ok' needs a finite 4x4 T_query_ref")

    @staticmethod
    def failed(reason: str, **kw: Any) -> "PoseResult":
        return PoseResult(status="failed", T_query_ref=None, reason=reason, **kw)


class Method(Protocol):
    """What the harness, the pipeline and the viewer call.  Methods built on PnP derive
    from ``nerfels.methods.stages.PnPBasedMethod`` (their stages composed at build time)."""

    name: str

    def estimate(self, ref: Frame, query: Frame, observers: Sequence[Any] = ()) -> PoseResult: ...


MethodFactory = Callable[[MethodContext], Method]
