"""Paired statistics of two evaluation runs on the same pairs (issue 20, docs/results.md §3.43).

Medians of ~20 pairs move by hundredths of a degree when pairs near the median swap, and
a ground truth with its own ~0.3° per frame (HoloLens, §3.37-§3.40) cannot certify a line
such as "0.75x PnP's median".  What it can say is which of two runs lies nearer on the
same pairs, and whether a change of a median is distinguishable from none.  Given a
*baseline* run and another run (each the dict ``nerfels eval`` writes to results.json),
this module gives, for the rotation and the translation error separately:

- the per-pair change ``other - baseline`` (negative: the other run nearer the truth);
- "nearer on k of n": the exact two-sided binomial (sign) test of ``P(nearer) = 1/2``
  (``sign_test``; pairs with no change are ties, left out of ``n`` and counted), and the
  Clopper-Pearson interval of the share nearer;
- the Wilcoxon signed-rank test of the changes (``wilcoxon``: zero changes dropped, tied
  magnitudes averaged; the exact null distribution for ``n <= 50`` without ties, else the
  normal approximation with the tie correction and no continuity correction, as
  ``scipy.stats.wilcoxon``'s ``method="exact"`` / ``"approx"``);
- a seeded paired bootstrap (``paired_bootstrap``: the pairs resampled with replacement,
  both runs' errors of a pair together) of the ratio of the medians and of the change of
  the median (``median(other) - median(baseline)``), with percentile intervals read as
  order statistics (so a failed pair's ``inf`` never interpolates to NaN).

**Failures.**  The baseline's failed pairs are left out and counted (``n_baseline_failed``):
medians are over the pairs the baseline solved, as every accuracy claim of the project.  A
pair the other run failed and the baseline solved counts as an error of ``+inf``: farther on
the sign test, the largest change in the Wilcoxon ranks, and in the medians as in
``metrics.summarize`` (a median that lands on a failure is ``inf``).

**An alternative reference.**  ``read_reference`` reads a pose per pair (a results.json-shaped
file, ``{"pairs": [{"ref", "query", "status", "T_query_ref"}, ...]}``, as ``nerfels eval`` or
``scripts/pseudo_gt.py poses`` writes it) and ``rescore`` replaces a run's ``t_err_m`` /
``r_err_deg`` by its pose's distance from that reference (``pose_errors_np``); the
reference's own failed pairs are left out and counted.

``holm`` adjusts a family of p-values (every run and quantity of one comparison, in
``compare_paired``'s ``*_p_holm``).  ``compare_paired`` ties it together; ``nerfels compare --baseline DIR [--reference FILE]``
writes it into compare.json and table.md (``format_paired``) and draws ``paired.png``
(``plot_paired``).  Slow references: tests compare ``sign_test`` with
``scipy.stats.binomtest`` and ``wilcoxon`` with ``scipy.stats.wilcoxon``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from nerfels.errors import DatasetError

QUANTITIES = (("r", "r_err_deg", "deg"), ("t", "t_err_m", "m"))
EXACT_MAX_N = 50  # the Wilcoxon's exact null distribution up to this many non-zero changes


def _names(keys: Sequence[tuple], limit: int = 4) -> str:
    shown = [" -> ".join(k[-2:]) if len(k) == 2 else f"{k[0]}: {k[1]} -> {k[2]}" for k in list(keys)[:limit]]
    more = f" and {len(keys) - limit} more" if len(keys) > limit else ""
    return ", ".join(shown) + more


def _key(rec: dict) -> tuple:
    return (rec["ref"], rec["query"]) if rec.get("scene") is None else (rec["scene"], rec["ref"], rec["query"])


def _error(rec: dict, field: str) -> float:
    """A record's error, ``inf`` for a failed pair."""
    v = rec.get(field)
    if rec.get("status") != "ok" or v is None:
        return math.inf
    v = float(v)
    if not (v >= 0.0):  # NaN or negative: a bug upstream, not a failure
        raise ValueError(f"pair {_names([_key(rec)])}: {field} is {v}")
    return v


# ---------------------------------------------------------------------------------------------
# The tests (pure functions of the per-pair changes)


