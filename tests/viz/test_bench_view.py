"""``nerfels bench view`` (``nerfels_viz.viser_app.bench``, registered through the
``nerfels.benchmarks`` entry point): listed by ``nerfels bench``, and in its tiny
configuration it starts the viewer in a fresh process on the trajectory screen (one
frustum per frame, the pair search done) and times a redraw at every step of a short
planar solve, forward and back."""

from __future__ import annotations

import json
import math

from nerfels.bench import BENCHMARKS, available_benchmarks, run_benchmarks


def test_bench_view_is_listed_and_measures_start_and_redraw(tmp_path):
    benchmarks = available_benchmarks()
    assert "view" in benchmarks and "view" not in BENCHMARKS  # added by nerfels_viz, not the core
    res = run_benchmarks(["view"], repeats=1, workdir=tmp_path, progress=False, tiny=True)
    json.dumps(res, allow_nan=False)
    view = res["results"]["view"]
    start = view["start"]
    (run,) = start["runs"]
    assert run["n_cameras"] == 8 and run["n_points"] > 100 and run["n_pairs_found"] is not None
    assert 0 < run["imported"] < run["scene_built"] < run["http_answered"] <= run["pairs_listed"] < 120
    assert start["seconds_to_http_best"] == start["seconds_to_http_median"] == run["http_answered"]
    assert start["met"] == (run["http_answered"] <= 5.0)
    redraw = view["redraw"]
    assert redraw["solve"] == "ok" and redraw["iterations"] == 5
    assert redraw["steps"] == 6 and redraw["redraws"] == 12
    assert 0 < redraw["median_s"] <= redraw["p90_s"] <= redraw["max_s"] < 10 and math.isfinite(redraw["max_s"])
    assert redraw["met"] == (redraw["p90_s"] <= 0.1)
    run = view["run"]  # the Run against solve, side by side (tiny: planar on gt matches, 5 iterations)
    (turn,) = run["turns"]
    assert turn["solve_status"] == turn["view_status"] == "ok" and turn["steps"] == 6
    assert run["ratio"] == turn["view_seconds"] / turn["solve_seconds"] and run["met"] == (run["ratio"] <= 1.3)
    assert 0 < turn["first_step_seconds"] <= turn["view_seconds"]
    assert 0 < turn["view_solver_cpu_seconds"] <= turn["view_process_cpu_seconds"]
    assert "**ok**" in turn["status_line"] and "stages: " in turn["status_line"] and run["client_messages"] > 0
    flood = view["flood"]  # a client's Run with and without another's 1000 msg/s slider flood
    assert [t["flooded"] for t in flood["turns"]] == [False, True]
    quiet, loud = flood["turns"]
    assert quiet["status"].startswith("**ok**") and loud["status"].startswith("**ok**")
    assert loud["flood_sent"] > 0 and loud["callbacks_run"] < loud["flood_sent"]  # coalesced
    assert flood["ratio"] == loud["seconds"] / quiet["seconds"]
