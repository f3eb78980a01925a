"""The viser app's Compare tab (``panels.compare``, ``compare.Lockstep``) and the step
markers of its plots (``panels.markers``), on a tiny synthetic sequence with exact
poses: a two-method compare's table holds the final errors of the methods run directly
on the same (noisy) matches from the same start; one slider steps both runs (each
camera at its run's pose of that iteration, in its own colour; the plots' marker at
the slider's iteration); the strips hold a row per run; a running compare refuses
other solves; and in single mode every plot marks the selected step."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import invert_pose, pose_errors_np
from nerfels.methods import MethodContext, get_method
from nerfels.methods.pnp import pnp_options
from nerfels.solve.events import StepState
from nerfels_viz.viser_app import ViewerApp
from nerfels_viz.viser_app.app import SolveBusy, viser_to_pose
from nerfels_viz.viser_app.compare import RUN_COLOURS, css
from nerfels_viz.rerun_sink import to_uint8
from nerfels_viz.viser_app.panels.compare import ComparePanel, parse_compare_options, run_options, strip_window
from nerfels_viz.viser_app.panels.markers import curve_data, marker_x, stage_marker, with_marker
from nerfels_viz.viser_app.panels.strips import STRIP_HEIGHT
from nerfels_viz.viser_app.scene import COLOURS
from tests.viz.helpers import held_solves, tiny_sequence, wait_shown

W, H = 96, 72
METHODS = ["planar", "colour"]
NOISE = 2.0  # px on the gt query keypoints: PnP's start is off the truth
ITERS = 8


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory) -> Path:
    return tiny_sequence(tmp_path_factory, "viser-compare", 3, W, H)


@pytest.fixture(scope="module")
def app(seq_path):
    # preset=paper: the paper's Adam runs exactly ITERS iterations (the default LM stops when converged)
    a = ViewerApp(seq_path, ref="0", query="1", method="planar", features="gt",
                  options={"preset": "paper", "iters": ITERS},
                  keypoint_noise_px=NOISE, port=0)
    yield a
    a.close()


def _panel(app) -> ComparePanel:
    return next(p for p in app.panels if isinstance(p, ComparePanel))


def _wait_shown(panel, timeout=60.0) -> None:
    assert panel.worker.join(timeout), "compare did not finish"
    assert wait_shown(panel)  # the panel's loop shows the finished compare


@pytest.fixture(scope="module")
def compared(app):
    panel = _panel(app)
    with held_solves() as release:  # the compare still runs at both asks, on any machine
        worker = panel.run(METHODS, options="")
        with pytest.raises(SolveBusy, match="a compare is running"):
            app.run()
        with pytest.raises(SolveBusy, match="a compare is running"):
            panel.run(METHODS, options="")
        release.set()
        _wait_shown(panel)
    return panel, worker


def test_table_holds_the_errors_of_the_methods_run_directly(app, compared):
    """Each run's final error is the error of its method run by hand with the same
    options, the same noisy gt matches (same pair seed) and PnP's start."""
    panel, worker = compared
    opts = app.gui_options()
    context = MethodContext(features="gt", keypoint_noise_px=NOISE, options=opts)
    pnp = get_method("pnp", MethodContext(features="gt", keypoint_noise_px=NOISE, options=pnp_options(opts)))
    T_start = pnp.estimate(app.ref, app.query).T_query_ref
    assert pose_errors_np(T_start, app.T_gt)[0] > 1e-4  # the noise moved the start off the truth
    for m in METHODS:
        res = worker.workers[m].result
        assert worker.workers[m].error is None and res.status == "ok"
        np.testing.assert_array_equal(res.T_query_ref_init, T_start)
        direct = get_method(m, MethodContext(features="gt", keypoint_noise_px=NOISE, options=opts,
                                             initial_pose=T_start)).estimate(app.ref, app.query)
        want = app.pair.errors(direct.T_query_ref)
        row = panel.table[m]
        assert row["status"] == "ok" and row["iterations"] == ITERS
        np.testing.assert_allclose(row["final"], want, rtol=0, atol=1e-12)
        np.testing.assert_allclose(row["start"], app.pair.errors(T_start), rtol=0, atol=1e-12)
        assert f"{100 * want[0]:.2f} / {want[1]:.3f}" in app.gui["compare_table"].content
    assert context.options == opts
    assert panel.table["planar"]["final"] != panel.table["colour"]["final"]  # two methods, two answers
    assert set(panel.checked()) == set(METHODS)  # the boxes show what is compared (in the list's order)


