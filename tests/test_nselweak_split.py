"""scripts/nselweak_split.py (docs/results.md §3.59): the pairs nearer than PnP on each side of the
cut by PnP's own error, on small runs whose answers are known by hand."""

from __future__ import annotations

import json
from math import comb

import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def sp():
    return load_script("nselweak_split")


def _run(path, errs, status=None, n_sel=None):
    """A run directory whose pair ``q`` has rotation error ``errs[q]`` deg and ``errs[q] / 100`` m."""
    pairs = [{"ref": "a", "query": q, "status": (status or {}).get(q, "ok"), "r_err_deg": e, "t_err_m": e / 100,
              "extras": {} if n_sel is None else {"n_selected": n_sel[q]}} for q, e in errs.items()]
    path.mkdir(parents=True)
    (path / "results.json").write_text(json.dumps({"method": "x", "pairs": pairs}))
    return path


def _sign_p(k, n):
    """The two-sided exact sign p, summed directly (the slow reference)."""
    m = min(k, n - k)
    return min(1.0, 2 * sum(comb(n, i) for i in range(m + 1)) / 2 ** n)


def test_split_counts_each_side_and_a_failure_is_farther(sp, tmp_path):
    # PnP errors: 3 pairs above the cut 1.0 (2.0, 1.5, 1.2), 3 at or below (1.0, 0.5, 0.2);
    # the run is nearer on all 3 above, and on 1 below (0.5 -> 0.4), farther on 0.2 -> 0.6, and q3 failed
    pnp = _run(tmp_path / "pnp", {"q0": 2.0, "q1": 1.5, "q2": 1.2, "q3": 1.0, "q4": 0.5, "q5": 0.2})
    run = _run(tmp_path / "run", {"q0": 1.0, "q1": 1.4, "q2": 0.2, "q3": 0.1, "q4": 0.4, "q5": 0.6},
               status={"q3": "failed"})
    P, R = sp.load(str(pnp)), sp.load(str(run))
    s = sp.split(P, R, "r_err_deg", 1.0)
    assert (s["above"]["nearer"], s["above"]["n"]) == (3, 3)
    assert (s["below"]["nearer"], s["below"]["n"]) == (1, 3)   # q3's low error does not count: it failed
    assert s["above"]["p"] == pytest.approx(_sign_p(3, 3)) == pytest.approx(0.25)
    assert s["below"]["p"] == pytest.approx(_sign_p(1, 3))
    assert s["above"]["median_change"] == pytest.approx(-1.0)              # -1.0, -0.1, -1.0
    assert s["below"]["median_change"] == pytest.approx(0.15)              # -0.1, +0.4, the failure left out
    # translation in cm: the same pairs (t = R / 100 m, cut 0.01 m), the change scaled to cm
    st = sp.split(P, R, "t_err_m", 0.01, scale=100.0)
    assert st["above"]["nearer"] == 3 and st["below"]["median_change"] == pytest.approx(0.15)


def test_ties_are_dropped_and_n_selected_summarised(sp, tmp_path):
    pnp = _run(tmp_path / "pnp", {f"q{i}": 2.0 + i for i in range(4)})
    run = _run(tmp_path / "run", {"q0": 2.0, "q1": 1.0, "q2": 1.0, "q3": 9.0},
               n_sel={"q0": 24, "q1": 20, "q2": 13, "q3": 24})
    P, R = sp.load(str(pnp)), sp.load(str(run))
    s = sp.split(P, R, "r_err_deg", 0.5)["above"]
    assert (s["nearer"], s["n"]) == (2, 4) and s["p"] == pytest.approx(_sign_p(1, 3))   # q0 tied
    assert sp.n_selected(R) == (13, 22.0, 24)
    assert sp.n_selected(P) == (-1, pytest.approx(float("nan"), nan_ok=True), -1)


def test_a_run_on_a_subset_is_split_over_that_subset(sp, tmp_path):
    # PnP on 4 pairs, the run on 2 of them: a pair the run never ran is neither nearer nor farther
    pnp = _run(tmp_path / "pnp", {"q0": 2.0, "q1": 3.0, "q2": 0.1, "q3": 0.2})
    run = _run(tmp_path / "run", {"q0": 1.0, "q2": 0.3})
    s = sp.split(sp.load(str(pnp)), sp.load(str(run)), "r_err_deg", 1.0)
    assert (s["above"]["nearer"], s["above"]["n"], s["below"]["nearer"], s["below"]["n"]) == (1, 1, 0, 1)


