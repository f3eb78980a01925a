"""nerfels.eval.paired: paired statistics of two runs on the same pairs, against scipy's
tests, a hand-computed case, the bootstrap's coverage, and the runs' bookkeeping."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import stats

from nerfels.errors import DatasetError
from nerfels.eval import paired


def _run(errs_r, errs_t, names=None, status=None, poses=None):
    names = names or [f"{i:03d}" for i in range(len(errs_r))]
    recs = []
    for i, (r, t) in enumerate(zip(errs_r, errs_t)):
        ok = status is None or status[i] == "ok"
        rec = {"ref": names[i], "query": f"q{names[i]}", "status": "ok" if ok else "failed",
               "r_err_deg": r if ok else None, "t_err_m": t if ok else None}
        if poses is not None:
            rec["T_query_ref"] = None if poses[i] is None else poses[i].tolist()
        recs.append(rec)
    return {"method": "m", "features": "sift", "config": {}, "pairs": recs}


# ----------------------------------------------------------------------------------- the tests

@pytest.mark.parametrize("k,n", [(0, 1), (3, 10), (5, 10), (11, 22), (17, 22), (22, 22), (1, 7), (30, 45)])
def test_sign_test_matches_binomtest(k, n):
    changes = [-1.0] * k + [2.0] * (n - k) + [0.0, 0.0]  # two ties, not counted
    s = paired.sign_test(changes, confidence=0.9)
    ref = stats.binomtest(k, n, 0.5)
    assert (s.nearer, s.farther, s.ties, s.n) == (k, n - k, 2, n)
    assert s.p == pytest.approx(ref.pvalue, rel=1e-9, abs=1e-15)
    ci = ref.proportion_ci(confidence_level=0.9, method="exact")
    assert s.share_ci == pytest.approx((ci.low, ci.high), rel=1e-9, abs=1e-15)


def test_sign_test_counts_a_failure_as_farther():
    s = paired.sign_test([-0.1, -0.2, math.inf, 0.3])
    assert (s.nearer, s.farther) == (2, 2)


@pytest.mark.parametrize("seed", range(6))
def test_wilcoxon_exact_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    n = [5, 9, 14, 22, 30, 50][seed]
    d = rng.normal(0.1 * seed, 1.0, n)
    w = paired.wilcoxon(d)
    ref = stats.wilcoxon(d, method="exact")
    assert w.method == "exact"
    assert w.statistic == pytest.approx(ref.statistic, abs=1e-12)
    assert w.p == pytest.approx(ref.pvalue, rel=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_wilcoxon_with_ties_and_zeros_matches_scipy_approx(seed):
    rng = np.random.default_rng(100 + seed)
    d = np.round(rng.normal(0.3, 1.0, 25 + 20 * seed), 1)  # tied magnitudes
    d[:3] = 0.0  # zeros dropped (zero_method="wilcox")
    w = paired.wilcoxon(d)
    ref = stats.wilcoxon(d, method="approx", zero_method="wilcox", correction=False)
    zeros = int((d == 0).sum())
    assert w.method == "approx" and zeros >= 3 and w.zeros == zeros and w.n == d.size - zeros
    assert w.statistic == pytest.approx(ref.statistic, abs=1e-9)
    assert w.p == pytest.approx(ref.pvalue, rel=1e-9)


def test_wilcoxon_large_untied_sample_uses_the_normal_approximation():
    d = np.random.default_rng(7).normal(0.2, 1.0, 80)
    w = paired.wilcoxon(d)
    ref = stats.wilcoxon(d, method="approx", correction=False)
    assert w.method == "approx" and w.p == pytest.approx(ref.pvalue, rel=1e-9)


def test_five_pairs_by_hand():
    """base 1..5, changes -0.1 +0.2 -0.3 -0.4 -0.5: nearer on 4 of 5, sign p = 2 (5 + 1) / 32;
    ranks 1..5, W+ = 2, W- = 13, P(T <= 2) = #{{}, {1}, {2}} / 32, two-sided 6 / 32; medians
    3 and 2.7: ratio 0.9, change -0.3."""
    base = [1.0, 2.0, 3.0, 4.0, 5.0]
    other = [0.9, 2.2, 2.7, 3.6, 4.5]
    d = np.subtract(other, base)
    s = paired.sign_test(d)
    assert (s.nearer, s.n) == (4, 5) and s.p == pytest.approx(12 / 32, abs=1e-15)
    w = paired.wilcoxon(d)
    assert (w.r_plus, w.r_minus, w.statistic) == (2.0, 13.0, 2.0)
    assert w.p == pytest.approx(6 / 32, abs=1e-15)
    b = paired.paired_bootstrap(base, other, draws=500, seed=3)
    assert b.ratio == pytest.approx(0.9, abs=1e-12) and b.change == pytest.approx(-0.3, abs=1e-12)
    assert b.ratio_ci[0] <= 0.9 <= b.ratio_ci[1]
    # and the same through the runs
    doc = paired.compare_paired(_run(base, [0.01] * 5), [("m", _run(other, [0.02] * 5))], draws=500, seed=3)
    r, t = doc["runs"][0]["r"], doc["runs"][0]["t"]
    assert (r["nearer"], r["farther"], r["sign_p"]) == (4, 1, pytest.approx(12 / 32))
    assert r["wilcoxon_p"] == pytest.approx(6 / 32) and r["ratio"] == pytest.approx(0.9)
    assert r["changes"] == pytest.approx(list(d))
    assert (t["nearer"], t["farther"], t["ratio"], t["median_change"]) == (0, 5, pytest.approx(2.0), pytest.approx(0.01))


# ----------------------------------------------------------------------------------- bootstrap

def test_bootstrap_is_reproducible_by_seed():
    rng = np.random.default_rng(0)
    b, o = rng.exponential(1.0, 22), rng.exponential(0.8, 22)
    x = paired.paired_bootstrap(b, o, draws=300, seed=5)
    y = paired.paired_bootstrap(b, o, draws=300, seed=5)
    z = paired.paired_bootstrap(b, o, draws=300, seed=6)
    assert x == y
    assert x.ratio_ci != z.ratio_ci or x.change_ci != z.change_ci


def test_bootstrap_interval_covers_a_known_ratio_at_about_the_nominal_rate():
    """Correlated log-normal pairs, median(base) = 1 and median(other) = 0.7 exactly: the
    90% interval of the ratio of medians of 40 pairs covers 0.7 in about 90% of 300 samples
    (binomial sd 1.7%; percentile intervals of a median run a little short or long)."""
    rng = np.random.default_rng(11)
    hits_ratio = hits_change = 0
    trials, n = 300, 40
    for i in range(trials):
        z1, z2 = rng.normal(size=n), rng.normal(size=n)
        base = np.exp(0.5 * z1)
        other = 0.7 * np.exp(0.5 * (0.6 * z1 + 0.8 * z2))
        b = paired.paired_bootstrap(base, other, draws=400, seed=i, confidence=0.9)
        hits_ratio += b.ratio_ci[0] <= 0.7 <= b.ratio_ci[1]
        hits_change += b.change_ci[0] <= -0.3 <= b.change_ci[1]
    assert 0.84 <= hits_ratio / trials <= 0.96
    assert 0.84 <= hits_change / trials <= 0.96


def test_bootstrap_with_a_failure_keeps_order_statistics_finite_or_inf():
    base = np.linspace(1, 2, 9)
    other = base * 0.9
    other[0] = math.inf
    b = paired.paired_bootstrap(base, other, draws=200, seed=0)
    assert not any(math.isnan(x) for x in (*b.ratio_ci, *b.change_ci))


# ----------------------------------------------------------------------------------- runs

def test_mismatched_pairs_are_one_line_naming_them():
    a = _run([1, 2, 3], [0.1, 0.2, 0.3], names=["a", "b", "c"])
    b = _run([1, 2, 3], [0.1, 0.2, 0.3], names=["a", "b", "d"])
    with pytest.raises(DatasetError) as exc:
        paired.pair_runs(a, b, base_name="pnp", other_name="planar")
    msg = str(exc.value)
    assert "\n" not in msg and "c -> qc" in msg and "d -> qd" in msg and "only in pnp" in msg and "only in planar" in msg
    common = paired.pair_runs(a, b, common=True)
    assert common.keys == [("a", "qa"), ("b", "qb")] and common.n_not_common == 2


def test_failed_pairs_counted_as_stated():
    """The baseline's failure is left out (counted); the run's failure on a pair the baseline
    solved is an infinite error: farther, and in the median."""
    base = _run([1.0, 2.0, 3.0, 4.0, 5.0], [0.1] * 5, status=["ok", "ok", "ok", "ok", "failed"])
    other = _run([0.5, 1.5, 2.5, 9.0, 0.1], [0.05] * 5, status=["ok", "failed", "ok", "ok", "ok"])
    p = paired.pair_runs(base, other)
    assert p.n_baseline_failed == 1 and p.n_other_failed == 1 and len(p.keys) == 4
    assert p.other["r"][1] == math.inf and p.other["t"][1] == math.inf
    doc = paired.judge(p, draws=100)
    r = doc["r"]
    assert (r["nearer"], r["farther"]) == (2, 2)
    # medians over the 4 pairs the baseline solved: base 2.5, other (0.5, inf, 2.5, 9) -> 5.75
    assert r["median_baseline"] == pytest.approx(2.5) and r["median_other"] == pytest.approx(5.75)
    text = paired.format_paired({"baseline": "pnp", "reference": None, "runs": [{"label": "x", **doc}]}, line=0.75)
    assert "1 pairs the baseline failed left out" in text and "1 pairs it failed counted as infinite errors" in text


def _pose(angle_deg, t):
    a = math.radians(angle_deg)
    T = np.eye(4)
    T[:3, :3] = [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = t
    return T


def test_rescore_against_a_reference(tmp_path):
    ref = {"pairs": [{"ref": "a", "query": "qa", "status": "ok", "T_query_ref": _pose(0, [0, 0, 0]).tolist()},
                     {"ref": "b", "query": "qb", "status": "ok", "T_query_ref": _pose(1.0, [0.1, 0, 0]).tolist()},
                     {"ref": "c", "query": "qc", "status": "failed"}]}
    path = tmp_path / "ref.json"
    path.write_text(json.dumps(ref))
    reference = paired.read_reference(path)
    run = _run([9, 9, 9], [9, 9, 9], names=["a", "b", "c"],
               poses=[_pose(0.5, [0, 0.03, 0]), _pose(3.0, [0.1, 0, 0.04]), _pose(0, [0, 0, 0])])
    out, left = paired.rescore(run, reference, "run")
    assert left == 1 and [p["ref"] for p in out["pairs"]] == ["a", "b"]
    assert out["pairs"][0]["r_err_deg"] == pytest.approx(0.5, abs=1e-9)
    assert out["pairs"][0]["t_err_m"] == pytest.approx(0.03, abs=1e-12)
    assert out["pairs"][1]["r_err_deg"] == pytest.approx(2.0, abs=1e-9)
    assert out["pairs"][1]["t_err_m"] == pytest.approx(0.04, abs=1e-12)
    # a pair the reference lacks: one line naming it
    extra = _run([1, 1], [1, 1], names=["a", "z"], poses=[_pose(0, [0, 0, 0])] * 2)
    with pytest.raises(DatasetError, match=r"no pose for 1 pairs of run \(z -> qz\)"):
        paired.rescore(extra, reference, "run")


@pytest.mark.parametrize("content,match", [
    ("not json", "not a readable JSON"),
    ('{"x": 1}', "'pairs' list"),
    ('{"pairs": [{"ref": "a"}]}', r"pairs\[0\] lacks ref/query"),
    ('{"pairs": [{"ref": "a", "query": "b", "T_query_ref": [[1, 0], [0, 1]]}]}', "a -> b: T_query_ref is not a finite 4x4"),
    ('{"pairs": [{"ref": "a", "query": "b", "T_query_ref": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}', "not rigid"),
])
def test_bad_reference_is_one_line(tmp_path, content, match):
    path = tmp_path / "ref.json"
    path.write_text(content)
    with pytest.raises(DatasetError, match=match) as exc:
        paired.read_reference(path)
    assert "\n" not in str(exc.value) and "ref.json" in str(exc.value)
    with pytest.raises(DatasetError, match="no such reference file"):
        paired.read_reference(tmp_path / "missing.json")


def test_plot_writes_a_png(tmp_path):
    base = _run([1.0, 2.0, 3.0], [0.1, 0.2, 0.3])
    doc = paired.compare_paired(base, [("a", _run([0.5, 2.5, 2.0], [0.1, 0.1, 0.4])),
                                       ("b", _run([1.5, 1.0, 3.5], [0.2, 0.1, 0.2], status=["ok", "failed", "ok"]))],
                                draws=50)
    paired.plot_paired(doc, tmp_path / "paired.png")
    assert (tmp_path / "paired.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ----------------------------------------------------------------------------------- nerfels compare

def _cli(*argv):
    from nerfels.cli import main

    return main(["compare", *map(str, argv)])


def test_compare_baseline_and_reference_through_the_cli(tmp_path, capsys):
    from tests.eval.test_report import _write_run, fake_run

    pnp = fake_run("pnp", "sift", [(0.02, 0.3), (0.01, 0.2), (0.03, 0.5), (None, None), (0.02, 0.4)])
    other = fake_run("planar", "sift", [(0.01, 0.2), (0.02, 0.1), (0.02, 0.4), (0.01, 0.1), (0.01, 0.35)])
    ident = [_pose(0, [0, 0, 0])]
    for run, poses in ((pnp, [_pose(0.3, [0.02, 0, 0]), _pose(0.2, [0, 0.01, 0]), _pose(0.5, [0, 0, 0.03]), None,
                              _pose(0.4, [0.02, 0, 0])]),
                       (other, [_pose(0.2, [0.01, 0, 0]), _pose(0.1, [0, 0.02, 0]), _pose(0.4, [0, 0, 0.02]),
                                _pose(0.1, [0.01, 0, 0]), _pose(0.35, [0.01, 0, 0])])):
        for rec, T in zip(run["pairs"], poses):
            rec["T_query_ref"] = None if T is None else T.tolist()
    a, b = _write_run(tmp_path / "pnp", pnp), _write_run(tmp_path / "planar", other)
    # without the new flags: the old output, no paired section, no paired.png
    from nerfels.eval.report import compare_runs

    compare_runs_plain = compare_runs([a, b], tmp_path / "plain")
    assert "paired" not in compare_runs_plain and "reference" not in compare_runs_plain
    assert not (tmp_path / "plain" / "paired.png").exists()
    before = (tmp_path / "plain" / "table.md").read_text()
    assert "Paired" not in before

    assert _cli(b, "--baseline", a, "--line", "0.75", "--bootstrap", "300", "--out", tmp_path / "cmp") == 0
    doc = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    run = doc["paired"]["runs"][0]
    assert doc["paired"]["baseline"] == "pnp / sift" and run["label"] == "planar / sift"
    assert run["n_pairs"] == 4 and run["n_baseline_failed"] == 1 and run["bootstrap_draws"] == 300
    assert (run["r"]["nearer"], run["r"]["farther"]) == (4, 0)
    assert run["r"]["sign_p"] == pytest.approx(stats.binomtest(4, 4).pvalue)
    assert run["r"]["ratio"] == pytest.approx(np.median([0.2, 0.1, 0.4, 0.35]) / np.median([0.3, 0.2, 0.5, 0.4]))
    table = (tmp_path / "cmp" / "table.md").read_text()
    assert table.startswith(before.split("\n## Per pair")[0])  # the old sections first, unchanged
    assert "## Paired against pnp / sift" in table and "1 pairs the baseline failed left out" in table
    assert (tmp_path / "cmp" / "paired.png").read_bytes()[:4] == b"\x89PNG"

    # against a reference equal to the identity, the errors are the poses' own sizes
    ref = tmp_path / "ref.json"
    ref.write_text(json.dumps({"pairs": [{"ref": p["ref"], "query": p["query"], "status": "ok",
                                          "T_query_ref": ident[0].tolist()} for p in pnp["pairs"]]}))
    assert _cli(a, b, "--baseline", a, "--reference", ref, "--bootstrap", "300", "--out", tmp_path / "ref") == 0
    doc = json.loads((tmp_path / "ref" / "compare.json").read_text())
    assert doc["reference"]["path"] == str(ref)
    assert doc["paired"]["runs"][0]["t"]["changes"] == pytest.approx([-0.01, 0.01, -0.01, -0.01])
    assert "Errors against the reference poses of" in (tmp_path / "ref" / "table.md").read_text()
    capsys.readouterr()
    # bad input: one line each
    assert _cli(a, "--line", "0.75", "--out", tmp_path / "x") != 0
    assert "--line needs --baseline" in capsys.readouterr().err
    assert _cli(a, "--baseline", tmp_path / "nowhere", "--out", tmp_path / "y") != 0
    err = capsys.readouterr().err
    assert "nowhere" in err and len(err.strip().splitlines()) == 1
    assert _cli(a, b, "--baseline", a, "--reference", tmp_path / "ref-missing.json", "--out", tmp_path / "z") != 0
    assert "no such reference file" in capsys.readouterr().err


def test_compare_baseline_outside_the_runs_and_of_another_dataset(tmp_path):
    from nerfels.eval.report import compare_runs
    from tests.eval.test_report import _write_run, fake_run

    a = _write_run(tmp_path / "pnp", fake_run("pnp", "sift", [(0.02, 0.3), (0.01, 0.2), (0.03, 0.5)]))
    b = _write_run(tmp_path / "nf", fake_run("nerfels", "sift", [(0.01, 0.2), (0.02, 0.1), (0.02, 0.4)]))
    doc = compare_runs([b], tmp_path / "c1", baseline=a / "results.json", draws=100)  # added first, by its file
    assert [r["dir"] for r in doc["runs"]] == [str(a), str(b)]
    assert doc["paired"]["baseline"] == "pnp / sift" and doc["paired"]["runs"][0]["n_pairs"] == 3
    doc = compare_runs([a, b], tmp_path / "c2", baseline=a, draws=100)  # among the runs: not added twice
    assert len(doc["runs"]) == 2
    other = fake_run("nerfels", "sift", [(0.01, 0.2), (0.02, 0.1), (0.02, 0.4)])
    other["dataset"] = "/data/another"
    c = _write_run(tmp_path / "elsewhere", other)
    with pytest.raises(DatasetError, match="evaluated /data/another, the baseline") as exc:
        compare_runs([a, c], tmp_path / "c3", baseline=a)
    assert "\n" not in str(exc.value) and not (tmp_path / "c3").exists()


def test_holm_by_hand():
    """p = (0.01, 0.04, 0.03, 0.2): sorted 0.01 x 4 = 0.04, 0.03 x 3 = 0.09, 0.04 x 2 = 0.08 -> 0.09
    (monotone), 0.2 x 1 = 0.2."""
    assert paired.holm([0.01, 0.04, 0.03, 0.2]) == pytest.approx([0.04, 0.09, 0.09, 0.2])
    assert paired.holm([0.5, 0.6]) == pytest.approx([1.0, 1.0])
    assert paired.holm([]) == []
    with pytest.raises(ValueError):
        paired.holm([1.5])
    doc = paired.compare_paired(_run([1.0, 2.0, 3.0, 4.0, 5.0], [0.01] * 5),
                                [("m", _run([0.9, 2.2, 2.7, 3.6, 4.5], [0.02] * 5))], draws=50)
    r, t = doc["runs"][0]["r"], doc["runs"][0]["t"]
    assert [r["wilcoxon_p_holm"], t["wilcoxon_p_holm"]] == pytest.approx(paired.holm([r["wilcoxon_p"], t["wilcoxon_p"]]))


def test_paired_family_script(tmp_path, capsys):
    from nerfels.eval.report import compare_runs
    from tests.eval.test_report import _write_run, fake_run
    from tests.helpers import load_script

    a = _write_run(tmp_path / "pnp", fake_run("pnp", "sift", [(0.02, 0.3), (0.01, 0.2), (0.03, 0.5)]))
    b = _write_run(tmp_path / "nf", fake_run("nerfels", "sift", [(0.03, 0.2), (0.02, 0.1), (0.04, 0.4)]))
    compare_runs([a, b], tmp_path / "c", baseline=a, draws=100)
    mod = load_script("paired_family")
    assert mod.main([f"X={tmp_path / 'c' / 'compare.json'}", "--raised"]) == 0
    out = capsys.readouterr().out
    # t rose by 1 cm on every pair (3 of 3 farther), R fell: only the t row is printed
    assert "2 tests" in out and "| X `nerfels` t | +50.0% |" in out and "`nerfels` R" not in out
    assert "0 of 3 (0.250)" in out
