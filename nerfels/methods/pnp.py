"""The ``pnp`` method: match features, lift reference keypoints with depth, PnP + RANSAC.

This is the paper's "vanilla PnP" baseline and the initialisation of every refining
method.  Per pair:

1. ``features``: the feature preset (``context.features``) matches the two frames;
2. ``pnp``: reference keypoints with valid, continuous depth become 3D points in the
   reference camera (``nerfels.pose.lift``), and PnP + RANSAC on the query keypoints
   gives ``T_query_ref`` (``nerfels.pose.pnp``).

Options (``context.options``, values may be strings as typed on a command line):
every field of ``PnPConfig`` except ``seed`` and ``accept`` by its name (``ransac_px=8``,
``solver=opencv``, ``refine=false``, ...; the PnP solver also as ``pnp_solver``, the
name a refining method takes it by, since there ``solver`` is the refinement's), every
field of ``LiftConfig`` with a
``lift_`` prefix (``lift_interpolation=nearest``, ``lift_max_relative_range=0.1``),
every field of the confidence test's ``ConfidenceConfig`` with an ``accept_`` prefix
(``accept_min_inliers=20``, ``accept_enabled=false``), and ``features_<name>=value``,
forwarded to the feature preset as ``name=value``.

A pose that fails the confidence test (``nerfels.pose.confidence``) is a failed pair
whose reason says which criterion failed; its criteria values are the result's
``confidence`` either way (``PoseResult.confidence``, ``results.json``).

Randomness: one seed per pair, ``zlib.crc32(f"{context.seed}:{ref.name}:{query.name}")``,
drives both the feature preset's rng (the ``gt`` preset's keypoint noise) and RANSAC,
so a pair gets the same result whatever order or worker it is evaluated in.
"""

from __future__ import annotations

import dataclasses
import time
import typing
from typing import Any, Sequence

import numpy as np

from nerfels.data.frame import Frame
from nerfels.data.pairs import pair_seed
from nerfels.errors import ConfigError, did_you_mean
from nerfels.features.base import FeaturePipeline, PairMatches
from nerfels.methods import register
from nerfels.methods.base import START_POSES, MethodContext, PoseResult
# the one option converter; SIZE_BOUNDS and coerce_option imported here for their users
from nerfels.methods.options import SIZE_BOUNDS, coerce_option, config_options, parse_options, value_options  # noqa: F401
from nerfels.pose.confidence import ConfidenceConfig
from nerfels.pose.lift import LiftConfig, LiftedPoints, lift_keypoints
from nerfels.pose.pnp import PnPConfig, PnPResult, estimate_pnp

_LIFT_PREFIX = "lift_"
_ACCEPT_PREFIX = "accept_"
_FEATURES_PREFIX = "features_"
_UNKNOWN_OPTION = "unknown pnp option"  # nerfels.pipeline.options_taken recognises the error by it
# PnPConfig.solver by the name a refining method takes it by (its ``solver`` is JointConfig's)
_SOLVER_ALIAS = "pnp_solver"


class UnknownPnPOption(ConfigError):
    """An option neither PnP nor (where ``make_pnp_stage`` re-raises it) the method takes:
    ``key`` and the ``valid`` names, so that a method adding its own names can suggest the
    nearest of all of them.  Pickles with its fields (an eval worker hands it back)."""

    def __init__(self, key: str, valid: Sequence[str], prefix: str = "", own: Sequence[str] = (), method: str = ""):
        self.key, self.valid, self.own, self.prefix, self.method = key, list(valid), list(own), prefix, method
        near = did_you_mean(key, [*valid, *own])
        text = f"{prefix}{_UNKNOWN_OPTION} {key!r}{near}; valid options: {', '.join(valid)}"
        if own:
            text += f"; or one of the {method} method's own options: {', '.join(own)}"
        super().__init__(text)

    def __reduce__(self):
        return type(self), (self.key, self.valid, self.prefix, self.own, self.method)


