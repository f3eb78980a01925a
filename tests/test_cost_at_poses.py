"""scripts/cost_at_poses.py (docs/results.md §3.69): the report's counts, sign tests and
medians on a hand-built document whose answers are known, and the recorded-cost check."""

from __future__ import annotations

import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def cp():
    return load_script("cost_at_poses")


def _pair(costs_gt_anchor, costs_pnp_anchor, profiled, recorded):
    def anchor(c):
        return {"cost": {"start": dict(c), "end:gt": dict(c), "end:pnp": dict(c)}, "profiled": dict(profiled),
                "sigma_profiled": {}, "n_samples": {}, "sigmas": {}}
    return {"ref": "a", "query": "b", "anchors": {"gt": anchor(costs_gt_anchor), "pnp": anchor(costs_pnp_anchor)},
            "recorded": recorded}


def _doc():
    # pair 1: the from-truth end lower under both objectives; pairs 2, 3: higher
    pairs = [
        _pair({"end:gt": 1.0, "end:pnp": 2.0, "truth": 3.0, "pnp": 4.0},
              {"end:gt": 1.5, "end:pnp": 2.0, "truth": 3.0, "pnp": 4.0},
              {"end:gt": -1.0, "end:pnp": -0.5, "truth": 0.0, "pnp": 0.5}, {"gt": 1.0, "pnp": 2.0}),
        _pair({"end:gt": 3.0, "end:pnp": 2.0, "truth": 3.0, "pnp": 4.0},
              {"end:gt": 3.0, "end:pnp": 2.0, "truth": 3.0, "pnp": 4.0},
              {"end:gt": 0.0, "end:pnp": -0.5, "truth": 0.0, "pnp": 0.5}, {"gt": 3.0, "pnp": 2.2}),
        _pair({"end:gt": 4.0, "end:pnp": 2.0, "truth": 3.0, "pnp": 4.0},
              {"end:gt": 4.0, "end:pnp": 2.0, "truth": 3.0, "pnp": 4.0},
              {"end:gt": 0.5, "end:pnp": -0.5, "truth": 0.0, "pnp": 0.5}, {"gt": 4.0, "pnp": 2.0}),
    ]
    return {"method": "simulated", "anchors": ["gt", "pnp"], "runs": {"gt": "x", "pnp": "y"}, "pairs": pairs}


def test_compare_counts_medians_and_sign_test(cp):
    rows = {(r["anchor"], r["scale"]): r for r in cp.compare(_doc(), "end:gt", "end:pnp")}
    r = rows[("gt", "start")]
    assert (r["n"], r["lower"], r["higher"]) == (3, 1, 2)
    assert r["median"] == pytest.approx(0.5)  # (1-2)/2, (3-2)/2, (4-2)/2 -> -0.5, 0.5, 1.0
    assert r["p"] == pytest.approx(1.0)
    assert rows[("pnp", "start")]["median"] == pytest.approx(0.5)  # -0.25, 0.5, 1.0
    prof = rows[("gt", "profiled")]
    assert (prof["lower"], prof["higher"]) == (1, 2) and prof["median"] == pytest.approx(0.5)  # score differences
    # the truth against PnP: lower on every pair, (3-4)/4
    t = {(r["anchor"], r["scale"]): r for r in cp.compare(_doc(), "truth", "pnp")}[("gt", "end:gt")]
    assert (t["lower"], t["higher"], t["median"]) == (3, 0, pytest.approx(-0.25))
    assert t["p"] == pytest.approx(0.25)


def test_recorded_check_and_report(cp):
    chk = cp.recorded_check(_doc())
    # each run's own anchor and end scale: gt exact; pnp the recorded 2.0, 2.2, 2.0 against 2.0
    assert chk["gt"]["max"] == 0.0
    assert chk["pnp"]["n"] == 3 and chk["pnp"]["median"] == 0.0 and chk["pnp"]["max"] == pytest.approx(0.2 / 2.2)
    text = cp.report(_doc(), "gt", "pnp")
    assert "| gt | start | 3 | 1 | 2 | 1 | +0.5 |" in text and "3 pairs; method simulated" in text


def test_restart_report(cp):
    """A restart's cost against the objective's own end, and its errors against the truth's."""
    doc = _doc()
    for i, p in enumerate(doc["pairs"]):
        for anc in ("gt", "pnp"):
            c = p["anchors"][anc]
            own = c["cost"]["start"]["end:" + anc]
            for s in c["cost"].values():
                s["restart:truth"] = own * (0.5 if i == 0 else 2.0)  # lower on pair 1 only
            c["profiled"]["restart:truth"] = c["profiled"]["end:" + anc] + (-1.0 if i == 0 else 1.0)
        p["restart"] = {"pnp": {"truth": {"converged": "step" if i else "", "iterations": 50}}}
        p["errors"] = {"pnp": {"end:pnp": {"r_err_deg": 0.4, "t_err_m": 0.02}, "pnp": {"r_err_deg": 0.5, "t_err_m": 0.02},
                               "restart:truth": {"r_err_deg": 0.3, "t_err_m": 0.03}}}
    rows = {(r["anchor"], r["scale"]): r for r in cp.compare(doc, "restart:truth", "end:{anchor}")}
    assert (rows[("pnp", "start")]["lower"], rows[("pnp", "start")]["higher"]) == (1, 2)
    assert rows[("pnp", "start")]["median"] == pytest.approx(1.0)
    text = "\n".join(cp.restart_report(doc))
    # nearer the truth in R on 3 of 3, in t on 0 of 3; one restart at the cap
    assert "| pnp | 3 | 0.400 / 2.00 | 0.300 / 3.00 | 3 (0.25) / 0 (0.25) | 1 |" in text
    # the lower-cost of the two ends: the restart on pair 1 only -> errors 0.3 / 3, 0.4 / 2, 0.4 / 2
    assert "| pnp | 3 | 1 | 0.400 / 2.00 | 0.80x / 1.00x |" in text