def test_one_slider_steps_every_run_in_its_own_colour(app, compared):
    panel, worker = compared
    slider = app.gui["compare_step"]
    assert slider.max == ITERS and slider.value == ITERS and not slider.disabled
    poses = {m: [e.T_query_ref for e in worker.workers[m].recorder.snapshot()
                 if isinstance(e, StepState) and e.stage == "refine"] for m in METHODS}
    assert all(len(p) == ITERS + 1 for p in poses.values())
    for s in (0, 3, ITERS, 5):
        slider.value = s
        for m in METHODS:
            h = panel.nodes[m]
            np.testing.assert_allclose(viser_to_pose(h.wxyz, h.position), invert_pose(poses[m][s]), atol=1e-9)
            assert h.visible
        for key in ("compare_loss", "compare_t_err", "compare_r_err"):
            assert marker_x(app.gui[key].data) == s, key
        assert app.gui["compare_step_label"].content.startswith(f"iteration {s} of {ITERS}")
    # the curves: per run its loss and errors at every iteration
    x, *ys = curve_data(app.gui["compare_t_err"].data)
    np.testing.assert_array_equal(x, np.arange(ITERS + 1))
    for m, y in zip(METHODS, ys):
        t = pose_errors_np(np.stack(poses[m]), app.T_gt[None])[0]
        np.testing.assert_allclose(y, 100 * t, rtol=1e-12)
    # colours: one per run, distinct, none a scene camera's; the curves and frustums wear them
    colours = [tuple(panel.nodes[m].color) for m in METHODS]
    assert colours == list(RUN_COLOURS[:2]) and len(set(colours)) == 2
    assert not set(colours) & {tuple(c) for c in COLOURS.values()}
    assert len(set(RUN_COLOURS)) == len(RUN_COLOURS)
    strokes = [s.get("stroke") for s in app.gui["compare_loss"].series[1:3]]
    assert strokes == [css(c) for c in colours]


def test_strips_hold_a_row_per_run(app, compared):
    panel, _ = compared
    app.gui["compare_step"].value = 2
    strips = {k: h for k, h in app.gui.items() if k.startswith("compare_strip/") and h.visible}
    assert strips
    ls = panel.lockstep
    for key, h in strips.items():
        name = int(key.split("/")[1])
        img = h.image
        # each row: the run's colour band, then observed | rendered | residual of its patch,
        # every row on one window of the query image at one scale (equal fields of view)
        views = [ls.patches_at(m, 2)[name] for m in METHODS]
        box, scale, (h_row, cols) = strip_window(views)
        uv_all = np.concatenate([v.uv.reshape(-1, 2) for v in views])
        np.testing.assert_allclose(box, [*(uv_all.min(0) - 0.5), *(uv_all.max(0) + 0.5)])
        assert h_row == STRIP_HEIGHT and cols == round((box[2] - box[0]) * scale)
        top = 0
        for j, (m, v) in enumerate(zip(METHODS, views)):
            row = img[top: top + h_row, 10: 10 + 3 * cols + 4]
            assert (img[top: top + h_row, :8] == RUN_COLOURS[j]).all(), (key, m)
            # each sample's own pixel, looked up independently: the canvas pixel under it
            # shows its observed colour (first panel) and its rendered colour (second)
            uv, obs, ren = v.uv.reshape(-1, 2), to_uint8(v.observed).reshape(-1, 3), to_uint8(v.rendered).reshape(-1, 3)
            for n in range(0, len(uv), 7):
                c = int(np.floor((uv[n, 0] - box[0]) * scale))
                r = int(np.floor((uv[n, 1] - box[1]) * scale))
                u_c, v_c = box[0] + (c + 0.5) / scale, box[1] + (r + 0.5) / scale
                nearest = int(np.argmin(np.hypot(uv[:, 0] - u_c, uv[:, 1] - v_c)))
                np.testing.assert_array_equal(row[r, c], obs[nearest])
                np.testing.assert_array_equal(row[r, cols + 2 + c], ren[nearest])
            top += h_row + 2
        assert img.shape[0] == top - 2


def test_a_compared_run_is_shown_on_the_step_slider(app, compared):
    """``Show on the Step slider`` loads one compared run as the app's timeline: its
    steps, poses and final pose, with the Solver and Plots tabs on it."""
    panel, worker = compared
    assert app.gui["compare_inspect"].options == tuple(METHODS) and not app.gui["compare_show"].disabled
    app.gui["compare_inspect"].value = "colour"
    app.gui["compare_show"].value = True  # a click: a button runs its callbacks on every assignment
    tl = app.timeline
    steps = worker.workers["colour"].recorder.steps("refine")
    assert len(tl) == len(steps) == ITERS + 1 and app.gui["step"].value == ITERS
    est = app.nodes["/world/query_est"]
    np.testing.assert_allclose(viser_to_pose(est.wxyz, est.position),
                               invert_pose(worker.workers["colour"].result.T_query_ref), atol=1e-9)
    assert "| loss: total |" in app.gui["solver_state"].content
    assert not any(h.visible for h in panel.nodes.values())  # the compare's cameras stepped aside
    app.gui["compare_step"].value = 1  # and come back with the compare's slider
    assert all(h.visible for h in panel.nodes.values())