def split_stage_options(options: dict[str, Any], own: dict[str, Any], perturb: dict[str, Any], stage: str
                        ) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """``(own config fields, initial-pose perturbation, the rest for the pnp parser)`` of a
    refining stage's ``options``: ``own`` is the stage config's option table
    (``nerfels.methods.options.config_options``), ``perturb`` ``{name: default}``; errors
    name ``stage``; anything else is left for :func:`make_pnp_stage`.  Shared by
    ``dense`` and ``direct``."""
    kw, rest = parse_options(options, own, stage)
    moved, rest = parse_options(rest, value_options(perturb), stage)
    return kw, moved, rest


# The initial-pose perturbation a refining stage takes (as ``nerfels.methods.refine``'s options).
PERTURB_OPTIONS = {"init_perturb_m": 0.0, "init_perturb_deg": 0.0}


def split_config_options(options: dict[str, Any], config_cls: type, stage: str
                         ) -> tuple[Any, dict[str, float], dict[str, Any]]:
    """``(config_cls(**its fields), initial-pose perturbation, the rest for the pnp
    parser)`` of ``options`` (:func:`split_stage_options` with every field of
    ``config_cls`` and ``PERTURB_OPTIONS``)."""
    kw, perturb, rest = split_stage_options(options, config_options(config_cls), PERTURB_OPTIONS, stage)
    return config_cls(**kw), perturb, rest


def config_and_stage(stage: str, context: MethodContext, config_cls: type) -> tuple[Any, Any]:
    """``(the stage's config, its PnP stage)`` of a refining method whose options are a
    config dataclass's fields and the perturbation (``dense``, ``direct``): the config from
    ``context.options`` (:func:`split_config_options`), the rest to :func:`make_pnp_stage`."""
    config, perturb, rest = split_config_options(dict(context.options), config_cls, stage)
    own = [*config_options(config_cls), *PERTURB_OPTIONS]
    return config, make_pnp_stage(stage, context, rest, own, perturb)


def _option_tables() -> tuple[dict, dict, dict]:
    """The ``pnp`` method's option tables (``nerfels.methods.options.config_options``):
    ``PnPConfig`` but the seed and the nested ``accept``, ``LiftConfig`` as ``lift_*``,
    ``ConfidenceConfig`` as ``accept_*``."""
    return (config_options(PnPConfig, exclude=("seed",)), config_options(LiftConfig, _LIFT_PREFIX),
            config_options(ConfidenceConfig, _ACCEPT_PREFIX))


def _option_kind(key: str) -> str | None:
    """``"pnp"``, ``"lift"``, ``"accept"`` or ``"features"``: where the ``pnp`` option ``key``
    goes; None when the ``pnp`` method does not take it."""
    if key == _SOLVER_ALIAS:
        return "pnp"
    for kind, table in zip(("pnp", "lift", "accept"), _option_tables()):
        if key in table:
            return kind
    if key.startswith(_FEATURES_PREFIX) and len(key) > len(_FEATURES_PREFIX):
        return "features"
    return None


def pnp_options(options: dict[str, Any]) -> dict[str, Any]:
    """The entries of a refining method's ``options`` that reach its PnP stage (PnP,
    ``lift_*``, ``accept_*``, ``features_*``, ``pnp_solver``), so a ``pnp`` run built with
    them solves PnP as that method's stage does.  ``solver`` is not among them: a refining
    method takes it for its refinement (``JointConfig.solver``)."""
    return {k: v for k, v in options.items() if k != "solver" and _option_kind(k) is not None}


