"""``nerfels_viz.rerun_sink`` and ``nerfels record``: recordings of a short planar solve
on a tiny synthetic pair pass ``rerun rrd verify`` and, read back with rerun's own
reader (``rerun.chunk.RrdReader``), hold the documented entities with one row per
emitted step on each timeline and the values the solver emitted, one plot subtree per
unit, each static entity once and the stage log on the step timelines; hand-made
inversion events fill the ``inversion_step`` timeline; the file is replaced atomically."""

from __future__ import annotations

import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from nerfels.cli import main
from nerfels.geometry.numpy_ops import invert_pose, pose_errors_np, relative_pose
from nerfels.methods import MethodContext, get_method
from nerfels.solve.events import PatchImages, Recorder, StageEnd, StageStart, StepState
from nerfels_viz.rerun_sink import RerunSink, depth_points, residual_colours

RERUN_CLI = Path(sys.executable).parent / "rerun"
ITERS = 12


def read_rrd(path: Path) -> tuple[set[str], dict[tuple[str, str], list]]:
    """(static entity paths, {(entity, timeline): [(step, record batch row dict), ...]})."""
    static: set[str] = set()
    rows: dict[tuple[str, str], list] = defaultdict(list)
    reader = rr.chunk.RrdReader(path)
    for chunk in reader.stream():
        if chunk.is_static:
            static.add(chunk.entity_path)
            continue
        batch = chunk.to_record_batch()
        if "log_time" in batch.schema.names:  # wall-clock ns: pyarrow cannot make datetimes of them
            batch = batch.drop_columns(["log_time"])
        batch = batch.to_pylist()
        for tl in chunk.timeline_names:
            if tl != "log_time":
                rows[(chunk.entity_path, tl)] += [(row[tl], row) for row in batch]
    for key in rows:
        rows[key].sort(key=lambda r: r[0])
    return static, rows


def static_rows(path: Path) -> dict[str, int]:
    """{static entity path: number of static rows logged to it} (1 when logged once)."""
    count: dict[str, int] = defaultdict(int)
    for chunk in rr.chunk.RrdReader(path).stream():
        if chunk.is_static:
            count[chunk.entity_path] += chunk.to_record_batch().num_rows
    return dict(count)


def texts(rows, timeline: str) -> list[tuple[int, str]]:
    """The ``/log`` entries on ``timeline`` as (time, text), in time order."""
    return [(t, row["TextLog:text"][0] if isinstance(row["TextLog:text"], list) else row["TextLog:text"])
            for t, row in rows[("/log", timeline)]]


def in_view(view, entity: str) -> bool:
    """Whether ``entity`` is in a blueprint view's contents (the ``+``/``-`` rules with
    ``$origin`` and ``/**`` that ``RerunSink.blueprint`` uses; a ``-`` rule wins)."""
    def match(rule: str) -> bool:
        rule = rule.replace("$origin", str(view.origin).rstrip("/"))
        return entity == rule[:-3] or entity.startswith(rule[:-2]) if rule.endswith("/**") else entity == rule

    rules = [r.split(" ", 1) for r in view.contents]
    return any(op == "+" and match(r) for op, r in rules) and not any(op == "-" and match(r) for op, r in rules)


def verify(path: Path) -> None:
    if not RERUN_CLI.exists():
        pytest.skip(f"the rerun CLI is not installed next to {sys.executable}")
    proc = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory) -> Path:
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("rr") / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=3, width=160, height=120), progress=False)
    return root


@pytest.fixture(scope="module")
def solved(seq_path, tmp_path_factory):
    """One planar solve with a Recorder and a RerunSink attached: (ref, query, T_gt,
    result, recorder, rrd, the sink's refine plot views)."""
    from nerfels.data.readers import open_sequence

    seq = open_sequence(seq_path)
    ref, query = seq[0], seq[1]
    T_gt = relative_pose(ref.T_world_cam, query.T_world_cam)
    method = get_method("planar", MethodContext(features="gt", options={"preset": "paper", "iters": ITERS}))
    rec = Recorder(wants={"patches"})
    out = tmp_path_factory.mktemp("rr_out") / "planar.rrd"
    matches = method.pnp.pipeline.match_pair(ref, query, np.random.default_rng(0))
    with RerunSink(out, recording_id="planar-test") as sink:
        sink.log_scene(ref, query, T_query_ref_gt=T_gt, matches=matches)
        res = method.estimate(ref, query, observers=[rec, sink])
    assert res.status == "ok", res.reason
    return ref, query, T_gt, res, rec, out, sink._refine_plots()


