"""``nerfels_viz.viser_app``: the replay model (``Timeline``) on hand-made events, the
planar-at-pixels prediction against ``PlanarPatches``, and the app itself on a tiny
synthetic sequence: it serves its page on a free port, holds the documented scene
nodes, the step slider moves the estimated camera through the recorded poses, a
worker-thread solve fills the timeline while HTTP keeps answering, the ``nerfels``
method (a tiny untrained model) puts Nerfel spheres at their recovered poses, and a
dragged gizmo pose is where the refinement starts."""

from __future__ import annotations

import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import viser

from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import invert_pose, pose_errors_np, relative_pose
from nerfels.solve.events import PatchImages, Recorder, StageEnd, StageStart, StepState
from nerfels_viz.viser_app import SCENE_NODES, Timeline, ViewerApp
from nerfels_viz.viser_app.app import parse_options, viser_to_pose
from nerfels_viz.viser_app.panels.markers import curve_data
from tests.viz.helpers import held_solves, wait_shown

W, H = 96, 72


def _pose(rng, scale=0.1) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(0, scale, 3)).as_matrix()
    T[:3, 3] = rng.normal(0, scale, 3)
    return T


def _patches(rng, P, h=4, w=5) -> PatchImages:
    obs, ren = rng.random((P, h, w, 3)), rng.random((P, h, w, 3))
    return PatchImages(uv=rng.random((P, h, w, 2)) * 10, rendered=ren, observed=obs, residual=ren - obs,
                       mask=np.ones((P, h, w), bool))


def _events(rng):
    """Two Nerfels' inversions (3 steps, 2 hypotheses) then a 4-step refinement of 2 patches."""
    ev, finals, refine_poses = [], {}, []
    T_init = _pose(rng)
    for i in (3, 5):  # non-contiguous Nerfel indices (a skipped keypoint)
        ev.append(StageStart(stage="inversion", nerfel=i, config={}, T_query_ref=np.stack([_pose(rng)] * 2)))
        for k in range(3):
            hyps = np.stack([_pose(rng), _pose(rng)])
            ev.append(StepState(stage="inversion", nerfel=i, step=k, T_query_ref=hyps, losses={"total": 1.0 / (k + 1)},
                                lr=0.01, patch_losses=np.array([0.5, 0.2]), patches=_patches(rng, 2)))
        finals[i] = _pose(rng)
        ev.append(StageEnd(stage="inversion", nerfel=i, result={"nearest_code": i + 1}, T_query_ref=finals[i],
                           seconds=0.1))
    ev.append(StageStart(stage="refine", config={}, T_query_ref=T_init))
    for k in range(4):
        refine_poses.append(_pose(rng))
        ev.append(StepState(stage="refine", step=k, T_query_ref=refine_poses[-1],
                            losses={"total": 10.0 - k, "reprojection": 5.0 - k, "photometric": 0.1},
                            lr=0.01, patch_losses=np.array([0.1, 0.2]), patches=_patches(rng, 2, 6, 6)))
    ev.append(StageEnd(stage="refine", result={"status": "ok"}, T_query_ref=refine_poses[-1], seconds=1.0))
    return ev, T_init, finals, refine_poses


