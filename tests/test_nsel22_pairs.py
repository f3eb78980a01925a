"""scripts/nsel22_pairs.py (docs/results.md §3.57): the Nerfels each pair really got, and the split
of pairs by whether more Nerfels moved them nearer the truth, on small files whose answers are known
by hand."""

from __future__ import annotations

import json

import numpy as np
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


def test_change_rho(np22, tmp_path):
    # the error ratio second / first falls as n_selected rises, exactly monotone: rho = -1 in R and t;
    # inliers rise with n_selected: rho -1 too; PnP's error falls with it: rho +1
    n = [6, 10, 14, 20, 24]
    pnp = {("a", str(i)): {"status": "ok", "r_err_deg": 1.0 - 0.1 * i, "t_err_m": 0.01, "n_inliers": 10 * m}
           for i, m in enumerate(n)}
    first = {k: {"r_err_deg": 0.5, "t_err_m": 0.02} for k in pnp}
    second = {("a", str(i)): {"r_err_deg": 0.5 / m, "t_err_m": 0.02 / m, "extras": {"n_selected": m}}
              for i, m in enumerate(n)}
    with pytest.warns(RuntimeWarning):  # scipy's ConstantInputWarning for first's constant error
        rho = np22.change_rho(pnp, first, second, list(pnp))
    for axis in ("R", "t"):
        assert rho[axis]["n_selected"][0] == pytest.approx(-1.0)
        assert rho[axis]["inliers"][0] == pytest.approx(-1.0)
        assert rho[axis]["pnp_r_deg"][0] == pytest.approx(1.0)
        assert np.isnan(rho[axis]["first_r_deg"][0])  # first's error is constant: no rank order


def test_inversion_fit(np22):
    inv = lambda *e: {"extras": {"inversion": [{"photometric_error": x} for x in e]}}
    pairs = {"p": inv(1, 2, 3, 4, 5, 6, 10, 30), "q": inv(3, 3, 3, 3, 3, 3), "r": inv(0, 0, 0, 0, 0, 0, 50)}
    # first 6: pair medians 3.5, 3, 0 -> 3; the rest: 20 (p), 50 (r) -> 35; q has no rest
    assert np22.inversion_fit(pairs, ["p", "q", "r"]) == (3.0, 35.0)
    head, rest = np22.inversion_fit(pairs, ["q"])
    assert head == 3.0 and np.isnan(rest)
