"""scripts/invdepth_perpair.py (docs/results.md §3.54): the per-pair join of depth errors and
drifts, the cost fall read from a profile, the subset and the rerun check, on small files
whose answers are known by hand."""

from __future__ import annotations

import json

import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def pp():
    return load_script("invdepth_perpair")


def _results(path, errs, status=None):
    pairs = [{"ref": r, "query": q, "status": (status or {}).get(q, "ok"), "r_err_deg": e, "t_err_m": e / 100}
             for (r, q), e in errs.items()]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"method": "x", "pairs": pairs, "summary": {}}))
    return path


def _rays(path, absmed):
    path.write_text("".join(json.dumps({"ref": r, "query": q, "vs_depth": {"mlp": {"absmed_mm": v, "med_mm": -v}}}) + "\n"
                            for (r, q), v in absmed.items()))
    return path


KEYS = [("a", f"q{i}") for i in range(5)]


def test_spearman_against_the_rank_formula(pp, tmp_path, capsys):
    from scipy.stats import t as student_t

    rays = _rays(tmp_path / "rays.jsonl", {k: float(i) for i, k in enumerate(KEYS)})
    # ranks 0 2 1 3 4 against 0 1 2 3 4: sum d^2 = 2, rho = 1 - 6 * 2 / (5 * 24) = 0.9
    up = _results(tmp_path / "up.json", {k: [0.0, 2.0, 1.0, 3.0, 4.0][i] ** 2 for i, k in enumerate(KEYS)})
    down = _results(tmp_path / "down.json", {k: [5.0, 3.0, 4.0, 1.0, 0.0][i] for i, k in enumerate(KEYS)},
                    status={"q4": "failed"})  # the failed pair is left out: ranks 3 1 2 0 of 4, rho = -0.8
    assert pp.main([str(rays), "--run", f"up={up}", "--run", f"down={down}", "--measure", "mlp.absmed_mm"]) == 0
    rows = {line.split(" | ")[1]: line for line in capsys.readouterr().out.splitlines() if line.startswith("| mlp")}

    def p_of(rho, n):  # scipy's two-sided p: Student's t with n - 2 degrees of freedom
        return 2 * student_t.sf(abs(rho) * ((n - 2) / (1 - rho * rho)) ** 0.5, n - 2)

    assert rows["up"] == f"| mlp.absmed_mm (2.00) | up | 5 | +0.90 ({p_of(0.9, 5):.2g}) | +0.90 ({p_of(0.9, 5):.2g}) |"
    assert rows["down"] == f"| mlp.absmed_mm (1.50) | down | 4 | -0.80 ({p_of(0.8, 4):.2g}) | -0.80 ({p_of(0.8, 4):.2g}) |"
    assert f"{p_of(0.9, 5):.2g}" == "0.037"


def test_fall_reads_the_profile_at_s_0_and_1(pp, tmp_path):
    prof = tmp_path / "prof.jsonl"
    prof.write_text(json.dumps({"ref": "a", "query": "q0", "s": [-1.0, 0.0, 0.5, 1.0],
                                "profiles": {"bc": [1.1, 2.0, 1.9, 1.5]}}) + "\n")
    name, fall = pp.load_fall(f"bc={prof}:bc")
    assert name == "bc" and fall == {("a", "q0"): pytest.approx(0.25)}
    with pytest.raises(SystemExit, match="NAME=PROFILE.jsonl:FIELD"):
        pp.load_fall(str(prof))


def test_subset_keeps_the_csv_order_and_names_a_missing_pair(pp, tmp_path):
    res = _results(tmp_path / "run" / "results.json", {k: float(i) for i, k in enumerate(KEYS)})
    csv = tmp_path / "p.csv"
    csv.write_text("ref,query\na,q3\na,q1\n")
    out = tmp_path / "sub" / "results.json"
    assert pp.main(["--subset", str(res), str(csv), str(out)]) == 0
    got = json.loads(out.read_text())
    assert [p["query"] for p in got["pairs"]] == ["q3", "q1"] and "summary" not in got
    csv.write_text("ref,query\na,q9\n")
    with pytest.raises(SystemExit, match="no pair a -> q9"):
        pp.main(["--subset", str(res), str(csv), str(tmp_path / "bad.json")])
    assert not (tmp_path / "bad.json").exists()


def test_same_reports_the_largest_difference(pp, tmp_path, capsys):
    old = _results(tmp_path / "old.json", {k: 1.0 for k in KEYS})
    new = _results(tmp_path / "new.json", {k: 1.0 + (0.5 if k == KEYS[2] else 0.0) for k in KEYS[:3]})
    assert pp.main(["--same", str(new), str(old)]) == 0
    assert "3 pairs, largest difference 5.00e-01 deg / 5.00e-01 cm" in capsys.readouterr().out