def test_timeline_one_global_step_index_across_stages():
    rng = np.random.default_rng(0)
    ev, T_init, finals, refine_poses = _events(rng)
    T_gt = _pose(rng)
    tl = Timeline(ev, T_query_ref_gt=T_gt)
    assert len(tl) == 3 + 3 + 4
    assert [(s.stage, s.nerfel, s.step) for s in tl.steps][:4] == [("inversion", 3, 0), ("inversion", 3, 1),
                                                                  ("inversion", 3, 2), ("inversion", 5, 0)]
    assert tl.inverted == [3, 5] and tl.nearest_code == {3: 4, 5: 6}
    # during the inversions the estimate is the refinement's initial pose; then each refine step's
    for k in range(6):
        np.testing.assert_array_equal(tl.pose_at(k), T_init)
    for j, T in enumerate(refine_poses):
        np.testing.assert_array_equal(tl.pose_at(6 + j), T)
    # Nerfel 3 is at its best hypothesis (index 1, loss 0.2) while inverted, at its result after
    e2 = tl.steps[2].event
    assert set(tl.nerfel_poses_at(2)) == {3}
    np.testing.assert_array_equal(tl.nerfel_poses_at(2)[3], e2.T_query_ref[1])
    p4 = tl.nerfel_poses_at(4)
    np.testing.assert_array_equal(p4[3], finals[3])
    np.testing.assert_array_equal(p4[5], tl.steps[4].event.T_query_ref[1])
    np.testing.assert_array_equal(tl.hypotheses_at(4), tl.steps[4].event.T_query_ref[:, :3, 3])
    assert tl.hypotheses_at(7) is None
    # images: the best hypothesis' crop while inverting, the refine patch p = p-th inverted Nerfel after
    views = tl.patches_at(4)
    assert set(views) == {3, 5} and views[3].global_step == 2 and views[5].global_step == 4
    np.testing.assert_array_equal(views[5].rendered, tl.steps[4].event.patches.rendered[1])
    views = tl.patches_at(8)
    assert {n: v.stage for n, v in views.items()} == {3: "refine", 5: "refine"}
    np.testing.assert_array_equal(views[5].observed, tl.steps[8].event.patches.observed[1])
    # series and pose errors per refine step
    x, y = tl.series("refine", "reprojection")
    np.testing.assert_array_equal(x, [0, 1, 2, 3])
    np.testing.assert_array_equal(y, [5, 4, 3, 2])
    xe, t, r = tl.pose_errors()
    t_ref, r_ref = pose_errors_np(np.stack(refine_poses), T_gt[None])
    np.testing.assert_allclose(t, t_ref)
    np.testing.assert_allclose(r, r_ref)
    assert "refine" in tl.label(9) and "iteration 3/3" in tl.label(9) and "Nerfel 5" in tl.label(3)
    with pytest.raises(IndexError):
        tl.pose_at(10)
    # a refine-only history (planar/colour): patches keep their own index
    tl2 = Timeline(ev[-6:])
    assert len(tl2) == 4 and set(tl2.patches_at(0)) == {0, 1} and tl2.nerfel_poses_at(0) == {}


def test_parse_options():
    assert parse_options("iters=100, n_select = 4;robust=huber") == {"iters": "100", "n_select": "4",
                                                                     "robust": "huber"}
    assert parse_options("  ") == {}
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_options("iters")


# ---- the app -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory) -> Path:
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("viser") / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=4, width=W, height=H), progress=False)
    return root


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory) -> Path:
    """An untrained tiny decoder saved with the training checkpoint API (+ a t-SNE file)."""
    import torch

    from nerfels.render import DecoderConfig, RenderConfig
    from nerfels.train import AutoDecoder, TrainConfig, save_checkpoint

    torch.manual_seed(0)
    cfg = TrainConfig(decoder=DecoderConfig(width=16, depth=2, skips=(0,), view_width=8, n_freqs_xyz=2,
                                            n_freqs_dir=1, code_dim=8),
                      render=RenderConfig(n_coarse=4, n_fine=0, radius=0.15))
    n = 10
    path = save_checkpoint(tmp_path_factory.mktemp("model") / "model.pt", AutoDecoder(cfg, n),
                           np.tile(np.eye(4), (n, 1, 1)), 0.15)
    np.save(path.with_suffix(".tsne.npy"), np.random.default_rng(0).normal(size=(n, 2)))
    return path


@pytest.fixture(scope="module")
def planar_history(seq_path):
    """(recorder, T_gt) of a 12-iteration planar solve of frames 0 -> 1 with patches."""
    from nerfels.data.readers import open_sequence
    from nerfels.methods import MethodContext, get_method

    seq = open_sequence(seq_path)
    ref, query = seq[0], seq[1]
    rec = Recorder(wants={"patches"})
    res = get_method("planar", MethodContext(features="gt", options={"preset": "paper", "iters": 12})).estimate(ref, query, [rec])
    assert res.status == "ok", res.reason
    return rec, relative_pose(ref.T_world_cam, query.T_world_cam)


