"""Summary metrics against hand-computed values (failures as infinite error)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from nerfels.eval.metrics import (
    as_errors,
    cumulative_curve,
    cutoff_means,
    median_error,
    pose_auc,
    recall,
    summarize,
)
from nerfels.eval.reference import pose_auc_reference

INF = math.inf


def test_cutoff_means_straddling_pairs():
    # 0.25 exactly is not "under" the 0.25 cut-off; the failure is under none.
    t = np.array([0.1, 0.25, 0.3, 0.6, 2.0, INF])
    r = np.array([1.0, 7.0, 2.0, 3.0, 4.0, INF])
    assert cutoff_means(t, r, 0.25) == {"n": 1, "mean_t_err_m": pytest.approx(0.1), "mean_r_err_deg": 1.0}
    c05 = cutoff_means(t, r, 0.5)
    assert c05["n"] == 3
    assert c05["mean_t_err_m"] == pytest.approx((0.1 + 0.25 + 0.3) / 3)
    assert c05["mean_r_err_deg"] == pytest.approx((1.0 + 7.0 + 2.0) / 3)
    c1 = cutoff_means(t, r, 1.0)
    assert c1["n"] == 4
    assert c1["mean_t_err_m"] == pytest.approx((0.1 + 0.25 + 0.3 + 0.6) / 4)
    assert c1["mean_r_err_deg"] == pytest.approx(13.0 / 4)
    assert cutoff_means(np.array([0.3, INF]), np.array([1.0, INF]), 0.25) == {
        "n": 0,
        "mean_t_err_m": None,
        "mean_r_err_deg": None,
    }


def test_median_counts_failures():
    assert median_error(np.array([0.1, 0.2, 0.3, INF])) == pytest.approx(0.25)
    assert median_error(np.array([0.1, 0.5, INF])) == pytest.approx(0.5)
    # Half or more failed: the median is a failure, reported as None (null in JSON).
    assert median_error(np.array([0.1, 0.2, INF, INF])) is None
    assert median_error(np.array([0.1, INF, INF])) is None
    assert median_error(np.array([])) is None


def test_recall_joint_thresholds():
    t = np.array([0.04, 0.04, 0.09, 0.2, INF])
    r = np.array([4.0, 6.0, 9.0, 1.0, INF])
    assert recall(t, r, 0.05, 5.0) == pytest.approx(1 / 5)
    assert recall(t, r, 0.10, 10.0) == pytest.approx(3 / 5)
    assert recall(np.array([]), np.array([]), 0.05, 5.0) is None


def test_pose_auc_by_hand():
    # Sorted errors 1, 2, 8, inf over N = 4: the curve passes (0,0) (1,.25) (2,.5) (8,.75).
    # @5: trapezoids 0..1: .125, 1..2: .375, then flat at .5 to 5: 1.5 -> 2.0 / 5.
    # @10: .125 + .375 + (2..8) 6 * .625 = 3.75, flat .75 to 10: 1.5 -> 5.75 / 10.
    # @20: .125 + .375 + 3.75 + 12 * .75 = 13.25 -> 13.25 / 20.
    errs = np.array([1.0, INF, 2.0, 8.0])
    assert pose_auc(errs, [5.0, 10.0, 20.0]) == pytest.approx([0.4, 0.575, 0.6625])
    # All perfect: AUC 1; all failed: AUC 0.
    assert pose_auc(np.zeros(3), [5.0]) == pytest.approx([1.0])
    assert pose_auc(np.full(3, INF), [5.0]) == pytest.approx([0.0])
    assert pose_auc(np.array([]), [5.0]) == [None]


def test_pose_auc_matches_dense_reference():
    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 50):
        errs = rng.exponential(6.0, size=n)
        errs[rng.random(n) < 0.2] = INF
        for th in (5.0, 10.0, 20.0):
            assert pose_auc(errs, [th])[0] == pytest.approx(pose_auc_reference(errs, th), abs=1e-6)


def test_cumulative_curve_keeps_failures_in_denominator():
    x, y = cumulative_curve(np.array([0.3, INF, 0.1, INF]))
    np.testing.assert_allclose(x, [0.1, 0.3])
    np.testing.assert_allclose(y, [0.25, 0.5])


def test_as_errors_rejects_nan_and_negative():
    np.testing.assert_array_equal(as_errors([0.5, None]), [0.5, INF])
    with pytest.raises(ValueError, match="NaN"):
        as_errors([0.1, math.nan], "t_errs")
    with pytest.raises(ValueError, match="negative"):
        as_errors([-0.1])


def test_summarize_full_example_is_strict_json():
    t = [0.04, 0.2, 0.3, 0.6, None, 0.08]
    r = [4.0, 12.0, 2.0, 30.0, None, 8.0]
    s = summarize(t, r)
    assert s["n_pairs"] == 6 and s["n_failed"] == 1
    # Sorted t: .04 .08 .2 .3 .6 inf -> median (.2 + .3) / 2; r: 2 4 8 12 30 inf -> 10.
    assert s["median_t_err_m"] == pytest.approx(0.25)
    assert s["median_r_err_deg"] == pytest.approx(10.0)
    assert s["cutoffs"]["0.25"] == {"n": 3, "mean_t_err_m": pytest.approx(0.32 / 3), "mean_r_err_deg": 8.0}
    assert s["cutoffs"]["0.5"]["n"] == 4
    assert s["cutoffs"]["1.0"]["n"] == 5
    assert s["cutoffs"]["1.0"]["mean_r_err_deg"] == pytest.approx(56.0 / 5)
    assert s["recall"] == {"5cm_5deg": pytest.approx(1 / 6), "10cm_10deg": pytest.approx(2 / 6)}
    assert set(s["auc_r_deg"]) == {"5", "10", "20"}
    # @5 over N = 6: points (0,0) (2,1/6) (4,2/6), flat to 5.
    auc5 = (2 * (1 / 6) / 2 + 2 * (1 / 6 + 2 / 6) / 2 + 1 * (2 / 6)) / 5
    assert s["auc_r_deg"]["5"] == pytest.approx(auc5)
    json.dumps(s, allow_nan=False)


def test_summarize_marks_pair_failed_when_either_error_is_missing():
    s = summarize([0.1, 0.1], [1.0, INF])
    assert s["n_failed"] == 1
    assert s["cutoffs"]["0.25"]["n"] == 1
    with pytest.raises(ValueError, match="pairs"):
        summarize([0.1], [1.0, 2.0])


def test_summarize_empty():
    s = summarize([], [])
    assert s["n_pairs"] == 0 and s["median_t_err_m"] is None
    assert s["recall"]["5cm_5deg"] is None and s["auc_r_deg"]["5"] is None
    json.dumps(s, allow_nan=False)
