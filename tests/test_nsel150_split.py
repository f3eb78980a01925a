"""scripts/nsel150_split.py (docs/results.md §3.58): the pairs split by PnP's own error, on small
files whose counts, sign p-values (scipy.stats.binomtest as the slow reference) and medians are
worked out by hand."""

from __future__ import annotations

import json

import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def sp():
    return load_script("nsel150_split")


def _write(path, errs, failed=()):
    """A results.json with each pair's (R deg, t m) error; pairs in ``failed`` failed."""
    pairs = [{"ref": "a", "query": q, "status": "failed" if q in failed else "ok",
              "r_err_deg": None if q in failed else r, "t_err_m": None if q in failed else t}
             for q, (r, t) in errs.items()]
    path.mkdir(parents=True, exist_ok=True)
    (path / "results.json").write_text(json.dumps({"pairs": pairs}))
    return path


# PnP's errors: R deg 0.1 0.2 0.3 0.6 0.7 0.8 0.9 1.0 (t m the same / 10); the cut 0.5 deg / 5 cm puts
# q0-q2 below and q3-q7 above.  q8 PnP failed: never counted, whatever the run did there.
PNP = {f"q{i}": (r, r / 10) for i, r in enumerate([0.1, 0.2, 0.3, 0.6, 0.7, 0.8, 0.9, 1.0])} | {"q8": (0.0, 0.0)}
# the run: below the cut farther on all 3 (+0.1 deg each); above nearer on q3-q6 by 0.2, 0.3, 0.4, 0.5 deg,
# q7 failed (farther, +inf, left out of the median)
RUN = {"q0": (0.2, 0.02), "q1": (0.3, 0.03), "q2": (0.4, 0.04), "q3": (0.4, 0.04), "q4": (0.4, 0.04),
       "q5": (0.4, 0.04), "q6": (0.4, 0.04), "q7": (0.0, 0.0), "q8": (0.1, 0.01)}


def test_fixed_cut_counts_p_and_medians(sp, tmp_path):
    from scipy.stats import binomtest

    pnp = sp.load(str(_write(tmp_path / "pnp", PNP, failed={"q8"})))
    run = sp.load(str(_write(tmp_path / "run", RUN, failed={"q7"})))
    cuts = {k: (0.5, 0.05) for k in pnp}
    cells = {(c["axis"], c["side"]): c for c in sp.split_row(pnp, run, pnp, cuts)}
    above, below = cells["R", "above"], cells["R", "below"]
    assert (above["n"], above["nearer"], above["farther"], above["ties"]) == (5, 4, 1, 0)
    assert above["p"] == pytest.approx(binomtest(1, 5, 0.5).pvalue)  # 0.375
    assert above["median_change"] == pytest.approx(-0.35)  # of -0.2 -0.3 -0.4 -0.5
    assert (below["n"], below["nearer"], below["farther"]) == (3, 0, 3)
    assert below["p"] == pytest.approx(0.25) and below["median_change"] == pytest.approx(0.1)
    # translation: the same pairs, the change in cm (x100 of the file's metres)
    assert cells["t", "above"]["median_change"] == pytest.approx(-3.5)
    assert cells["t", "below"]["median_change"] == pytest.approx(1.0)


def test_per_pair_cut_and_another_baseline(sp, tmp_path, capsys):
    pnp = _write(tmp_path / "pnp", PNP, failed={"q8"})
    run = _write(tmp_path / "run", RUN, failed={"q7"})
    # each pair's own cut: q0-q3 cut 0.05 deg (PnP above), q4-q6 cut 2.0 (below); q7 no finite cut: dropped
    drift = _write(tmp_path / "drift", {**{f"q{i}": (0.05, 0.005) for i in range(4)},
                                        **{f"q{i}": (2.0, 0.2) for i in (4, 5, 6)}, "q7": (0, 0), "q8": (0, 0)},
                   failed={"q7"})
    assert sp.main([str(pnp), "--row", f"run={run}", "--row", f"self={run}@{run}", "--cut-run", str(drift)]) == 0
    out = capsys.readouterr().out
    assert "7 PnP-solved pairs (1 left out: no finite cut)" in out  # q7 (no cut); q8 PnP failed
    rows = {line.split(" | ")[0]: line for line in out.splitlines() if line.startswith("| ")}
    # above: q0-q2 farther (+0.1), q3 nearer (-0.2) -> 1 of 4 (p 0.625), median +0.1;
    # below: q4-q6 nearer by 0.3 0.4 0.5 -> 3 of 3 (p 0.25), median -0.4
    assert rows["| run"] == ("| run | 1 of 4 (0.62), +0.100 deg | 3 of 3 (0.25), -0.400 deg"
                             " | 1 of 4 (0.62), +1.000 cm | 3 of 3 (0.25), -4.000 cm |")
    assert rows["| self"].count(", 4 tied (1), +0.000") == 2  # a run against itself: every pair tied


def test_by_selected_bins(sp, tmp_path):
    from scipy.stats import binomtest

    base = _write(tmp_path / "base", {f"q{i}": (1.0, 0.01) for i in range(5)})
    run = _write(tmp_path / "run", {"q0": (0.5, 0.02), "q1": (0.7, 0.02), "q2": (1.5, 0.005), "q3": (0.2, 0.001),
                                    "q4": (0.4, 0.001)})
    recs = json.loads((run / "results.json").read_text())
    for p, n in zip(recs["pairs"], [4, 10, 11, 20, 24]):  # bins 0-11: q0 q1 q2; >= 12: q3 q4
        p["extras"] = {"n_selected": n}
    (run / "results.json").write_text(json.dumps(recs))
    lo, hi = sp.by_selected(sp.load(str(run)), sp.load(str(base)), [0, 12])
    assert (lo["n"], lo["R"]["nearer"], lo["R"]["farther"]) == (3, 2, 1)
    assert lo["R"]["p"] == pytest.approx(binomtest(2, 3, 0.5).pvalue)  # 1.0
    assert lo["R"]["median_run"] == pytest.approx(0.7) and lo["R"]["median_base"] == pytest.approx(1.0)
    assert (lo["t"]["nearer"], lo["t"]["farther"]) == (1, 2) and lo["t"]["median_run"] == pytest.approx(2.0)  # cm
    assert (hi["lo"], hi["n"], hi["R"]["nearer"], hi["R"]["median_run"]) == (12, 2, 2, pytest.approx(0.3))
    assert hi["R"]["p"] == pytest.approx(0.5)