@pytest.fixture(scope="module")
def app(seq_path, planar_history):
    a = ViewerApp(seq_path, history=planar_history[0], ref="0", query="1", method="planar", features="gt",
                  options={"preset": "paper", "iters": 12}, port=0)
    yield a
    a.close()


def _get(url: str) -> tuple[int, str]:
    with urllib.request.urlopen(url, timeout=10) as r:
        return r.status, r.read().decode("utf-8", "replace")


def test_serves_its_page_on_a_free_port(app):
    assert app.port > 0 and app.url == f"http://127.0.0.1:{app.port}"
    status, body = _get(app.url)
    assert status == 200 and "<html" in body.lower() and "viser" in body.lower()


def test_scene_holds_the_documented_nodes(app):
    fixed = [n for n in SCENE_NODES if "<" not in n]
    assert set(fixed) <= set(app.nodes)
    registered = app.server.scene._handle_from_node_name  # viser's own registry of live nodes
    for name in fixed:
        assert name in registered and registered[name] is app.nodes[name], name
    assert isinstance(app.nodes["/world/query_est"], viser.CameraFrustumHandle)
    assert isinstance(app.nodes["/world/query_drag"], viser.TransformControlsHandle)
    pts = app.nodes["/world/points"].points
    assert 100 < len(pts) <= 20000 and np.isfinite(pts).all()
    # the ground-truth query camera sits at inv(T_query_ref_gt)
    gt = app.nodes["/world/query_gt"]
    np.testing.assert_allclose(viser_to_pose(gt.wxyz, gt.position), invert_pose(app.T_gt), atol=1e-6)
    for name in ("ref", "query", "method", "features", "run", "step", "play"):
        assert name in app.gui


def test_slider_moves_the_estimated_camera_through_the_recorded_poses(app, planar_history):
    rec = planar_history[0]
    poses = rec.poses("refine")
    assert len(app.timeline) == len(poses) == 13
    assert app.gui["step"].max == len(poses) - 1
    est = app.nodes["/world/query_est"]
    for k in (0, 5, 12, 3):
        app.show_step(k)
        np.testing.assert_allclose(viser_to_pose(est.wxyz, est.position), invert_pose(poses[k]), atol=1e-9)
        assert est.visible
        assert app.gui["step_label"].content.startswith(f"step {k}/12: refine")
    # the initial pose node is the refine stage's start; one strip per planar patch
    init = app.nodes["/world/query_init"]
    np.testing.assert_allclose(viser_to_pose(init.wxyz, init.position), invert_pose(poses[0]), atol=1e-9)
    P = rec.steps("refine")[0].patches.mask.shape[0]
    strips = [k for k, h in app.gui.items() if k.startswith("strip/") and h.visible]
    assert len(strips) == P
    img = app.gui["strip/0"].image
    assert img.dtype == np.uint8 and img.shape[0] >= 32 and img.std() > 5
    assert {"loss", "pose_error"} <= set(app.gui)
    assert len(curve_data(app.gui["pose_error"].data)[0]) == 13  # the curve, without the step marker's points


def test_worker_solve_fills_the_timeline_while_http_answers(app):
    answered, stop = [], threading.Event()

    def poll():
        while not stop.is_set():
            t0 = time.perf_counter()
            answered.append((_get(app.url)[0], time.perf_counter() - t0))

    th = threading.Thread(target=poll, daemon=True)
    th.start()
    try:
        with held_solves() as release:  # still running at the second Run, on any machine
            worker = app.run(method="planar", features="gt", options={"preset": "paper", "iters": 40})
            with pytest.raises(ConfigError, match="already running"):
                app.run()
            release.set()
            assert worker.join(60), "solve did not finish"
        assert wait_shown(app)  # the poll thread shows the finished run
    finally:
        stop.set()
        th.join(10)
    assert worker.error is None and worker.result.status == "ok"
    assert len(app.timeline) == 41 == len(worker.recorder.steps("refine"))
    assert app.gui["step"].max == 40 and app.gui["step"].value == 40  # followed the solve to its end
    assert "**ok**" in app.gui["status"].content
    assert answered and all(s == 200 for s, _ in answered) and max(dt for _, dt in answered) < 5.0
    est = app.nodes["/world/query_est"]
    np.testing.assert_allclose(viser_to_pose(est.wxyz, est.position), invert_pose(worker.result.T_query_ref),
                               atol=1e-9)