def test_single_mode_plots_mark_the_selected_step(app, compared):
    """After the compare, a single run: every plot's marker is at the selected step's iteration."""
    worker = app.run(method="planar")
    assert worker.join(60) and worker.error is None and wait_shown(app)
    tl = app.timeline
    assert len(tl) == ITERS + 1
    assert not any(h.visible for h in _panel(app).nodes.values())  # the compare's cameras stepped aside
    for k in (0, 4, ITERS):
        app.show_step(k)
        assert app.gui["step"].value == k
        for key in ("loss", "pose_error"):
            assert marker_x(app.gui[key].data) == tl.steps[k].step == k, key


def test_marker_data_and_stage_positions():
    x = np.array([0.0, 1, 2, 3])
    y = np.array([4.0, 3, 2, 1])
    data = with_marker(x, [y], 2.0)
    np.testing.assert_array_equal(data[0], [0, 1, 2, 2, 2, 3])
    np.testing.assert_array_equal(data[1], [4, 3, 2, 2, 2, 1])  # the curve repeats its own point: no gap, no NaN
    np.testing.assert_array_equal(data[2], [np.nan, np.nan, np.nan, 0, 1, np.nan])
    assert marker_x(data) == 2.0
    between = with_marker(x, [y], 1.25)  # between two points: on the line joining them
    np.testing.assert_array_equal(between[0], [0, 1, 1.25, 1.25, 2, 3])
    np.testing.assert_array_equal(between[1], [4, 3, 2.75, 2.75, 2, 1])
    assert np.isnan(with_marker(x, [y], 7.0)[1][-2:]).all()  # beyond the curve: nothing to repeat
    for back in curve_data(data), with_marker(x, [y], None)[:2]:
        np.testing.assert_array_equal(back[0], x)
        np.testing.assert_array_equal(back[1], y)
    assert marker_x(with_marker(x, [y], None)) is None
    # a plot of a stage marks its first iteration before the stage, its last after it
    from tests.viz.test_viser_app import _events  # two Nerfels' inversions (3 steps), a 4-step refinement

    from nerfels_viz.viser_app import Timeline

    tl = Timeline(_events(np.random.default_rng(0))[0])
    assert [stage_marker(tl, k, "refine") for k in (0, 5, 6, 8)] == [0.0, 0.0, 0.0, 2.0]
    assert [stage_marker(tl, k, "inversion") for k in (1, 4, 7)] == [1.0, 1.0, 2.0]


def test_compare_options_and_refusals(app, compared):
    assert parse_compare_options("iters=5, planar.patch_size=8", METHODS) == ({"iters": "5"},
                                                                              {"planar": {"patch_size": "8"}})
    with pytest.raises(ConfigError, match="'dense' is not a compared method"):
        parse_compare_options("dense.iterations=5", METHODS)
    opts = run_options({"iters": "5", "ransac_px": "6"}, {"pnp": {"min_inliers": "6"}, "planar": {"patch_size": "8"}},
                       ["pnp", "planar"])
    assert opts == {"pnp": {"ransac_px": "6", "min_inliers": "6"},
                    "planar": {"iters": "5", "ransac_px": "6", "patch_size": "8"}}
    panel = _panel(app)
    with pytest.raises(ConfigError, match="two or more methods"):
        panel.run(["planar"])


