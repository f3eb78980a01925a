"""Where the pose information is, in the debugger (``nerfels_viz.information``, the
viewer's "Pull" tab, ``RerunSink.log_information`` and ``nerfels record --information``),
on a tiny synthetic pair solved with ``planar``:

- each patch's pull is the projected image motion of its anchor under its own shift,
  computed here independently (numpy SE(3) exponential and pinhole projection);
- an ellipsoid's half axes are k sqrt(eigenvalues) of the camera centre's covariance and
  its mesh lies on that quadric; the centre is ``-R^T t``;
- the slices pass through the pose's own costs at offset 0, the marks are the twist
  coordinates of the truth and PnP, and the words quote the figures they summarise;
- the app shows all of it at the selected step, the recording holds it at the first,
  middle and last refine steps.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from nerfels.methods.base import MethodContext
from nerfels.methods.stages import RefinementCapture
from nerfels.pipeline import MethodSpec, open_pair, prepare_pair
from nerfels_viz.information import (ellipsoid, ellipsoid_mesh, normalised, pull_image, slice_ranges,
                                     step_information, summary)
from tests.viz.helpers import tiny_sequence, wait_shown

W, H = 96, 72


def _hat(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def se3_exp_np(xi):
    """The left twist ``[omega, v]``'s exponential, Rodrigues' formula in numpy."""
    w, v = np.asarray(xi[:3], float), np.asarray(xi[3:], float)
    th = np.linalg.norm(w)
    Wm = _hat(w)
    if th < 1e-12:
        R, V = np.eye(3) + Wm, np.eye(3) + 0.5 * Wm
    else:
        R = np.eye(3) + np.sin(th) / th * Wm + (1 - np.cos(th)) / th ** 2 * Wm @ Wm
        V = np.eye(3) + (1 - np.cos(th)) / th ** 2 * Wm + (th - np.sin(th)) / th ** 3 * Wm @ Wm
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, V @ v
    return T


def project(K, T, X):
    p = (X @ T[:3, :3].T + T[:3, 3]) @ K.T
    return p[..., :2] / p[..., 2:]


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory) -> Path:
    return tiny_sequence(tmp_path_factory, "viz-information", 3, W, H)


@pytest.fixture(scope="module")
def solved(seq_path):
    pair = open_pair(seq_path, "0", "1")
    capture = RefinementCapture()
    ctx = MethodContext(features="gt", keypoint_noise_px=2.0, refinement_capture=capture, options={"iters": "8"})
    result = prepare_pair(pair, MethodSpec("planar", ctx)).estimate()
    assert result.status == "ok"
    problem, camera = capture.problem()
    si = step_information(problem, camera, result.T_query_ref, pair.T_query_ref_gt, capture.st.pnp_pose, n_slice=5)
    return pair, capture, problem, result, si


def test_ellipsoid_axes_are_the_sqrt_eigenvalues_and_the_mesh_lies_on_the_quadric():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3))
    C = A @ A.T * 1e-4 + np.diag([1e-6, 4e-6, 9e-6])
    half, R = ellipsoid(C, k=2.0)
    np.testing.assert_allclose(half, 2.0 * np.sqrt(np.linalg.eigvalsh(C)), rtol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R @ np.diag((half / 2) ** 2) @ R.T, C, atol=1e-15)
    c = np.array([0.3, -0.2, 1.5])
    v, f = ellipsoid_mesh(c, half, R)
    d = v.astype(np.float64) - c
    q = np.einsum("ni,ij,nj->n", d, np.linalg.inv(C), d)
    np.testing.assert_allclose(q, 4.0, rtol=1e-4)  # k^2 (float32 vertices)
    assert f.max() < len(v) and f.shape[1] == 3
    C[0, 0] = np.inf
    assert ellipsoid(C) is None


def test_pulls_are_the_anchors_image_motion_under_each_patch_shift(solved):
    pair, capture, problem, result, si = solved
    T = np.asarray(result.T_query_ref, np.float64)
    anchors = problem.patch_model.points_ref.numpy().mean(1)  # planar: the centre of each patch's grid
    K = np.asarray(pair.query.K, np.float64)
    uv = project(K, T, anchors)
    np.testing.assert_allclose(si.uv, uv, atol=1e-9)
    assert len(si.info.patches) == len(anchors) >= 3
    for p, term in enumerate(si.info.patches):
        moved = project(K, se3_exp_np(term.shift) @ T, anchors[p])
        np.testing.assert_allclose(si.pull[p], moved - uv[p], atol=1e-9)
    assert np.abs(si.pull).max() > 1e-3  # not a trivially zero test
    img, gain = pull_image(pair.query.rgb, si.uv, si.pull, width=192)
    assert img.shape == (144, 192, 3) and gain >= 1.0
    longest = np.hypot(*si.pull.T).max() * 192 / W
    assert gain * longest == pytest.approx(0.15 * 192) or gain == 1.0


def test_centre_ellipsoids_and_slices(solved):
    pair, capture, problem, result, si = solved
    from nerfels.solve.information import term_costs, twist_coordinates

    T = np.asarray(result.T_query_ref, np.float64)
    np.testing.assert_allclose(si.centre, -T[:3, :3].T @ T[:3, 3], atol=1e-12)
    for term in ("reprojection", "photometric", "joint"):
        half, R = si.ellipsoids[term]
        np.testing.assert_allclose(half, np.sqrt(np.linalg.eigvalsh(si.info.terms[term].centre_cov_m2)), rtol=1e-9)
    # the joint knows the centre better than either term alone (information adds)
    assert si.ellipsoids["joint"][0].max() <= min(si.ellipsoids[t][0].max() for t in ("reprojection", "photometric"))
    costs = term_costs(problem, T)
    mid = len(si.offsets_t_m) // 2
    assert si.offsets_t_m[mid] == 0 and si.offsets_r_deg[mid] == 0
    for term in ("reprojection", "photometric", "total"):
        np.testing.assert_allclose(si.slices[term][:, mid], costs[term], rtol=1e-9)
    np.testing.assert_allclose(si.marks["gt"], twist_coordinates(pair.T_query_ref_gt, T), atol=1e-12)
    np.testing.assert_allclose(si.marks["current"], 0.0)
    reach_r, reach_t = slice_ranges(si.marks)
    assert si.offsets_r_deg[-1] == pytest.approx(reach_r) and si.offsets_t_m[-1] == pytest.approx(reach_t)
    assert reach_r >= 1.25 * np.abs(si.marks["gt"][:3]).max() - 1e-12  # the truth is on the slices
    y = normalised(np.array([3.0, 1.0, 2.0, np.nan]))
    np.testing.assert_allclose(y[:3], [1.0, 0.0, 0.5])


def test_words_quote_the_figures(solved):
    pair, capture, problem, result, si = solved
    words = summary(si)
    pr = np.sqrt(np.sum(si.info.terms["photometric"].sigma_r_deg ** 2))
    kr = np.sqrt(np.sum(si.info.terms["reprojection"].sigma_r_deg ** 2))
    assert f"photometric sigma {pr:.3g} deg" in words and f"vs keypoints {kr:.3g} deg" in words
    better = "the photometric term is better informed in rotation" if pr < kr else "the keypoints are better informed"
    assert better in words
    T = np.asarray(result.T_query_ref, np.float64)
    from nerfels.geometry.numpy_ops import pose_errors_np

    t0, r0 = pose_errors_np(T, pair.T_query_ref_gt)
    after = [pose_errors_np(se3_exp_np(p.shift) @ T, pair.T_query_ref_gt) for p in si.info.patches]
    change = [r + 100 * t - (r0 + 100 * t0) for t, r in after]
    worst = int(np.argmax(change))
    m = re.search(r"patch (\d+) pulls", words)
    assert m and int(m.group(1)) == worst
    assert f"{sum(c > 0 for c in change)} of {len(change)} patches pull away" in words
    assert f"its anchor moving {np.hypot(*si.pull[worst]):.2g} px" in words


def test_app_pull_tab_at_the_selected_step(seq_path):
    import time

    from nerfels_viz.viser_app import ViewerApp
    from nerfels_viz.viser_app.panels.information import NO_OBJECTIVE, InformationPanel, slice_plot_data

    with ViewerApp(seq_path, ref="0", query="1", method="planar", features="gt", keypoint_noise_px=2.0,
                   port=0) as app:
        panel = next(p for p in app.panels if isinstance(p, InformationPanel))
        w = app.run(method="planar", options={"iters": "6"})
        assert w.join(60) and w.error is None, w.error
        assert wait_shown(app)
        tl = app.timeline
        k = 2
        panel.complete = None
        app.show_step(k)
        deadline = time.time() + 60
        while panel.complete is None and time.time() < deadline:
            time.sleep(0.05)
        si = panel.complete
        assert si is not None
        T = tl.pose_at(k)
        np.testing.assert_array_equal(si.T_query_ref, T)
        # the pull of each patch, independently
        problem = w.run.spec.context.refinement_capture.problem()[0]
        anchors = problem.patch_model.points_ref.numpy().mean(1)
        K = np.asarray(app.query.K, np.float64)
        for p, term in enumerate(si.info.patches):
            moved = project(K, se3_exp_np(term.shift) @ T, anchors[p])
            np.testing.assert_allclose(si.pull[p], moved - project(K, T, anchors[p]), atol=1e-9)
        assert app.gui["info_status"].content.startswith(f"**step {k}:** {summary(si)}")
        assert app.gui["info_pull"].visible and "arrows x" in app.gui["info_pull"].label
        # the ellipsoids: k-sigma meshes on the quadric of the centre covariance
        ksig = float(app.gui["info_sigma_k"].value)
        for term in ("reprojection", "photometric", "joint"):
            node = panel._nodes[f"/world/information/{term}"]
            d = np.asarray(node.vertices, np.float64) - si.centre
            C = si.info.terms[term].centre_cov_m2
            np.testing.assert_allclose(np.einsum("ni,ij,nj->n", d, np.linalg.inv(C), d), ksig ** 2, rtol=1e-3)
        # six slices, each with its terms and the three marks at their coordinates
        for j, axis in enumerate(("rx", "ry", "rz", "tx", "ty", "tz")):
            h = app.gui[f"info_slice/{axis}"]
            labels = [s["label"] for s in h.series[1:]]
            assert labels == ["reprojection", "photometric", "total", "truth", "PnP", "this step"]
            data, _ = slice_plot_data(si, j)
            for a, b in zip(h.data, data):
                np.testing.assert_array_equal(np.asarray(a), b)
            x = np.asarray(h.data[0])
            for n, mark in enumerate(("gt", "pnp", "current")):
                line = np.asarray(h.data[4 + n])
                assert np.isfinite(line).sum() == 2
                np.testing.assert_allclose(x[np.isfinite(line)], si.marks[mark][j])
        # cached: the same step again is the same object, computed once
        assert panel.measure(tl, k) is si
        # a loaded history has no objective to measure
        app.load_history(w.recorder)
        app.show_step(1)
        deadline = time.time() + 60  # a bound (the panel's thread, under load), as the wait above
        while app.gui["info_status"].content != NO_OBJECTIVE and time.time() < deadline:
            time.sleep(0.05)
        assert app.gui["info_status"].content == NO_OBJECTIVE and not panel._nodes


def test_record_holds_the_information_at_first_middle_and_last_step(seq_path, tmp_path, capsys):
    from nerfels.cli import main
    from nerfels_viz.cli_record import information_steps
    from tests.viz.test_rerun_sink import read_rrd, verify

    assert information_steps(list(range(9)), 3) == [0, 4, 8]
    assert information_steps([0, 1], 3) == [0, 1] and information_steps([5, 7], 1) == [7]
    assert information_steps([0, 1, 2], 0) == []
    out = tmp_path / "r.rrd"
    assert main(["record", str(seq_path), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt",
                 "--option", "iters=6", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "information at refine steps 0, 3, 6; at step 6: photometric sigma" in printed, printed
    verify(out)
    static, rows = read_rrd(out)
    for entity in ("/world/query_est/image/pull", "/world/information/reprojection",
                   "/world/information/photometric", "/world/information/joint", "/information/summary",
                   *(f"/information/slices/{a}" for a in ("rx", "ry", "rz", "tx", "ty", "tz"))):
        steps = sorted(s for s, _ in rows[(entity, "refine_step")])
        assert steps == [0, 3, 6], entity


def test_sink_logs_the_numbers_it_is_given(solved, tmp_path):
    from nerfels_viz.rerun_sink import RerunSink
    from tests.viz.test_rerun_sink import read_rrd

    pair, capture, problem, result, si = solved
    out = tmp_path / "i.rrd"
    with RerunSink(out) as sink:
        sink.log_scene(pair.ref, pair.query, T_query_ref_gt=pair.T_query_ref_gt)
        sink.log_information(4, si, k_sigma=3.0)
    _, rows = read_rrd(out)
    (step, row), = rows[("/world/query_est/image/pull", "refine_step")]
    _, gain = pull_image(np.zeros((2, W, 3), np.uint8), si.uv, si.pull, W)
    vec = np.asarray([v for v in row["Arrows2D:vectors"]], np.float64)
    org = np.asarray([v for v in row["Arrows2D:origins"]], np.float64)
    assert step == 4
    np.testing.assert_allclose(vec, gain * si.pull, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(org, si.uv + 0.5, rtol=1e-6)
    (_, row), = rows[("/world/information/photometric", "refine_step")]
    half = np.asarray(row["Ellipsoids3D:half_sizes"][0], np.float64)
    np.testing.assert_allclose(half, 3.0 * np.sqrt(np.linalg.eigvalsh(si.info.terms["photometric"].centre_cov_m2)),
                               rtol=1e-5)
    np.testing.assert_allclose(np.asarray(row["Ellipsoids3D:centers"][0]), si.centre, rtol=1e-5)
