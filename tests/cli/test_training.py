"""Shared training-CLI pieces: flag checks name the flag, a new run's overrides follow
--iters / --minutes, the report is written as JSON."""

import argparse
import json

import pytest
import torch

from nerfels.cli._training import preset_overrides, run_limits, write_report
from nerfels.errors import ConfigError


def _args(**kw):
    base = dict(iters=None, minutes=None, threads=1, lr=5e-4, seed=3, batch_rays=None)
    base.update(kw)
    return argparse.Namespace(**base)


def test_run_limits_checks_flags_and_returns_seconds():
    threads = torch.get_num_threads()
    try:
        assert run_limits(_args()) is None
        assert run_limits(_args(minutes=1.5)) == 90.0
        for kw, flag in ((dict(iters=0), "--iters"), (dict(minutes=0.0), "--minutes"), (dict(threads=0), "--threads")):
            with pytest.raises(ConfigError, match=flag):
                run_limits(_args(**kw))
    finally:
        torch.set_num_threads(threads)


def test_preset_overrides():
    assert preset_overrides(_args(), None) == {"lr": 5e-4, "iters": 20000, "seed": 3}
    assert preset_overrides(_args(iters=7, batch_rays=64), 60.0) == {"lr": 5e-4, "iters": 7, "seed": 3, "batch_rays": 64}
    assert preset_overrides(_args(), 60.0)["iters"] == 10**9  # the schedule then runs over the time


def test_write_report(tmp_path):
    path = tmp_path / "r.json"
    write_report(path, {"a": 1, "b": [1.5]})
    assert json.loads(path.read_text()) == {"a": 1, "b": [1.5]} and path.read_text().endswith("\n")
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_report_budget_counts_what_fits_and_says_what_it_cut(monkeypatch):
    from nerfels.cli._training import ReportBudget

    # no --report-minutes: no budget at all (every unit scored: tests/train/test_report_counts.py)
    assert ReportBudget(argparse.Namespace(report_minutes=None), 1500.0).seconds is None
    assert ReportBudget(argparse.Namespace(report_minutes=2.0), 1500.0).seconds == 120.0
    b = ReportBudget(argparse.Namespace(report_minutes=0.5))
    monkeypatch.setattr(b, "left", lambda: 20.0)
    assert b.count("crops", 512, 0.5, share=0.5) == 20 and b.capped["crops"] == (20, 512)  # 10 s / 0.5 s
    assert b.count("crops", 8, 0.5, share=0.5) == 8 and "crops" not in b.capped  # all fit: no cut recorded
    assert b.count("pairs", 12, 100.0, share=0.9, least=0) == 0 and b.capped["pairs"] == (0, 12)
    assert b.count("one", 5, 100.0, share=0.9, least=1) == 1
    assert b.summary() == "reports cut to fit 30 s: 0 of 12 pairs, 1 of 5 one (--report-minutes to change)"
