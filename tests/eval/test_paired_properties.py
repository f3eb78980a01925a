"""nerfels.eval.paired, session 12's planted-bug campaign (docs/testing.md, "Session 12"):
the bootstrap's percentile interval as order statistics counted by hand and symmetric under
negation, and the bootstrap *paired* (a run that is an exact multiple or shift of the
baseline pair by pair has a ratio or change of the medians that no resample can move), a
NaN or negative error refused naming its pair, and the paired table's cells by hand."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from nerfels.eval import paired


def _run(errs, status=None):
    return {"pairs": [{"ref": f"{i:03d}", "query": f"q{i:03d}", "status": "ok" if status is None else status[i],
                       "r_err_deg": r, "t_err_m": t} for i, (r, t) in enumerate(errs)]}


@pytest.mark.parametrize("b,confidence", [(20, "0.9"), (40, "0.9"), (2000, "0.9"), (1999, "0.8"), (25, "0.5"),
                                          (2000, "0.95"), (300, "0.8")])
def test_percentile_interval_is_the_order_statistics_counted_by_hand(b, confidence):
    """Values 1..B shuffled: ``k = floor(a B)`` draws are cut off at each end, ``a = (1 -
    confidence) / 2`` counted in exact arithmetic (``fractions``), so the interval is the
    (k + 1)-th smallest and the (k + 1)-th largest: with B = 20 at 90% the 2nd and the 19th;
    with the default 2000 draws at 90%, the 101st and the 1900th."""
    values = np.random.default_rng(b).permutation(np.arange(1.0, b + 1))
    k = math.floor((1 - Fraction(confidence)) / 2 * b)
    assert paired._order_interval(values, float(confidence)) == (float(k + 1), float(b - k))
    if (b, confidence) == (20, "0.9"):
        assert (k + 1, b - k) == (2, 19)
    if (b, confidence) == (2000, "0.9"):
        assert (k + 1, b - k) == (101, 1900)


@pytest.mark.parametrize("seed", range(4))
def test_percentile_interval_is_symmetric_under_negation(seed):
    """The interval of ``-x`` is the negated interval of ``x`` (as many draws cut off at each
    end), for draw counts whose tails are and are not whole numbers."""
    rng = np.random.default_rng(seed)
    for b in (20, 40, 333, 2000):
        x = rng.normal(size=b)
        for conf in (0.9, 0.8, 0.95):
            lo, hi = paired._order_interval(x, conf)
            nlo, nhi = paired._order_interval(-x, conf)
            assert (nlo, nhi) == (-hi, -lo), (b, conf)


def test_an_exact_multiple_of_the_baseline_has_that_ratio_in_every_resample():
    """``other = c base`` pair by pair: every paired resample's median ratio is ``c`` exactly (a
    median commutes with a positive scale), so the interval is ``(c, c)``; ``other = base + d``:
    every change is ``d``.  An unpaired resample of the other run spreads both."""
    base = np.random.default_rng(3).exponential(0.3, 22) + 0.05
    c, d = 0.7, -0.04
    bs = paired.paired_bootstrap(base, c * base, draws=500, seed=1)
    assert bs.ratio == pytest.approx(c, rel=1e-12)
    assert bs.ratio_ci == pytest.approx((c, c), rel=1e-12)
    bs = paired.paired_bootstrap(base, base + d, draws=500, seed=1)
    assert bs.change == pytest.approx(d, abs=1e-12)
    assert bs.change_ci == pytest.approx((d, d), abs=1e-12)


def test_the_bootstrap_draws_pairs_together_by_hand():
    """The paired bootstrap with its seed replayed here: resample indices drawn once, both
    runs' medians over the same indices, intervals as order statistics."""
    rng = np.random.default_rng(9)
    base, other = rng.exponential(1.0, 15), rng.exponential(0.8, 15)
    draws, seed, conf = 300, 4, 0.9
    bs = paired.paired_bootstrap(base, other, draws=draws, seed=seed, confidence=conf)
    idx = np.random.default_rng(seed).integers(0, 15, size=(draws, 15))
    ratios, changes = [], []
    for row in idx:
        mb, mo = float(np.median(base[row])), float(np.median(other[row]))
        ratios.append(mo / mb)
        changes.append(mo - mb)
    k_lo, k_hi = math.floor(0.05 * draws), math.ceil(0.95 * draws) - 1  # 0-based
    assert bs.ratio_ci == pytest.approx((sorted(ratios)[k_lo], sorted(ratios)[k_hi]), rel=1e-12)
    assert bs.change_ci == pytest.approx((sorted(changes)[k_lo], sorted(changes)[k_hi]), rel=1e-12)
    assert bs.ratio == pytest.approx(np.median(other) / np.median(base), rel=1e-12)