def test_residual_colours_use_the_fixed_range():
    res = np.zeros((1, 5, 3))
    res[0, 1] = 0.5  # +range: red
    res[0, 2] = -0.5  # -range: blue
    res[0, 3] = 1.0  # beyond the range: clipped to red
    res[0, 4] = 0.25  # half the range: pink
    mask = np.ones((1, 5), bool)
    out = residual_colours(res, mask, 0.5)
    np.testing.assert_array_equal(out[0], [[255, 255, 255], [255, 0, 0], [0, 0, 255], [255, 0, 0], [255, 128, 128]])
    mask[0, 0] = False
    assert residual_colours(res, mask, 0.5)[0, 0].tolist() == [96, 96, 96]
    # the range, not the data, fixes the colours: scaling the data changes them
    assert residual_colours(res * 0.5, np.ones((1, 5), bool), 0.5)[0, 1].tolist() == [255, 128, 128]
    with pytest.raises(ValueError, match="range"):
        residual_colours(res, mask, 0.0)


def test_depth_points_reproject_to_their_pixels():
    from nerfels.data.frame import Frame

    H, W = 30, 40
    K = np.array([[50.0, 0, 19.5], [0, 55.0, 14.5], [0, 0, 1]])
    v, u = np.mgrid[0:H, 0:W]
    depth = (1.0 + 0.01 * u + 0.02 * v).astype(np.float32)
    depth[0, 0] = 0  # invalid
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0] = u
    frame = Frame(name="f", rgb=rgb, depth=depth, K=K, T_world_cam=np.eye(4))
    pts, cols = depth_points(frame, max_points=300)
    assert 0 < len(pts) <= 300 and len(cols) == len(pts)
    p = pts @ K.T
    uv = p[:, :2] / p[:, 2:]
    np.testing.assert_allclose(uv, np.round(uv), atol=1e-9)  # every point lands on a pixel centre
    ui, vi = np.round(uv).astype(int).T
    np.testing.assert_allclose(pts[:, 2], depth[vi, ui], rtol=1e-6)
    np.testing.assert_array_equal(cols[:, 0], ui)
    assert not ((ui == 0) & (vi == 0)).any()


