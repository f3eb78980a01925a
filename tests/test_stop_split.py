"""scripts/stop_split.py (docs/results.md §3.63): pairs split by whether the LM ran out of iterations,
on small hand-built results whose counts, medians and moved distances are known."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def ss():
    return load_script("stop_split")


def _pose(deg_z: float, tx_cm: float) -> list:
    """A 4x4 rotation of deg_z about z with a translation of tx_cm along x."""
    c, s = np.cos(np.radians(deg_z)), np.sin(np.radians(deg_z))
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[0, 3] = tx_cm / 100
    return T.tolist()


def _run(path, rows, start=None):
    """rows: {query: (status, r_err_deg, t_err_cm, converged or None (absent), pose)}; ref is "a"."""
    pairs = []
    for q, (st, r, t, conv, T) in rows.items():
        refine = {} if conv is None else {"converged": conv}
        extras = {"refine": refine, **({"start": start} if start else {})}
        pairs.append({"ref": "a", "query": q, "status": st, "r_err_deg": r, "t_err_m": t / 100,
                      "T_query_ref": T, "extras": extras})
    path.mkdir(parents=True)
    (path / "results.json").write_text(json.dumps({"pairs": pairs}))
    return str(path)


def test_split_from_pnp(ss, tmp_path):
    base = _run(tmp_path / "pnp", {"1": ("ok", 0.1, 1.0, None, _pose(0, 0)), "2": ("ok", 0.2, 2.0, None, _pose(0, 0)),
                                   "3": ("ok", 0.3, 3.0, None, _pose(1, 0)), "4": ("failed", 9, 9, None, _pose(0, 0)),
                                   "5": ("ok", 0.5, 5.0, None, _pose(0, 0))})
    run = _run(tmp_path / "run", {
        "1": ("ok", 1.0, 4.0, "", _pose(2, 0)),                  # at the cap, moved 2 deg / 0 cm
        "2": ("ok", 3.0, 8.0, "", _pose(0, 6)),                  # at the cap, moved 0 deg / 6 cm
        "3": ("ok", 0.4, 1.0, "step below lm_step_tol", _pose(1.5, 0)),   # moved 0.5 deg from PnP's 1 deg
        "4": ("ok", 0.1, 0.1, "", _pose(0, 0)),                  # PnP failed this pair: left out
        "5": ("failed", 0.0, 0.0, "", _pose(0, 0)),              # the run failed: left out
    })
    s = ss.split(ss.load(base), ss.load(run))
    assert s["cap"]["n"] == 2 and s["tol"]["n"] == 1
    assert s["cap"]["r"] == pytest.approx(2.0) and s["cap"]["t"] == pytest.approx(6.0)
    assert s["cap"]["moved_r"] == pytest.approx(1.0) and s["cap"]["moved_t"] == pytest.approx(3.0)
    assert s["tol"]["r"] == pytest.approx(0.4) and s["tol"]["t"] == pytest.approx(1.0)
    assert s["tol"]["moved_r"] == pytest.approx(0.5, abs=1e-6) and s["tol"]["moved_t"] == pytest.approx(0.0, abs=1e-9)


def test_from_the_truth_moved_is_the_drift_and_absent_reason_is_no_cap(ss, tmp_path):
    base = _run(tmp_path / "pnp", {"1": ("ok", 0.1, 1.0, None, _pose(0, 0)), "2": ("ok", 0.2, 2.0, None, _pose(0, 0))})
    run = _run(tmp_path / "gt", {"1": ("ok", 0.7, 3.0, "", _pose(5, 5)), "2": ("ok", 0.2, 0.5, None, _pose(5, 5))},
               start="gt")
    s = ss.split(ss.load(base), ss.load(run))
    # from the truth, the distance moved is the error itself, not the distance from PnP's pose
    assert s["cap"]["n"] == 1 and s["cap"]["moved_r"] == pytest.approx(0.7) and s["cap"]["moved_t"] == pytest.approx(3.0)
    # a pair with no recorded stop reason is not counted at the cap
    assert s["tol"]["n"] == 1 and s["tol"]["moved_t"] == pytest.approx(0.5)


def test_empty_group_reads_none(ss, tmp_path):
    base = _run(tmp_path / "pnp", {"1": ("ok", 0.1, 1.0, None, _pose(0, 0))})
    run = _run(tmp_path / "run", {"1": ("ok", 0.3, 1.0, "cost decrease below lm_cost_tol", _pose(0, 0))})
    s = ss.split(ss.load(base), ss.load(run))
    assert s["cap"] == {"n": 0, "r": None, "t": None, "moved_r": None, "moved_t": None}
    assert s["tol"]["n"] == 1