def test_a_dragged_gizmo_pose_is_where_the_refinement_starts(app):
    g = app.nodes["/world/query_drag"]
    T_ref_query = invert_pose(app.T_gt)
    T_ref_query[:3, 3] += [0.05, -0.02, 0.03]  # 6 cm off the ground truth
    from nerfels_viz.viser_app.app import pose_to_viser

    g.wxyz, g.position = pose_to_viser(T_ref_query)
    np.testing.assert_allclose(app.gizmo_pose(), invert_pose(T_ref_query), atol=1e-9)
    app.gui["from_gizmo"].value = True
    app.gui["options"].value = "iters=5"
    app._run_clicked()
    assert app.worker.join(60) and app.worker.error is None
    start = [e for e in app.worker.recorder.events if isinstance(e, StageStart) and e.stage == "refine"][0]
    np.testing.assert_allclose(start.T_query_ref, invert_pose(T_ref_query), atol=1e-9)
    np.testing.assert_allclose(app.worker.result.T_query_ref_init, invert_pose(T_ref_query), atol=1e-9)
    app.gui["from_gizmo"].value = False


def test_keypoint_noise_field_reaches_the_gt_features(app):
    """The GUI's noise (px) goes to the method context: exact gt matches give an exact
    PnP start, 4 px of noise a start that is off."""
    from nerfels.geometry.numpy_ops import pose_errors_np

    starts = {}
    for noise in (0.0, 4.0):
        app.gui["noise"].value = noise
        # accept_max_ambiguity=1.0: at 96 x 72, 4 px of noise leaves 13 of 30 inliers and a
        # second pose 28 deg away explaining them 94% as well, which the default 0.87
        # rightly fails (docs/results.md §7.5); this test is about the noise field.
        app.gui["options"].value = "iters=2, accept_max_ambiguity=1.0"
        app._run_clicked()
        assert app.worker.join(60) and app.worker.error is None
        starts[noise] = pose_errors_np(app.worker.result.T_query_ref_init, app.T_gt)
    app.gui["noise"].value = 0.0
    assert starts[0.0][0] < 1e-6 and starts[0.0][1] < 1e-4
    assert starts[4.0][1] > 1e-3
    with pytest.raises(ConfigError, match="keypoint_noise_px"):
        ViewerApp(app.seq.root, keypoint_noise_px=-1.0, port=0)


def test_the_start_choice_starts_at_the_truth(app):
    """The "Start" dropdown (issue 20): gt starts the refinement at the ground truth
    (projected onto SE(3)) under 4 px keypoint noise, where PnP's start is off; a pnp run
    ignores it."""
    from nerfels.geometry.numpy_ops import nearest_rigid, pose_errors_np

    assert app.gui["start"].value == "pnp"
    # accept_max_ambiguity=1.0: as in test_keypoint_noise_field_reaches_the_gt_features
    app.gui["start"].value, app.gui["noise"].value, app.gui["options"].value = ("gt", 4.0,
                                                                                "iters=2, accept_max_ambiguity=1.0")
    try:
        app._run_clicked()
        assert app.worker.join(60) and app.worker.error is None
        np.testing.assert_allclose(app.worker.result.T_query_ref_init, nearest_rigid(app.T_gt), atol=1e-12)
        assert app.run_spec(method="pnp").context.start == "pnp"
    finally:
        app.gui["start"].value, app.gui["noise"].value = "pnp", 0.0
    app._run_clicked()
    assert app.worker.join(60) and app.worker.error is None
    assert pose_errors_np(app.worker.result.T_query_ref_init, app.T_gt)[1] < 1e-4  # exact matches: PnP exact


