"""Summary metrics at their edges and under their invariances (nerfels.eval.metrics):
an error exactly at a threshold is not under it (recalls, AUCs, cut-offs all use ``<``),
AUCs are invariant to the order of the pairs and to one scale applied to errors and
thresholds alike, and agree with the dense reference on ties and edge values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nerfels.eval.metrics import cumulative_curve, cutoff_means, median_error, pose_auc, recall, summarize
from nerfels.eval.reference import pose_auc_reference

INF = math.inf


def test_an_error_at_the_threshold_is_not_under_it():
    t = np.array([0.05, 0.049, 0.05, 0.10, 0.0999])
    r = np.array([1.0, 5.0, 4.999, 9.0, 10.0])
    assert recall(t, r, 0.05, 5.0) == pytest.approx(0.0)  # each fails one of the two by equality
    assert recall(t, r, 0.10, 10.0) == pytest.approx(3 / 5)
    assert cutoff_means(np.array([0.25, 0.5, 1.0]), np.ones(3), 0.5)["n"] == 1
    # AUC@5 of a single error at exactly 5: the curve reaches it only at 5, area 0
    assert pose_auc(np.array([5.0]), [5.0]) == pytest.approx([0.0], abs=1e-15)
    assert pose_auc(np.array([5.0 - 1e-9]), [5.0])[0] > 0


def test_auc_is_order_and_scale_free_and_equals_the_reference_on_ties():
    rng = np.random.default_rng(4)
    errs = np.round(rng.exponential(6.0, 40), 0)  # many ties, several exactly at 5, 10 or 20
    errs[::7] = INF
    errs[:3] = [5.0, 10.0, 20.0]
    base = pose_auc(errs, [5.0, 10.0, 20.0])
    assert pose_auc(rng.permutation(errs), [5.0, 10.0, 20.0]) == pytest.approx(base, rel=1e-12)
    assert pose_auc(errs * 3.7, [18.5, 37.0, 74.0]) == pytest.approx(base, rel=1e-12)
    for th, a in zip((5.0, 10.0, 20.0), base):
        assert a == pytest.approx(pose_auc_reference(errs, th), abs=2e-5)


def test_median_and_curve_by_hand():
    assert median_error(np.array([0.4, 0.1, 0.3, 0.2])) == pytest.approx(0.25)  # the mean of the middle two
    x, frac = cumulative_curve(np.array([0.3, INF, 0.1, 0.1]))
    assert x.tolist() == [0.1, 0.1, 0.3] and frac.tolist() == [0.25, 0.5, 0.75]


def test_summary_failure_marks_both_errors():
    s = summarize([0.01, 0.02, None, 0.5], [1.0, INF, 2.0, 3.0])
    assert s["n_failed"] == 2 and s["recall"]["5cm_5deg"] == pytest.approx(1 / 4)
    assert s["cutoffs"]["0.25"]["n"] == 1 and s["cutoffs"]["1.0"]["n"] == 2
    assert s["median_t_err_m"] is None  # half the pairs failed: the median is a failure
