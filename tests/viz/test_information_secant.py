"""The debugger's information with the Jacobians as secants over a step (issue 20: the
debugger must not count roughness as information): ``step_information(..., fd_step=h)``,
the Pull tab's "secant step (mm)" field and ``nerfels record --information-fd-step``, on
a tiny synthetic pair solved with ``simulated`` (the splat renders its colours at fixed
query pixels, so its whole residual is differenced).

- the figures are ``pose_information(problem, T, fd_step=h)``'s and the pulls the anchors'
  projected motion under the secant shifts (numpy, independently); at a tiny step they
  are the exact ones; over 4 mm they differ, and the words say which step;
- in the app the field recomputes the words, pulls and ellipsoids at the selected step
  with that step, and 0 gives the exact figures back (the cached ones);
- the recording logs the secant figures when asked and refuses a bad step in one line.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from nerfels.methods.base import MethodContext
from nerfels.methods.stages import RefinementCapture
from nerfels.pipeline import MethodSpec, open_pair, prepare_pair
from nerfels.solve.information import patch_anchors, pose_information
from nerfels_viz.information import step_information, summary
from tests.viz.helpers import tiny_sequence, wait_shown
from tests.viz.test_information import project, se3_exp_np

W, H = 96, 72
OPTIONS = {"iters": "6"}


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory):
    return tiny_sequence(tmp_path_factory, "viz-information-secant", 3, W, H)


@pytest.fixture(scope="module")
def solved(seq_path):
    pair = open_pair(seq_path, "0", "1")
    capture = RefinementCapture()
    ctx = MethodContext(features="gt", keypoint_noise_px=2.0, refinement_capture=capture, options=OPTIONS)
    result = prepare_pair(pair, MethodSpec("simulated", ctx)).estimate()
    assert result.status == "ok"
    problem, camera = capture.problem()
    return pair, capture, problem, camera, np.asarray(result.T_query_ref, np.float64)


def _rel(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / max(np.abs(np.asarray(b)).max(), 1e-300))


def test_step_information_with_a_secant(solved):
    pair, capture, problem, camera, T = solved
    exact = step_information(problem, camera, T, pair.T_query_ref_gt, capture.st.pnp_pose, n_slice=3, slices=False)
    tiny = step_information(problem, camera, T, pair.T_query_ref_gt, capture.st.pnp_pose, n_slice=3, slices=False,
                            fd_step=1e-7)
    # (the splat re-chooses each pixel's neighbour points once its points have moved more
    # than SplatConfig.reselect_px, so the first evaluation 4 mm away changes the cost at T
    # by ~0.2%; from then on the same figures come back: measured once before comparing)
    pose_information(problem, T, fd_step=0.004)
    want = pose_information(problem, T, fd_step=0.004)
    sec = step_information(problem, camera, T, pair.T_query_ref_gt, capture.st.pnp_pose, n_slice=3, slices=False,
                           fd_step=0.004)
    assert exact.info.fd_step is None and sec.info.fd_step == 0.004
    anchors = patch_anchors(problem.patch_model)
    K = np.asarray(pair.query.K, np.float64)
    uv = project(K, T, anchors)
    for p, term in enumerate(want.patches):
        np.testing.assert_allclose(sec.info.patches[p].shift, term.shift, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(sec.pull[p], project(K, se3_exp_np(term.shift) @ T, anchors[p]) - uv[p],
                                   atol=1e-9)
    for t in ("reprojection", "photometric", "joint"):
        np.testing.assert_allclose(sec.info.terms[t].centre_cov_m2, want.terms[t].centre_cov_m2, rtol=1e-12)
        if sec.ellipsoids[t] is not None:
            np.testing.assert_allclose(sec.ellipsoids[t][0], np.sqrt(np.linalg.eigvalsh(want.terms[t].centre_cov_m2)),
                                       rtol=1e-9)
        # a tiny step is the exact derivative
        assert _rel(tiny.info.terms[t].centre_cov_m2, exact.info.terms[t].centre_cov_m2) < 1e-4, t
    assert _rel(tiny.pull, exact.pull) < 1e-4
    # 4 mm is not: the splat's colours are not linear over it
    assert _rel(sec.info.terms["photometric"].hessian, exact.info.terms["photometric"].hessian) > 1e-3
    assert summary(sec).startswith("secant over 4 mm / mrad: photometric sigma")
    assert summary(exact) == summary(exact).lstrip() and not summary(exact).startswith("secant")


def test_app_pull_tab_secant_field(seq_path):
    from nerfels_viz.viser_app import ViewerApp
    from nerfels_viz.viser_app.panels.information import InformationPanel

    with ViewerApp(seq_path, ref="0", query="1", method="simulated", features="gt", keypoint_noise_px=2.0,
                   port=0) as app:
        panel = next(p for p in app.panels if isinstance(p, InformationPanel))
        w = app.run(method="simulated", options=OPTIONS)
        assert w.join(60) and w.error is None, w.error
        assert wait_shown(app)
        tl, k = app.timeline, 2

        def shown_with(h):
            deadline = time.time() + 60
            while time.time() < deadline:
                si = panel.complete
                if si is not None and si.info.fd_step == h and np.array_equal(si.T_query_ref, tl.pose_at(k)):
                    return si
                time.sleep(0.05)
            raise AssertionError(f"the Pull tab did not show step {k} with fd_step {h}")

        assert app.gui["info_fd_step"].value == 0.0 and panel.fd_step() is None
        panel.complete = None
        app.show_step(k)
        exact = shown_with(None)
        problem = next(iter(panel._problems.values()))[1][0]  # the panel's own objective
        pose_information(problem, np.array(tl.pose_at(k)), fd_step=0.004)  # the splat's neighbours settled (first test)
        app.gui["info_fd_step"].value = 4.0
        panel._remeasure()  # what the field's update callback does
        sec = shown_with(0.004)
        want = pose_information(problem, np.array(tl.pose_at(k)), fd_step=0.004)
        assert app.gui["info_status"].content.startswith(f"**step {k}:** secant over 4 mm / mrad: ")
        ksig = float(app.gui["info_sigma_k"].value)
        for term in ("reprojection", "photometric", "joint"):
            C = want.terms[term].centre_cov_m2
            node = panel._nodes[f"/world/information/{term}"]
            d = np.asarray(node.vertices, np.float64) - sec.centre
            np.testing.assert_allclose(np.einsum("ni,ij,nj->n", d, np.linalg.inv(C), d), ksig ** 2, rtol=1e-3)
        for p, term in enumerate(want.patches):
            np.testing.assert_allclose(sec.info.patches[p].shift, term.shift, rtol=1e-12, atol=1e-15)
        assert sec.slices is exact.slices  # reused: the slices do not depend on the step
        assert _rel(sec.info.terms["photometric"].hessian, exact.info.terms["photometric"].hessian) > 1e-3
        app.gui["info_fd_step"].value = 0.0
        panel._remeasure()
        assert shown_with(None) is exact  # the exact figures, cached


def test_record_logs_the_secant_figures(seq_path, tmp_path, capsys):
    from nerfels.cli import main

    args = ["record", str(seq_path), "--ref", "0", "--query", "1", "--method", "simulated", "--features", "gt",
            "--option", "iters=4", "--information", "1"]
    assert main([*args, "--information-fd-step", "0.004", "--out", str(tmp_path / "s.rrd")]) == 0
    printed = capsys.readouterr().out
    assert "information at refine steps 4; at step 4: secant over 4 mm / mrad: photometric sigma" in printed, printed
    assert (tmp_path / "s.rrd").stat().st_size > 1000
    for bad in ("0", "0.2", "nan"):
        assert main([*args, "--information-fd-step", bad, "--out", str(tmp_path / "b.rrd")]) == 1
        err = capsys.readouterr().err
        assert "--information-fd-step must be in (0, 0.1]" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "b.rrd").exists()