def _split_options(options: dict[str, Any]) -> tuple[PnPConfig, LiftConfig, dict[str, Any]]:
    """(PnP config, lift config, feature options) from the method's options."""
    tables = _option_tables()
    kw, rest = [], dict(options)
    if _SOLVER_ALIAS in rest:
        if "solver" in rest:
            raise ConfigError(f"pnp options solver={rest['solver']} and {_SOLVER_ALIAS}={rest[_SOLVER_ALIAS]} "
                              f"both set the PnP solver; give one")
        rest["solver"] = rest.pop(_SOLVER_ALIAS)
    for table in tables:
        got, rest = parse_options(rest, table, "pnp")
        kw.append(got)
    feat_kw: dict[str, Any] = {}
    for key, value in rest.items():
        if _option_kind(key) != "features":
            valid = [name for table in tables for name in sorted(table)] + [_FEATURES_PREFIX + "<name>"]
            raise UnknownPnPOption(key, valid)
        feat_kw[key[len(_FEATURES_PREFIX):]] = value
    return PnPConfig(**kw[0], accept=ConfidenceConfig(**kw[2])), LiftConfig(**kw[1]), feat_kw


@dataclasses.dataclass(frozen=True, eq=False)
class PnPStages:
    """Everything ``PnPMethod.solve`` computed for one pair.

    Attributes:
        matches: the feature preset's matches (``M`` of them).
        lifted: the reference keypoints lifted with depth (``[M]`` rows).
        pnp: PnP on the matches with valid depth (its ``inliers`` index that subset).
        inliers: ``[M]`` bool over all matches: PnP inliers (valid depth implied).
        seed: the pair's seed.
        seconds: ``{"features": .., "pnp": ..}``.
        extras: JSON-ready facts the ``pnp`` method reports.
        T_query_ref_pnp: ``[4, 4]`` PnP's own solution where an ``InitialPoseOverride``
            replaced ``pnp.T_query_ref`` by another start (None: ``pnp.T_query_ref`` is
            PnP's own); ``pnp_pose`` gives it either way.
    """

    matches: PairMatches
    lifted: LiftedPoints
    pnp: PnPResult
    inliers: np.ndarray  # [M] bool
    seed: int
    seconds: dict[str, float]
    extras: dict[str, Any]
    T_query_ref_pnp: np.ndarray | None = None  # [4, 4]

    @property
    def pnp_pose(self) -> np.ndarray:  # [4, 4]
        """PnP's own ``T_query_ref``, whatever start an override reports (the pose its
        ``refine_inliers`` were refined at)."""
        return self.pnp.T_query_ref if self.T_query_ref_pnp is None else self.T_query_ref_pnp

    def result_fields(self) -> dict[str, Any]:
        """The ``PoseResult`` fields every method built on PnP reports: ``n_matches``,
        ``n_inliers``, PnP's ``confidence`` (its criteria values, None when PnP found no
        pose) and fresh copies of ``seconds`` and ``extras`` (a refining method adds its
        own stages and facts to those copies)."""
        conf = self.pnp.confidence
        return dict(n_matches=len(self.matches), n_inliers=self.pnp.n_inliers, seconds=dict(self.seconds),
                    extras=dict(self.extras), confidence=None if conf is None else conf.to_dict())


class PnPMethod:
    """Feature matching + depth lifting + PnP/RANSAC for one run's settings.

    Build it with ``get_method("pnp", context)``; tests may pass a pipeline directly.
    """

    name = "pnp"

    def __init__(
        self,
        pipeline: FeaturePipeline,
        pnp_config: PnPConfig = PnPConfig(),
        lift_config: LiftConfig = LiftConfig(),
        seed: int = 0,
    ):
        self.pipeline = pipeline
        self.pnp_config = pnp_config
        self.lift_config = lift_config
        self.seed = int(seed)

    def solve(self, ref: Frame, query: Frame) -> PnPStages:
        """Match, lift and solve one pair, keeping every intermediate (refining methods
        start from them)."""
        seed = pair_seed(self.seed, ref.name, query.name)
        t0 = time.perf_counter()
        matches = self.pipeline.match_pair(ref, query, np.random.default_rng(seed))
        t1 = time.perf_counter()
        lifted = lift_keypoints(matches.xy_ref, ref.depth, ref.K, self.lift_config)
        valid = lifted.valid
        result = estimate_pnp(
            lifted.points[valid],
            matches.xy_query[valid],
            query.K,
            query.width,
            query.height,
            dataclasses.replace(self.pnp_config, seed=seed),
        )
        t2 = time.perf_counter()
        inliers = np.zeros(len(matches), bool)
        inliers[np.flatnonzero(valid)[result.inliers]] = True
        extras = {
            "n_valid_depth": lifted.n_valid,
            "lift": lifted.counts(),
            "solver": result.solver,
            "ransac_iterations": result.ransac_iterations,
            "pair_seed": seed,
        }
        return PnPStages(matches, lifted, result, inliers, seed, {"features": t1 - t0, "pnp": t2 - t1}, extras)

    def estimate(self, ref: Frame, query: Frame, observers: Sequence[Any] = ()) -> PoseResult:
        """``T_query_ref`` for one pair.  ``observers`` are accepted for the common
        interface; PnP has no iterations to report, only its matches (``PnPMatches``, to
        observers that want ``"matches"``)."""
        from nerfels.methods.evidence import emit_pnp_matches

        st = self.solve(ref, query)
        emit_pnp_matches(observers, st, query)
        common = st.result_fields()
        if not st.pnp.ok:
            return PoseResult.failed(st.pnp.reason, **common)
        return PoseResult(status="ok", T_query_ref=st.pnp.T_query_ref, **common)



