"""``nerfels bench pair`` on a tiny synthetic scene with a tiny model (``tiny``: a test of
the JSON, not a measurement): the keys issue 21 names, medians that are the medians of
the per-pair runs, ``speedup`` the ratio of the seconds, a re-run that reused every
Nerfel and the bake and so took less than the first solve, and ``held_back_by`` naming
a stage for exactly the goals missed."""

import json

import numpy as np
import pytest

from nerfels.bench import ERRORS_RTOL, PAIR_GOALS, run_benchmarks
from nerfels.errors import ConfigError

STAGES = {"features", "pnp", "select", "invert", "bake", "refine"}


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    import torch

    from tests.methods.conftest import make_nerfels_scene

    scene = make_nerfels_scene(tmp_path_factory.getbasetemp())
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        res = run_benchmarks(["pair"], dataset=scene.seq, model=scene.model, pairs=2, repeats=1,
                             workdir=tmp_path_factory.mktemp("bench-pair"), progress=False, tiny=True)
    finally:
        torch.set_num_threads(before)
    json.dumps(res, allow_nan=False)  # strict JSON
    return res["results"]["pair"]


def test_the_issue_keys_and_medians(result):
    r = result
    assert r["pairs"] == r["pairs_asked"] == 2 and len(r["per_pair"]) == 2
    assert r["pairs_tried"] == r["pairs"] + len(r["pnp_failed"])
    for key in ("seconds", "rerun_seconds", "paper_seconds"):
        assert r[key] == pytest.approx(float(np.median([p[key] for p in r["per_pair"]])))
    assert set(r["stages"]) == set(r["rerun_stages"]) == set(r["paper_stages"]) == STAGES
    assert r["stages"]["invert"] == pytest.approx(float(np.median([p["stages"]["invert"] for p in r["per_pair"]])))
    for p in r["per_pair"]:
        assert sum(p["stages"].values()) <= p["seconds"] + 1e-9
    assert r["speedup"] == pytest.approx(r["paper_seconds"] / r["seconds"])
    assert r["paper_options"]["preset"] == "paper" and r["defaults_options"].get("preset") is None
    for name in ("pnp", "defaults", "paper"):
        assert r["errors"][name]["median_t_err_m"] >= 0 and r["errors"][name]["median_r_err_deg"] >= 0
    assert r["errors_pairs"] == 2
    assert r["cpu_seconds"] > 0 and r["paper_cpu_seconds"] > 0 and 0 < r["rerun_cpu_seconds"] < r["cpu_seconds"]


def test_the_rerun_reuses_everything_and_is_faster(result):
    for p in result["per_pair"]:
        assert p["rerun_reused"] == {"nerfels": p["n_nerfels"], "bake": True}
        assert p["rerun_stages"]["features"] == p["rerun_stages"]["pnp"] == 0.0  # PnPMemo's mark
        assert p["rerun_stages"]["invert"] < p["stages"]["invert"]
        assert p["rerun_seconds"] < p["seconds"]
    assert result["rerun_seconds"] < result["seconds"]


def test_goals_and_what_holds_them_back(result):
    r = result
    assert r["goals"]["seconds"] == PAIR_GOALS["seconds"] == 2.0 and PAIR_GOALS["speedup"] == 8.0
    assert r["meets"]["seconds"] == (r["seconds"] <= 2.0)
    assert r["meets"]["rerun_seconds"] == (r["rerun_seconds"] <= 0.3)
    assert r["meets"]["speedup"] == (r["speedup"] >= 8.0)
    e = r["errors"]
    tol = 1 + ERRORS_RTOL
    assert r["meets"]["errors"] == (e["defaults"]["median_t_err_m"] <= e["paper"]["median_t_err_m"] * tol + 1e-12
                                    and e["defaults"]["median_r_err_deg"] <= e["paper"]["median_r_err_deg"] * tol + 1e-12)
    assert set(r["held_back_by"]) == {k for k, ok in r["meets"].items() if not ok}
    for goal in ("seconds", "rerun_seconds", "speedup"):
        if goal in r["held_back_by"]:
            assert r["held_back_by"][goal].split(":")[0] in STAGES


def test_a_dataset_needs_a_model(tmp_path):
    with pytest.raises(ConfigError, match="--model"):
        run_benchmarks(["pair"], dataset=tmp_path, progress=False)
    with pytest.raises(ConfigError, match="pairs"):
        run_benchmarks(["pair"], pairs=0, progress=False)


def test_medians_are_over_the_pairs_that_have_the_value():
    """A stage a pair did not run, or an error of a configuration that failed it, is
    absent (None), not a failure counted as infinite: the median is over the others."""
    from nerfels.bench import _median

    assert _median([None, 1.0, 3.0]) == 2.0 and _median([4.0, None]) == 4.0
    assert _median([None, None]) is None and _median([]) is None
    assert _median([3.0, 1.0, 2.0, 10.0]) == 2.5  # numpy's median: the average of the middle two
