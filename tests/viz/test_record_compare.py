"""``nerfels record --method A --method B``: a compare recording of two methods on a tiny
synthetic pair passes ``rerun rrd verify``, holds the shared scene once and each run's
entities under ``runs/<method>/`` (and nothing else) on the shared ``refine_step`` timeline (one row per
emitted step, the pose error each run's own), both runs start from the same pose, and
the blueprint puts them side by side; a repeated method is a one-line error."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from nerfels.cli import main

from .test_rerun_sink import verify

METHODS = ("planar", "colour")


def entities(path: Path) -> tuple[dict[str, int], dict[tuple[str, str], int]]:
    """({static entity: rows}, {(entity, timeline): rows}) of a recording."""
    static: dict[str, int] = defaultdict(int)
    timed: dict[tuple[str, str], int] = defaultdict(int)
    for chunk in rr.chunk.RrdReader(path).stream():
        n = chunk.to_record_batch().num_rows
        if chunk.is_static:
            static[chunk.entity_path] += n
        for tl in chunk.timeline_names:
            if tl != "log_time":
                timed[(chunk.entity_path, tl)] += n
    return dict(static), dict(timed)


@pytest.fixture(scope="module")
def compare(tmp_path_factory):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("cmp")
    write_synthetic_sequence(root / "seq", SynthConfig(frames=3, width=160, height=120), progress=False)
    out = root / "cmp.rrd"
    argv = ["record", str(root / "seq"), "--ref", "0", "--query", "1", "--features", "gt", "--option", "preset=paper", "--option", "iters=8",
            "--out", str(out)]
    for m in METHODS:
        argv += ["--method", m]
    assert main(argv) == 0
    return root, out


def test_compare_recording_verifies_and_holds_both_runs(compare, capsys):
    _, out = compare
    verify(out)
    static, timed = entities(out)
    for shared in ("/world/points", "/world/ref/image", "/world/query_gt", "/world/ref/image/keypoints"):
        assert static.get(shared) == 1, shared
    # every entity is the shared scene or one run's: nothing else at the top
    paths = set(static) | {e for e, _ in timed}
    shared = {"/__properties", "/world", "/world/points", "/world/ref", "/world/ref/image", "/world/ref/image/keypoints",
              "/world/query_gt", "/world/query_gt/image", "/world/query_gt/image/keypoints"}
    assert {e for e in paths - shared if not any(e.startswith(f"/runs/{m}/") for m in METHODS)} == set()
    assert {e.split("/")[2] for e in paths if e.startswith("/runs/")} == set(METHODS)
    assert not any(e.startswith("/world/query_est") or e.startswith("/plots") for e in static)  # only per run
    for m in METHODS:
        for e in ("world/query_init", "world/query_est/image", "world/query_est/image/keypoints"):
            assert static.get(f"/runs/{m}/{e}") == 1, (m, e)
        # 8 iterations: 9 steps (the start and every iteration) per run, on the shared timeline
        for e in ("world/query_est", "plots/refine/loss/total", "plots/refine/pose_error/t_err_m",
                  "nerfels/0/residual"):
            assert timed.get((f"/runs/{m}/{e}", "refine_step")) == 9, (m, e, timed.get((f"/runs/{m}/{e}", "refine_step")))
        assert timed.get((f"/runs/{m}/log", "refine_step")) == 2  # its start and end


def test_compare_runs_share_the_start_and_the_blueprint_puts_them_side_by_side(compare):
    """Both runs' StageStart pose (world/query_init) is one pose; the first column
    overlays both runs, then one column per run."""
    _, out = compare
    poses = {}
    for chunk in rr.chunk.RrdReader(out).stream():
        for m in METHODS:
            if chunk.is_static and chunk.entity_path == f"/runs/{m}/world/query_init":
                row = chunk.to_record_batch().to_pylist()[0]
                poses[m] = np.array([v for k, v in row.items() if "Translation3D" in k or "translation" in k][0],
                                    float).ravel()
    assert set(poses) == set(METHODS)
    np.testing.assert_array_equal(poses["planar"], poses["colour"])


def test_compare_sink_blueprint_columns(tmp_path):
    from nerfels_viz.rerun_sink import CompareSink

    sink = CompareSink(tmp_path / "x.rrd", list(METHODS))
    try:
        for m in METHODS:
            sink.run(m)._scalars("plots/refine/pose_error", {"t_err_m": 0.1})
        assert sink.run("planar").entity("plots/refine") == "runs/planar/plots/refine"
        bp = sink.blueprint()
        top = bp.root_container
        assert len(top.contents) == 1 + len(METHODS)
        assert [c.name for c in top.contents[1:]] == list(METHODS)  # a column per run, in order
        for m, col in zip(METHODS, top.contents[1:]):
            # labelled: a one-tab Tabs container named by the method, its plots titled with it
            assert type(col).__name__ == "Tabs" and len(col.contents) == 1 and col.contents[0].name == m
            grid = col.contents[0].contents[0]
            assert all(v.name.startswith(f"{m}: ") for v in grid.contents)
    finally:
        sink.abort()
    assert not (tmp_path / "x.rrd").exists()


def test_repeated_method_is_a_one_line_error(compare, capsys):
    root, _ = compare
    out = root / "dup.rrd"
    rc = main(["record", str(root / "seq"), "--ref", "0", "--query", "1", "--features", "gt",
               "--method", "planar", "--method", "planar", "--out", str(out)])
    assert rc == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "each method once" in err, err
    assert not out.exists()


def test_compare_recording_columns_have_height_and_runs_distinct_colours(compare):
    """Each run's column gives its plots most of the height (they were squeezed to
    their title bars by the patch rows), and the curves overlaid for all runs are drawn
    in each run's own colour, the viewer's Compare palette (distinct, none a camera's)."""
    from nerfels_viz.rerun_sink import COMPARE_PATCH_ROWS, RUN_COLOURS, CompareSink
    from nerfels_viz.viser_app.compare import RUN_COLOURS as VIEWER_COLOURS
    from nerfels_viz.viser_app.scene import COLOURS

    assert RUN_COLOURS == VIEWER_COLOURS and len(set(RUN_COLOURS)) == len(RUN_COLOURS)
    assert not set(RUN_COLOURS) & {tuple(c) for c in COLOURS.values()}
    _, out = compare
    colours = {}
    for chunk in rr.chunk.RrdReader(out).stream():
        if chunk.is_static and chunk.entity_path.endswith(("/plots/refine/loss/total", "/plots/refine/pose_error/t_err_m",
                                                            "/plots/refine/pose_error/r_err_deg")):
            row = chunk.to_record_batch().to_pylist()[0]
            packed = [v for k, v in row.items() if k.endswith("SeriesLines:colors")][0][0]
            colours[chunk.entity_path] = ((packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255)
    for j, m in enumerate(METHODS):
        for sub in ("loss/total", "pose_error/t_err_m", "pose_error/r_err_deg"):
            assert colours[f"/runs/{m}/plots/refine/{sub}"] == RUN_COLOURS[j], (m, sub)
    sink = CompareSink(Path(out).with_name("y.rrd"), list(METHODS))
    try:
        for m in METHODS:
            run = sink.run(m)
            run._scalars("plots/refine/pose_error", {"t_err_m": 0.1, "r_err_deg": 1.0})
            run._scalars("plots/refine/loss", {"total": 1.0})
            run.n_patches = 6
        for col in sink.blueprint().root_container.contents[1:]:
            column = col.contents[0]
            shares = list(column.row_shares)
            assert len(shares) == 1 + COMPARE_PATCH_ROWS
            assert shares[0] / sum(shares) >= 0.5, shares  # the plots get at least half the height
    finally:
        sink.abort()
