"""scripts/nsel22_pairs.py (docs/results.md §3.57): the Nerfels each pair really got, and the split
of pairs by whether more Nerfels moved them nearer the truth, on small files whose answers are known
by hand."""

from __future__ import annotations

import json

import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def np22():
    return load_script("nsel22_pairs")


def _run(path, rows, options=None):
    """rows: {query: (status, r_err_deg, t_err_cm, n_inliers, n_selected)}; ref is always "a"."""
    pairs = [{"ref": "a", "query": q, "status": s, "r_err_deg": r, "t_err_m": t / 100, "n_inliers": i,
              "extras": {"n_selected": n}} for q, (s, r, t, i, n) in rows.items()]
    path.mkdir(parents=True)
    (path / "results.json").write_text(json.dumps({"config": {"options": options or {}}, "pairs": pairs}))
    return str(path)


def test_counts_and_split(np22, tmp_path):
    pnp = _run(tmp_path / "pnp", {"1": ("ok", 0.2, 1.0, 100, 0), "2": ("ok", 0.4, 2.0, 50, 0),
                                  "3": ("ok", 0.6, 3.0, 30, 0), "4": ("failed", 9.0, 9.0, 5, 0)})
    six = _run(tmp_path / "six", {"1": ("ok", 0.5, 2.0, 100, 6), "2": ("ok", 0.3, 1.0, 50, 6),
                                  "3": ("ok", 0.9, 4.0, 30, 6), "4": ("ok", 1.0, 5.0, 5, 6)})
    many = _run(tmp_path / "many", {"1": ("ok", 0.1, 1.0, 100, 48), "2": ("ok", 0.3, 3.0, 50, 31),
                                    "3": ("ok", 0.2, 1.0, 30, 40), "4": ("ok", 0.1, 1.0, 5, 12)},
                options={"n_select": "48", "grid": "8x6"})
    _, p = np22.load(pnp)
    _, a = np22.load(six)
    cfg, b = np22.load(many)
    assert np22.asked(cfg) == (48, "8x6")
    assert np22.asked({"options": {}}) == (6, "8x6")
    keys = np22.common_keys(p, [a, b])
    assert keys == [("a", "1"), ("a", "2"), ("a", "3")]  # PnP failed "4": left out
    assert np22.selected_counts(b, keys, 48) == {"min": 31, "median": 40.0, "max": 48, "fewer": 2}
    s = np22.split(p, a, b, keys)
    assert s["nearer"]["pairs"] == [("a", "1"), ("a", "3")]
    assert s["not"]["pairs"] == [("a", "2")]  # a tie (0.3 against 0.3) is not nearer
    assert s["nearer"]["pnp_r_deg"] == pytest.approx(0.4)
    assert s["nearer"]["inliers"] == pytest.approx(65.0)
    assert s["nearer"]["n_selected"] == pytest.approx(44.0)
    assert s["not"]["pnp_t_cm"] == pytest.approx(2.0)
