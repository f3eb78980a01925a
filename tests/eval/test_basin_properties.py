"""A basin run's verdict (nerfels.eval.basin.run_record) against the errors computed by
hand: "converged" needs *both* thresholds (a run inside one and outside the other is
not converged), the thresholds themselves count as inside, a failed or non-finite run
never converges; and the cell shares are the counts of those verdicts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nerfels.eval.basin import BasinConfig, basin_document, basin_starts, cell_shares, run_record


def _gt() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.2, -0.4, 0.1]).as_matrix()
    T[:3, 3] = [0.3, 0.1, -0.5]
    return T


def _moved(T: np.ndarray, t_m: float, r_deg: float) -> np.ndarray:
    """``T`` with its translation moved by ``t_m`` and its rotation by ``r_deg`` (left)."""
    out = T.copy()
    out[:3, :3] = Rotation.from_rotvec(np.deg2rad(r_deg) * np.array([0.6, 0.0, 0.8])).as_matrix() @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + t_m * np.array([0.0, 0.6, -0.8])
    return out


CONFIG = BasinConfig(grid=2, per_cell=1, converged_t_m=0.05, converged_r_deg=1.0)


@pytest.mark.parametrize("t_m,r_deg,expected", [
    (0.01, 0.2, True),  # inside both
    (0.01, 3.0, False),  # inside the translation threshold, outside the rotation one
    (0.20, 0.2, False),  # inside the rotation threshold, outside the translation one
    (0.20, 3.0, False),  # outside both
    (0.05 - 1e-9, 1.0 - 1e-7, True),  # just inside both
    (0.05 + 1e-6, 0.2, False),
    (0.01, 1.0 + 1e-6, False),
])
def test_converged_needs_both_thresholds(t_m, r_deg, expected):
    gt = _gt()
    start = basin_starts(gt, CONFIG)[0]
    T = _moved(gt, t_m, r_deg)
    rec = run_record(start, "ok", None, T, 0.5, gt, CONFIG)
    assert rec["t_err_m"] == pytest.approx(t_m, abs=1e-12)
    assert rec["r_err_deg"] == pytest.approx(r_deg, abs=1e-6)
    assert rec["converged"] is expected


def test_a_failed_or_non_finite_run_never_converges():
    gt = _gt()
    start = basin_starts(gt, CONFIG)[0]
    assert run_record(start, "ok", None, gt, 0.1, gt, CONFIG)["converged"] is True
    for status, T in (("failed", gt), ("ok", None), ("ok", np.full((4, 4), math.nan))):
        rec = run_record(start, status, "why", T, 0.1, gt, CONFIG)
        assert rec["converged"] is False and rec["t_err_m"] is None and rec["r_err_deg"] is None


def test_shares_count_the_verdicts_of_each_cell():
    gt = _gt()
    config = BasinConfig(grid=2, per_cell=3, converged_t_m=0.05, converged_r_deg=1.0)
    starts = basin_starts(gt, config)
    finals = [(0.01, 0.1), (0.01, 5.0), (0.2, 0.1)]  # converged, rotation off, translation off
    # cell (0, 1): its second run converges too; cell (1, 1): its first does not
    chosen = {(0, 1, 1): (0.0, 0.0), (1, 1, 0): (0.3, 0.0)}
    runs = [run_record(s, "ok", None, _moved(gt, *chosen.get((s.i_t, s.i_r, s.k), finals[s.k])), 0.1, gt, config)
            for s in starts]
    runs[0] = run_record(starts[0], "failed", "no", None, 0.1, gt, config)  # cell (0, 0) loses its converged run
    share, n = cell_shares(runs, config)
    assert n.tolist() == [[3, 3], [3, 3]]
    np.testing.assert_allclose(share, [[0.0, 2 / 3], [1 / 3, 0.0]])  # rows: translation, columns: rotation
    doc = basin_document("planar", config, runs, complete=True)
    assert doc["share_converged"].tolist() == share.tolist() and doc["runs_per_cell"].tolist() == n.tolist()