@pytest.mark.parametrize("side", ["baseline", "other"])
@pytest.mark.parametrize("field,bad", [("r_err_deg", math.nan), ("t_err_m", math.nan), ("r_err_deg", -0.1)])
def test_a_nan_or_negative_error_is_refused_naming_the_pair_not_counted_as_a_failure(side, field, bad):
    """An ``ok`` pair whose error is NaN or negative is a bug upstream: a ValueError naming the
    pair and the field, never a silent failure (a failed pair's error is None, ``inf`` here)."""
    good = [(0.5, 0.01), (0.7, 0.02), (0.2, 0.03)]
    broken = [dict(zip(("r_err_deg", "t_err_m"), e)) for e in good]
    broken[1][field] = bad
    broken = [(e["r_err_deg"], e["t_err_m"]) for e in broken]
    base, other = (_run(broken), _run(good)) if side == "baseline" else (_run(good), _run(broken))
    with pytest.raises(ValueError, match=f"pair 001 -> q001: {field} is {bad}"):
        paired.pair_runs(base, other)
    # a failed pair (status failed, no error) is counted, not refused
    failed = _run([(0.5, 0.01), (None, None), (0.2, 0.03)], status=["ok", "failed", "ok"])
    p = paired.pair_runs(_run(good), failed)
    assert p.n_other_failed == 1 and p.other["r"][1] == math.inf


def _row(label, q, ratio_ci, **over):
    base = {"median_baseline": 0.01234, "median_other": 0.01111, "ratio": 0.9, "ratio_ci": list(ratio_ci),
            "median_change": -0.00123, "median_change_ci": [-0.004, 0.0015], "nearer": 7, "farther": 3, "ties": 1,
            "sign_p": 0.34375, "wilcoxon_p": 0.0004}
    return {**base, **over}


def test_the_paired_table_cells_by_hand():
    """``format_paired``'s rows written out: rotation in degrees (3 digits), translation in cm
    (2 digits), the ratio and change with their intervals, nearer on k of n with the tie count
    and the sign p, the Wilcoxon p (``1e-3`` and below in exponent form), and where the line
    lies against each ratio interval: below its lower end, above its upper end, inside
    otherwise (the ends themselves inside)."""
    runs = []
    for label, r_ci, t_ci in (("a", (0.8, 0.95), (0.5, 0.7)), ("b", (0.75, 0.9), (0.6, 0.75))):
        runs.append({"label": label, "confidence": 0.9, "n_pairs": 11, "n_baseline_failed": 0, "n_other_failed": 0,
                     "n_not_common": 0, "r": _row(label, "r", r_ci, median_baseline=0.5, median_other=0.45,
                                                   median_change=-0.05, median_change_ci=[-0.1, 0.02]),
                     "t": _row(label, "t", t_ci, ratio=t_ci[0] + 0.1)})
    text = paired.format_paired({"baseline": "pnp", "reference": None, "runs": runs}, line=0.75)
    lines = [ln for ln in text.splitlines() if ln.startswith("| a ") or ln.startswith("| b ")]
    cells = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines]
    assert cells[0] == ["a", "R (deg)", "11", "0.500", "0.450", "0.90 (0.80 – 0.95)", "-0.050 (-0.100 – 0.020)",
                        "7 of 10, 1 tied (0.344)", "4.0e-04", "below"]
    assert cells[1] == ["a", "t (cm)", "11", "1.23", "1.11", "0.60 (0.50 – 0.70)", "-0.12 (-0.40 – 0.15)",
                        "7 of 10, 1 tied (0.344)", "4.0e-04", "above"]
    assert cells[2][-1] == "inside" and cells[3][-1] == "inside"  # 0.75 at an interval's lower / upper end
    head = [c.strip() for c in text.splitlines()[0].strip("|").split("|")]
    assert head[-1] == "0.75x" and head[5] == "ratio (90% interval)"
    assert "0.75x" not in paired.format_paired({"baseline": "pnp", "reference": None, "runs": runs})