@dataclass(frozen=True)
class SignTest:
    """"Nearer on ``nearer`` of ``n``": ``nearer`` changes below 0, ``farther`` above,
    ``ties`` exactly 0 (not in ``n``); ``p`` the exact two-sided binomial p of a share
    1/2; ``share_ci`` the Clopper-Pearson interval of the share nearer at ``confidence``
    (``(0, 1)`` when ``n`` is 0)."""

    nearer: int
    farther: int
    ties: int
    p: float
    share_ci: tuple[float, float]
    confidence: float

    @property
    def n(self) -> int:
        return self.nearer + self.farther


def _binom_cdf_half(k: int, n: int) -> float:
    """``P(X <= k)`` for ``X ~ Binomial(n, 1/2)``, exactly summed in log space."""
    if k < 0:
        return 0.0
    if k >= n:
        return 1.0
    logs = [math.lgamma(n + 1) - math.lgamma(i + 1) - math.lgamma(n - i + 1) - n * math.log(2.0) for i in range(k + 1)]
    m = max(logs)
    return float(min(1.0, math.exp(m) * sum(math.exp(v - m) for v in logs)))


def clopper_pearson(k: int, n: int, confidence: float) -> tuple[float, float]:
    """The exact (Clopper-Pearson) interval of a binomial share, ``k`` of ``n``."""
    from scipy.special import betaincinv

    if n == 0:
        return 0.0, 1.0
    a = (1.0 - confidence) / 2.0
    lo = 0.0 if k == 0 else float(betaincinv(k, n - k + 1, a))
    hi = 1.0 if k == n else float(betaincinv(k + 1, n - k, 1.0 - a))
    return lo, hi


def sign_test(changes: Sequence[float], confidence: float = 0.9) -> SignTest:
    """The exact sign test of per-pair ``changes`` (``inf`` allowed: a failure, farther)."""
    d = np.asarray(changes, dtype=np.float64).reshape(-1)
    if np.isnan(d).any():
        raise ValueError("sign_test: NaN change")
    nearer, farther = int((d < 0).sum()), int((d > 0).sum())
    n = nearer + farther
    k = min(nearer, farther)
    p = 1.0 if n == 0 else min(1.0, 2.0 * _binom_cdf_half(k, n))
    return SignTest(nearer, farther, int(d.size - n), p, clopper_pearson(nearer, n, confidence), confidence)


@dataclass(frozen=True)
class Wilcoxon:
    """The signed-rank test: ``n`` non-zero changes (``zeros`` dropped), ``r_plus`` /
    ``r_minus`` the rank sums of the positive (farther) / negative (nearer) changes,
    ``statistic`` = their minimum, ``p`` two-sided, ``method`` ``exact`` or ``approx``."""

    n: int
    zeros: int
    r_plus: float
    r_minus: float
    statistic: float
    p: float
    method: str


def _exact_signed_rank_cdf(t: int, n: int) -> float:
    """``P(T+ <= t)`` under the null for ``n`` untied ranks 1..n (the subset-sum counts)."""
    top = n * (n + 1) // 2
    counts = np.zeros(top + 1, dtype=np.float64)
    counts[0] = 1.0
    for r in range(1, n + 1):
        counts[r:] = counts[r:] + counts[:-r].copy()
    return float(counts[: t + 1].sum() / 2.0 ** n)


