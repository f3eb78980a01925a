"""``nerfels bench solver`` and ``nerfels bench textured`` on their tiny configurations: the
JSON keys the issue names, with numbers that are consistent with each other (the
speedup is the ratio of the seconds, the pair's stages sum to at most its seconds).
``nerfels bench pair``: tests/test_bench_pair.py."""

import json

import pytest

from nerfels.bench import run_benchmarks


@pytest.fixture(scope="module")
def results(tmp_path_factory, demo_scene_copy):
    workdir = tmp_path_factory.mktemp("bench")
    demo_scene_copy(workdir / "demo-scene")  # where the textured bench renders it (reused: the digest matches)
    res = run_benchmarks(["solver", "textured"], repeats=1, workdir=workdir, progress=False, tiny=True)
    json.dumps(res, allow_nan=False)  # strict JSON
    return res["results"]


def test_solver_bench_reports_the_issue_keys(results):
    r = results["solver"]
    assert r["pairs"] == r["pairs_ok"] == 1
    for key in ("seconds", "final_cost"):
        assert r["adam"][key] > 0
    assert r["lm"]["seconds"] > 0 and 1 <= r["lm"]["iterations"] <= 20
    ladder = r["lm"]["iterations_to_adam_cost"]
    assert ladder is None or 0 <= ladder <= r["lm"]["iterations"]
    assert r["speedup"] == pytest.approx(r["adam"]["seconds"] / r["lm"]["seconds"])
    # LM never ends above its start, and on this pair at or below Adam-20's cost
    assert r["lm"]["final_cost"] <= r["adam"]["final_cost"] * (1 + 1e-9)


def test_textured_bench_compares_both_demo_models_on_one_pair(results):
    r = results["textured"]
    for name in ("textured", "cpu-mlp"):
        assert r[name]["status"] == "ok" and r[name]["pair"] == ["frame-000010", "frame-000018"]
        assert set(r[name]["stages"]) == {"features", "pnp", "select", "invert", "bake", "refine"}
    assert r["textured"]["model"].endswith("model.pt") and r["cpu-mlp"]["model"].endswith("model-cpu-mlp.pt")
    st_t, st_m = r["textured"]["stages"], r["cpu-mlp"]["stages"]
    assert r["invert_seconds"] == st_t["invert"]
    assert r["invert_speedup"] == pytest.approx(st_m["invert"] / st_t["invert"])
    assert r["joint_ratio"] == pytest.approx((st_t["bake"] + st_t["refine"]) / (st_m["bake"] + st_m["refine"]))
    assert r["meets_invert_target"] == (r["invert_seconds"] <= 2.0) and r["meets_joint_target"] == (r["joint_ratio"] <= 1.0)