def test_recording_of_a_planar_solve(solved):
    ref, query, T_gt, res, rec, out, _ = solved
    verify(out)
    reader = rr.chunk.RrdReader(out)
    assert [r.recording_id for r in reader.recordings()] == ["planar-test"]
    assert len(reader.blueprints()) == 1  # the blueprint travels with the recording
    assert rr.get_global_data_recording() is None  # the sink never touched rerun's global stream
    static, rows = read_rrd(out)
    for path in ("/world", "/world/points", "/world/ref", "/world/ref/image", "/world/query_gt",
                 "/world/query_gt/image", "/world/query_init", "/world/query_est/image",
                 "/world/ref/image/keypoints", "/world/query_est/image/keypoints"):
        assert path in static, path
    steps = rec.steps("refine")
    n = len(steps)
    assert n == ITERS + 1
    P = steps[0].patches.mask.shape[0]
    timed = [f"/plots/refine/loss/{t}" for t in ("total", "reprojection", "photometric", "lambda_photometric")]
    timed += ["/plots/refine/lr"] + [f"/plots/refine/patch/{p}" for p in range(P)]
    timed += [f"/plots/refine/pose_error/{t}" for t in ("t_err_m", "r_err_deg")]
    timed += [f"/plots/refine/reprojection_px/{t}" for t in ("mean", "median", "max")]
    timed += ["/world/query_est", "/world/query_est/image/reprojection"]
    timed += [f"/nerfels/{p}/{k}" for p in range(P) for k in ("observed", "rendered", "residual", "mask")]
    for path in timed:
        got = [s for s, _ in rows[(path, "refine_step")]]
        assert got == [s.step for s in steps], path  # one row per emitted step
    assert not any(tl == "inversion_step" for _, tl in rows)
    # the old flat layout is gone: every refine series sits in its quantity's subtree
    assert not any(e.count("/") == 3 and e.startswith("/plots/refine/") and e != "/plots/refine/lr"
                   for e, _ in rows), sorted(e for e, _ in rows if e.startswith("/plots/refine/"))
    # values: the losses as emitted, the pose error of each step's pose, the final camera
    def series(path):
        return np.array([row["Scalars:scalars"][0] for _, row in rows[(path, "refine_step")]])

    np.testing.assert_allclose(series("/plots/refine/loss/total"), rec.history("refine", "total"), rtol=1e-12)
    lam = next(e for e in rec.events if isinstance(e, StageStart)).config["joint"]["lambda_photo"]
    assert lam > 0
    photo = rec.history("refine", "photometric")
    np.testing.assert_allclose(series("/plots/refine/loss/lambda_photometric"), lam * photo, rtol=1e-12)
    # with the reprojection term on, total = reprojection + lambda x photometric
    np.testing.assert_allclose(series("/plots/refine/loss/reprojection") + lam * photo,
                               series("/plots/refine/loss/total"), rtol=1e-9)
    np.testing.assert_allclose(series("/plots/refine/lr"), [s.lr for s in steps], rtol=1e-12)
    for name, fn in (("mean", np.mean), ("median", np.median), ("max", np.max)):
        np.testing.assert_allclose(series(f"/plots/refine/reprojection_px/{name}"),
                                   [fn(s.reprojection_px) for s in steps], rtol=1e-12, err_msg=name)
    r_err = [row["Scalars:scalars"][0] for _, row in rows[("/plots/refine/pose_error/r_err_deg", "refine_step")]]
    np.testing.assert_allclose(r_err, [pose_errors_np(s.T_query_ref, T_gt)[1] for s in steps], rtol=1e-9)
    last = rows[("/world/query_est", "refine_step")][-1][1]
    np.testing.assert_allclose(last["Transform3D:translation"][0], invert_pose(res.T_query_ref)[:3, 3], atol=1e-9)
    patch0 = [row["Scalars:scalars"][0] for _, row in rows[("/plots/refine/patch/0", "refine_step")]]
    np.testing.assert_allclose(patch0, [s.patch_losses[0] for s in steps], rtol=1e-12)
    img = rows[("/nerfels/0/observed", "refine_step")][-1][1]
    h, w = steps[-1].patches.mask.shape[1:]
    expect = np.round(255 * np.clip(steps[-1].patches.observed[0], 0, 1)).astype(np.uint8)
    np.testing.assert_array_equal(np.array(img["Image:buffer"][0], np.uint8).reshape(h, w, 3), expect)
    # residuals: the fixed range at every step (sink default 0.25), never the step's own extremes
    for (_, row), s in zip(rows[("/nerfels/0/residual", "refine_step")], steps):
        got = np.array(row["Image:buffer"][0], np.uint8).reshape(h, w, 3)
        np.testing.assert_array_equal(got, residual_colours(s.patches.residual[0], s.patches.mask[0], 0.25))
    # the stage log: refine's start at its first step, its end at its last, on refine_step
    log = texts(rows, "refine_step")
    assert [t for t, _ in log] == [steps[0].step, steps[-1].step], log
    assert log[0][1].startswith("refine start:") and log[1][1].startswith("refine end after")
    # static data once each: one static row per entity, the legend names among them
    counts = static_rows(out)
    assert {e: c for e, c in counts.items() if c != 1} == {}
    legend = {c.entity_path: c.to_record_batch().to_pylist()[0] for c in reader.stream()
              if c.is_static and c.entity_path.startswith("/plots/")}
    assert legend["/plots/refine/loss/lambda_photometric"]["SeriesLines:names"] == ["lambda x photometric"]
    assert legend["/plots/refine/pose_error/t_err_m"]["SeriesLines:names"] == ["t error (m)"]
    assert legend["/plots/refine/patch/0"]["SeriesLines:names"] == ["patch 0"]  # planar: no Nerfels