def wilcoxon(changes: Sequence[float]) -> Wilcoxon:
    """The two-sided Wilcoxon signed-rank test of per-pair ``changes`` (``inf``: a failure,
    the largest magnitude)."""
    from scipy.special import ndtr
    from scipy.stats import rankdata

    d = np.asarray(changes, dtype=np.float64).reshape(-1)
    if np.isnan(d).any():
        raise ValueError("wilcoxon: NaN change")
    nz = d[d != 0]
    n, zeros = int(nz.size), int(d.size - nz.size)
    if n == 0:
        return Wilcoxon(0, zeros, 0.0, 0.0, 0.0, 1.0, "exact")
    ranks = rankdata(np.abs(nz))  # average ranks for tied magnitudes (inf with inf too)
    r_plus, r_minus = float(ranks[nz > 0].sum()), float(ranks[nz < 0].sum())
    stat = min(r_plus, r_minus)
    _, tie_counts = np.unique(ranks, return_counts=True)
    tied = bool((tie_counts > 1).any())
    if n <= EXACT_MAX_N and not tied and zeros == 0:
        # untied ranks: the statistic is an integer and the null distribution symmetric
        p = min(1.0, 2.0 * _exact_signed_rank_cdf(int(round(stat)), n))
        method = "exact"
    else:
        mean = n * (n + 1) / 4.0
        var = n * (n + 1) * (2 * n + 1) / 24.0 - float((tie_counts ** 3 - tie_counts).sum()) / 48.0
        z = 0.0 if var <= 0 else (stat - mean) / math.sqrt(var)
        p = float(min(1.0, 2.0 * ndtr(-abs(z))))
        method = "approx"
    return Wilcoxon(n, zeros, r_plus, r_minus, stat, p, method)


@dataclass(frozen=True)
class Bootstrap:
    """A paired bootstrap of two medians: the ratio ``median(other) / median(base)`` and
    the change ``median(other) - median(base)``, each with its point value over all pairs
    and its percentile interval at ``confidence`` over ``draws`` resamples (seed
    ``seed``); a ratio is None where the baseline's median is 0."""

    ratio: float | None
    ratio_ci: tuple[float, float] | None
    change: float
    change_ci: tuple[float, float]
    draws: int
    seed: int
    confidence: float


def _order_interval(values: np.ndarray, confidence: float) -> tuple[float, float]:
    """The percentile interval as order statistics of ``values`` (sorted copy), as many draws
    cut off at each end: the ``(k + 1)``-th smallest and the ``(k + 1)``-th largest, ``k =
    floor(a B)``, ``a = (1 - confidence) / 2``.  ``a B`` is counted with a 1e-9 allowance for
    rounding: in floating point ``(1 - 0.9) / 2 * 2000`` is 99.99999999999997, whose floor
    would cut 99 draws below and 100 above (the interval of ``-x`` would not be the negated
    interval of ``x``)."""
    s = np.sort(values)
    b = s.size
    k = min(b - 1, int(math.floor((1.0 - confidence) / 2.0 * b + 1e-9)))
    return float(s[k]), float(s[b - 1 - k])


