"""The viser app's ``InversionMemo``: a second Run of the ``nerfels`` method with another
refinement option inverts nothing (the status line says how many inverted Nerfels it
reused), its timeline has no inversion steps but the refinement's, and its pose equals
a direct run of the method with that option."""

from __future__ import annotations


import numpy as np
import pytest

from nerfels.methods import MethodContext, get_method
from nerfels_viz.viser_app import ViewerApp
from tests.viz.helpers import wait_shown

OPTIONS = {"iters": "5", "inversion_iters": "4", "inversion_hypotheses": "2", "inversion_rays": "64"}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from tests.methods.conftest import make_nerfels_scene

    return make_nerfels_scene(tmp_path_factory.getbasetemp())


def _run(app):
    app._run_clicked()
    w = app.worker
    assert w.join(120) and w.error is None, w.error
    assert wait_shown(app)
    return w.result


def test_a_rerun_reuses_the_inverted_nerfels_and_says_so(scene):
    with ViewerApp(scene.seq, model=scene.model, ref="frame-000002", query="frame-000004", method="nerfels",
                   features="gt", keypoint_noise_px=1.0, options=dict(OPTIONS), port=0) as app:
        first = _run(app)
        n = first.extras["n_selected"]
        assert first.status == "ok" and n >= 1 and "inverted Nerfels" not in app.gui["status"].content
        assert any(s.stage == "inversion" for s in app.timeline.steps)
        app.gui["lambda"].value = "300"
        again = _run(app)
        assert again.extras["inversion_reused"] == n and app.inversion_memo.hits == n
        assert f"reused {n} inverted Nerfels" in app.gui["status"].content
        assert {s.stage for s in app.timeline.steps} == {"refine"}
        assert sorted(app.timeline.inverted) == list(range(n))  # every Nerfel still known to the scene
        direct = get_method("nerfels", MethodContext(features="gt", keypoint_noise_px=1.0, model_path=scene.model,
                                                     options={**OPTIONS, "lambda_photo": "300"}))
        ref, query = app.pair.ref, app.pair.query
        np.testing.assert_array_equal(again.T_query_ref, direct.estimate(ref, query).T_query_ref)