class InitialPoseOverride:
    """An initial-pose stage (``stages.InitialPoseStage``) that runs the wrapped stage and
    reports another initial pose: the base of the stages that move where a refining
    method starts (the ablations' perturbed starts, the viewer's dragged pose).

    ``solve`` runs the wrapped stage and, when PnP succeeded, replaces
    ``pnp.T_query_ref`` by ``initial_pose(stages)`` and ``extras`` by
    ``initial_extras(stages)``, keeping PnP's own pose in ``T_query_ref_pnp`` (the
    innermost one when overrides nest); a failed PnP is returned as it is (no inliers to refine
    with: the pair fails as it would have).  Composed by :func:`make_pnp_stage` when the
    method is built; the matcher is the wrapped stage's, chosen then too.
    """

    def __init__(self, pnp):
        self.pnp = pnp
        self.name = getattr(pnp, "name", "pnp")

    def initial_pose(self, stages: PnPStages) -> np.ndarray:  # [4, 4] T_query_ref
        raise NotImplementedError

    def initial_extras(self, stages: PnPStages) -> dict[str, Any]:
        return stages.extras

    def solve(self, ref: Frame, query: Frame) -> PnPStages:
        st = self.pnp.solve(ref, query)
        if not st.pnp.ok:
            return st
        return dataclasses.replace(st, pnp=dataclasses.replace(st.pnp, T_query_ref=self.initial_pose(st)),
                                   extras=self.initial_extras(st), T_query_ref_pnp=st.pnp_pose)


# Mixed with the pair's seed so the perturbation's draw is independent of RANSAC's.
_PERTURB_SALT = 0x9E7B


class PerturbedPnP(InitialPoseOverride):
    """The ``pnp`` stage with its pose moved by a seeded rigid motion of exactly
    ``translation_m`` metres and ``rotation_deg`` degrees (the ``init_perturb_m`` /
    ``init_perturb_deg`` options): ``perturb_pose(T, translation_m, rotation_deg, (pair
    seed, salt))``, recorded in ``extras["init_perturbation"]`` with the unperturbed PnP
    pose."""

    def __init__(self, pnp: PnPMethod, translation_m: float, rotation_deg: float):
        from nerfels.solve.joint import perturb_pose

        perturb_pose(np.eye(4), translation_m, rotation_deg, 0)  # bad sizes fail here, not on the first pair
        super().__init__(pnp)
        self.translation_m, self.rotation_deg = float(translation_m), float(rotation_deg)

    def initial_pose(self, stages) -> np.ndarray:
        from nerfels.solve.joint import perturb_pose

        return perturb_pose(stages.pnp.T_query_ref, self.translation_m, self.rotation_deg,
                            (stages.seed, _PERTURB_SALT))

    def initial_extras(self, stages) -> dict[str, Any]:
        return {**stages.extras, "init_perturbation": {
            "translation_m": self.translation_m, "rotation_deg": self.rotation_deg,
            "T_query_ref_pnp": np.asarray(stages.pnp.T_query_ref).tolist()}}


