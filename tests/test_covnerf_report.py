"""scripts/covnerf_report.py (docs/results.md §3.33) on hand-built results files: medians over
the pairs PnP solved that the run solved too, the change against PnP's median on the same
pairs, the pairs worse than PnP, the patch counts and the CPU seconds a pair from the
``/usr/bin/time`` file, each checked against numbers worked out by hand."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def report():
    return load_script("covnerf_report")


def _rec(i: int, r, t_cm, status="ok", n_selected=None) -> dict:
    extras = {} if n_selected is None else {"n_selected": n_selected}
    return {"ref": f"{i:05d}", "query": f"{i + 4:05d}", "status": status,
            "r_err_deg": r, "t_err_m": None if t_cm is None else t_cm / 100, "extras": extras}


def _write(path: Path, pairs: list[dict], time: str | None = None) -> Path:
    path.mkdir(parents=True)
    (path / "results.json").write_text(json.dumps({"complete": True, "pairs": pairs}))
    if time is not None:
        (path.parent / f"{path.name}.time").write_text(time)
    return path


def test_row_over_the_pairs_both_solved(tmp_path, report):
    # PnP solves pairs 0-3 (4 fails); the run fails pair 3, so its medians are over 0-2
    pnp = _write(tmp_path / "pnp", [_rec(0, 1.0, 4.0), _rec(1, 2.0, 2.0), _rec(2, 3.0, 6.0), _rec(3, 9.0, 9.0),
                                    _rec(4, None, None, status="failed")])
    run = _write(tmp_path / "run", [_rec(0, 0.5, 5.0, n_selected=12), _rec(1, 2.5, 1.0, n_selected=10),
                                    _rec(2, 1.0, 3.0, n_selected=12), _rec(3, None, None, status="failed"),
                                    _rec(4, 0.1, 0.1, n_selected=12)],
                 time="Command exited with non-zero status 1\n8.00 user 2.00 sys 30.00 wall\n")
    row = report.row(report.load(pnp), run, gt=False)
    cells = [c.strip() for c in row.strip("|").split("|")]
    # run R [0.5, 2.5, 1.0] -> 1.0, t [5, 1, 3] -> 3.0; PnP on the same pairs R [1, 2, 3] -> 2.0, t [4, 2, 6] -> 4.0
    assert cells[0] == "run"
    assert cells[1] == "3 (1 failed)"
    assert cells[2:4] == ["1.000", "3.00"]
    assert cells[4] == "2.000 / 4.00"
    assert cells[5] == "-50.0% / -25.0%"
    assert cells[6] == "1 / 1"  # pair 1 worse in R (2.5 > 2), pair 0 worse in t (5 > 4)
    assert cells[7] == "12 (10-12)"
    assert cells[8] == "2.0"  # (8 + 2) CPU s over the run's 5 pairs
    assert report.cpu_seconds(run) == pytest.approx(10.0)


def test_ratio_from_the_truth_and_no_time_file(tmp_path, report):
    pnp = _write(tmp_path / "pnp", [_rec(0, 0.2, 1.0), _rec(1, 0.4, 3.0)])
    run = _write(tmp_path / "gt", [_rec(0, 0.6, 2.0), _rec(1, 0.2, 4.0)])
    cells = [c.strip() for c in report.row(report.load(pnp), run, gt=True).strip("|").split("|")]
    # drift R [0.6, 0.2] -> 0.4 over PnP's 0.3; t [2, 4] -> 3 over PnP's 2
    assert cells[5] == f"{0.4 / 0.3:.2f} / 1.50"
    assert cells[6] == "1 / 2"  # R: pair 0 (0.6 > 0.2); t: both (2 > 1, 4 > 3)
    assert cells[7] == "–" and cells[8] == "–"
    assert report.cpu_seconds(run) is None
