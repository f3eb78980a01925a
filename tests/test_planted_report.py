"""scripts/planted_report.py (docs/results.md §3.41): its sign-test marks come from
``nerfels.eval.paired.sign_test``, checked against the exact binomial tail by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def report():
    return load_script("planted_report")


def _two_sided(k: int, n: int) -> float:
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(min(k, n - k) + 1)) / 2**n)


def test_wide_table_marks_follow_the_exact_sign_test(report, capsys):
    clean_r = np.linspace(1.0, 2.0, 10)
    clean_t = np.linspace(1.0, 2.0, 10)
    # R: nearer on 9 of 10 (p = 22/1024 < 0.05, "-R"); t: farther on 7 of 10 (p = 0.34, no mark);
    # one tie in t that the test drops (7 farther, 2 nearer of 9: p = 0.18).
    var_r = clean_r - 0.1
    var_r[0] += 0.5
    var_t = clean_t.copy()
    var_t[:7] += 0.2
    var_t[7:9] -= 0.2
    E = np.zeros((10, 4, 4))
    est = {("clean", "planar"): (E, clean_r, clean_t), ("blur", "planar"): (E, var_r, var_t)}
    assert report.sign_test(var_r - clean_r).p == pytest.approx(_two_sided(1, 10), rel=1e-12)
    assert report.sign_test(var_t - clean_t).p == pytest.approx(_two_sided(2, 9), rel=1e-12)
    assert _two_sided(1, 10) == pytest.approx(22 / 1024) and _two_sided(2, 9) == pytest.approx(92 / 512)
    report.wide_table(est, 1.0, 1.0)  # median R: (1.4 + 1.456) / 2 = 1.428
    row = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| blur |")]
    assert len(row) == 1 and row[0].endswith("(1.43x) -R |"), row
