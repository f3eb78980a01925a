"""The verdict on one solved pair, in words (pure: no viewer).

``verdict(...)`` says, from the poses and counts of a run, whether the refinement made
PnP's pose better or worse against the ground truth, how it started and ended, on how
many matches and inliers, the inliers' median reprojection residual, the time per stage
and, for a failed pair, why.  ``timeline_verdict`` reads those inputs off a
``viser_app.state.Timeline`` (its ``PnPMatches`` and the events of its pose stage,
``Timeline.pose_stage``: ``refine``, or ``dense`` / ``direct`` / ``inerf``'s own) and, when
the run finished in this process, its ``PoseResult``.

Units: translation errors in **centimetres**, rotation errors in degrees (the viewer's
units throughout; recordings and the CLI's JSON keep metres).

Kinds (``Verdict.kind``):

- ``"better"`` / ``"worse"``: the final pose is nearer to / farther from the ground
  truth than PnP's in both translation and rotation (one may be equal);
- ``"mixed"``: one nearer, the other farther (both said in words);
- ``"same"``: equal errors (the refinement did not move the pose);
- ``"failed"``: no final pose (PnP failed, the method failed the pair, the solve
  raised), with the reason;
- ``"no_ground_truth"``: a final pose but nothing to compare it with;
- ``"running"``: no final pose yet.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels_viz.evidence import inlier_residuals

SEP = " \u00b7 "
STAGE_ORDER = ("features", "pnp", "select", "invert", "bake", "refine")


@dataclass(frozen=True)
class Verdict:
    """``kind`` (module docstring), ``headline`` (markdown, one line), ``lines``
    (markdown, the facts under it), ``errors``: ``{"start" | "pnp" | "final": (cm, deg)}``."""

    kind: str
    headline: str
    lines: tuple[str, ...] = ()
    errors: dict = field(default_factory=dict)

    @property
    def markdown(self) -> str:
        return "  \n".join((self.headline, *self.lines))


def _err(T, T_gt) -> tuple[float, float] | None:
    if T is None or T_gt is None:
        return None
    T = np.asarray(T, np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        return None
    t, r = pose_errors_np(T, np.asarray(T_gt, np.float64))
    return 100.0 * float(t), float(r)


def _fmt(e: tuple[float, float]) -> str:
    return f"{e[0]:.2f} cm, {e[1]:.2f} deg"


def _signed(d: float, unit: str) -> str:
    return f"{d:+.2f} {unit}".replace("-", "\u2212")


def _seconds_line(seconds: dict | None) -> str | None:
    if not seconds:
        return None
    keys = [k for k in STAGE_ORDER if k in seconds] + sorted(k for k in seconds if k not in STAGE_ORDER)
    parts = [f"{k} {float(seconds[k]):.1f} s" for k in keys if seconds[k] is not None]
    total = sum(float(seconds[k]) for k in keys if seconds[k] is not None)
    return f"time: {SEP.join(parts)} (total {total:.1f} s)" if parts else None


def verdict(T_gt: np.ndarray | None, T_pnp: np.ndarray | None, T_start: np.ndarray | None,
            T_final: np.ndarray | None, *, status: str = "ok", reason: str = "",
            n_matches: int | None = None, n_inliers: int | None = None, n_valid_depth: int | None = None,
            residual_px: tuple[float | None, float | None] = (None, None), seconds: dict | None = None,
            done: bool = True, converged: bool | None = None) -> Verdict:
    """The verdict on a run (module docstring).

    Args:
        T_gt, T_pnp, T_start, T_final: ``[4, 4]`` ``T_query_ref`` of the ground truth,
            PnP, the refinement's start (PnP's unless dragged or perturbed) and the final
            pose; each may be None.
        status, reason: the run's (``"failed"`` with its reason; ``"fallback"``: the
            refinement returned PnP's pose).
        n_matches, n_inliers, n_valid_depth: PnP's counts.
        residual_px: the inliers' median reprojection residual (px) at the start and at
            the final pose.
        seconds: wall time per stage.
        done: False while the solve runs.
        converged: the refinement's own convergence flag, when known.
    """
    e_pnp, e_start, e_final = _err(T_pnp, T_gt), _err(T_start, T_gt), _err(T_final, T_gt)
    errors = {k: v for k, v in (("pnp", e_pnp), ("start", e_start), ("final", e_final)) if v is not None}
    counts = []
    if n_matches is not None:
        counts.append(f"{n_matches} matches")
    if n_valid_depth is not None:
        counts.append(f"{n_valid_depth} with depth")
    if n_inliers is not None:
        counts.append(f"{n_inliers} inliers")
    r0, r1 = residual_px
    if r0 is not None and np.isfinite(r0):
        counts.append(f"median inlier residual {r0:.2f} px" + (f" \u2192 {r1:.2f} px" if r1 is not None
                                                                 and np.isfinite(r1) else ""))
    lines = [SEP.join(counts)] if counts else []
    if e_pnp is not None:
        lines.append(f"PnP: {_fmt(e_pnp)}")
    sec = _seconds_line(seconds)
    if status == "failed" or (done and T_final is None):
        why = reason or "no final pose"
        return Verdict("failed", f"**failed**: {why}", tuple(lines + ([sec] if sec else [])), errors)
    if T_final is None:
        return Verdict("running", "**running** ...", tuple(lines + ([sec] if sec else [])), errors)
    if status == "fallback":
        lines.insert(0, f"the refinement fell back to its start{': ' + reason if reason else ''}")
    if converged is False:
        lines.insert(0, "the refinement did not converge (stopped at its iteration limit)")
    if e_final is None:
        kind, head = "no_ground_truth", "**no ground truth**: the final pose cannot be judged"
    else:
        ref = e_start if e_start is not None else e_pnp
        move = ""
        if ref is not None:
            move = (f"{_fmt(ref)} \u2192 {_fmt(e_final)} ({_signed(e_final[0] - ref[0], 'cm')}, "
                    f"{_signed(e_final[1] - ref[1], 'deg')})")
        else:
            move = _fmt(e_final)
        if e_pnp is None:
            kind, words = "no_pnp", "no PnP pose to compare with"
        else:
            dt, dr = np.sign(round(e_final[0] - e_pnp[0], 6)), np.sign(round(e_final[1] - e_pnp[1], 6))
            if dt == 0 and dr == 0:
                kind, words = "same", "same as PnP"
            elif dt <= 0 and dr <= 0:
                kind, words = "better", "better than PnP"
            elif dt >= 0 and dr >= 0:
                kind, words = "worse", "worse than PnP"
            else:
                kind = "mixed"
                words = (f"translation {'better' if dt < 0 else 'worse'} than PnP, "
                         f"rotation {'better' if dr < 0 else 'worse'} than PnP")
        head = f"**{words}**: {move}"
        if e_start is not None and e_pnp is not None and not np.allclose(e_start, e_pnp):
            lines.insert(0, "started away from PnP (a dragged or perturbed start)")
    if sec:
        lines.append(sec)
    return Verdict(kind, head, tuple(lines), errors)


def median_residual(matches, T: np.ndarray | None) -> float | None:
    """The PnP inliers' median reprojection residual (px) of a ``PnPMatches`` at ``T``."""
    if matches is None or T is None:
        return None
    _, _, px = inlier_residuals(matches.xy_query, matches.points_ref, matches.inliers, matches.K_query, T)
    return float(np.median(px)) if len(px) else None


