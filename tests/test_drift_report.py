"""scripts/drift_report.py (docs/results.md §3.13) on hand-built results files: medians over
the pairs PnP solved, the ratio to PnP's median, the per-pair counts, the bootstrap interval
and the distance between the poses from two starts, each checked against numbers by hand."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from nerfels.geometry.numpy_ops import pose_errors_np
from tests.helpers import load_script


@pytest.fixture(scope="module")
def report():
    return load_script("drift_report")


def _rot_z(deg: float, t=(0.0, 0.0, 0.0)) -> list:
    a = np.deg2rad(deg)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[:3, 3] = t
    return T.tolist()


def _write(path: Path, pairs: list[dict]) -> None:
    path.mkdir(parents=True)
    (path / "results.json").write_text(json.dumps({"complete": True, "pairs": pairs}))


def _rec(i: int, r: float | None, t: float | None, status="ok", T=None, **extra) -> dict:
    return {"ref": f"a{i}", "query": f"b{i}", "status": status, "r_err_deg": r, "t_err_m": t,
            "T_query_ref": T if T is not None else np.eye(4).tolist(), **extra}


def test_medians_ratios_and_counts_by_hand(report, tmp_path):
    seq = tmp_path / "holo40"
    # PnP: pairs 0-3 solved (R 1, 2, 3, 4 deg; t 1, 2, 3, 4 cm), pair 4 failed and is left out
    _write(seq / "pnp", [_rec(i, float(i + 1), (i + 1) / 100, T=_rot_z(i + 1)) for i in range(4)]
           + [_rec(4, None, None, status="failed")])
    # direct from the truth: R 0.5, 3, 1, 1 deg (median 1); t 2, 1, 1, 5 cm (median 1.5); pair 4 'ok' but unsolved by PnP
    r, t = [0.5, 3.0, 1.0, 1.0], [0.02, 0.01, 0.01, 0.05]
    _write(seq / "direct-g2000", [_rec(i, r[i], t[i], T=_rot_z(i + 1), r_err_init_deg=1e-14, t_err_init_m=0.0)
                                  for i in range(4)] + [_rec(4, 9.0, 9.0)])
    # the same from PnP: pair 0 ends 0.5 deg away, the others at the same pose
    _write(seq / "from-pnp" / "direct-g2000", [_rec(i, 0.0, 0.0, T=_rot_z(i + 1 + (0.5 if i == 0 else 0.0)))
                                               for i in range(4)])
    text = report.table(seq, per_pair=False)
    assert "PnP solves 4 of 5 pairs" in text
    assert "| PnP's own error on the same 4 pairs (for scale) | 2.500 | 2.50 |" in text
    row = next(line for line in text.splitlines() if line.startswith("| `direct`, 2000"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1:4] == ["1.000", "1.50", f"{1 / 2.5:.2f} / {1.5 / 2.5:.2f}"]
    assert cells[5:7] == ["1 of 4", "2 of 4"]  # R: 3 > 2 (pair 1) only; t: 2 > 1 cm (pair 0) and 5 > 4 cm (pair 3)
    # the distances between the poses from the two starts: 0.5 deg on one pair, 0 on three
    assert "0.000 / 0.00 (within 0.01° on 3 of 4 pairs" in text
    # the final pose against PnP's: identical poses here (T equal), so 0 deg
    assert "| `direct`, 2000 gradient-selected px (default) | 0.000 / 0.00 |" in text


def test_counts_each_pair_against_its_own_pnp_error(report, tmp_path):
    seq = tmp_path / "s"
    _write(seq / "pnp", [_rec(0, 1.0, 0.05), _rec(1, 0.1, 0.001)])
    _write(seq / "direct-p6", [_rec(0, 0.5, 0.04), _rec(1, 0.2, 0.002)])  # only pair 1 passes its PnP error
    row = next(line for line in report.table(seq, False).splitlines() if "direct_patches=6" in line)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[5:7] == ["1 of 2", "1 of 2"]


def test_bootstrap_interval_brackets_the_ratio_and_is_seeded(report):
    rng = np.random.default_rng(1)
    own = rng.uniform(0.5, 2.0, 24)
    drift = 0.7 * own * rng.uniform(0.8, 1.25, 24)
    lo, hi = report.boot_ratio(drift, own)
    ratio = np.median(drift) / np.median(own)
    assert lo < ratio < hi and (lo, hi) == report.boot_ratio(drift, own)
    # identical drifts and errors: every resample's ratio is exactly 1
    assert report.boot_ratio(own, own) == (1.0, 1.0)


def test_pose_distance_used_is_the_harness_metric():
    t, r = pose_errors_np(np.array(_rot_z(1.0, (0.01, 0, 0))), np.array(_rot_z(1.5)))
    assert r == pytest.approx(0.5) and t == pytest.approx(0.01)
