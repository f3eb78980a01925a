"""scripts/bstR_rows.py (docs/results.md §3.65): a run's table row from hand-made compare.json,
results.json and /usr/bin/time files whose answers are known."""

from __future__ import annotations

import json

import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def rows():
    return load_script("bstR_rows")


def _paired(r, t):
    """A compare.json ``paired`` side: (median_other, ratio, lo, hi, nearer, farther, sign_p)."""
    keys = ("median_other", "ratio", "lo", "hi", "nearer", "farther", "sign_p")
    out = {}
    for name, vals in (("r", r), ("t", t)):
        v = dict(zip(keys, vals))
        out[name] = {"median_other": v["median_other"], "ratio": v["ratio"], "ratio_ci": [v["lo"], v["hi"]],
                     "nearer": v["nearer"], "farther": v["farther"], "ties": 0, "sign_p": v["sign_p"]}
    return out


def _compare(path, entries):
    path.mkdir(parents=True)
    runs = [{"label": label, **side} for label, side in entries.items()]
    (path / "compare.json").write_text(json.dumps({"paired": {"baseline": "x", "runs": runs}}))
    return str(path)


def _run(path, converged, r=0.5, t=0.02):
    path.mkdir(parents=True)
    pairs = [{"status": "ok", "extras": {"refine": {"converged": c}}} for c in converged]
    pairs.append({"status": "failed", "extras": {"refine": {"converged": ""}}})  # a failure is not counted
    (path / "results.json").write_text(json.dumps({"pairs": pairs, "summary": {"median_r_err_deg": r,
                                                                              "median_t_err_m": t}}))
    return str(path)


def test_row_from_compare_and_run(rows, tmp_path):
    run = _run(tmp_path / "R-nrf24-bp-gt", ["step below lm_step_tol", "", "predicted decrease below lm_gain_tol", ""])
    (tmp_path / "R-nrf24-bp-gt.time").write_text("\tUser time (seconds): 90.5\n\tSystem time (seconds): 6.25\n")
    pnp = _compare(tmp_path / "cmp-pnp", {
        "nerfels / sift [R-nrf24-bp-gt]": _paired((0.1021, 0.62, 0.38, 1.06, 12, 8, 0.5), (0.0072, 0.74, 0.5, 1.12, 12, 8, 0.5)),
        "nerfels / sift [R-nrf24-bf-gt]": _paired((9, 9, 9, 9, 1, 1, 1), (9, 9, 9, 9, 1, 1, 1))})
    b0 = _compare(tmp_path / "cmp-b0", {
        "nerfels / sift [R-nrf24-bp-gt]": _paired((0.1, 1.25, 0.7, 2.2, 10, 10, 1.0), (0.007, 1.0, 0.7, 1.4, 12, 7, 0.359))})
    line = rows.row(run, rows._by_name([pnp]), rows._by_name([b0]))
    assert line == ("| `R-nrf24-bp-gt` | 0.102 / 0.72 | 0.62 (0.38–1.06) / 0.74 (0.50–1.12) | 12 of 20 / 12 of 20 "
                    "| 10 of 20 (1) / 12 of 19 (0.36) | 2 of 4 | 97 |")


def test_row_without_comparisons(rows, tmp_path):
    run = _run(tmp_path / "R-sim6-bf-def", ["a", "b"], r=0.25, t=0.0123)
    assert rows.row(run, {}, {}) == "| `R-sim6-bf-def` | 0.250 / 1.23 | – | – | – | 0 of 2 | – |"


def test_first_compare_folder_wins(rows, tmp_path):
    a = _compare(tmp_path / "a", {"m [R-x]": _paired((1, 1, 1, 1, 3, 1, 0.6), (1, 1, 1, 1, 3, 1, 0.6))})
    b = _compare(tmp_path / "b", {"m [R-x]": _paired((2, 2, 2, 2, 1, 3, 0.6), (2, 2, 2, 2, 1, 3, 0.6))})
    assert rows._by_name([a, b])["R-x"]["r"]["nearer"] == 3
    assert rows._by_name([b, a])["R-x"]["r"]["nearer"] == 1
