"""scripts/join_runs.py (docs/results.md §3.76): two parts of one run on disjoint pairs joined in the
pairs file's order; every mismatch that would make the joined run a different run refused."""

from __future__ import annotations

import json

import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def jr():
    return load_script("join_runs")


def _part(path, queries, model="/a/model.pt", weight="chi2", complete=True):
    pairs = [{"ref": "r", "query": q, "status": "ok", "r_err_deg": float(i), "t_err_m": i / 100}
             for i, q in enumerate(queries)]
    cfg = {"method": "nerfels", "model_path": model, "options": {"photo_weight": weight}, "nerfels_version": model}
    path.mkdir(parents=True)
    (path / "results.json").write_text(json.dumps({"dataset": "d", "config": cfg, "complete": complete, "pairs": pairs}))
    return str(path)


def _pairs(path, queries):
    path.write_text("ref,query,overlap\n" + "".join(f"r,{q},0.5\n" for q in queries))
    return str(path)


def test_join_keeps_each_record_in_the_pairs_files_order(jr, tmp_path):
    a = _part(tmp_path / "a", ["q1", "q3"])
    b = _part(tmp_path / "b", ["q2", "q0"], model="/b/model.pt")
    csv = _pairs(tmp_path / "p.csv", ["q0", "q1", "q2", "q3"])
    assert jr.main([str(tmp_path / "j"), a, b, "--pairs", csv, "--ignore", "model_path"]) == 0
    res = json.loads((tmp_path / "j" / "results.json").read_text())
    assert [p["query"] for p in res["pairs"]] == ["q0", "q1", "q2", "q3"]
    # each record is its part's, untouched: q0 was b's second (error 1.0), q1 a's first (0.0)
    assert [p["r_err_deg"] for p in res["pairs"]] == [1.0, 0.0, 0.0, 1.0]
    assert res["complete"] and res["config"]["options"] == {"photo_weight": "chi2"}
    # an existing output is kept without --overwrite
    assert jr.main([str(tmp_path / "j"), a, b, "--pairs", csv, "--ignore", "model_path"]) == 1


@pytest.mark.parametrize("case, match", [
    ("model", "model_path"), ("option", "photo_weight"), ("incomplete", "not complete"),
    ("overlap", "held by another part"), ("missing", "in no part"), ("extra", "not in the pairs file")])
def test_join_refuses_what_would_make_another_run(jr, tmp_path, case, match):
    a = _part(tmp_path / "a", ["q0", "q1"])
    qb = {"overlap": ["q1", "q2"], "missing": ["q2"], "extra": ["q2", "q3", "q9"]}.get(case, ["q2", "q3"])
    b = _part(tmp_path / "b", qb, model="/b/model.pt" if case == "model" else "/a/model.pt",
              weight="mean" if case == "option" else "chi2", complete=case != "incomplete")
    csv = _pairs(tmp_path / "p.csv", ["q0", "q1", "q2", "q3"])
    with pytest.raises(ValueError, match=match):
        jr.join([json.loads((tmp_path / n / "results.json").read_text()) for n in "ab"], ["a", "b"],
                 [(None, "r", q) for q in ["q0", "q1", "q2", "q3"]], set())
    assert jr.main([str(tmp_path / "j"), a, b, "--pairs", csv]) == 1


def test_join_refuses_parts_of_another_dataset(jr, tmp_path):
    """Two runs of one config on different sequences are not one run (session 18)."""
    a = _part(tmp_path / "a", ["q0", "q1"])
    b = _part(tmp_path / "b", ["q2", "q3"])
    doc = json.loads((tmp_path / "b" / "results.json").read_text())
    (tmp_path / "b" / "results.json").write_text(json.dumps({**doc, "dataset": "other"}))
    csv = _pairs(tmp_path / "p.csv", ["q0", "q1", "q2", "q3"])
    with pytest.raises(ValueError, match=r"^b: dataset 'other', the first part's 'd'$"):
        jr.join([json.loads((tmp_path / n / "results.json").read_text()) for n in "ab"], ["a", "b"],
                [(None, "r", q) for q in ["q0", "q1", "q2", "q3"]], set())
    assert jr.main([str(tmp_path / "j"), a, b, "--pairs", csv]) == 1
    assert not (tmp_path / "j").exists()
