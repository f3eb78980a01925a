"""scripts/pframe_analysis.py (docs/results.md §3.66): the pair-by-pair comparison of held-out chi2
on a small file whose answer is known by hand, and the held-out reading of a fold's fit (a pair is
corrected by the fold that did not see it, its keypoints rescaled by its frames' focal scales)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def pa():
    return load_script("pframe_analysis")


def _fig(ref, query, chi2, r=0.2, opt=0.2):
    return {"ref": ref, "query": query, "chi2": chi2, "r_deg": r, "median_px_best": opt}


def test_compare_counts_pairs_against_the_baseline(pa, tmp_path, capsys):
    base = [_fig("a", str(k), 10.0) for k in range(6)]
    better = [_fig("a", str(k), c, r=0.1) for k, c in enumerate([5.0, 5.0, 5.0, 5.0, 20.0, 10.0])]
    p = tmp_path / "f.json"
    p.write_text(json.dumps({"rotation+translation": base, "rotation+translation+focal xy": better,
                             "fold_fits": {}, "config": {"folds": 5}}))
    assert pa.compare(argparse.Namespace(frames=str(p), baseline="rotation+translation")) == 0
    row = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("| rotation+translation+focal xy")][0]
    cells = [c.strip() for c in row.strip("|").split("|")]
    # 6 pairs, 4 lower, one tie left out of the sign test: binomial(4 of 5) two-sided p = 0.375
    assert cells[1:5] == ["6", "4", "0.38", "0.50"]
    assert cells[5] == "6"  # the rotation from the optimum lower on every pair


def test_held_out_pairs_are_read_with_the_fold_that_did_not_see_them(pa):
    from nerfels.eval.gt_calibrate import CalibPair, CameraModel

    cam = CameraModel(500.0, 500.0, 100.0, 50.0)
    xy = np.array([[150.0, 100.0]])
    pairs = [CalibPair(xy, xy, np.eye(4), "a", "b"), CalibPair(xy, xy, np.eye(4), "b", "c")]  # fold 0, fold 1
    zero = {"xi": [0.0] * 6, "focal": [0.0, 0.0]}
    fits = {"m": [{"a": {"xi": [0.0, 0.0, 0.01, 0.0, 0.0, 0.0], "focal": [0.1, 0.0]}, "b": zero},
                  {"b": {"xi": [0.0] * 6, "focal": [0.0, 0.25]}, "c": zero}]}
    js = {"fold_fits": fits, "config": {"folds": 2}}
    got = list(pa._held_out(pairs, js, "m", cam))
    assert [(p.ref, p.query) for p, _ in got] == [("a", "b"), ("b", "c")]
    (p0, c0), (p1, c1) = got
    # fold 0's fit reads pair 0: frame a's fx 10% longer, so its keypoint sits 50 / 1.1 px from cx
    np.testing.assert_allclose(c0.xy_ref, [[100.0 + 50.0 / 1.1, 100.0]])
    np.testing.assert_allclose(c0.xy_query, xy)
    assert not np.allclose(c0.T_traj, np.eye(4))  # a's rotation correction applied
    # fold 1's fit reads pair 1: frame b's fy 25% longer
    np.testing.assert_allclose(c1.xy_ref, [[150.0, 50.0 + 50.0 / 1.25]])
    np.testing.assert_allclose(c1.T_traj, np.eye(4))
    assert [c for _, c in pa._held_out(pairs, js, "none", cam)] == pairs  # the file's truth: unchanged