def paired_bootstrap(base: Sequence[float], other: Sequence[float], draws: int = 2000, seed: int = 0,
                     confidence: float = 0.9) -> Bootstrap:
    """The seeded paired bootstrap of the ratio and the change of two runs' medians over
    the same pairs (``base[i]`` and ``other[i]`` one pair; ``other`` may hold ``inf``)."""
    b = np.asarray(base, dtype=np.float64).reshape(-1)
    o = np.asarray(other, dtype=np.float64).reshape(-1)
    if b.shape != o.shape or b.size == 0:
        raise ValueError(f"paired_bootstrap: {b.size} baseline errors against {o.size}")
    if not np.isfinite(b).all():
        raise ValueError("paired_bootstrap: the baseline's errors must be finite (its failures left out)")
    if draws < 1:
        raise ValueError(f"paired_bootstrap: draws must be >= 1, got {draws}")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, b.size, size=(draws, b.size))
    mb = np.median(b[idx], axis=1)
    mo = np.median(o[idx], axis=1)  # inf where a failure is the median (or beside it)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratios = np.where(mb > 0, mo / np.where(mb > 0, mb, 1.0), np.inf)
        changes = mo - mb
    m_b, m_o = float(np.median(b)), float(np.median(o))
    ratio = None if m_b <= 0 else m_o / m_b
    return Bootstrap(ratio, None if ratio is None else _order_interval(ratios, confidence), m_o - m_b,
                     _order_interval(changes, confidence), int(draws), int(seed), float(confidence))


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjustment of ``p_values`` (one family of tests): the ``k``-th
    smallest times ``m - k`` (``k`` from 0), made monotone and capped at 1, in the input's
    order.  A test whose adjusted p is below ``alpha`` is significant at a family-wise
    error rate ``alpha``."""
    p = np.asarray(p_values, dtype=np.float64).reshape(-1)
    if np.isnan(p).any() or (p < 0).any() or (p > 1).any():
        raise ValueError("holm: p-values must lie in [0, 1]")
    m = p.size
    order = np.argsort(p, kind="stable")
    adjusted = np.empty(m)
    running = 0.0
    for k, i in enumerate(order):
        running = max(running, min(1.0, (m - k) * float(p[i])))
        adjusted[i] = running
    return [float(x) for x in adjusted]


# ---------------------------------------------------------------------------------------------
# Runs: pairing, failures, an alternative reference


@dataclass(frozen=True)
class Paired:
    """Two runs' errors on the pairs both hold that the baseline solved: ``keys`` in the
    baseline's order, ``base[q]`` / ``other[q]`` ``[n]`` per quantity (``"r"`` degrees,
    ``"t"`` metres; ``other`` ``inf`` where it failed), and the counts left out."""

    keys: list[tuple]
    base: dict[str, np.ndarray]
    other: dict[str, np.ndarray]
    n_baseline_failed: int
    n_other_failed: int
    n_not_common: int


def pair_runs(base: dict, other: dict, *, common: bool = False, base_name: str = "baseline",
              other_name: str = "run") -> Paired:
    """``other``'s errors paired with ``base``'s.  Without ``common`` both runs must hold
    the same pairs: otherwise a one-line DatasetError naming the pairs only one holds.
    With ``common`` the pairs both hold are taken and the others counted (``n_not_common``).
    The baseline's failed pairs are left out and counted."""
    bmap = {_key(p): p for p in base["pairs"]}
    omap = {_key(p): p for p in other["pairs"]}
    only_b = [k for k in bmap if k not in omap]
    only_o = [k for k in omap if k not in bmap]
    if (only_b or only_o) and not common:
        parts = []
        if only_b:
            parts.append(f"{len(only_b)} pairs only in {base_name} ({_names(only_b)})")
        if only_o:
            parts.append(f"{len(only_o)} pairs only in {other_name} ({_names(only_o)})")
        raise DatasetError(Path(other_name), "not the same pairs as the baseline: " + "; ".join(parts))
    keys, failed_b = [], 0
    for k in bmap:
        if k not in omap:
            continue
        if not math.isfinite(_error(bmap[k], "r_err_deg")) or not math.isfinite(_error(bmap[k], "t_err_m")):
            failed_b += 1
            continue
        keys.append(k)
    if not keys:
        raise DatasetError(Path(other_name), f"no pair that both runs hold and {base_name} solved")
    b = {q: np.array([_error(bmap[k], f) for k in keys]) for q, f, _ in QUANTITIES}
    o = {}
    for q, f, _ in QUANTITIES:
        o[q] = np.array([_error(omap[k], f) for k in keys])
    # one failure mark for both errors, as summarize: a pose exists or it does not
    failed_o = ~(np.isfinite(o["r"]) & np.isfinite(o["t"]))
    for q in o:
        o[q] = np.where(failed_o, math.inf, o[q])
    return Paired(keys, b, o, failed_b, int(failed_o.sum()), len(only_b) + len(only_o))


@dataclass(frozen=True)
class Reference:
    """An alternative reference pose per pair: ``poses`` ``key -> [4, 4]`` (its ``ok``
    pairs, projected onto SE(3)) and ``failed`` ``key -> status`` (the others)."""

    path: str
    poses: dict[tuple, np.ndarray]
    failed: dict[tuple, str]


