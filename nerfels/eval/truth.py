"""Is a sequence's ground truth consistent with its images?  Per pair, from the feature
matches alone, the file's relative pose ``T_query_ref`` against the pose the matches
prefer (``nerfels truth``; docs/results.md §3.32, §3.75).

The depth-free check (the headline): the matches' epipolar geometry sees the rotation
and the direction of the translation (5 dof), never the depth, so a depth map
misregistered to its colour image cannot enter it.

1. **Inliers** (``TruthConfig.inliers``): ``pnp``, the PnP stage's RANSAC inliers (the
   matches the reference depth and PnP's pose accept: what §3.32 measured; the depth
   chooses the set, the residuals below never read it); ``truth`` (depth-free, for a
   sequence without depth or a pair PnP cannot solve): the matches within
   ``inlier_px`` (3) pixels of the truth's epipolar lines, a set biased towards the
   truth if anything, so a ``disputed`` from it is conservative (§3.32's ``gt:3``);
   ``auto`` (default): ``pnp`` where PnP solved the pair and the reference has depth,
   else ``truth``.  (A depth-free essential-matrix RANSAC was tried and dropped: on the
   exact room's SIFT matches its model lands in a second minimum 1-12 deg away on half
   the pairs, and its inliers pull the fit there.)
2. **The optimum**: ``fit_epipolar`` from the truth with a redescending Cauchy kernel at
   ``KERNEL_SCALES`` (2.385, Cauchy's 95%-efficiency constant) times the residuals'
   robust scale at the truth, then again from its end at the scale there
   (``_fit_at_own_scale``; §3.32's ``soft_l1`` at 1 px is a plain least-squares fit of
   SIFT's 0.1-0.2 px residuals, which a few 1-8 px inliers swing by degrees); its formal
   covariance ``s^2 (J^T W J)^-1`` with ``s`` the residuals' ``1.4826 MAD``.
3. **The truth against it** (``gt_check.pose_floor``): the Mahalanobis ``chi2`` of the
   truth's 5 parameters about the optimum, its p-value ``P(chi2_5 > x)``, the rotation
   angle between the two poses and the angle between their translation directions; the
   median |Sampson| at the truth and at the optimum.  **Verdict**: ``unknown`` under
   ``min_matches`` inliers (or a truth without translation: no epipolar geometry),
   ``disputed`` when ``chi2`` exceeds the 5-dof ``level`` point (11.07 at 95%), else
   ``consistent`` (``chi2`` divided by ``TruthConfig.chi2_scale`` first: a detector's
   over-dispersion measured on an exact scene).  An error-free truth reads ``chi2 ~ 5``
   and is called disputed on ``1 - level`` of the pairs by chance *when the matches'
   errors are independent*: the formal covariance counts every match as independent
   evidence, so correlated errors (a real detector's localisation on the same texture)
   inflate chi2; on the exact room with SIFT the truth reads a median chi2 of 11.0, half
   its pairs ``disputed`` (docs/results.md §3.75; ``chi2_scale`` 2.52 calibrates it), so
   a ``disputed`` with a chi2 in the tens is weak evidence, one in the hundreds is not.

The depth check (where the reference has depth): the same inliers' reference keypoints
lifted with the reference depth, the reprojection optimum (``fit_reprojection``:
PnP's optimum, 6 dof) and the truth against it (``chi2`` on 6 dof, rotation, translation
distance).  It reads the depth, so a depth error enters it; the two checks together
separate the two.

``check_matches`` is the numeric core (arrays in, a ``PairTruth`` out);
``check_pairs`` drives it over a sequence's pairs through the PnP stage's matches (a
match cache reused); ``summarise`` gives the counts and medians; ``verdict_text`` the
one line the viewer shows (the chi2 after ``chi2_scale``, which it names when not 1).
Tests: tests/eval/test_truth.py (the exact room reads consistent, a planted 0.5 deg
rotation in one frame's pose file reads disputed with 0.5 deg measured, the residuals
against the optimum's).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from nerfels.eval.gt_check import (PoseFit, fit_epipolar, fit_reprojection, pose_floor, reprojection_residuals,
                                   robust_scale, sampson_residuals)

VERDICTS = ("consistent", "disputed", "unknown")
INLIER_MODES = ("auto", "pnp", "truth")


@dataclass(frozen=True)
class TruthConfig:
    """How a pair's truth is judged (module docstring).

    Attributes:
        inliers: ``auto`` (default), ``pnp`` (PnP's inliers) or ``truth`` (the matches
            within ``inlier_px`` of the truth's epipolar lines).
        inlier_px: the ``truth`` selection's Sampson threshold (query pixels); in (0, 50].
        min_matches: fewer inliers than this read ``unknown`` (5 parameters and a noise
            scale from the residuals need a margin); at least 8.
        level: the chi2 test's level (0.95: ``disputed`` above the 95% point).
        chi2_scale: the chi2 (and the likelihood ratio) are divided by it before the test
            and the p-value: a detector's over-dispersion, measured on an exact scene
            (``summarise``'s ``chi2_scale_to_median`` of a control run; SIFT on the demo
            room: 2.52, docs/results.md §3.75); 1 (default): the formal covariance as it is;
            in [1, 1e6].
    """

    inliers: str = "auto"
    inlier_px: float = 3.0
    min_matches: int = 15
    level: float = 0.95
    chi2_scale: float = 1.0

    def __post_init__(self) -> None:
        from nerfels.errors import ConfigError

        if self.inliers not in INLIER_MODES:
            raise ConfigError(f"inliers must be one of {', '.join(INLIER_MODES)}, got {self.inliers!r}")
        if not (isinstance(self.inlier_px, (int, float)) and math.isfinite(self.inlier_px) and 0 < self.inlier_px <= 50):
            raise ConfigError(f"inlier_px must be in (0, 50] pixels, got {self.inlier_px!r}")
        if not (isinstance(self.min_matches, int) and 8 <= self.min_matches <= 100000):
            raise ConfigError(f"min_matches must be an integer in [8, 100000], got {self.min_matches!r}")
        if not (isinstance(self.level, float) and 0.5 <= self.level < 1.0):
            raise ConfigError(f"level must be in [0.5, 1), got {self.level!r}")
        if not (isinstance(self.chi2_scale, (int, float)) and math.isfinite(self.chi2_scale)
                and 1.0 <= self.chi2_scale <= 1e6):
            raise ConfigError(f"chi2_scale must be in [1, 1e6], got {self.chi2_scale!r}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class TermCheck:
    """The truth against one term's optimum (epipolar: 5 dof, reprojection: 6).

    Attributes:
        verdict: ``consistent`` / ``disputed`` / ``unknown``.
        reason: why ``unknown`` (None otherwise).
        n: inliers the fit used.
        median_px_truth, median_px_optimum: median |residual| (pixels) at the truth and
            at the optimum.
        scale_px: the residuals' robust scale at the optimum (``1.4826 MAD``).
        chi2, dof, p: the truth's Mahalanobis distance squared from the optimum (the
            formal one, before ``chi2_scale``), its degrees of freedom and
            ``P(chi2_dof > chi2 / chi2_scale)``.
        chi2_scale: the ``TruthConfig.chi2_scale`` the verdict and ``p`` used.
        lr: ``2 (C(truth) - C(optimum)) / s^2`` over the residuals under 3 s at the
            optimum: the likelihood-ratio form of the same test (about chi2 where the
            cost is quadratic; far below it where the optimum lies in a curved valley,
            the rotation-translation ambiguity of a narrow view).
        r_deg: rotation angle between the truth and the optimum (degrees).
        sigma_r_deg: the optimum's formal rotation sigma (``sqrt(trace)``, degrees).
        t_dir_deg: angle between their translation directions (degrees).
        t_cm: distance of their translations (reprojection only; None for epipolar).
    """

    verdict: str
    reason: str | None = None
    n: int = 0
    median_px_truth: float | None = None
    median_px_optimum: float | None = None
    scale_px: float | None = None
    chi2: float | None = None
    dof: int | None = None
    p: float | None = None
    lr: float | None = None
    chi2_scale: float = 1.0
    r_deg: float | None = None
    sigma_r_deg: float | None = None
    t_dir_deg: float | None = None
    t_cm: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class PairTruth:
    """One pair's checks.

    Attributes:
        ref, query: the frame names.
        n_matches: the matcher's matches; n_inliers: those the checks use.
        epipolar: the depth-free check (its verdict is the pair's ``verdict``).
        reprojection: the depth check, None where the sequence has no depth.
        T_truth, T_epipolar, T_reprojection: ``[4, 4]`` the file's ``T_query_ref``
            and the two optima (None where not fitted).
    """

    ref: str
    query: str
    n_matches: int
    n_inliers: int
    epipolar: TermCheck
    reprojection: TermCheck | None
    T_truth: np.ndarray
    T_epipolar: np.ndarray | None = None
    T_reprojection: np.ndarray | None = None

    @property
    def verdict(self) -> str:
        return self.epipolar.verdict

    def to_dict(self) -> dict[str, Any]:
        def mat(T):
            return None if T is None else np.asarray(T, np.float64).tolist()

        return {"ref": self.ref, "query": self.query, "verdict": self.verdict, "n_matches": self.n_matches,
                "n_inliers": self.n_inliers, "epipolar": self.epipolar.to_dict(),
                "reprojection": None if self.reprojection is None else self.reprojection.to_dict(),
                "T_truth": mat(self.T_truth), "T_epipolar": mat(self.T_epipolar),
                "T_reprojection": mat(self.T_reprojection)}


def chi2_point(dof: int, level: float) -> float:
    """The ``level`` quantile of chi2 on ``dof`` (11.07 for 5 dof at 0.95)."""
    from scipy.stats import chi2

    return float(chi2.ppf(level, dof))


def _decide(floor, fit: PoseFit, config: TruthConfig, t_cm: bool) -> TermCheck:
    from scipy.stats import chi2 as chi2_dist

    x = floor.chi2 / config.chi2_scale
    return TermCheck(verdict="disputed" if x > chi2_point(floor.dof, config.level) else "consistent",
                     n=fit.n if fit.kind == "epipolar" else fit.n // 2, median_px_truth=floor.median_px,
                     median_px_optimum=floor.median_px_best, scale_px=fit.scale_px, chi2=floor.chi2,
                     dof=floor.dof, p=float(chi2_dist.sf(x, floor.dof)), lr=2.0 * floor.delta_cost,
                     chi2_scale=float(config.chi2_scale), r_deg=floor.r_deg,
                     sigma_r_deg=floor.sigma_r_deg, t_dir_deg=floor.t_dir_deg,
                     t_cm=100.0 * floor.t_m if t_cm and floor.t_m is not None else None)


def _fit_at_own_scale(fit: Callable[[np.ndarray, float, str], PoseFit], T0: np.ndarray,
                      residual: Callable[[np.ndarray], np.ndarray]) -> PoseFit:
    """``fit(T, scale_px, LOSS)`` from ``T0`` with the kernel at ``KERNEL_SCALES`` times the
    residuals' robust scale at ``T0``, then again from its end at the scale there.  Sub-pixel
    SIFT residuals (0.1-0.2 px) under a 1 px kernel are a plain least-squares fit, and the
    1-3 px matches an inlier set keeps swing a weakly constrained epipolar pose by degrees
    (the exact room's truth read chi2 in the hundreds); a redescending kernel at their own
    scale gives those matches almost no weight."""
    s = robust_scale(residual(T0))
    f = fit(T0, max(KERNEL_SCALES * s, 0.02) if math.isfinite(s) and s > 0 else 1.0, LOSS)
    s = KERNEL_SCALES * f.scale_px
    if math.isfinite(s) and s > 0:
        f = fit(f.T, max(s, 0.02), LOSS)
    return f


KERNEL_SCALES = 2.385
"""The robust kernel's scale in units of the residuals' ``1.4826 MAD`` (``_fit_at_own_scale``)."""
LOSS = "cauchy"
"""The second fit's kernel: redescending, so the 1-8 px matches a PnP or RANSAC inlier set keeps weigh
almost nothing at the residuals' own scale (``soft_l1`` there let them hold the exact room's truth at
chi2 ~15 with SIFT)."""


def check_matches(xy_ref: np.ndarray, xy_query: np.ndarray,  # [N, 2], [N, 2] pixels
                  K_ref: np.ndarray, K_query: np.ndarray,  # [3, 3], [3, 3]
                  T_truth: np.ndarray,  # [4, 4] the file's T_query_ref
                  points_ref: np.ndarray | None = None,  # [N, 3] reference camera (NaN: no depth)
                  inliers: np.ndarray | None = None,  # [N] bool: given (PnP's), else chosen here
                  config: TruthConfig = TruthConfig(), ref: str = "ref", query: str = "query") -> PairTruth:
    """One pair's checks from its matches (module docstring).  ``inliers``: PnP's, used
    under ``pnp`` (and ``auto`` with depth); None: the depth-free ``truth`` selection.
    ``points_ref`` None (or no finite row): no depth check.  Deterministic: nothing is drawn."""
    xy_ref = np.asarray(xy_ref, np.float64).reshape(-1, 2)
    xy_query = np.asarray(xy_query, np.float64).reshape(-1, 2)
    if xy_ref.shape != xy_query.shape:
        raise ValueError(f"check_matches: xy_ref {xy_ref.shape} and xy_query {xy_query.shape} differ")
    T_truth = np.asarray(T_truth, np.float64)
    n = len(xy_ref)
    has_depth = points_ref is not None and bool(np.isfinite(np.asarray(points_ref, np.float64)).all(1).any())

    def unknown(reason, k=0):
        return TermCheck(verdict="unknown", reason=reason, n=k)

    def result(epi, rep, k, T_epi=None, T_rep=None):
        return PairTruth(ref, query, n, k, epi, rep, T_truth, T_epi, T_rep)

    if not np.linalg.norm(T_truth[:3, 3]) > 0:
        why = "the truth has no translation: no epipolar geometry"
        return result(unknown(why), unknown(why) if has_depth else None, 0)

    def sampson(T, a=xy_ref, b=xy_query):
        return sampson_residuals(a, b, K_ref, K_query, T)

    px = float(config.inlier_px)
    mode = config.inliers
    if mode == "auto":
        mode = "pnp" if inliers is not None and has_depth else "truth"
    if mode == "pnp":
        if inliers is None:
            raise ValueError("check_matches: inliers='pnp' needs the PnP stage's inliers")
        keep = np.asarray(inliers, bool).reshape(-1)
        if keep.shape != (n,):
            raise ValueError(f"check_matches: inliers has {keep.shape[0]} rows for {n} matches")
    else:  # depth-free: the matches the truth explains (a set biased towards the truth, if anything)
        keep = np.abs(np.nan_to_num(sampson(T_truth), nan=np.inf)) < px
    k = int(keep.sum())
    if k < config.min_matches:
        why = (f"{k} PnP inliers of {n} matches ({config.min_matches} needed)" if mode == "pnp" else
               f"{k} of {n} matches within {px:g} px of the truth's epipolar lines ({config.min_matches} needed)")
        return result(unknown(why, k), unknown(why, k) if has_depth else None, k)

    a, b = xy_ref[keep], xy_query[keep]
    fit = _fit_at_own_scale(lambda T0, s, loss: fit_epipolar(a, b, K_ref, K_query, T0, s, loss), T_truth,
                            lambda T: sampson(T, a, b))
    floor = pose_floor(fit, T_truth, lambda T: sampson(T, a, b))
    epi = _decide(floor, fit, config, t_cm=False)

    rep, T_rep = None, None
    if has_depth:
        P = np.asarray(points_ref, np.float64)[keep]
        ok = np.isfinite(P).all(1) & (P[:, 2] > 0)
        if ok.sum() < config.min_matches:
            rep = unknown(f"{int(ok.sum())} inliers with depth ({config.min_matches} needed)", int(ok.sum()))
        else:
            P, q = P[ok], b[ok]
            fit_r = _fit_at_own_scale(lambda T0, s, L: fit_reprojection(P, q, K_query, T0, s, L), T_truth,
                                      lambda T: reprojection_residuals(P, q, K_query, T).ravel())
            floor_r = pose_floor(fit_r, T_truth, lambda T: reprojection_residuals(P, q, K_query, T).ravel())
            rep, T_rep = _decide(floor_r, fit_r, config, t_cm=True), fit_r.T
    return result(epi, rep, k, fit.T, T_rep)


# ---------------------------------------------------------------- over a sequence
def frame_problem(seq, name: str) -> str | None:
    """Why ``name`` (a frame name or index, as ``--ref`` takes it) names no usable frame
    of ``seq`` (no such frame; its pose not finite), else None; reads no image."""
    if name in seq.names:
        i = seq.names.index(name)
    elif name.lstrip("-").isdigit() and -len(seq) <= int(name) < len(seq):
        i = int(name) % len(seq)
    else:
        return f"frame {name!r} is not in {seq.root} ({len(seq)} frames, e.g. {', '.join(seq.names[:3])})"
    if not np.isfinite(np.asarray(seq.poses[i], np.float64)).all():
        return f"frame {seq.names[i]!r} of {seq.root} has no ground-truth pose (its pose is not finite)"
    return None


def pnp_stage(features: str = "sift", match_cache=None, seed: int = 0, options: dict | None = None,
              keypoint_noise_px: float = 0.0, pnp_memo=None):
    """The PnP stage (``get_method("pnp", ...)``: the matches, seed and inliers of every
    method built on PnP) of ``features``' preset and ``options``, matching through
    ``pnp_memo`` or a disk-only ``PnPMemo`` on ``match_cache`` (the cache ``nerfels eval``
    writes) where given; a caller's ``pnp_memo`` answers the PnP solve too (the viewer's
    truth line and a Run on the pair then compute PnP once between them)."""
    from nerfels.methods import MethodContext, get_method
    from nerfels.methods.memo import PnPMemo

    memo = pnp_memo if pnp_memo is not None else PnPMemo(size=0, root=match_cache) if match_cache else None
    ctx = MethodContext(features=features, seed=seed, options=dict(options or {}),
                        keypoint_noise_px=keypoint_noise_px, pnp_memo=memo)
    stage = get_method("pnp", ctx)
    return pnp_memo.wrap_stage(stage) if pnp_memo is not None else stage


def solve_with_truth(stage, ref, query, seed: int = 0):
    """``(stage.solve(ref, query), the file's T_query_ref [4, 4], the pair's seed)``: the
    global generators seeded with the pair's seed for the solve and put back after it (as
    ``nerfels eval`` does), the
    truth ``inv(T_world_query) T_world_ref`` projected onto SE(3) (float32 pose files);
    ``scripts/gt_floor.py collect`` and ``check_pairs`` share it."""
    from nerfels.data.pairs import pair_seed
    from nerfels.geometry.numpy_ops import nearest_rigid, relative_pose
    from nerfels.numerics import global_rngs_seeded

    s = pair_seed(seed, ref.name, query.name)
    T = relative_pose(nearest_rigid(ref.T_world_cam), nearest_rigid(query.T_world_cam))
    with global_rngs_seeded(s):  # the caller's generators put back after the solve
        return stage.solve(ref, query), T, s


def check_pairs(seq, pairs: Sequence[tuple[str, str]], *, features: str = "sift", match_cache=None,
                seed: int = 0, options: dict | None = None, keypoint_noise_px: float = 0.0,
                config: TruthConfig = TruthConfig(), pnp_memo=None,
                on_pair: Callable[[PairTruth], None] | None = None) -> Iterator[PairTruth]:
    """``check_matches`` of each ``(ref, query)`` of ``seq`` (names or indices) on the
    PnP stage's matches (``features``' preset, ``options`` as ``nerfels eval`` takes
    them, ``keypoint_noise_px`` for the ``gt`` preset, the pair's seed, read from
    ``match_cache`` where it holds them, or through ``pnp_memo``, a
    ``nerfels.methods.memo.PnPMemo`` a caller shares: the viewer's); the truth is
    ``inv(T_world_query) T_world_ref`` projected onto SE(3) (float32 pose files)."""
    stage = pnp_stage(features=features, match_cache=match_cache, seed=seed, options=options,
                      keypoint_noise_px=keypoint_noise_px, pnp_memo=pnp_memo)
    for ref_name, query_name in pairs:
        ref, query = seq.find_frame(str(ref_name)), seq.find_frame(str(query_name))
        st, T, _ = solve_with_truth(stage, ref, query, seed)
        m = st.matches
        points = np.where(st.lifted.valid[:, None], st.lifted.points, np.nan) if len(m) else None
        given = st.inliers if st.pnp.ok else None  # auto: PnP's inliers where PnP solved the pair
        if config.inliers == "pnp" and given is None:
            why = f"PnP found no pose ({st.pnp.reason}): no PnP inliers"
            none = TermCheck(verdict="unknown", reason=why)
            rec = PairTruth(ref.name, query.name, len(m), 0, none, none if points is not None else None, T)
            if on_pair is not None:
                on_pair(rec)
            yield rec
            continue
        rec = check_matches(m.xy_ref, m.xy_query, ref.K, query.K, T, points_ref=points, inliers=given,
                            config=config, ref=ref.name, query=query.name)
        if on_pair is not None:
            on_pair(rec)
        yield rec


# ---------------------------------------------------------------- the summary and the words
def _median(xs) -> float | None:
    xs = [float(x) for x in xs if x is not None and math.isfinite(float(x))]
    return float(np.median(xs)) if xs else None


def summarise(records: Sequence[dict]) -> dict[str, Any]:
    """Counts of each verdict and medians over the decided pairs (``PairTruth.to_dict``
    records), for the epipolar check and, where any pair has depth, the reprojection one."""
    out: dict[str, Any] = {"pairs": len(records)}
    for term in ("epipolar", "reprojection"):
        checks = [r[term] for r in records if r.get(term) is not None]
        if not checks:
            out[term] = None
            continue
        decided = [c for c in checks if c["verdict"] != "unknown"]
        s = {"counts": {v: sum(c["verdict"] == v for c in checks) for v in VERDICTS}}
        for key in ("chi2", "p", "lr", "r_deg", "sigma_r_deg", "t_dir_deg", "median_px_truth", "median_px_optimum",
                    "scale_px", "n"):
            s[f"median_{key}"] = _median(c[key] for c in decided)
        if term == "reprojection":
            s["median_t_cm"] = _median(c["t_cm"] for c in decided)
        # on an exact scene: the --chi2-scale that brings this run's median (formal) chi2 to
        # the median of chi2 on its dof (4.35 on 5): a detector's over-dispersion
        dof = next((c["dof"] for c in decided if c.get("dof")), None)
        s["chi2_scale_to_median"] = (None if s["median_chi2"] is None or dof is None
                                     else s["median_chi2"] / chi2_point(dof, 0.5))
        out[term] = s
    out["counts"] = out["epipolar"]["counts"] if out["epipolar"] else {v: 0 for v in VERDICTS}
    return out


def verdict_text(rec: dict) -> str:
    """One line on a ``PairTruth.to_dict`` record's depth-free verdict: ``truth
    consistent with the matches (chi2 3.1 on 5 dof)``, ``truth disputed by the matches
    (chi2 184, 0.43° from their optimum)``, ``truth unknown: 7 PnP inliers of 9 matches (15
    needed)``."""
    e = rec["epipolar"]
    if e["verdict"] == "unknown":
        return f"truth unknown: {e['reason']}"
    x = e["chi2"] / (e.get("chi2_scale") or 1.0)
    chi2 = f"{x:.1f}" if x < 100 else f"{x:.0f}"
    if (e.get("chi2_scale") or 1.0) != 1.0:
        chi2 += f" after /{e['chi2_scale']:g}"
    if e["verdict"] == "consistent":
        return f"truth consistent with the matches (chi2 {chi2} on {e['dof']} dof)"
    return f"truth disputed by the matches (chi2 {chi2}, {e['r_deg']:.2f}° from their optimum)"


COLOURS = {"consistent": "#2a9d4b", "disputed": "#d1495b", "unknown": "#8d8d8d"}


def truth_figure(doc: dict):
    """``truth.png``'s figure (a matplotlib ``Figure`` on an Agg canvas) of ``truth.json``'s
    document: per pair the median |Sampson| at the truth against at the optimum, coloured
    by verdict (the diagonal: the truth as good as the optimum), and the histogram of the
    rotation between the truth and the optimum."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4.2), dpi=100)
    FigureCanvasAgg(fig)
    ax, bx = fig.subplots(1, 2)
    pairs = doc["pairs"]
    decided = [p for p in pairs if p["epipolar"]["verdict"] != "unknown"]
    top = 1e-3
    for v in ("consistent", "disputed"):
        xs = [p["epipolar"]["median_px_optimum"] for p in decided if p["verdict"] == v]
        ys = [p["epipolar"]["median_px_truth"] for p in decided if p["verdict"] == v]
        if xs:
            ax.scatter(xs, ys, s=18, c=COLOURS[v], label=f"{v} ({len(xs)})", alpha=0.85)
            top = max(top, max(xs), max(ys))
    ax.plot([0, 1.05 * top], [0, 1.05 * top], color="0.5", lw=0.8, ls="--", label="truth = optimum")
    ax.set_xlim(0, 1.05 * top)
    ax.set_ylim(0, 1.05 * top)
    ax.set_xlabel("median |Sampson| at the matches' optimum (px)")
    ax.set_ylabel("median |Sampson| at the file's truth (px)")
    n_unknown = len(pairs) - len(decided)
    ax.set_title(f"{len(pairs)} pairs" + (f" ({n_unknown} unknown, not drawn)" if n_unknown else ""), fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    r = [p["epipolar"]["r_deg"] for p in decided]
    if r:
        bins = np.linspace(0, max(max(r), 1e-3) * 1.05, 21)
        for v in ("consistent", "disputed"):
            rv = [p["epipolar"]["r_deg"] for p in decided if p["verdict"] == v]
            if rv:
                bx.hist(rv, bins=bins, color=COLOURS[v], alpha=0.8, label=v)
        bx.axvline(float(np.median(r)), color="k", lw=0.8, ls=":", label=f"median {np.median(r):.3f}°")
        bx.legend(fontsize=8)
    bx.set_xlabel("rotation between the truth and the matches' optimum (deg)")
    bx.set_ylabel("pairs")
    c = doc["summary"]["counts"]
    fig.suptitle(f"nerfels truth: {Path(doc.get('dataset', '')).name} — consistent {c['consistent']}, disputed "
                 f"{c['disputed']}, unknown {c['unknown']} (chi2 on 5 dof, {100 * doc['config']['level']:.0f}%)",
                 fontsize=10)
    fig.tight_layout()
    return fig


__all__ = ["TruthConfig", "TermCheck", "PairTruth", "check_matches", "check_pairs",
           "frame_problem", "pnp_stage", "solve_with_truth", "summarise", "verdict_text", "truth_figure", "chi2_point", "VERDICTS"]