def test_blueprint_gives_each_unit_its_own_plot(solved):
    """Every refine series is in exactly one of the blueprint's refine plots, the raw
    photometric error beside the per-patch errors (same unit), not beside the px^2 terms."""
    *_, out, views = solved
    _, rows = read_rrd(out)
    by_name = {v.name: v for v in views}
    assert sorted(by_name) == sorted(["loss terms", "photometric per patch", "reprojection px", "t error (m)",
                                      "R error (deg)", "learning rate", "costs after weighting"])
    plotted = sorted({e for e, tl in rows if tl == "refine_step" and e.startswith("/plots/refine/")})
    assert len(plotted) > 10
    for e in plotted:
        homes = [v.name for v in views if in_view(v, e)]
        assert len(homes) == 1, (e, homes)
    assert in_view(by_name["photometric per patch"], "/plots/refine/loss/photometric")
    assert [e for e in plotted if in_view(by_name["loss terms"], e)] == [
        "/plots/refine/loss/lambda_photometric", "/plots/refine/loss/reprojection", "/plots/refine/loss/total"]


def test_cli_record_and_history_replay(seq_path, solved, tmp_path, capsys):
    out = tmp_path / "cli.rrd"
    assert main(["record", str(seq_path), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt",
                 "--option", "preset=paper", "--option", f"iters={ITERS}", "--out", str(out)]) == 0
    assert f"refine {ITERS + 1}" in capsys.readouterr().out
    verify(out)
    static, rows = read_rrd(out)
    assert {"/world/query_gt", "/world/ref/image/keypoints"} <= static
    assert len(rows[("/plots/refine/loss/total", "refine_step")]) == ITERS + 1
    assert len(rows[("/world/query_est/image/reprojection", "refine_step")]) == ITERS + 1
    # a saved history replays into the same timeline, with the scene when the pair is given
    *_, rec, _, _ = solved
    hist = tmp_path / "run.npz"
    rec.save(hist)
    for extra, has_scene in (([], False), ([str(seq_path), "--ref", "0", "--query", "1"], True)):
        conv = tmp_path / f"hist{int(has_scene)}.rrd"
        assert main(["record", *extra, "--history", str(hist), "--out", str(conv)]) == 0
        assert f"refine {ITERS + 1}" in capsys.readouterr().out
        verify(conv)
        static, rows = read_rrd(conv)
        assert ("/world/points" in static) == has_scene and "/world/query_init" in static
        total = [row["Scalars:scalars"][0] for _, row in rows[("/plots/refine/loss/total", "refine_step")]]
        np.testing.assert_allclose(total, rec.history("refine", "total"), rtol=1e-12)
        assert len(rows[("/nerfels/0/residual", "refine_step")]) == ITERS + 1
        assert [t for t, _ in texts(rows, "refine_step")] == [0, ITERS]
        assert {e: c for e, c in static_rows(conv).items() if c != 1} == {}


def _inversion_events(nerfel: int, H: int = 3, steps: int = 4, S: int = 6):
    rng = np.random.default_rng(nerfel)
    T0 = np.tile(np.eye(4), (H, 1, 1))
    T0[:, :3, 3] = [0.1 * nerfel, 0.0, 2.0]
    yield StageStart(stage="inversion", nerfel=nerfel, config={}, T_query_ref=T0, info={"n_hypotheses": H})
    for k in range(steps):
        per = rng.uniform(0.1, 1.0, H)
        obs = rng.uniform(0, 1, (H, S, S, 3))
        ren = rng.uniform(0, 1, (H, S, S, 3))
        uv = np.zeros((H, S, S, 2))
        patches = PatchImages(uv=uv, rendered=ren, observed=obs, residual=ren - obs, mask=np.ones((H, S, S), bool))
        yield StepState(stage="inversion", step=k, nerfel=nerfel, T_query_ref=T0, losses={"total": float(per.min()),
                        "photometric": 0.5}, lr=0.01, patch_losses=per, patch_counts=np.full(H, S * S),
                        patches=patches)
    yield StageEnd(stage="inversion", nerfel=nerfel, result={"status": "ok"}, T_query_ref=T0[0], seconds=0.1)


