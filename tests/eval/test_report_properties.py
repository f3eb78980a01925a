"""The report's aggregation on a hand-made results dict (docs/testing.md): a collection
whose scenes share frame names, failures among them, so that a filter on the wrong key,
a dropped scene filter or a delta taken the wrong way round shows in the numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nerfels.eval.metrics import summarize
from nerfels.eval.report import errors_of, pair_deltas, pair_key


def _rec(scene, ref, query, t, r, ok=True):
    return {"scene": scene, "ref": ref, "query": query, "status": "ok" if ok else "failed",
            "t_err_m": t if ok else None, "r_err_deg": r if ok else None}


RESULTS = {"pairs": [
    _rec("a", "f0", "f1", 0.10, 1.0), _rec("a", "f1", "f2", 0.30, 3.0), _rec("a", "f0", "f2", 0, 0, ok=False),
    _rec("b", "f0", "f1", 0.05, 0.5), _rec("b", "f1", "f2", 0.70, 7.0),
]}


def test_errors_of_filters_by_scene_and_key_and_counts_failures_as_inf():
    t, r = errors_of(RESULTS)
    np.testing.assert_array_equal(t, [0.10, 0.30, math.inf, 0.05, 0.70])
    np.testing.assert_array_equal(r, [1.0, 3.0, math.inf, 0.5, 7.0])
    ta, ra = errors_of(RESULTS, scene="a")
    np.testing.assert_array_equal(ta, [0.10, 0.30, math.inf]) and np.testing.assert_array_equal(ra, [1.0, 3.0, math.inf])
    tb, _ = errors_of(RESULTS, scene="b")
    np.testing.assert_array_equal(tb, [0.05, 0.70])
    # keys are (scene, ref, query): the same frame names in another scene are another pair
    tk, _ = errors_of(RESULTS, keys={("b", "f0", "f1"), ("a", "f0", "f2")})
    np.testing.assert_array_equal(tk, [math.inf, 0.05])
    assert pair_key(RESULTS["pairs"][0]) == ("a", "f0", "f1") and pair_key({"ref": "x", "query": "y"}) == ("x", "y")
    # the per-scene medians: scene a's median is its middle pair, failures included
    assert summarize(ta, ra)["median_t_err_m"] == pytest.approx(0.30)
    assert summarize(tb, errors_of(RESULTS, scene="b")[1])["median_t_err_m"] == pytest.approx(0.375)


def test_pair_deltas_are_each_run_minus_pnp_in_pnps_order():
    pnp = {"pairs": [_rec("a", "f1", "f2", 0.30, 3.0), _rec("a", "f0", "f1", 0.10, 1.0),
                     _rec("b", "f0", "f1", 0.05, 0.5)]}
    other = {"pairs": [_rec("a", "f0", "f1", 0.04, 1.5), _rec("b", "f0", "f1", 0, 0, ok=False),
                       _rec("a", "f1", "f2", 0.36, 2.0)]}
    rows = pair_deltas(["pnp", "nerfels"], [pnp, other], 0)
    assert [row["pair"] for row in rows] == ["a: f1 -> f2", "a: f0 -> f1", "b: f0 -> f1"]
    first = rows[0]["runs"]["nerfels"]
    assert first["t_err_m"] == pytest.approx(0.36) and first["dt_m"] == pytest.approx(0.06)
    assert first["dr_deg"] == pytest.approx(-1.0)
    assert rows[1]["runs"]["nerfels"]["dt_m"] == pytest.approx(-0.06)
    assert rows[2]["runs"]["nerfels"] == {"t_err_m": None, "r_err_deg": None, "dt_m": None, "dr_deg": None}
    assert rows[0]["runs"]["pnp"]["dt_m"] == 0.0
    only = pair_deltas(["pnp", "nerfels"], [pnp, other], 0, keys={("b", "f0", "f1")})
    assert [row["pair"] for row in only] == ["b: f0 -> f1"]
