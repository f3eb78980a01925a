"""What ``nerfels train``'s end-of-training reports score does not depend on the clock.

The bug (session 18): the reports stopped on a wall-clock budget (10% of the training's
seconds by default), so under load model.json scored 184 of 512 held-out crops and two
trainings of the same model reported different figures; a cut drew a fresh random subset,
which shared no guaranteed crop with the full one.  Now every unit asked is scored unless
``--report-minutes`` sets a budget, a cut scores the first units of a fixed order (nested),
and model.json's ``reports.scored`` says how many were scored of how many asked.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from nerfels.cli import main
from nerfels.cli._training import ReportBudget
from nerfels.eval.crossview import held_out_pairs
from nerfels.train.validate import validation_rows


def scored_counts(report: dict) -> dict:  # imported here: a test of main's code fails on its numbers, not at import
    from nerfels.cli._training import scored_counts as counts

    return counts(report)


def first_rows(rows, n: int):
    from nerfels.train.validate import first_rows as first

    return first(rows, n)


def test_without_a_budget_every_unit_is_scored_however_slow():
    b = ReportBudget(argparse.Namespace(report_minutes=None), 10.0)
    assert not b.limited
    # a unit of 10 s would have fitted once in main's default 30 s (share 0.5: 15 s)
    assert b.count("held-out crops", 512, 10.0, share=0.5) == 512
    assert b.count("cross-view pairs per bin", 12, 1e6, share=0.9, least=0) == 12
    assert b.summary() is None and b.to_dict()["budget_s"] is None
    assert b.to_dict()["scored"] == {"held-out crops": {"used": 512, "asked": 512},
                                     "cross-view pairs per bin": {"used": 12, "asked": 12}}


def test_a_budget_still_cuts_and_records_both_counts(monkeypatch):
    b = ReportBudget(argparse.Namespace(report_minutes=0.5), 10.0)
    assert b.limited and b.seconds == 30.0
    monkeypatch.setattr(b, "left", lambda: 20.0)
    assert b.count("held-out crops", 512, 0.5, share=0.5) == 20  # 10 s / 0.5 s
    assert b.to_dict()["scored"]["held-out crops"] == {"used": 20, "asked": 512}
    assert b.summary() == "reports cut to fit 30 s: 20 of 512 held-out crops (--report-minutes to change)"


def test_first_rows_are_nested_and_the_full_set_is_unchanged():
    rows = np.sort(np.random.default_rng(3).choice(2000, size=633, replace=False))
    full = first_rows(rows, 512)
    assert full.shape == (512,) and np.all(np.diff(full) > 0) and set(full) <= set(rows)
    assert np.array_equal(first_rows(rows, 633), rows) and np.array_equal(first_rows(rows, 10_000), rows)
    for small, big in ((1, 2), (20, 184), (184, 512), (511, 512)):
        assert set(first_rows(rows, small)) <= set(first_rows(rows, big)), (small, big)
    # the old cut (a fresh draw of n) is not nested: what made a cut run's figure a different crop set
    old = lambda n: set(np.random.default_rng(0).choice(rows, size=n, replace=False))  # noqa: E731
    assert not old(184) <= old(512)


def test_cross_view_takes_are_nested_and_the_full_draw_unchanged(tiny_mined):
    full = held_out_pairs(tiny_mined, 3)
    assert held_out_pairs(tiny_mined, 3, take=3) == full == held_out_pairs(tiny_mined, 3, take=99)
    one, two = held_out_pairs(tiny_mined, 3, take=1), held_out_pairs(tiny_mined, 3, take=2)
    assert set(one) <= set(two) <= set(full) and len(one) < len(full)


def test_scored_counts_read_old_and_new_reports():
    old = {"validation": {"nerfel": {"n_crops": 184}}, "cross_view_psnr": {"n": [12, 12, 12, 0, 0]},
           "strip": {"rows": [1, 2, 3]}, "reports": {"budget_s": 30.0, "seconds": 29.1,
                                                     "capped": {"held-out crops": {"used": 184, "asked": 512}}}}
    assert scored_counts(old) == {"held-out crops": 184, "cross-view pairs": 36, "strip crops": 3}
    assert scored_counts({"validation": {"nerfel": {"n_crops": 7}}}) == {"held-out crops": 7, "cross-view pairs": 0,
                                                                         "strip crops": 0}
    assert scored_counts({})["held-out crops"] is None


@pytest.fixture(scope="module")
def two_budgets(tiny_mined, tmp_path_factory):
    """The same training (2 steps) three times: no budget, a budget it fits (60 min), and a
    budget nothing fits (1e-6 min): the three model.json."""
    root = tmp_path_factory.mktemp("report-counts")
    mined = root / "m"
    tiny_mined.save(mined)
    fast = ["--batch-rays", "64", "--no-footprint", "--no-tsne", "--quiet", "--threads", "1", "--val-crops", "8",
            "--iters", "2", "--strip", "2", "--cross-view", "3", "--seed", "0"]
    reports = {}
    for name, extra in (("none", []), ("fits", ["--report-minutes", "60"]), ("cut", ["--report-minutes", "1e-6"])):
        out = root / name / "model.pt"
        out.parent.mkdir()
        assert main(["train", "unused", "--out", str(out), "--mined", f"{mined}.npz", *fast, *extra]) == 0
        reports[name] = json.loads(out.with_suffix(".json").read_text())
    return tiny_mined, reports


def test_two_budgets_that_both_finish_report_the_same_figures(two_budgets):
    mined, r = two_budgets
    held_out = len(validation_rows(mined, 512))
    for name in ("none", "fits"):
        assert r[name]["reports"]["scored"]["held-out crops"] == {"used": held_out, "asked": held_out}
        assert r[name]["reports"]["capped"] == {}
        assert scored_counts(r[name])["held-out crops"] == held_out
    assert r["none"]["reports"]["budget_s"] is None and r["fits"]["reports"]["budget_s"] == 3600.0
    # the same training, the same crops and pairs: the same figures to the last bit
    # (iteration, seconds, val PSNR) of the final validation: the same model, scored alike
    assert [(h[0], h[2]) for h in r["none"]["history"]] == [(h[0], h[2]) for h in r["fits"]["history"]]
    for key in ("val_psnr", "val_psnr_full", "train_psnr"):
        assert r["none"][key] == r["fits"][key], key
    assert r["none"]["validation"]["per_crop"]["row"] == r["fits"]["validation"]["per_crop"]["row"]
    assert r["none"]["cross_view_psnr"]["nerfel"] == r["fits"]["cross_view_psnr"]["nerfel"]
    assert r["none"]["cross_view_psnr"]["n"] == r["fits"]["cross_view_psnr"]["n"]


def test_a_cut_scores_a_subset_of_the_full_report_and_says_so(two_budgets):
    mined, r = two_budgets
    cut, full = r["cut"], r["none"]
    used = cut["reports"]["scored"]["held-out crops"]
    assert used["used"] == 1 < used["asked"] == len(validation_rows(mined, 512))
    assert set(cut["validation"]["per_crop"]["row"]) <= set(full["validation"]["per_crop"]["row"])
    assert cut["reports"]["capped"]["held-out crops"] == used
    assert "cross_view_psnr" not in cut and scored_counts(cut)["cross-view pairs"] == 0


def test_every_bins_cut_is_a_subset_of_that_bins_full_draw():
    """Camera centres on an arc about one Nerfel, every crop held out: each baseline bin holds
    more pairs than ``per_bin``, so every bin's full report is a seeded draw, and a cut's
    pairs are, bin by bin, among the full report's (the cut's own generator: taking the cut
    from the per-bin draw's generator shifts every later bin's draw, so a cut scored pairs
    the full report never had)."""
    from types import SimpleNamespace

    from nerfels.eval.crossview import BINS, bin_of

    ang = np.radians([0.0, 2.0, 3.5, 7.0, 9.0, 13.0, 17.0, 24.0, 31.0, 38.0, 47.0, 58.0, 70.0])
    T = np.tile(np.eye(4), (len(ang), 1, 1))
    T[:, :3, 3] = np.stack([np.sin(ang), np.zeros_like(ang), -np.cos(ang)], -1)  # 1 m from the Nerfel
    mined = SimpleNamespace(is_val=np.ones(len(ang), bool), nerfel_index=np.zeros(len(ang), int), T_nerfel_cam=T)
    per_bin = 3
    full = held_out_pairs(mined, per_bin)
    counts = [sum(bin_of(p[2]) == k for p in full) for k in range(len(BINS))]
    assert counts == [per_bin] * len(BINS), counts  # every bin drawn from more than it keeps
    for take in (1, 2):
        cut = held_out_pairs(mined, per_bin, take=take)
        assert set(cut) <= set(full), take
        assert [sum(bin_of(p[2]) == k for p in cut) for k in range(len(BINS))] == [take] * len(BINS)