def test_inversion_events_fill_the_inversion_timeline(tmp_path):
    out = tmp_path / "inv.rrd"
    events = [e for i in range(2) for e in _inversion_events(i)]
    with RerunSink(out) as sink:
        for e in events:
            sink.on_event(e)
    verify(out)
    static, rows = read_rrd(out)
    for i in range(2):
        assert f"/world/nerfels/{i}" in static
        for path in (f"/plots/inversion/{i}/total", f"/plots/inversion/{i}/hypothesis/2",
                     f"/world/nerfels/{i}/hypotheses", f"/nerfels/{i}/inversion/residual"):
            assert [s for s, _ in rows[(path, "inversion_step")]] == [0, 1, 2, 3], path
        # the crop shown is the best hypothesis' one
        steps = [e for e in events if isinstance(e, StepState) and e.nerfel == i]
        for (_, row), s in zip(rows[(f"/nerfels/{i}/inversion/observed", "inversion_step")], steps):
            best = int(np.argmin(s.patch_losses))
            expect = np.round(255 * s.patches.observed[best]).astype(np.uint8)
            np.testing.assert_array_equal(np.array(row["Image:buffer"][0], np.uint8).reshape(6, 6, 3), expect)
    assert not any(tl == "refine_step" for _, tl in rows)
    # each inversion's start at its step 0, its end at its last step (3), on inversion_step
    log = texts(rows, "inversion_step")
    assert sorted(log) == sorted([(0, f"inversion (Nerfel {i}) start: {{'n_hypotheses': 3}}") for i in range(2)]
                                 + [(3, f"inversion (Nerfel {i}) end after 0.10 s: ok") for i in range(2)])
    assert {e: c for e, c in static_rows(out).items() if c != 1} == {}


def test_stage_log_without_steps_and_a_repeated_inversion(tmp_path):
    """A stage that emits no step logs its start and end at step 0 (a fallback as a
    warning); a Nerfel inverted twice keeps the sphere of its first inversion, logged once."""
    out = tmp_path / "edge.rrd"
    T = np.eye(4)
    with RerunSink(out) as sink:
        sink.on_event(StageStart(stage="refine", config={"joint": {"lambda_photo": 10.0}}, T_query_ref=T))
        sink.on_event(StageEnd(stage="refine", result={"status": "fallback", "message": "no points"},
                               T_query_ref=T, seconds=0.5))
        for _ in range(2):
            for e in _inversion_events(0):
                sink.on_event(e)
    assert sink.lambda_photo == {"refine": 10.0}
    static, rows = read_rrd(out)
    assert [(t, row["TextLog:text"][0], row["TextLog:level"][0]) for t, row in rows[("/log", "refine_step")]] == [
        (0, "refine start: {}", "INFO"), (0, "refine end after 0.50 s: fallback no points", "WARN")]
    assert len(rows[("/log", "inversion_step")]) == 4  # two starts, two ends
    assert static_rows(out)["/world/nerfels/0"] == 1
    assert "/world/query_init" in static


def test_failed_run_leaves_the_old_recording(tmp_path):
    out = tmp_path / "keep.rrd"
    out.write_bytes(b"a good recording")
    with pytest.raises(RuntimeError, match="boom"):
        with RerunSink(out, overwrite=True) as sink:  # a replacement asked for (without: kept, test_library_outputs)
            sink.on_event(next(_inversion_events(0)))
            raise RuntimeError("boom")
    assert out.read_bytes() == b"a good recording"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.rrd"]  # no temporary file left behind
    with RerunSink(out, overwrite=True):  # a run that logs nothing still completes
        pass
    assert out.read_bytes() != b"a good recording"
    verify(out)  # a complete run replaces it


def test_cli_errors_name_the_problem(seq_path, tmp_path, capsys):
    assert main(["record", "--out", str(tmp_path / "x.rrd")]) == 1
    assert "--history" in capsys.readouterr().err
    assert main(["record", str(seq_path), "--ref", "0", "--query", "1", "--out", str(tmp_path / "x.txt")]) == 1
    assert ".rrd" in capsys.readouterr().err
    assert main(["record", str(seq_path), "--ref", "0", "--query", "1", "--out", str(tmp_path / "no" / "x.rrd")]) == 1
    assert "does not exist" in capsys.readouterr().err
    assert main(["record", str(seq_path), "--ref", "0", "--query", "nope", "--method", "planar", "--features", "gt",
                 "--out", str(tmp_path / "x.rrd")]) == 1
    assert "frame 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists()
    with pytest.raises(ValueError, match="residual_range"):
        RerunSink(tmp_path / "y.rrd", residual_range=0)


