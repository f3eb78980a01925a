"""The viser app's Solver tab (``panels.solver``) on a tiny synthetic pair solved with
Levenberg-Marquardt, the noise model and affine brightness: at every selected step the
tab shows what the solver emitted there (damping, whether the step that led there was
accepted, the accepted / rejected counts so far, the raw losses, the costs after the
weighting, each patch's gain and bias), its plots hold the emitted costs and damping
and mark the selected step; an Adam run shows its learning rate and no damping."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nerfels_viz.viser_app import ViewerApp
from nerfels_viz.viser_app.panels.markers import curve_data, marker_x
from nerfels_viz.viser_app.panels.solver import solver_state, state_markdown
from tests.viz.helpers import tiny_sequence, wait_shown

W, H = 96, 72
LM = {"solver": "lm", "weighting": "noise", "affine_brightness": "true", "lambda_photo": "1", "lm_damping": "1e-6",
      "iters": "12"}


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory) -> Path:
    return tiny_sequence(tmp_path_factory, "viser-solver", 3, W, H)


def _solve(app, options):
    worker = app.run(method="planar", options=options)
    assert worker.join(60) and worker.error is None, worker.error
    assert wait_shown(app)
    return worker


def test_solver_tab_shows_what_lm_emitted_at_each_step(seq_path):
    with ViewerApp(seq_path, ref="0", query="1", method="planar", features="gt", keypoint_noise_px=2.0,
                   port=0) as app:
        worker = _solve(app, LM)
        tl = app.timeline
        steps = worker.recorder.steps("refine")
        assert len(tl) == len(steps) >= 3
        end = tl.results["refine"]
        assert end["solver"] == "lm" and end["rejected"] == sum(s.accepted is False for s in steps)
        assert 0 < end["rejected"] < len(steps) - 1  # both kinds of step to show (damping 1e-6 overshoots)
        for k in range(len(tl)):
            app.show_step(k)
            e = steps[k]
            st = solver_state(tl, k)
            assert (st["solver"], st["weighting"], st["lambda_photo"]) == ("lm", "noise", 1.0)
            assert st["sigma_px"] == end["sigma_px"] and st["sigma_photo"] == end["sigma_photo"]
            assert st["damping"] == e.damping and st["accepted"] == e.accepted
            assert st["n_accepted"] == sum(s.accepted is True for s in steps[: k + 1])
            assert st["n_rejected"] == sum(s.accepted is False for s in steps[: k + 1])
            assert st["costs"] == e.costs and st["losses"] == e.losses
            assert sum(st["costs"].values()) == pytest.approx(e.losses["total"], rel=1e-12)
            np.testing.assert_array_equal(st["brightness"], e.brightness)
            assert app.gui["solver_state"].content == state_markdown(st)
            assert f"| LM damping | {e.damping:.4g} |" in app.gui["solver_state"].content
            gain, bias = e.brightness[0]
            assert f"| 0 | {gain:.4f} | {bias:+.4f} |" in app.gui["solver_state"].content
            for key in ("solver_costs", "solver_damping"):
                assert marker_x(app.gui[key].data) == e.step, key
        x, *ys = curve_data(app.gui["solver_damping"].data)
        np.testing.assert_array_equal(x, [s.step for s in steps])
        np.testing.assert_allclose(ys[0], np.log10([s.damping for s in steps]), rtol=1e-15)
        x, rep, photo, total = curve_data(app.gui["solver_costs"].data)
        np.testing.assert_array_equal(photo, [s.costs["photometric"] for s in steps])
        np.testing.assert_array_equal(total, [s.losses["total"] for s in steps])
        # an Adam run: a learning rate, no damping, no brightness
        worker = _solve(app, {"preset": "paper", "iters": "4"})
        app.show_step(2)
        st = solver_state(app.timeline, 2)
        assert st["solver"] == "adam" and st["damping"] is None and st["brightness"] is None
        assert st["lr"] == worker.recorder.steps("refine")[2].lr
        assert "learning rate" in app.gui["solver_state"].content and "damping" not in app.gui["solver_state"].content
        assert not app.gui["solver_damping"].visible
        # brightness=frame: the frame's shared gain and bias, no per-patch table
        worker = _solve(app, {**LM, "affine_brightness": "false", "brightness": "frame", "iters": "3"})
        app.show_step(1)
        st, e = solver_state(app.timeline, 1), worker.recorder.steps("refine")[1]
        assert st["brightness"] is None and e.frame_brightness.shape == (1, 2)
        np.testing.assert_array_equal(st["frame_brightness"], e.frame_brightness)
        gain, bias = e.frame_brightness[0]
        assert f"| all channels | {gain:.4f} | {bias:+.4f} |" in app.gui["solver_state"].content
        assert "| patch | gain | bias |" not in app.gui["solver_state"].content
