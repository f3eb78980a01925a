"""The viser app's refinement option fields (``panels.options``) and what a changed
option re-runs: on a tiny synthetic pair, switching the Solver field from adam to lm
(or changing Lambda / Iterations) runs no feature matching and no PnP again (the
app's ``PnPMemo``), and the new result equals a direct run of the method with that
option; the truth line's check shares the memo (PnP computed once for both); a changed
keypoint noise matches and solves PnP afresh; an option set in both
the free text and its field is refused with both named."""

from __future__ import annotations


import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.methods import MethodContext, get_method
from nerfels_viz.viser_app import ViewerApp
from nerfels_viz.viser_app.panels.truth import TruthPanel

from tests.viz.helpers import tiny_sequence, wait_shown

W, H = 96, 72


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory):
    return tiny_sequence(tmp_path_factory, "viser-options", frames=3, width=W, height=H)


def _run(app):
    """Press Run; wait until the solve is done and its status shown."""
    app._run_clicked()
    w = app.worker
    assert w.join(60) and w.error is None, w.error
    assert wait_shown(app)
    return w.result


def test_a_changed_solver_refines_again_on_the_same_matches_and_pnp(seq_path, pnp_calls):
    # preset=paper in the app's options: the fields override the paper's Adam as before the
    # default became ``fast`` (whose LM stops when converged, so it need not run all ``iters``)
    with ViewerApp(seq_path, ref="0", query="1", method="planar", features="gt", keypoint_noise_px=1.0,
                   options={"preset": "paper"}, port=0) as app:
        g = app.gui
        # the truth line checks the shown pair through the app's memo: PnP computed once, there
        truth = next(p for p in app.panels if isinstance(p, TruthPanel))
        assert truth.wait_shown(app.pair.ref.name, app.pair.query.name, 60)
        assert pnp_calls == {"match": 1, "pnp": 1} and (app.memo.misses, app.memo.hits) == (1, 0)
        assert {g["solver"].value, g["weighting"].value, g["lambda"].value, g["iters"].value} == {"method default", ""}
        assert app.gui_options() == {"preset": "paper"}  # no field set: the app's options alone
        g["solver"].value, g["iters"].value = "adam", "6"
        assert app.gui_options() == {"preset": "paper", "solver": "adam", "iters": "6"}
        adam = _run(app)
        assert pnp_calls == {"match": 1, "pnp": 1}
        g["solver"].value, g["weighting"].value, g["lambda"].value = "lm", "noise", "10"
        lm = _run(app)
        assert pnp_calls == {"match": 1, "pnp": 1}, "the solver change re-ran matching or PnP"
        assert "matches and PnP reused" in g["status"].content
        g["iters"].value = "3"
        short = _run(app)
        assert pnp_calls == {"match": 1, "pnp": 1} and (app.memo.misses, app.memo.hits) == (1, 3)
        ref, query = app.pair.ref, app.pair.query
        for result, options in ((adam, {"preset": "paper", "solver": "adam", "iters": "6"}),
                                (lm, {"preset": "paper", "solver": "lm", "weighting": "noise", "lambda_photo": "10",
                                      "iters": "6"}),
                                (short, {"preset": "paper", "solver": "lm", "weighting": "noise", "lambda_photo": "10",
                                         "iters": "3"})):
            direct = get_method("planar", MethodContext(features="gt", keypoint_noise_px=1.0,
                                                        options=options)).estimate(ref, query)
            assert result.status == direct.status == "ok"
            np.testing.assert_array_equal(result.T_query_ref, direct.T_query_ref)
            np.testing.assert_array_equal(result.T_query_ref_init, direct.T_query_ref_init)
            assert result.extras["iterations"] == direct.extras["iterations"] == int(options["iters"])
        assert not np.array_equal(adam.T_query_ref, lm.T_query_ref)
        # the shown estimate at the last step is the lm run's final pose
        assert len(app.timeline) == 4 and np.array_equal(app.timeline.pose_at(3), short.T_query_ref)

        # keypoint noise decides the matches: matched and solved afresh
        g["noise"].value = 2.0
        _run(app)
        assert pnp_calls["match"] == 1 + 4 and pnp_calls["pnp"] == 1 + 4  # + the three direct runs above
        # computed once for the new noise: by the Run, or by the truth line the Run's first timeline
        # event re-checks at the controls' noise (then the Run waits for it and says "reused"), so the
        # memo's misses, not the status text, say that it was solved afresh
        assert app.memo.misses == 2

        g["options"].value = "iters=4"  # both in the text and in its field
        with pytest.raises(ConfigError, match=r"'iters' given twice: in Options \(iters=4\) and in the Iterations"):
            app._run_clicked()
        g["iters"].value = ""
        assert app.gui_options() == {"iters": "4", "solver": "lm", "weighting": "noise", "lambda_photo": "10"}


def test_the_fields_offer_the_joint_solvers_presets_and_weightings():
    from nerfels.solve import joint
    from nerfels_viz.viser_app.panels import options

    assert options.SOLVERS == tuple(joint.SOLVERS) and options.WEIGHTINGS == tuple(joint.WEIGHTINGS)
    assert options.PRESETS == tuple(joint.PRESETS)


def test_the_preset_field_selects_the_papers_configuration(seq_path):
    # Solver "adam" alone overrides one field of the default preset (fast: noise weighting);
    # Preset "paper" is the paper's whole configuration
    from nerfels.methods.refine import split_refine_options
    from nerfels.solve.joint import JointConfig

    with ViewerApp(seq_path, ref="0", query="1", method="planar", features="gt", port=0) as app:
        g = app.gui
        assert g["preset"].value == "method default" and app.gui_options() == {}
        g["solver"].value = "adam"
        adam_on_fast = split_refine_options("planar", app.gui_options(), {})[0]
        assert (adam_on_fast.solver, adam_on_fast.weighting) == ("adam", "noise")
        g["solver"].value, g["preset"].value = "method default", "paper"
        assert app.gui_options() == {"preset": "paper"}
        assert split_refine_options("planar", app.gui_options(), {})[0] == JointConfig()
