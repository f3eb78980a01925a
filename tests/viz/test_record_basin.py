"""``nerfels basin --record``: the recording of a 2 x 2 grid (one start per cell) of planar
on a tiny synthetic pair passes ``rerun rrd verify``; its entity paths are the shared
scene, the map and one ``basin/t<i_t>_r<i_r>/k<k>/`` subtree per start and nothing else;
each start's camera is its ``basin.json`` start pose, its final camera and final errors
are its record's, its pose-error curve runs on ``refine_step`` and ends at the record's
errors; the map is ``basin_image`` of ``basin.json``; a bad ``--record`` is a one-line
error that writes nothing.  The starts' series are sent as columns at close
(``batch_scalars``): the same rows as logging each value as it comes."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from nerfels.cli import main
from nerfels.geometry.numpy_ops import invert_pose

from .helpers import tiny_sequence
from .test_rerun_sink import _inversion_events, read_rrd, verify

ITERS = 12
CELLS = ("t0_r0", "t0_r1", "t1_r0", "t1_r1")
SHARED = {"/__properties", "/world", "/world/points", "/world/ref", "/world/ref/image", "/world/ref/image/keypoints",
          "/world/query_gt", "/world/query_gt/image", "/world/query_gt/image/keypoints", "/world/query_start",
          "/world/query_start/image", "/basin/map"}


def static_values(path: Path) -> dict[str, dict]:
    """{static entity path: its static row's columns (component name -> first value)}."""
    out: dict[str, dict] = defaultdict(dict)
    for chunk in rr.chunk.RrdReader(path).stream():
        if chunk.is_static:
            (row,) = chunk.to_record_batch().to_pylist()
            out[chunk.entity_path].update({k: v[0] for k, v in row.items() if isinstance(v, list)})
    return dict(out)


def pose_of(columns: dict) -> np.ndarray:  # [4, 4] T_ref_cam of a static Transform3D row
    T = np.eye(4)
    T[:3, :3] = np.asarray(columns["Transform3D:mat3x3"], float).reshape(3, 3).T  # rerun stores it column major
    T[:3, 3] = columns["Transform3D:translation"]
    return T


@pytest.fixture(scope="module")
def basin(tmp_path_factory):
    seq = tiny_sequence(tmp_path_factory, "basinrec", width=160, height=120)
    out = seq.parent / "b"
    rc = main(["basin", str(seq), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt",
               "--option", "preset=paper", "--option", f"iters={ITERS}", "--grid", "2", "--per-cell", "1", "--max-t", "0.1", "--max-r", "4",
               "--no-progress", "--out", str(out), "--record", str(out / "basin.rrd")])
    assert rc == 0
    return seq, out, json.loads((out / "basin.json").read_text())


def test_basin_recording_verifies_and_holds_one_subtree_per_start(basin):
    _, out, doc = basin
    rrd = out / "basin.rrd"
    verify(rrd)
    static, rows = read_rrd(rrd)
    paths = static | {e for e, _ in rows}
    runs = {e.split("/")[2] + "/" + e.split("/")[3] for e in paths if e.startswith("/basin/t")}
    assert runs == {f"{c}/k0" for c in CELLS}  # one subtree per start of the 2 x 2 x 1 grid
    stray = {e for e in paths - SHARED if not any(e.startswith(f"/basin/{c}/k0/") or e == f"/basin/{c}/k0"
                                                      for c in CELLS)}
    assert stray == set()
    assert SHARED - {"/__properties"} <= static  # the shared scene and the map, once each
    world = {"world", "world/query_init", "world/query_init/image", "world/query_est", "world/query_est/image",
             "world/query_final", "world/query_final/image"}
    for c in CELLS:
        run = f"/basin/{c}/k0"
        own = {e[len(run) + 1:] for e in paths if e.startswith(run + "/")}
        # its cameras, its curves, its log: no patch images, no reprojection lines (the size of a real grid)
        assert {e for e in own if e.startswith("world")} == world, (run, own)
        assert all(e.startswith("plots/refine/") for e in own - world - {"log"}), (run, own)
        assert {"world/query_init", "world/query_init/image", "world/query_est/image", "world/query_final",
                "world/query_final/image"} <= {e[len(run) + 1:] for e in static if e.startswith(run + "/")}
        # the start and every iteration on the shared step timeline, every start from 0
        for e in ("world/query_est", "plots/refine/loss/total", "plots/refine/pose_error/t_err_m",
                  "plots/refine/pose_error/r_err_deg"):
            steps = [t for t, _ in rows[(f"{run}/{e}", "refine_step")]]
            assert steps == list(range(ITERS + 1)), (run, e, steps)
        assert [t for t, _ in rows[(f"{run}/log", "refine_step")]] == [0, ITERS]  # its start and end
    # the query image once (the shared ground-truth camera), not once per start
    images = {e for e, cols in static_values(rrd).items() if "Image:buffer" in cols}
    assert images == {"/world/ref/image", "/world/query_gt/image", "/basin/map"}


def test_basin_recording_holds_basin_json_starts_finals_and_errors(basin):
    _, out, doc = basin
    rrd = out / "basin.rrd"
    values = static_values(rrd)
    _, rows = read_rrd(rrd)
    assert len(doc["runs"]) == len(CELLS)
    np.testing.assert_allclose(pose_of(values["/world/query_start"]), invert_pose(np.array(doc["T_query_ref_start"])),
                               atol=1e-6)  # float32 in the file
    for record in doc["runs"]:
        run = "/basin/t{}_r{}/k{}".format(*record["cell"], record["k"])
        final = values[f"{run}/world/query_final"]
        for key in ("t_init_m", "r_init_deg", "t_err_m", "r_err_deg", "converged", "status", "seconds"):
            assert final[key] == record[key], (run, key)  # exactly basin.json's
        np.testing.assert_allclose(pose_of(final), invert_pose(np.array(record["T_query_ref"])), atol=1e-6)
        np.testing.assert_allclose(pose_of(values[f"{run}/world/query_init"]),
                                   invert_pose(np.array(record["T_query_ref_init"])), atol=1e-6)
        colour = values[f"{run}/world/query_final/image"]["Pinhole:color"]
        assert colour == (0x28DC5AFF if record["converged"] else 0xE63232FF)  # green / red, RGBA
        # planar returns the pose after its last step (returned="final"): the curve ends at the record
        for key in ("t_err_m", "r_err_deg"):
            last = rows[(f"{run}/plots/refine/pose_error/{key}", "refine_step")][-1][1]["Scalars:scalars"][0]
            assert last == pytest.approx(record[key], rel=1e-12, abs=1e-15), (run, key)
    assert {r["converged"] for r in doc["runs"]} == {True, False}  # both colours are checked


def test_basin_recording_map_is_the_heat_map_of_basin_json(basin):
    from nerfels.eval.basin import basin_image

    _, out, doc = basin
    image = static_values(out / "basin.rrd")["/basin/map"]
    expected = basin_image(doc)  # [560, 640, 3]
    assert (image["Image:format"]["width"], image["Image:format"]["height"]) == (640, 560)
    np.testing.assert_array_equal(np.asarray(image["Image:buffer"], np.uint8).reshape(expected.shape), expected)


@pytest.mark.parametrize("record,expected", [
    ("basin.txt", "--record must name a .rrd file, got"),
    ("missing/basin.rrd", "does not exist"),
])
def test_bad_record_is_a_one_line_error_and_writes_nothing(basin, tmp_path, capsys, record, expected):
    seq, _, _ = basin
    out = tmp_path / "b"
    rc = main(["basin", str(seq), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt",
               "--grid", "1", "--per-cell", "1", "--no-progress", "--out", str(out),
               "--record", str(tmp_path / record)])
    assert rc == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("nerfels basin: error:") and expected in err, err
    assert not out.exists() and not (tmp_path / record).exists()


def test_batched_series_hold_the_rows_logged_one_by_one(basin, tmp_path):
    """An LM + affine-brightness planar solve and two Nerfels' inversions replayed into a
    sink logging each value and one sending columns: every series has the same (step,
    value) rows on each timeline."""
    from nerfels.data.readers import open_sequence
    from nerfels.geometry.numpy_ops import relative_pose
    from nerfels.methods import MethodContext, get_method
    from nerfels.solve.events import Recorder
    from nerfels_viz.rerun_sink import RerunSink, replay

    seq = open_sequence(basin[0])
    ref, query = seq[0], seq[1]
    rec = Recorder()
    method = get_method("planar", MethodContext(features="gt", options={"iters": 6, "solver": "lm",
                                                                        "affine_brightness": True}))
    assert method.estimate(ref, query, observers=[rec]).status == "ok"
    events = [e for i in range(2) for e in _inversion_events(i)] + list(rec.events)
    series = []
    for batch in (False, True):
        out = tmp_path / f"batch-{batch}.rrd"
        with RerunSink(out, patches=False, batch_scalars=batch) as sink:
            sink.log_scene(ref, query, T_query_ref_gt=relative_pose(ref.T_world_cam, query.T_world_cam))
            replay(events, sink)
        verify(out)
        _, rows = read_rrd(out)
        series.append({key: [(t, r["Scalars:scalars"]) for t, r in v] for key, v in rows.items()
                       if "Scalars:scalars" in v[0][1]})
    logged, batched = series
    assert batched == logged
    timelines = {tl for _, tl in logged}
    assert timelines == {"refine_step", "inversion_step"}
    for e in ("/plots/refine/solver/log10_damping", "/plots/refine/brightness/gain/0", "/plots/inversion/1/total"):
        assert any(key[0] == e for key in logged), e


def test_basin_recording_says_converged_or_diverged_in_words(basin):
    """A start that ends "ok" far from the truth is logged as diverged, with its errors."""
    _, out, doc = basin
    logs = {}
    for c in rr.chunk.RrdReader(out / "basin.rrd").stream():
        if c.entity_path.endswith("/log"):
            logs.setdefault(c.entity_path, []).extend(str(x) for x in c.to_record_batch().column("TextLog:text")
                                                      .to_pylist())
    for record in doc["runs"]:
        run = "/basin/t{}_r{}/k{}/log".format(*record["cell"], record["k"])
        word = "converged" if record["converged"] else "diverged" if record["status"] == "ok" else "failed"
        line = next(x for x in logs[run] if "start cell" in x)
        assert f": {word} at {100 * record['t_err_m']:.2f} cm" in line and "solver status ok" in line, line


def test_basin_curves_wear_their_verdict_and_the_map_is_large(basin):
    """Each start's curves carry its legend and its verdict's colour (converged green,
    otherwise red, as its final camera), and the map gets most of its column."""
    from nerfels_viz.rerun_sink import CONVERGED_COLOURS, BasinSink

    _, out, doc = basin
    values = static_values(out / "basin.rrd")
    assert any(r["converged"] for r in doc["runs"]) and not all(r["converged"] for r in doc["runs"])
    for record in doc["runs"]:
        root = "/basin/t{}_r{}/k{}".format(*record["cell"], record["k"])
        for sub in ("pose_error/t_err_m", "pose_error/r_err_deg", "loss/total"):
            line = values[f"{root}/plots/refine/{sub}"]
            packed = line["SeriesLines:colors"]
            rgb = ((packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255)
            assert rgb == CONVERGED_COLOURS[bool(record["converged"])], (root, sub)
            assert line["SeriesLines:names"].startswith(f"t {100 * record['t_init_m']:.3g} cm")
    sink = BasinSink(out / "unused.rrd")
    try:
        right = sink.blueprint().root_container.contents[1]
        assert right.contents[0].name == "share converged" and right.row_shares[0] / sum(right.row_shares) >= 0.5
    finally:
        sink.abort()


def test_a_basin_around_the_truth_records_its_centre_as_the_start_not_pnp(basin, tmp_path):
    """``--start gt``: the grid's centre ``world/query_start`` is the truth (``basin.json``'s
    ``T_query_ref_start``, within float32 of ``T_query_ref_gt``), and no ``world/query_pnp``
    names it for PnP."""
    seq, _, _ = basin
    out = tmp_path / "g"
    rc = main(["basin", str(seq), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt",
               "--option", "preset=paper", "--option", "iters=2", "--grid", "1", "--per-cell", "1", "--max-t", "0.1",
               "--max-r", "4", "--start", "gt", "--no-progress", "--out", str(out), "--record", str(out / "basin.rrd")])
    assert rc == 0
    doc = json.loads((out / "basin.json").read_text())
    assert doc["start"] == "gt"
    np.testing.assert_allclose(doc["T_query_ref_start"], doc["T_query_ref_gt"], atol=1e-9)
    values = static_values(out / "basin.rrd")
    assert "/world/query_pnp" not in values
    np.testing.assert_allclose(pose_of(values["/world/query_start"]), invert_pose(np.array(doc["T_query_ref_gt"])),
                               atol=1e-6)