def read_reference(path: str | Path) -> Reference:
    """The reference poses at ``path``: a JSON object whose ``pairs`` hold ``ref``,
    ``query``, ``status`` (optional, ``ok`` when absent), ``T_query_ref`` (and ``scene`` for a
    collection's pair).  A one-line DatasetError naming the file (and the pair) otherwise:
    missing, not JSON, no ``pairs`` list, a record without its fields, a pose that is not a
    finite 4x4 rigid transform within ``nearest_rigid``'s tolerance, a pair twice.  Parsed
    as JSON only (no code runs)."""
    from nerfels.geometry.numpy_ops import nearest_rigid

    p = Path(path)
    if p.is_dir():
        raise DatasetError(p, "is a directory; --reference takes a JSON file of poses per pair")
    if not p.is_file():
        raise DatasetError(p, "no such reference file")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(p, f"not a readable JSON file ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("pairs"), list):
        raise DatasetError(p, "expected a JSON object with a 'pairs' list (as results.json or pseudo_gt.py poses)")
    poses, failed = {}, {}
    for i, rec in enumerate(doc["pairs"]):
        if not isinstance(rec, dict) or "ref" not in rec or "query" not in rec:
            raise DatasetError(p, f"pairs[{i}] lacks ref/query")
        key = _key(rec)
        if key in poses or key in failed:
            raise DatasetError(p, f"pair {_names([key])} appears twice")
        status = rec.get("status", "ok")
        if status != "ok":
            failed[key] = str(status)
            continue
        try:
            T = np.asarray(rec.get("T_query_ref"), dtype=np.float64)
        except (TypeError, ValueError):
            raise DatasetError(p, f"pair {_names([key])}: T_query_ref is not a 4x4 matrix of numbers") from None
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise DatasetError(p, f"pair {_names([key])}: T_query_ref is not a finite 4x4 matrix")
        try:
            poses[key] = nearest_rigid(T)
        except ValueError as exc:
            raise DatasetError(p, f"pair {_names([key])}: T_query_ref is not rigid ({exc})") from None
    return Reference(str(p), poses, failed)


def rescore(results: dict, reference: Reference, name: str = "run") -> tuple[dict, int]:
    """``results`` with each pair's ``t_err_m`` / ``r_err_deg`` replaced by its pose's
    distance from ``reference`` (the reference's failed pairs left out), and how many were
    left out.  A one-line DatasetError naming the pairs ``reference`` does not hold, or an
    ``ok`` pair of ``name`` without a finite ``T_query_ref``."""
    from nerfels.geometry.numpy_ops import pose_errors_np

    missing = [_key(r) for r in results["pairs"] if _key(r) not in reference.poses and _key(r) not in reference.failed]
    if missing:
        raise DatasetError(Path(reference.path), f"holds no pose for {len(missing)} pairs of {name} ({_names(missing)})")
    out, left = [], 0
    for rec in results["pairs"]:
        key = _key(rec)
        if key in reference.failed:
            left += 1
            continue
        new = dict(rec)
        if rec.get("status") == "ok":
            T = rec.get("T_query_ref")
            try:
                T = np.asarray(T, dtype=np.float64)
            except (TypeError, ValueError):
                T = np.full((1,), np.nan)
            if T.shape != (4, 4) or not np.isfinite(T).all():
                raise DatasetError(Path(name), f"pair {_names([key])} is ok but has no finite 4x4 T_query_ref to re-score")
            new["t_err_m"], new["r_err_deg"] = pose_errors_np(T, reference.poses[key])
        out.append(new)
    return {**results, "pairs": out}, left


# ---------------------------------------------------------------------------------------------
# One comparison, and its table


def judge(paired: Paired, *, draws: int = 2000, seed: int = 0, confidence: float = 0.9) -> dict:
    """Every statistic of ``paired``, per quantity: the medians, the paired bootstrap, the
    sign test, the Wilcoxon test, and the per-pair changes (plain JSON data)."""
    out = {"n_pairs": len(paired.keys), "n_baseline_failed": paired.n_baseline_failed,
           "n_other_failed": paired.n_other_failed, "n_not_common": paired.n_not_common,
           "confidence": confidence, "bootstrap_draws": draws, "seed": seed}
    for q, _, unit in QUANTITIES:
        b, o = paired.base[q], paired.other[q]
        with np.errstate(invalid="ignore"):
            d = o - b
        s, w, bs = sign_test(d, confidence), wilcoxon(d), paired_bootstrap(b, o, draws, seed, confidence)
        out[q] = {
            "unit": unit,
            "median_baseline": float(np.median(b)),
            "median_other": float(np.median(o)),
            "ratio": bs.ratio, "ratio_ci": None if bs.ratio_ci is None else list(bs.ratio_ci),
            "median_change": bs.change, "median_change_ci": list(bs.change_ci),
            "median_pair_change": float(np.median(d)),
            "nearer": s.nearer, "farther": s.farther, "ties": s.ties,
            "sign_p": s.p, "nearer_share_ci": list(s.share_ci),
            "wilcoxon_statistic": w.statistic, "wilcoxon_r_plus": w.r_plus, "wilcoxon_r_minus": w.r_minus,
            "wilcoxon_p": w.p, "wilcoxon_method": w.method,
            "changes": [float(x) for x in d],
        }
    out["pairs"] = [" -> ".join(k[-2:]) if len(k) == 2 else f"{k[0]}: {k[1]} -> {k[2]}" for k in paired.keys]
    return out


def compare_paired(baseline: dict, others: Sequence[tuple[str, dict]], *, baseline_label: str = "baseline",
                   reference: Reference | None = None, common: bool = True, draws: int = 2000, seed: int = 0,
                   confidence: float = 0.9) -> dict:
    """Each ``(label, results)`` of ``others`` judged against ``baseline`` (``judge``), on the
    pairs both hold (``common``; else the same pairs or a one-line error), every run's
    errors first re-scored against ``reference`` when given.  Plain JSON data:
    ``{"baseline", "reference", "n_reference_failed", "runs": [{"label", ...judge}]}``."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    left = 0
    if reference is not None:
        baseline, left = rescore(baseline, reference, baseline_label)
    runs = []
    for label, res in others:
        if reference is not None:
            res, _ = rescore(res, reference, label)
        paired = pair_runs(baseline, res, common=common, base_name=baseline_label, other_name=label)
        runs.append({"label": label, **judge(paired, draws=draws, seed=seed, confidence=confidence)})
    # Holm over this comparison's family: every run, R and t, each test
    for test in ("sign_p", "wilcoxon_p"):
        cells = [(run, q) for run in runs for q, _, _ in QUANTITIES]
        for (run, q), adj in zip(cells, holm([run[q][test] for run, q in cells])):
            run[q][test + "_holm"] = adj
    return {"baseline": baseline_label, "reference": None if reference is None else reference.path,
            "n_reference_failed": left, "runs": runs}


def _p(x: float) -> str:
    return f"{x:.3f}" if x >= 0.001 else f"{x:.1e}"


def _num(x: float | None, scale: float, digits: int) -> str:
    if x is None:
        return "–"
    if not math.isfinite(x):
        return "inf" if x > 0 else "-inf"
    return f"{x * scale:.{digits}f}"


def _interval(ci, scale: float, digits: int) -> str:
    return "–" if ci is None else f"{_num(ci[0], scale, digits)} – {_num(ci[1], scale, digits)}"


def _where(line: float, ci) -> str:
    if ci is None:
        return "–"
    return "below" if line < ci[0] else ("above" if line > ci[1] else "inside")


def format_paired(doc: dict, line: float | None = None) -> str:
    """Markdown: one row per run and quantity (rotation in degrees, translation in cm):
    the medians, the ratio and the change of the median with their intervals, nearer on k
    of n with the sign test's p, the Wilcoxon p; with ``line`` (e.g. 0.75) whether it lies
    below, inside or above each ratio's interval."""
    if not doc["runs"]:
        return ""
    conf = doc["runs"][0]["confidence"]
    pc = f"{100 * conf:g}%"
    head = ["run", "", "pairs", f"median {doc['baseline']}", "median run", f"ratio ({pc} interval)",
            f"change of the median ({pc} interval)", "nearer (sign p)", "Wilcoxon p"]
    if line is not None:
        head.append(f"{line:g}x")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for run in doc["runs"]:
        for q, name, scale, digits in (("r", "R (deg)", 1.0, 3), ("t", "t (cm)", 100.0, 2)):
            s = run[q]
            n = s["nearer"] + s["farther"]
            ties = f", {s['ties']} tied" if s["ties"] else ""
            cells = [run["label"], name, str(run["n_pairs"]), _num(s["median_baseline"], scale, digits),
                     _num(s["median_other"], scale, digits),
                     f"{_num(s['ratio'], 1.0, 2)} ({_interval(s['ratio_ci'], 1.0, 2)})",
                     f"{_num(s['median_change'], scale, digits)} ({_interval(s['median_change_ci'], scale, digits)})",
                     f"{s['nearer']} of {n}{ties} ({_p(s['sign_p'])})", _p(s["wilcoxon_p"])]
            if line is not None:
                cells.append(_where(line, s["ratio_ci"]))
            lines.append("| " + " | ".join(cells) + " |")
    notes = []
    for run in doc["runs"]:
        parts = []
        if run["n_baseline_failed"]:
            parts.append(f"{run['n_baseline_failed']} pairs the baseline failed left out")
        if run["n_other_failed"]:
            parts.append(f"{run['n_other_failed']} pairs it failed counted as infinite errors")
        if run["n_not_common"]:
            parts.append(f"{run['n_not_common']} pairs not held by both left out")
        if parts:
            notes.append(f"- {run['label']}: " + "; ".join(parts) + ".")
    cells = [run[q] for run in doc["runs"] for q in ("r", "t")]
    if cells and "wilcoxon_p_holm" in cells[0]:
        notes.append(f"- Holm-adjusted over the {len(cells)} rows of this table: smallest sign p "
                     f"{_p(min(c['sign_p_holm'] for c in cells))}, smallest Wilcoxon p "
                     f"{_p(min(c['wilcoxon_p_holm'] for c in cells))} (compare.json: `sign_p_holm`, `wilcoxon_p_holm`).")
    text = "\n".join(lines) + "\n"
    if notes:
        text += "\n" + "\n".join(notes) + "\n"
    return text


def plot_paired(doc: dict, path: str | Path) -> None:
    """``path`` (PNG): each run's per-pair changes against the baseline, rotation (deg) and
    translation (cm), one row of dots per run (a failure drawn at the axis' end), on a
    symmetric-log axis linear up to the decade above the 75th percentile of a change's size."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from nerfels.atomic import atomic_write

    runs = doc["runs"]
    fig = Figure(figsize=(10, 1.2 + 0.45 * max(1, len(runs))))
    FigureCanvasAgg(fig)
    for col, (q, name, scale) in enumerate((("r", "rotation change (deg)", 1.0), ("t", "translation change (cm)", 100.0))):
        ax = fig.add_subplot(1, 2, col + 1)
        finite = [abs(c) * scale for run in runs for c in run[q]["changes"] if math.isfinite(c)]
        edge = 1.1 * max(finite) if finite else 1.0
        for i, run in enumerate(runs):
            c = np.array(run[q]["changes"], dtype=np.float64) * scale
            c = np.where(np.isfinite(c), c, edge)
            colour = np.where(c < 0, "tab:green", np.where(c > 0, "tab:red", "tab:grey"))
            ax.scatter(c, np.full(c.shape, i, dtype=float), s=14, c=list(colour), zorder=3)
            ax.plot([run[q]["median_change"] * scale] * 2, [i - 0.35, i + 0.35], color="black", lw=1.5)
        ax.axvline(0.0, color="grey", lw=0.8)
        if finite and max(finite) > 0:
            # symmetric log beyond the median change's size, so one far pair does not squash the rest
            size = max(float(np.percentile(finite, 75)), 1e-6 * max(finite))
            ax.set_xscale("symlog", linthresh=10.0 ** math.ceil(math.log10(size)), linscale=1.5)  # no tick inside
        ax.set_yticks(range(len(runs)))
        ax.set_yticklabels([run["label"] for run in runs] if col == 0 else [""] * len(runs), fontsize=8)
        ax.set_xlim(-edge, edge)
        ax.set_xlabel(name + f", against {doc['baseline']}")
        ax.set_ylim(-0.6, len(runs) - 0.4)
    fig.suptitle("per-pair change (green: nearer, red: farther; bar: change of the median)"
                 + (f"; errors against {Path(doc['reference']).name}" if doc.get("reference") else ""), fontsize=9)
    fig.tight_layout()
    with atomic_write(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=110)
