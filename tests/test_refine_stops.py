"""scripts/refine_stops.py (docs/results.md §3.44) on a hand-built results file: the medians
of the iterations and rejected steps over the solved pairs and the count of each stop reason,
checked against numbers by hand."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _load():
    spec = importlib.util.spec_from_file_location("refine_stops", ROOT / "scripts" / "refine_stops.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _pair(status, its, rej, why):
    return {"ref": "a", "query": f"q{its}", "status": status,
            "extras": {"refine": {"iterations": its, "rejected": rej, "converged": why}}}


def test_medians_and_reasons(tmp_path, monkeypatch, capsys):
    run = tmp_path / "results.json"
    run.write_text(json.dumps({"pairs": [
        _pair("ok", 10, 2, "step below lm_step_tol"),
        _pair("ok", 20, 6, "step below lm_step_tol"),
        _pair("ok", 50, 30, ""),                       # ran every iteration
        _pair("failed", 1, 0, "step below lm_step_tol"),  # not solved: left out
    ]}))
    monkeypatch.setattr("sys.argv", ["refine_stops.py", str(run)])
    _load().main()
    row = capsys.readouterr().out.strip().splitlines()[-1]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1:] == ["3", "20", "6", "step below lm_step_tol: 2; ran every iteration: 1", "–"]


def _turn_z(deg, tx_m=0.0):
    """``[4, 4]``: a rotation of ``deg`` about z and a translation of ``tx_m`` along x."""
    import numpy as np

    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[0, 3] = tx_m
    return T.tolist()


def test_a_row_per_warm_stage_with_how_far_each_moved(tmp_path, monkeypatch, capsys):
    """Two secant stages then the solve (docs/results.md §3.46): each stage's medians, its stop
    reasons (one older record without them) and how far it moved from the stage before."""
    def pair(q, ends, final, its, why):
        warm = [{"lm_fd_step": h, "iterations": i, "rejected": i // 2, "converged": w, "T_query_ref": _turn_z(*e)}
                for h, i, w, e in zip((0.004, 0.001), its, why, ends)]
        return {"ref": "a", "query": q, "status": "ok", "T_query_ref": _turn_z(*final),
                "extras": {"warm_starts": warm, "refine": {"iterations": 5, "rejected": 1, "converged": "x"}}}

    run = tmp_path / "results.json"
    old = pair("q3", [(0.0,), (0.4,)], (0.4,), (6, 6), ("", ""))
    for w in old["extras"]["warm_starts"]:
        del w["converged"]
    run.write_text(json.dumps({"pairs": [
        pair("q1", [(0.0,), (0.1, 0.01)], (0.3, 0.01), (10, 4), ("step below lm_step_tol", "")),
        pair("q2", [(1.0,), (1.3, 0.03)], (1.3, 0.03), (20, 8), ("step below lm_step_tol", "step below lm_step_tol")),
        old,
    ]}))
    monkeypatch.setattr("sys.argv", ["refine_stops.py", str(run)])
    _load().main()
    rows = [[c.strip() for c in r.strip("|").split("|")] for r in capsys.readouterr().out.strip().splitlines()[2:]]
    assert [r[0].split(" · ")[1] for r in rows] == ["lm_fd_step=0.004", "lm_fd_step=0.001", "solve"]
    assert rows[0][1:5] == ["3", "10", "5", "step below lm_step_tol: 2; not recorded: 1"]
    assert rows[0][5] == "–"  # the first stage's start is not in the record
    # moved: 0.1 / 1 cm, 0.3 / 3 cm, 0.4 / 0 cm -> medians 0.3 deg, 1 cm
    assert rows[1][1:] == ["3", "6", "3", "ran every iteration: 1; step below lm_step_tol: 1; not recorded: 1",
                           "0.300 / 1.00"]
    # the solve: 0.2 / 0, 0 / 0, 0 / 0 -> 0.000 / 0.00
    assert rows[2][1:] == ["3", "5", "1", "x: 3", "0.000 / 0.00"]