def test_medians_over_the_runs_pairs_and_a_failure_is_infinite(sp, tmp_path):
    pnp = _run(tmp_path / "pnp", {"q0": 2.0, "q1": 3.0, "q2": 0.1, "q3": 0.2})
    run = _run(tmp_path / "run", {"q0": 1.0, "q1": 5.0, "q2": 0.3}, status={"q1": "failed"})
    n, pr, pt, rr, rt = sp.medians(sp.load(str(pnp)), sp.load(str(run)))
    assert n == 3
    assert (pr, pt) == (pytest.approx(2.0), pytest.approx(2.0))        # PnP over q0..q2: 0.1, 2, 3 (cm: the same)
    assert (rr, rt) == (pytest.approx(1.0), pytest.approx(1.0))        # the run: 1.0, inf, 0.3


def test_calibration_medians_at_the_start_only(sp, tmp_path):
    run = _run(tmp_path / "run", {"q0": 1.0, "q1": 1.0, "q2": 1.0}, status={"q2": "failed"})
    res = json.loads((run / "results.json").read_text())
    cal = [[{"at": "start", "n_samples": 100, "inflation": 2.0, "chi2_terms": 3.0}, {"at": "first solve", "chi2_terms": 99.0}],
           [{"at": "start", "n_samples": 300, "inflation": 4.0, "chi2_terms": 5.0}],
           [{"at": "start", "n_samples": 1e6, "inflation": 1e6, "chi2_terms": 1e6}]]   # q2 failed: left out
    for p, c in zip(res["pairs"], cal):
        p["extras"]["refine"] = {"photo_calibration": c}
    (run / "results.json").write_text(json.dumps(res))
    assert sp.calibration(sp.load(str(run))) == {"n_samples": 200.0, "inflation": 3.0, "chi2_terms": 4.0}
    assert sp.calibration(sp.load(str(_run(tmp_path / "pnp", {"q0": 1.0})))) == {}


def test_pairs_file_restricts_every_run(sp, tmp_path, capsys):
    pnp = _run(tmp_path / "pnp", {"q0": 2.0, "q1": 3.0, "q2": 0.1})
    run = _run(tmp_path / "run", {"q0": 1.0, "q1": 4.0, "q2": 0.05}, n_sel={"q0": 3, "q1": 24, "q2": 20})
    (tmp_path / "p.csv").write_text("ref,query,overlap\na,q1,0.5\na,q2,0.5\n")
    assert sp.pairs_of(str(tmp_path / "p.csv")) == {("a", "q1"), ("a", "q2")}
    sp.main([str(pnp), str(run), "--cut-r", "1.0", "--pairs", str(tmp_path / "p.csv")])
    out = capsys.readouterr().out
    assert "n_selected 20/22/24" in out     # q0's 3 patches lie outside the file
    assert "2 pairs: PnP" in out and "deg PnP above: nearer 0 of 1" in out and "deg PnP below: nearer 1 of 1" in out


def test_a_per_pair_cut_from_another_run(sp, tmp_path, capsys):
    # each pair's cut is the cut run's own error there: q0 (PnP 2.0, cut 1.5) and q1 (3.0, 1.0) lie above,
    # q2 (0.1, cut 0.5) and q3 (0.2, cut 0.2: at the cut) below; q4's cut run failed and q5 it lacks, so
    # neither is on any side although one number (0.15) would put both above
    pnp = _run(tmp_path / "pnp", {"q0": 2.0, "q1": 3.0, "q2": 0.1, "q3": 0.2, "q4": 5.0, "q5": 6.0})
    cut = _run(tmp_path / "gt", {"q0": 1.5, "q1": 1.0, "q2": 0.5, "q3": 0.2, "q4": 0.01}, status={"q4": "failed"})
    run = _run(tmp_path / "run", {"q0": 1.6, "q1": 3.5, "q2": 0.3, "q3": 0.1, "q4": 0.1, "q5": 0.1})
    P, R, C = sp.load(str(pnp)), sp.load(str(run)), sp.load(str(cut))
    s = sp.split(P, R, "r_err_deg", C)
    assert (s["above"]["nearer"], s["above"]["n"]) == (1, 2)      # q0 nearer, q1 farther
    assert (s["below"]["nearer"], s["below"]["n"]) == (1, 2)      # q2 farther, q3 nearer
    assert s["above"]["median_change"] == pytest.approx(0.05)     # -0.4, +0.5
    assert s["below"]["median_change"] == pytest.approx(0.05)     # +0.2, -0.1
    one = sp.split(P, R, "r_err_deg", 0.15)                       # one number: q0, q1, q3, q4, q5 above
    assert one["above"]["n"] == 5 and one["below"]["n"] == 1
    sp.main([str(pnp), str(run), "--cut-run", str(cut)])
    out = capsys.readouterr().out
    assert "deg PnP above: nearer 1 of 2" in out and "cm PnP below: nearer 1 of 2" in out
