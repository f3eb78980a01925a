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
    assert cells[1:] == ["3", "20", "6", "step below lm_step_tol: 2; ran every iteration: 1"]