def test_lockstep_holds_each_run_at_its_latest_step():
    """``Lockstep``: at iteration s a run shows its latest step at or before s (its last
    after it ends), a run without steps (``pnp``) its result's pose, a pending one the
    shared start; aligned curves keep a run's latest value and are NaN only before its
    first point."""
    from nerfels.methods import PoseResult
    from nerfels_viz.viser_app import Timeline
    from nerfels_viz.viser_app.compare import Lockstep, RunState
    from tests.viz.test_viser_app import _events, _pose

    rng = np.random.default_rng(3)
    ev, _, _, refine_poses = _events(rng)
    T_gt, T_start, T_pnp = _pose(rng), _pose(rng), _pose(rng)
    a = Timeline(ev, T_gt)  # 6 inversion steps, then refine iterations 0..3
    ls = Lockstep([RunState("a", RUN_COLOURS[0], a),
                   RunState("pnp", RUN_COLOURS[1], Timeline([]), PoseResult("ok", T_query_ref=T_pnp)),
                   RunState("b", RUN_COLOURS[2], Timeline([]))], T_start, T_gt)
    assert ls.last == 3 and ls.methods == ["a", "pnp", "b"]
    np.testing.assert_array_equal(ls.iterations("a"), [0, 1, 2, 3])
    assert [ls.index_at("a", s) for s in (0, 2, 3, 9)] == [6, 8, 9, 9]  # global steps after the inversions
    np.testing.assert_array_equal(ls.pose_at("a", 9), refine_poses[-1])
    np.testing.assert_array_equal(ls.pose_at("pnp", 2), T_pnp)
    np.testing.assert_array_equal(ls.pose_at("b", 2), T_start)
    x, t, r = ls.error_curve("pnp")
    np.testing.assert_array_equal(x, [0.0])
    np.testing.assert_allclose((t[0], r[0]), pose_errors_np(T_pnp, T_gt))
    assert len(ls.error_curve("b")[0]) == 0
    x, ys = ls.aligned({"a": (np.array([0.0, 2.0]), np.array([5.0, 7.0])), "c": (np.array([1.0]), np.array([3.0])),
                        "b": (np.zeros(0), np.zeros(0))})
    np.testing.assert_array_equal(x, [0, 1, 2])
    np.testing.assert_array_equal(ys[0], [5, 5, 7])
    np.testing.assert_array_equal(ys[1], [np.nan, 3, 3])
    assert np.isnan(ys[2]).all()
    assert ls.final_errors() == {"a": None, "pnp": pytest.approx(pose_errors_np(T_pnp, T_gt)), "b": None}


def test_compare_strip_rows_share_one_field_of_view():
    """Two runs whose patches sample the query differently (16 samples 1 px apart, 8
    samples 2 px apart, same centre): both rows cover the same window at one scale, so a
    query pixel sits at the same column in each, and the coarse row's colours are its own
    samples'."""
    from nerfels_viz.viser_app.panels.compare import OUTSIDE, compare_strip
    from nerfels_viz.viser_app.state import PatchView

    def view(n, step, seed):
        g = 40.0 + step * (np.arange(n) - (n - 1) / 2)
        uu, vv = np.meshgrid(g, g)
        uv = np.stack([uu, vv], -1)
        obs = np.random.default_rng(seed).uniform(size=(n, n, 3))
        return PatchView(obs, obs, np.zeros_like(obs), np.ones((n, n), bool), uv, "refine", 0)

    fine, coarse = view(16, 1.0, 0), view(8, 2.0, 1)
    img = compare_strip([((255, 0, 0), fine), ((0, 0, 255), coarse)])
    box, scale, (rows, cols) = strip_window([fine, coarse])
    np.testing.assert_allclose(box, [32.0, 32.0, 48.0, 48.0])  # fine: 32.5..47.5, coarse: 33..47, +-0.5
    assert img.shape == (2 * rows + 2, 10 + 3 * cols + 4, 3)
    top_row, bottom_row = img[:rows, 10:10 + cols], img[rows + 2:, 10:10 + cols]
    for (u, v) in [(37.0, 39.0), (45.0, 35.0)]:  # a coarse sample's pixel: the same canvas pixel in both rows
        c, r = int((u - box[0]) * scale), int((v - box[1]) * scale)
        u_c, v_c = box[0] + (c + 0.5) / scale, box[1] + (r + 0.5) / scale
        for row, pv in ((top_row, fine), (bottom_row, coarse)):
            uv = pv.uv.reshape(-1, 2)
            nearest = int(np.argmin(np.hypot(uv[:, 0] - u_c, uv[:, 1] - v_c)))
            np.testing.assert_array_equal(row[r, c], to_uint8(pv.observed).reshape(-1, 3)[nearest])
    # both grids cover the whole window (a coarse sample stands for 2 px); a patch off to
    # one side leaves the rest of its row OUTSIDE
    assert not (top_row == OUTSIDE).all(-1).any() and not (bottom_row == OUTSIDE).all(-1).any()
    shifted = PatchView(coarse.observed, coarse.rendered, coarse.residual, coarse.mask, coarse.uv + [20.0, 0.0],
                        "refine", 0)
    img2 = compare_strip([((255, 0, 0), fine), ((0, 0, 255), shifted)])
    box2, scale2, (rows2, cols2) = strip_window([fine, shifted])
    assert box2[2] == pytest.approx(67.5) and cols2 > cols
    right = img2[rows2 + 2:, 10:10 + cols2]
    assert (right[:, : int(10 * scale2)] == OUTSIDE).all()  # 32..42: left of the shifted patch
    assert (img2[:rows2, 10 + int(30 * scale2): 10 + cols2] == OUTSIDE).all()  # 62..: right of the fine one