def timeline_verdict(tl, result=None, error: str | None = None, done: bool = True) -> Verdict:
    """``verdict`` of a ``viser_app.state.Timeline`` (its ``matches``, refine start / end,
    stage seconds) and, when known, the run's ``PoseResult`` and error text."""
    m = getattr(tl, "matches", None)
    T_pnp = None
    status, reason, seconds = "ok", "", dict(getattr(tl, "stage_seconds", {}) or {})
    n_matches = n_inliers = n_valid = None
    if m is not None:
        T_pnp = m.T_query_ref if np.isfinite(m.T_query_ref).all() else None
        n_matches, n_inliers = m.result.get("n_matches"), m.result.get("n_inliers")
        n_valid = m.result.get("n_valid_depth")
        if m.result.get("status") == "failed":
            status, reason = "failed", f"PnP: {m.result.get('reason', '')}"
        for k, v in (m.result.get("seconds") or {}).items():
            seconds.setdefault(k, v)
    T_start, T_final = tl.T_query_ref_init, tl.T_query_ref_final
    stage = tl.pose_stage() if hasattr(tl, "pose_stage") else "refine"
    own = [st for st in tl.steps if st.stage == stage]
    if stage != "refine" and own:  # a method whose own stage moves the pose (dense, direct, inerf)
        T_start = np.asarray(own[0].event.T_query_ref, np.float64).reshape(4, 4)
        if stage in tl.results:  # ended: its last step is the pose it returned
            T_final = np.asarray(own[-1].event.T_query_ref, np.float64).reshape(4, 4)
    refine = tl.results.get(stage, {})
    if refine.get("status") == "fallback":
        status, reason = "fallback", str(refine.get("message", ""))
    converged = refine.get("converged")
    if result is not None:
        n_matches, n_inliers = result.n_matches, result.n_inliers
        seconds = {**seconds, **{k: v for k, v in result.seconds.items() if v is not None}}
        if result.status == "failed":  # PnP's own failure keeps its stage's name
            status, reason = "failed", reason if reason.startswith("PnP: ") else (result.reason or reason)
        else:
            T_final = result.T_query_ref
            if result.T_query_ref_init is not None:
                T_start = result.T_query_ref_init
            if T_pnp is None and result.T_query_ref_init is None:  # the pnp method: its pose is PnP's
                T_pnp = result.T_query_ref
    elif T_final is None and m is not None and not tl.steps and done and status != "failed":
        T_final = T_pnp  # a pnp history: PnP is the final pose
    if error:
        status, reason = "failed", error
    if T_start is None:
        T_start = T_pnp
    return verdict(tl.T_query_ref_gt, T_pnp, T_start, T_final, status=status, reason=reason,
                   n_matches=n_matches, n_inliers=n_inliers, n_valid_depth=n_valid,
                   residual_px=(median_residual(m, T_start), median_residual(m, T_final)),
                   seconds=seconds or None, done=done, converged=converged)


__all__ = ["Verdict", "verdict", "timeline_verdict", "median_residual"]
