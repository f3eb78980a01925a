"""scripts/secant_pairs.py (docs/results.md §3.48) on hand-built results files: the per-pair
moves, the nearer counts, and the lower-cost-against-nearer split, counted by hand."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sp():
    spec = importlib.util.spec_from_file_location("secant_pairs", ROOT / "scripts" / "secant_pairs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(tmp: Path, name: str, rows) -> str:
    """rows: (query, status, r_deg, t_cm, photometric cost)."""
    pairs = [{"ref": "a", "query": q, "status": s, "r_err_deg": r, "t_err_m": t / 100,
              "extras": {"loss_final": {"photometric": c, "total": c}}} for q, s, r, t, c in rows]
    d = tmp / name
    d.mkdir()
    (d / "results.json").write_text(json.dumps({"pairs": pairs, "complete": True}))
    return str(d)


def test_counts_by_hand(tmp_path, sp):
    plain = _run(tmp_path, "plain", [("1", "ok", 1.0, 2.0, 0.10), ("2", "ok", 0.5, 1.0, 0.20),
                                     ("3", "ok", 0.3, 3.0, 0.30), ("4", "ok", 0.2, 1.0, 0.40),
                                     ("5", "failed", 0.0, 0.0, 0.0)])
    other = _run(tmp_path, "other", [("1", "ok", 0.8, 2.5, 0.09),        # lower cost, nearer R, farther t
                                     ("2", "ok", 0.505, 1.01, 0.20),      # moved under both thresholds, same cost
                                     ("3", "ok", 0.6, 2.0, 0.31),         # higher cost, farther R, nearer t
                                     ("4", "ok", 0.1, 0.5, 0.4000001),    # cost within 1e-4: not counted
                                     ("5", "ok", 0.1, 0.1, 0.1)])
    s = sp.summarize(plain, other)
    assert (s["n"], s["failed"]) == (4, 1)
    assert (s["moved_r"], s["moved_t"]) == (3, 3)
    assert s["max_abs_dr_deg"] == pytest.approx(0.3) and s["max_abs_dt_cm"] == pytest.approx(1.0)
    assert s["median_abs_dr_deg"] == pytest.approx((0.1 + 0.2) / 2)
    assert (s["nearer_r"], s["nearer_t"]) == (2, 2)
    assert (s["lower"], s["lower_nearer_r"], s["lower_nearer_t"]) == (1, 1, 0)
    assert (s["higher"], s["higher_nearer_r"], s["higher_nearer_t"]) == (1, 0, 1)


def test_different_pairs_and_bad_files_are_one_line(tmp_path, sp, capsys):
    a = _run(tmp_path, "a", [("1", "ok", 1.0, 1.0, 0.1)])
    b = _run(tmp_path, "b", [("2", "ok", 1.0, 1.0, 0.1)])
    with pytest.raises(SystemExit, match="different pairs"):
        sp.summarize(a, b)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "results.json").write_text("{not json")
    with pytest.raises(SystemExit, match="not a readable results.json"):
        sp.summarize(a, str(tmp_path / "bad"))
    assert sp.main([a, a]) == 0
    assert "1 pairs both solved" in capsys.readouterr().out