def test_bad_input_is_refused(seq_path, tmp_path):
    with pytest.raises(ConfigError, match="ref and query"):
        ViewerApp(seq_path, history=Recorder(), port=0)
    with pytest.raises(ConfigError, match="unknown method"):
        ViewerApp(seq_path, method="nope", port=0)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not an npz")
    from nerfels.errors import DatasetError

    with pytest.raises(DatasetError, match="bad.npz"):
        ViewerApp(seq_path, history=bad, ref="0", query="1", port=0)


def test_nerfels_method_puts_spheres_at_the_recovered_poses(seq_path, tiny_model):
    opts = {"iters": 3, "n_select": 2, "inversion_iters": 3, "inversion_hypotheses": 2, "inversion_rays": 64,
            "inversion_coarse": 4, "bake_resolution": 8, "render_coarse": 4, "patch_size": 6,
            "inversion_crop_size": 12}
    with ViewerApp(seq_path, model=tiny_model, ref="0", query="2", method="nerfels", features="gt", options=opts,
                   port=0) as a:
        assert a.radius == pytest.approx(0.15)
        w = a.run()
        assert w.join(120) and w.error is None, w.error
        assert wait_shown(a)
        tl = a.timeline
        assert tl.inverted, "no Nerfel was inverted"
        n_inv = sum(1 for s in tl.steps if s.stage == "inversion")
        assert n_inv == 4 * len(tl.inverted) and len(tl) == n_inv + 4
        a.show_step(len(tl) - 1)
        for i in tl.inverted:
            h = a.nodes[f"/world/nerfels/{i}"]
            np.testing.assert_allclose(viser_to_pose(h.wxyz, h.position), tl.nerfel_final[i][1], atol=1e-6)
            assert h.visible
        # a refine strip has four panels (observed | rendered | planar | residual)
        i0 = tl.inverted[0]
        assert "planar" in a.gui[f"strip/{i0}"].label
        a.show_step(0)  # during the first inversion only that Nerfel is shown, at its best hypothesis
        assert [i for i in tl.inverted if a.nodes[f"/world/nerfels/{i}"].visible] == [tl.steps[0].nerfel]
        assert a.nodes["/world/hypotheses"].visible
        assert "tsne" in a.gui and a.gui["tsne"].image.std() > 5
        assert set(tl.nearest_code) == set(tl.inverted)


def test_the_viewer_sets_torch_threads_once_and_its_solves_run_with_them(seq_path):
    """``threads`` is set at the viewer's start, in the main thread; the solve's worker
    thread (which sets nothing) runs with that count."""
    import torch

    from nerfels.methods import MethodContext, PoseResult, register
    from nerfels.methods import _FACTORIES  # noqa: PLC2701 - to leave the registry as found

    class ThreadsProbe:
        """The ground-truth pose, with the torch thread count the estimate ran under."""

        def __init__(self, context: MethodContext):
            self.context = context

        def estimate(self, ref, query, observers=()):
            return PoseResult(status="ok", T_query_ref=relative_pose(ref.T_world_cam, query.T_world_cam),
                              extras={"threads": torch.get_num_threads(),
                                      "thread": threading.current_thread().name})

    register("test-threads-probe")(ThreadsProbe)
    before = torch.get_num_threads()
    try:
        with ViewerApp(seq_path, ref="0", query="1", method="test-threads-probe", features="gt", threads=2,
                       port=0) as a:
            assert torch.get_num_threads() == 2
            worker = a.run()
            assert worker.join(30) and worker.error is None
            assert worker.result.extras == {"threads": 2, "thread": "nerfels-solve"}
    finally:
        _FACTORIES.pop("test-threads-probe")
        torch.set_num_threads(before)