class FixedInitialPose(InitialPoseOverride):
    """A ``pnp`` stage whose ``solve`` reports ``T_query_ref_init`` as its pose
    (``MethodContext.initial_pose``): the refining method then starts there, with PnP's
    matches and inliers (its Nerfels' query pixels are chosen at that pose, as they would
    be at the PnP pose)."""

    def __init__(self, pnp, T_query_ref_init: np.ndarray):  # [4, 4]
        T = np.asarray(T_query_ref_init, np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ConfigError(f"initial pose must be a finite [4, 4] matrix, got shape {T.shape}")
        super().__init__(pnp)
        self.T = start_on_se3(T, "initial pose")

    def initial_pose(self, stages: PnPStages) -> np.ndarray:  # [4, 4]
        return self.T.copy()


def start_on_se3(T: np.ndarray, what: str) -> np.ndarray:  # [4, 4]
    """``T`` projected onto SE(3) (``nearest_rigid``: a pose read from a float32 file is
    rigid to ~1e-6 only, which the solvers refuse); ConfigError naming ``what`` when ``T``
    is not a rigid transform to begin with."""
    from nerfels.geometry.numpy_ops import nearest_rigid

    try:
        with np.errstate(over="ignore", invalid="ignore"):  # an entry of 1e308 is refused below, not warned of
            return nearest_rigid(T)
    except ValueError as exc:
        raise ConfigError(f"{what} is not a rigid transform: {exc}") from None


class GroundTruthStart(InitialPoseOverride):
    """A ``pnp`` stage whose ``solve`` reports the pair's ground truth ``inv(T_world_query)
    @ T_world_ref`` (projected onto SE(3), ``start_on_se3``) as its pose
    (``MethodContext.start = "gt"``): the refining method starts at the truth with PnP's
    matches and inliers, so its errors are the drift from the truth.  A pair whose frame
    has no finite pose fails with that reason (as a failed PnP would)."""

    def solve(self, ref: Frame, query: Frame) -> PnPStages:
        from nerfels.geometry.numpy_ops import relative_pose

        st = self.pnp.solve(ref, query)
        if not st.pnp.ok:
            return st
        missing = [f.name for f in (ref, query) if f.T_world_cam is None or not np.isfinite(f.T_world_cam).all()]
        if missing:
            reason = f"--start gt: frame {missing[0]} has no ground-truth pose"
            return dataclasses.replace(st, pnp=dataclasses.replace(st.pnp, status="failed", reason=reason))
        T_gt = start_on_se3(relative_pose(ref.T_world_cam, query.T_world_cam),
                            f"ground truth {ref.name} -> {query.name}")
        return dataclasses.replace(st, pnp=dataclasses.replace(st.pnp, T_query_ref=T_gt),
                                   extras={**st.extras, "start": "gt"}, T_query_ref_pnp=st.pnp_pose)


@dataclasses.dataclass(frozen=True, eq=False)
class StartFile:
    """The starts a pose file gives (``MethodContext.start`` = its path: ``--start FILE``),
    read by :func:`read_start_file`: a results.json-shaped file (``{"pairs": [{"ref",
    "query", "status", "T_query_ref"}, ...]}``, as ``nerfels eval`` writes it) gives one
    start per pair, each ``ok`` pose projected onto SE(3) (``start_on_se3``); a plain
    4x4 matrix (16 numbers of text, a JSON ``[[...], ...]``, or a JSON object with a
    ``T_query_ref``: ``nerfels solve --json``'s output) is one start for any pair.

    Attributes:
        path: the file.
        poses: ``(ref, query) -> [4, 4]`` the file's ``ok`` poses, projected.
        failed: ``(ref, query) -> reason`` its pairs that were not ``ok`` there.
        matrix: ``[4, 4]`` the file's one matrix, projected; None for a results file.
    """

    path: str
    poses: dict[tuple[str, str], np.ndarray]
    failed: dict[tuple[str, str], str]
    matrix: np.ndarray | None

    def pose_for(self, ref: str, query: str) -> tuple[np.ndarray | None, str]:
        """``(T_query_ref, "")`` the start of ``ref -> query``, or ``(None, reason)``."""
        if self.matrix is not None:
            return self.matrix.copy(), ""
        key = (ref, query)
        if key in self.poses:
            return self.poses[key].copy(), ""
        if key in self.failed:
            return None, f"--start {self.path}: pair {ref} -> {query} is not ok there ({self.failed[key]})"
        return None, f"--start {self.path}: pair {ref} -> {query} is not in the file"


# A start file's largest translation component (metres): far beyond any scene the datasets hold.
START_MAX_TRANSLATION_M = 1e6


def _holds_a_boolean(value: Any) -> bool:
    """Whether a (nested) list or tuple holds a bool anywhere (JSON's true / false)."""
    if isinstance(value, (list, tuple)):
        return any(_holds_a_boolean(v) for v in value)
    return isinstance(value, (bool, np.bool_))


def _start_matrix(value: Any, what: str) -> np.ndarray:  # [4, 4]
    """``value`` as a finite 4x4 matrix with translations of at most
    ``START_MAX_TRANSLATION_M``, projected onto SE(3); ConfigError naming ``what``."""
    if _holds_a_boolean(value):
        # numpy reads true / false as 1 / 0: a matrix of them was taken (the identity, say)
        raise ConfigError(f"{what} holds true / false (JSON booleans) where numbers belong: a matrix is 16 numbers")
    try:
        T = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} is not a 4x4 matrix of numbers") from None
    if T.shape != (4, 4):
        raise ConfigError(f"{what} is not a 4x4 matrix (shape {T.shape})")
    if not np.isfinite(T).all():
        raise ConfigError(f"{what} is not finite")
    t = float(np.abs(T[:3, 3]).max())
    if t > START_MAX_TRANSLATION_M:
        # finite but no pose of a scene: 1e300 m overflowed the errors and the
        # reprojection cost to inf, and `nerfels solve`'s report to a traceback
        raise ConfigError(f"{what} has a translation of {t:.3g} m (at most {START_MAX_TRANSLATION_M:g} m: "
                          f"poses are in metres)")
    return start_on_se3(T, what)