def test_cli_record_nerfels_method(tmp_path_factory, capsys):
    """The nerfels method end to end: one inversion per Nerfel on ``inversion_step``, the
    spheres at the model's radius, the refine patches under the Nerfels' own indices, the
    model's t-SNE with the recovered Nerfels at training codes."""
    import shutil

    import torch

    from nerfels.train import load_model

    from ..methods.conftest import make_nerfels_scene

    scene = make_nerfels_scene(tmp_path_factory.getbasetemp())  # shared with tests/methods and tests/cli
    work = tmp_path_factory.mktemp("rr_nerfels")
    out, model = work / "nerfels.rrd", work / "model.pt"
    shutil.copy(scene.model, model)  # the t-SNE goes next to a copy: the shared scene stays as it was
    n_codes = len(load_model(model).codes)
    xy = np.stack([np.arange(n_codes, dtype=np.float64), np.arange(n_codes) ** 2.0], -1)
    np.save(work / "model.tsne.npy", xy)
    before = torch.get_num_threads()
    try:
        assert main(["record", str(scene.seq), "--ref", "0", "--query", "1", "--model", str(model),
                     "--features", "gt", "--keypoint-noise", "1", "--option", "preset=paper", "--option", "iters=6",
                     "--option", "inversion_iters=4", "--option", "inversion_hypotheses=2", "--option", "patch_size=8", "--out", str(out)]) == 0
    finally:
        torch.set_num_threads(before)
    printed = capsys.readouterr().out
    assert "refine 7" in printed and "codes/tsne from" in printed
    verify(out)
    static, rows = read_rrd(out)
    inverted = sorted({int(e.split("/")[3]) for e, tl in rows if e.startswith("/plots/inversion/")})
    assert inverted
    radius = float(load_model(scene.model).radius)
    reader = rr.chunk.RrdReader(out)
    spheres = {c.entity_path: c.to_record_batch().to_pylist()[0] for c in reader.stream()
               if c.is_static and c.entity_path.startswith("/world/nerfels/")}
    for i in inverted:
        assert [s for s, _ in rows[(f"/plots/inversion/{i}/total", "inversion_step")]] == [0, 1, 2, 3, 4]
        assert len(rows[(f"/nerfels/{i}/inversion/rendered", "inversion_step")]) == 5
        assert len(rows[(f"/nerfels/{i}/rendered", "refine_step")]) == 7  # patch p is inverted Nerfel p
        np.testing.assert_allclose(spheres[f"/world/nerfels/{i}"]["Ellipsoids3D:half_sizes"][0], [radius] * 3,
                                   rtol=1e-6)
    for path in ("/world/ref/image/keypoints", "/world/query_est/image/keypoints"):
        assert path in static, path
    assert len(rows[("/world/query_est/image/reprojection", "refine_step")]) == 7
    tsne = {c.entity_path: c.to_record_batch().to_pylist()[0] for c in reader.stream()
            if c.is_static and c.entity_path.startswith("/codes/")}
    np.testing.assert_allclose(tsne["/codes/tsne"]["Points2D:positions"], xy, rtol=1e-6)
    recovered = np.array(tsne["/codes/tsne/recovered"]["Points2D:positions"])
    assert len(recovered) == len(inverted)
    for p in recovered:  # each at one training code's coordinates
        assert np.isclose(xy, p, rtol=1e-6).all(-1).any()


def test_solve_record_writes_a_verified_recording(seq_path, tmp_path, capsys):
    """``nerfels solve --record`` attaches the sink beside the Recorder: both see every step."""
    rrd, hist = tmp_path / "solve.rrd", tmp_path / "solve.npz"
    assert main(["solve", str(seq_path), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt",
                 "--option", "preset=paper", "--option", f"iters={ITERS}", "--record", str(rrd), "--save-history", str(hist), "--json"]) == 0
    capsys.readouterr()
    verify(rrd)
    static, rows = read_rrd(rrd)
    assert {"/world/points", "/world/query_gt", "/world/query_est/image"} <= static
    n_steps = len(Recorder.load(hist).steps("refine"))
    assert n_steps == ITERS + 1
    assert len(rows[("/world/query_est", "refine_step")]) == n_steps


