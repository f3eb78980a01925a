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