def start_file_sha256(path) -> str:
    """The sha256 (hex) of the start file's bytes: a run's config records it (``nerfels eval``'s
    ``start_sha256``), so a resume whose start file has changed is refused.  A one-line
    ConfigError naming the file when it cannot be read."""
    import hashlib
    from pathlib import Path

    h = hashlib.sha256()
    try:
        with open(Path(path).expanduser(), "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    except OSError as exc:
        raise ConfigError(f"--start {path}: cannot read it ({exc.strerror or exc})") from None
    return h.hexdigest()


def read_start_file(path) -> StartFile:
    """The :class:`StartFile` at ``path``, every pose checked now: a one-line ConfigError
    naming the file (and the pair) for a missing file, a directory, unreadable content, a
    non-finite matrix or one that is no rigid transform within ``nearest_rigid``'s
    tolerance.  Parsed as JSON or as plain numbers only (no code runs)."""
    import json
    from pathlib import Path

    p = Path(path).expanduser()
    if p.is_dir():
        raise ConfigError(f"--start {path}: is a directory, not a pose file (a start is pnp, gt or a pose file)")
    if not p.is_file():
        raise ConfigError(f"--start {path}: no such file (a start is pnp, gt or a pose file)")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"--start {path}: cannot read it ({exc})") from None
    try:
        doc = json.loads(text)
    except ValueError:
        doc = None
    if doc is None:  # plain text: 16 numbers
        try:
            values = [float(v) for v in text.replace(",", " ").split()]
        except ValueError:
            raise ConfigError(f"--start {path}: neither JSON nor a 4x4 matrix of numbers") from None
        if len(values) != 16:
            raise ConfigError(f"--start {path}: a text start is 16 numbers (a 4x4 matrix), got {len(values)}")
        return StartFile(str(path), {}, {}, _start_matrix(np.reshape(values, (4, 4)), f"--start {path}: the matrix"))
    if isinstance(doc, dict) and "pairs" in doc:
        if not isinstance(doc["pairs"], list):
            raise ConfigError(f"--start {path}: 'pairs' is not a list")
        poses, failed, scenes = {}, {}, {}
        for i, rec in enumerate(doc["pairs"]):
            if not (isinstance(rec, dict) and isinstance(rec.get("ref"), str) and isinstance(rec.get("query"), str)):
                raise ConfigError(f"--start {path}: pairs[{i}] has no 'ref' and 'query' names")
            key = (rec["ref"], rec["query"])
            # starts are found by frame names: a collection's results with one pair in two
            # scenes would give one scene the other's pose, silently
            if scenes.setdefault(key, rec.get("scene")) != rec.get("scene"):
                raise ConfigError(f"--start {path}: pair {key[0]} -> {key[1]} is in two scenes "
                                  f"({scenes[key]}, {rec.get('scene')}); a start is found by its frame names, so a "
                                  f"file must hold each pair once (a collection's results: one scene's pairs)")
            if rec.get("status") != "ok":
                failed[key] = str(rec.get("reason") or f"status {rec.get('status')!r}")
                continue
            poses[key] = _start_matrix(rec.get("T_query_ref"),
                                       f"--start {path}: pair {key[0]} -> {key[1]}: T_query_ref")
            failed.pop(key, None)
        return StartFile(str(path), poses, failed, None)
    if isinstance(doc, dict) and "T_query_ref" in doc:
        doc = doc["T_query_ref"]
    return StartFile(str(path), {}, {}, _start_matrix(doc, f"--start {path}: the matrix"))