def test_recording_holds_the_solvers_own_state(seq_path, tmp_path):
    """An LM solve with the noise model and affine brightness: the recording holds, per
    refine step, the costs after the weighting, log10 of the damping, whether the step
    that led there was accepted (none at step 0) and each patch's gain and bias, equal
    to the emitted events, each series in one blueprint plot of its own."""
    from nerfels.data.readers import open_sequence

    seq = open_sequence(seq_path)
    ref, query = seq[0], seq[1]
    opts = {"preset": "noise", "affine_brightness": True, "lambda_photo": 1.0, "iters": 8, "lm_damping": 1e-6}
    method = get_method("planar", MethodContext(features="gt", keypoint_noise_px=2.0, options=opts))
    rec = Recorder()
    out = tmp_path / "lm.rrd"
    with RerunSink(out) as sink:
        res = method.estimate(ref, query, observers=[rec, sink])
        views = sink._refine_plots()
    assert res.status == "ok", res.reason
    verify(out)
    _, rows = read_rrd(out)
    steps = rec.steps("refine")
    assert len(steps) >= 3 and all(s.accepted is not None for s in steps[1:])

    def series(path):
        got = rows[(path, "refine_step")]
        return [t for t, _ in got], np.array([row["Scalars:scalars"][0] for _, row in got])

    for term in ("reprojection", "photometric"):
        t, v = series(f"/plots/refine/cost/{term}")
        assert t == [s.step for s in steps]
        np.testing.assert_array_equal(v, [s.costs[term] for s in steps])
    t, v = series("/plots/refine/solver/log10_damping")
    np.testing.assert_allclose(v, np.log10([s.damping for s in steps]), rtol=1e-15)
    t, v = series("/plots/refine/solver/accepted")
    assert t == [s.step for s in steps[1:]]
    np.testing.assert_array_equal(v, [float(s.accepted) for s in steps[1:]])
    P = len(steps[0].brightness)
    for p in range(P):
        for j, kind in enumerate(("gain", "bias")):
            _, v = series(f"/plots/refine/brightness/{kind}/{p}")
            np.testing.assert_array_equal(v, [s.brightness[p, j] for s in steps])
    names = [v.name for v in views]
    for name in ("costs after weighting", "LM damping (log10)", "LM step accepted", "brightness gain per patch",
                 "brightness bias per patch"):
        assert name in names, name
    for e in {e for e, tl in rows if tl == "refine_step" and e.startswith("/plots/refine/")}:
        assert len([v.name for v in views if in_view(v, e)]) == 1, e


def test_recording_holds_the_shared_brightness(seq_path, tmp_path):
    """``brightness=frame-rgb``: per refine step the frame's gain and bias of each channel,
    equal to the emitted events, in the blueprint's two shared-brightness plots; no
    per-patch series."""
    from nerfels.data.readers import open_sequence

    seq = open_sequence(seq_path)
    opts = {"preset": "noise", "brightness": "frame-rgb", "lambda_photo": 1.0, "iters": 4, "lm_damping": 1e-6}
    method = get_method("planar", MethodContext(features="gt", keypoint_noise_px=2.0, options=opts))
    rec = Recorder()
    out = tmp_path / "wb.rrd"
    with RerunSink(out) as sink:
        res = method.estimate(seq[0], seq[1], observers=[rec, sink])
        views = sink._refine_plots()
    assert res.status == "ok", res.reason
    verify(out)
    _, rows = read_rrd(out)
    steps = rec.steps("refine")
    assert steps and all(s.frame_brightness.shape == (3, 2) and s.brightness is None for s in steps)
    for c, name in enumerate(("R", "G", "B")):
        for j, kind in enumerate(("gain", "bias")):
            got = rows[(f"/plots/refine/frame_brightness/{kind}/{name}", "refine_step")]
            np.testing.assert_array_equal([row["Scalars:scalars"][0] for _, row in got],
                                          [s.frame_brightness[c, j] for s in steps])
    names = [v.name for v in views]
    assert "shared brightness gain" in names and "brightness gain per patch" not in names
    assert not any(e.startswith("/plots/refine/brightness/") for e, _ in rows)
