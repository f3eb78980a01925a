"""The viser app's Basin tab (``panels.basin``): on a tiny synthetic pair, the map it
computes in its thread has, start for start, the records ``nerfels basin`` writes to
basin.json for the same grid (cells, seeds, final poses, errors, converged) and the
same per-cell shares; the heat map is drawn; clicking a cell's button replays that
start: its recorded poses on the step slider, its start and final pose those of the
record; bad asks are one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.eval.basin import BasinConfig
from nerfels_viz.viser_app import ViewerApp
from nerfels_viz.viser_app.controller import SolveBusy
from nerfels_viz.viser_app.panels.basin import BasinPanel

W, H = 96, 72
GRID = dict(grid=2, max_t_m=0.6, max_r_deg=40.0, per_cell=2)  # starts that converge and starts that do not
OPTIONS = {"iters": "8", "solver": "lm"}


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("viser-basin") / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=3, width=W, height=H), progress=False)
    return root


@pytest.fixture(scope="module")
def basin_json(seq_path, tmp_path_factory) -> dict:
    from nerfels.cli import main

    out = tmp_path_factory.mktemp("basin-cli")
    argv = ["basin", str(seq_path), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt",
            "--grid", "2", "--max-t", "0.6", "--max-r", "40", "--per-cell", "2",
            "--out", str(out), "--no-progress"]
    for k, v in OPTIONS.items():
        argv += ["--option", f"{k}={v}"]
    assert main(argv) == 0
    return json.loads((out / "basin.json").read_text())


def test_the_basin_tab_maps_what_nerfels_basin_writes_and_replays_a_cell(seq_path, basin_json):
    with ViewerApp(seq_path, ref="0", query="1", method="planar", features="gt", port=0) as app:
        panel = next(p for p in app.panels if isinstance(p, BasinPanel))
        g = app.gui
        g["basin_grid"].value, g["basin_max_t"].value = 2, 0.6
        g["basin_max_r"].value, g["basin_per_cell"].value = 40.0, 2
        g["solver"].value, g["options"].value = "lm", "iters=8"
        assert panel.config() == BasinConfig(**GRID)
        with pytest.raises(ConfigError, match="no basin has been mapped yet"):
            panel.document()
        g["basin_run"].value = True  # a click
        with pytest.raises(SolveBusy, match="a basin is being mapped"):
            app.run()
        assert panel.wait(120), "the basin did not finish"
        assert "**done**: 8/8 starts" in g["basin_status"].content, g["basin_status"].content
        runs, cli = panel.runs, basin_json["runs"]
        assert len(runs) == len(cli) == 8
        for got, want in zip(runs, cli):
            for key in ("cell", "k", "seed", "t_init_m", "r_init_deg", "status", "converged"):
                assert got[key] == want[key], key
            for key in ("t_err_m", "r_err_deg"):
                assert got[key] == pytest.approx(want[key], rel=1e-12, abs=1e-15), key
            np.testing.assert_allclose(got["T_query_ref"], want["T_query_ref"], rtol=0, atol=1e-12)
            np.testing.assert_allclose(got["T_query_ref_init"], want["T_query_ref_init"], rtol=0, atol=1e-12)
        doc = panel.document()
        assert doc["complete"] and doc["method"] == basin_json["method"] == "planar"
        np.testing.assert_array_equal(np.asarray(doc["share_converged"], float),
                                      np.asarray(basin_json["share_converged"], float))
        assert 0 < sum(r["converged"] for r in runs) < 8  # a map, not a uniform colour
        img = g["basin_map"].image
        assert img.dtype == np.uint8 and img.ndim == 3 and img.std() > 10
        assert app.memo.misses == 1  # PnP once for all eight starts

        # a click on cell (t = 60 cm, r = 0 deg), start 1: that run on the step slider
        assert {k for k in g if k.startswith("basin_row/")} == {"basin_row/0", "basin_row/1"}
        assert g["basin_row/1"].label == "40 deg" and g["basin_row/0"].options == ("0 cm", "60 cm")
        g["basin_k"].value = "1"
        g["basin_row/0"].value = "60 cm"
        record = next(r for r in runs if r["cell"] == [1, 0] and r["k"] == 1)
        tl = app.timeline
        assert len(tl) == len(panel.histories[(1, 0, 1)].steps("refine")) == g["step"].max + 1 >= 3
        np.testing.assert_allclose(tl.T_query_ref_init, record["T_query_ref_init"], atol=1e-12)
        np.testing.assert_allclose(tl.pose_at(len(tl) - 1), record["T_query_ref"], atol=1e-12)
        assert g["step"].value == len(tl) - 1
        assert "basin start 1 of cell 60 cm, 0 deg" in g["status"].content
        # the gizmo sits at the replayed start
        np.testing.assert_allclose(app.gizmo_pose(), record["T_query_ref_init"], atol=1e-6)

        # bad asks: a second map while one runs, a start of no run, perturbing options
        with pytest.raises(ConfigError, match="has not run yet"):
            panel.replay(0, 0, k=5)
        g["options"].value = "iters=8, init_perturb_m=0.1"
        with pytest.raises(ConfigError, match="perturbs the start itself"):
            panel.start()
        g["options"].value = "iters=8"
        with pytest.raises(ConfigError, match="max_r_deg"):
            panel.start(BasinConfig(max_r_deg=200.0))