class FileStart(InitialPoseOverride):
    """A ``pnp`` stage whose ``solve`` reports the pair's pose in a :class:`StartFile` as
    its pose (``MethodContext.start`` = the file's path): the refining method starts there
    with PnP's matches and inliers.  A pair the file lacks, or has as failed, fails with
    that reason (as a failed PnP would)."""

    def __init__(self, pnp, start: StartFile):
        super().__init__(pnp)
        self.start = start

    def solve(self, ref: Frame, query: Frame) -> PnPStages:
        st = self.pnp.solve(ref, query)
        if not st.pnp.ok:
            return st
        T, reason = self.start.pose_for(ref.name, query.name)
        if T is None:
            return dataclasses.replace(st, pnp=dataclasses.replace(st.pnp, status="failed", reason=reason))
        return dataclasses.replace(st, pnp=dataclasses.replace(st.pnp, T_query_ref=T),
                                   extras={**st.extras, "start": self.start.path}, T_query_ref_pnp=st.pnp_pose)


@register("pnp")
def make_pnp(context: MethodContext) -> PnPMethod:
    """Factory for ``get_method("pnp", context)``: the stage alone, matching with
    ``context.matcher``'s pipeline (through ``context.pnp_memo``'s matches when given);
    ConfigError for ``context.initial_pose`` (PnP has no
    initial pose to start from)."""
    if context.initial_pose is not None or context.start != "pnp":
        raise ConfigError("method 'pnp' has no PnP stage to start from a given initial pose; "
                          "use a refining method (nerfels, planar, colour)")
    return _pnp_method(context)


