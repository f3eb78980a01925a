"""Summary statistics of relative-pose errors over a set of pairs.

Every function takes per-pair errors as 1-D arrays where a failed pair has error
``inf``: a failure then counts in the denominator of medians, recalls and AUCs (it
is never "under" a threshold) and is excluded from the cut-off means of the paper's
Table 1 (``inf`` is never under a cut-off).  NaN is not a valid error and is refused.

Summaries are plain dicts of Python floats/ints with ``None`` where a value does not
exist (the median when more than half the pairs failed, a mean over zero pairs), so
they serialise to strict JSON as they are.

:func:`nerfels.eval.reference.pose_auc_reference` integrates the curve of
:func:`pose_auc` numerically, for the tests.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

#: Translation-error cut-offs (metres) of the paper's Table 1.
CUTOFFS_M: tuple[float, ...] = (0.25, 0.5, 1.0)
#: (translation metres, rotation degrees) thresholds of the joint recalls.
RECALL_THRESHOLDS: tuple[tuple[float, float], ...] = ((0.05, 5.0), (0.10, 10.0))
#: Rotation-error thresholds (degrees) of the pose AUCs.
AUC_THRESHOLDS_DEG: tuple[float, ...] = (5.0, 10.0, 20.0)


def as_errors(values: Sequence[float | None] | np.ndarray, name: str = "errors") -> np.ndarray:
    """Errors as a float64 ``[N]`` array, ``None`` (a failed pair in JSON) as ``inf``.

    ValueError on NaN or negative values: both mean a bug upstream, not a failure.
    """
    arr = np.array([math.inf if v is None else v for v in values], dtype=np.float64).reshape(-1)
    if np.isnan(arr).any():
        raise ValueError(f"{name}: NaN error at positions {np.flatnonzero(np.isnan(arr))[:10].tolist()}")
    if (arr < 0).any():
        raise ValueError(f"{name}: negative error at positions {np.flatnonzero(arr < 0)[:10].tolist()}")
    return arr


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def median_error(errors: np.ndarray) -> float | None:  # errors: [N]
    """Median with failures as ``inf``; None for no pairs or when the median is a failure."""
    if errors.size == 0:
        return None
    return _finite_or_none(float(np.median(errors)))


def recall(t_errs: np.ndarray, r_errs: np.ndarray, t_max: float, r_max: float) -> float | None:
    """Fraction of all pairs with ``t_err < t_max`` and ``r_err < r_max`` (None if no pairs)."""
    if t_errs.size == 0:
        return None
    return float(np.mean((t_errs < t_max) & (r_errs < r_max)))


def cutoff_means(t_errs: np.ndarray, r_errs: np.ndarray, cutoff_m: float) -> dict[str, Any]:
    """The paper's Table 1 entry at one cut-off: mean errors over pairs with ``t_err < cutoff_m``.

    Returns ``{"n", "mean_t_err_m", "mean_r_err_deg"}``; the means are None when no pair
    is under the cut-off.
    """
    keep = t_errs < cutoff_m
    n = int(keep.sum())
    if n == 0:
        return {"n": 0, "mean_t_err_m": None, "mean_r_err_deg": None}
    return {"n": n, "mean_t_err_m": float(t_errs[keep].mean()), "mean_r_err_deg": float(r_errs[keep].mean())}


def pose_auc(errors: np.ndarray, thresholds: Sequence[float]) -> list[float | None]:
    """Area under the recall-vs-error curve up to each threshold, divided by the threshold.

    The standard pose AUC of SuperGlue / LightGlue (``cal_error_auc``): sort the N
    errors ``e_(1) <= ... <= e_(N)``, take the curve through ``(0, 0)`` and the points
    ``(e_(i), i / N)`` joined by straight lines, hold it flat from the last error under
    ``t`` to ``t``, and integrate it over ``[0, t]`` with the trapezoid rule:

        AUC@t = (1 / t) * integral_0^t recall(e) de

    Failures (``inf``) never reach the curve's support but count in N.  None for no pairs.
    """
    if errors.size == 0:
        return [None for _ in thresholds]
    e_sorted = np.sort(errors)
    n = e_sorted.size
    e = np.concatenate([[0.0], e_sorted])
    r = np.concatenate([[0.0], np.arange(1, n + 1) / n])
    aucs: list[float | None] = []
    for t in thresholds:
        # Points strictly below t, then the curve held at its last value up to t.
        last = int(np.searchsorted(e, t))
        xs = np.concatenate([e[:last], [t]])
        ys = np.concatenate([r[:last], [r[last - 1]]])
        aucs.append(float(np.sum(np.diff(xs) * (ys[1:] + ys[:-1]) / 2.0) / t))
    return aucs


def cumulative_curve(errors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cumulative error curve: sorted finite errors ``[M]`` and the fraction of *all*
    N pairs at or below each ``[M]`` (so failures keep the curve below 1)."""
    finite = np.sort(errors[np.isfinite(errors)])
    frac = np.arange(1, finite.size + 1) / max(errors.size, 1)
    return finite, frac


def summarize(t_errs: Sequence[float | None] | np.ndarray, r_errs: Sequence[float | None] | np.ndarray) -> dict:
    """All summary numbers of one run.

    Args:
        t_errs: translation errors in metres ``[N]``, ``inf`` or None for failed pairs.
        r_errs: rotation errors in degrees ``[N]``, same pairs in the same order.

    Returns:
        ``{"n_pairs", "n_failed", "median_t_err_m", "median_r_err_deg",
        "cutoffs": {"0.25"|"0.5"|"1.0": {"n", "mean_t_err_m", "mean_r_err_deg"}},
        "recall": {"5cm_5deg", "10cm_10deg"}, "auc_r_deg": {"5", "10", "20"}}``.
        A pair failed when either error is infinite.
    """
    t = as_errors(t_errs, "t_errs")
    r = as_errors(r_errs, "r_errs")
    if t.shape != r.shape:
        raise ValueError(f"t_errs has {t.size} pairs but r_errs has {r.size}")
    # One failure mark for both: a pose either exists or it does not.
    failed = ~(np.isfinite(t) & np.isfinite(r))
    t = np.where(failed, math.inf, t)
    r = np.where(failed, math.inf, r)
    recalls = {
        f"{round(tm * 100)}cm_{round(rd)}deg": recall(t, r, tm, rd) for tm, rd in RECALL_THRESHOLDS
    }
    aucs = pose_auc(r, AUC_THRESHOLDS_DEG)
    return {
        "n_pairs": int(t.size),
        "n_failed": int(failed.sum()),
        "median_t_err_m": median_error(t),
        "median_r_err_deg": median_error(r),
        "cutoffs": {str(c): cutoff_means(t, r, c) for c in CUTOFFS_M},
        "recall": recalls,
        "auc_r_deg": {f"{th:g}": a for th, a in zip(AUC_THRESHOLDS_DEG, aucs)},
    }