def _coerce_feature_option(preset: Any, name: str, value: Any) -> Any:
    """``features_<name>=value`` typed like the preset's field ``name``.  A field whose
    default is None (``resize_max: int | None``) takes ``none`` or a value of its
    annotation's other type, so ``--option features_resize_max=270`` reaches the preset
    as the integer 270; other names pass through unchanged."""
    default = getattr(preset, name, None)
    if default is not None:
        return coerce_option(_FEATURES_PREFIX + name, value, default)
    if name not in {f.name for f in dataclasses.fields(preset)}:
        return value
    if value is None or (isinstance(value, str) and value.strip().lower() == "none"):
        return None
    kinds = [t for t in typing.get_args(typing.get_type_hints(type(preset))[name]) if t is not type(None)]
    if len(kinds) == 1 and kinds[0] in (bool, int, float, str):
        return coerce_option(_FEATURES_PREFIX + name, value, kinds[0]())
    return value


def _pnp_method(context: MethodContext) -> PnPMethod:
    """The ``PnPMethod`` of ``context``'s features, options, seed and matcher, matching
    through ``context.pnp_memo`` when given."""
    from nerfels.features import get_config, get_features  # presets import heavy libraries lazily

    pnp_config, lift_config, feat_kw = _split_options(dict(context.options))
    # Keypoint noise is an option of the presets that simulate it (``gt``) only.
    preset = get_config(context.features)
    preset_fields = {f.name for f in dataclasses.fields(preset)}
    # Typed like the preset's field (argv gives strings); unknown names pass through for
    # get_features to check.
    feat_kw = {k: _coerce_feature_option(preset, k, v) for k, v in feat_kw.items()}
    if "keypoint_noise_px" in preset_fields:
        feat_kw.setdefault("keypoint_noise_px", context.keypoint_noise_px)
    elif context.keypoint_noise_px:
        raise ConfigError(
            f"keypoint_noise_px={context.keypoint_noise_px:g} needs a feature preset that simulates "
            f"keypoint noise (e.g. 'gt'); preset {context.features!r} detects real keypoints"
        )
    pipeline = get_features(context.features, **feat_kw)
    if context.matcher is not None:  # a given matcher
        pipeline = context.matcher.wrap(pipeline)
    if context.pnp_memo is not None:  # matches computed once (in memory, or on disk)
        pipeline = context.pnp_memo.wrap(pipeline)
    return PnPMethod(pipeline, pnp_config, lift_config, seed=context.seed)


def make_pnp_stage(method: str, context: MethodContext, options: dict[str, Any],
                   own_options: Sequence[str], perturb: dict[str, float] | None = None):
    """The initial-pose stage (``stages.InitialPoseStage``) of a method built on PnP,
    composed once: the ``PnPMethod`` of ``context`` (its matcher ``context.matcher``)
    with the ``options`` the method did not take itself, its matches and its solve
    answered from ``context.pnp_memo`` when given (``nerfels.methods.memo``); a ``GroundTruthStart``
    around it for ``context.start == "gt"`` (a ``FileStart`` for a pose file's path); a
    ``PerturbedPnP`` around that when
    ``perturb`` (``init_perturb_m``, ``init_perturb_deg``) is non-zero (so it moves the
    truth under ``start="gt"``); a ``FixedInitialPose`` outermost for
    ``context.initial_pose``.  An option PnP does not
    know either is a ConfigError that lists the method's ``own_options`` too."""
    try:
        stage = _pnp_method(dataclasses.replace(context, options=options))
    except UnknownPnPOption as exc:  # the nearest of PnP's names and the method's own
        raise UnknownPnPOption(exc.key, exc.valid, f"{method}: ", own_options, method) from None
    if context.pnp_memo is not None:  # innermost: a moved start moves the reused PnP pose
        stage = context.pnp_memo.wrap_stage(stage)
    if context.start == "gt":  # inside the perturbation: init_perturb_* then moves the truth (or the file's start)
        stage = GroundTruthStart(stage)
    elif context.start not in START_POSES:  # a pose file's path
        stage = FileStart(stage, read_start_file(context.start))
    perturb = perturb or {}
    if any(perturb.values()):  # off by default: the plain PnP stage, untouched
        stage = PerturbedPnP(stage, perturb.get("init_perturb_m", 0.0), perturb.get("init_perturb_deg", 0.0))
    if context.initial_pose is not None:
        stage = FixedInitialPose(stage, context.initial_pose)
    return stage
