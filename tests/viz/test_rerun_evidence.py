"""The recording's evidence (``RerunSink`` with ``PnPMatches`` / ``Selection``): the
matches on both images by class, the selection grid and the chosen keypoints, each
inlier's residual line per refine step at its projection, and PnP's counts in the log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from nerfels.geometry.numpy_ops import relative_pose
from nerfels.methods import MethodContext, get_method
from nerfels.solve.events import PnPMatches, Recorder
from nerfels_viz.rerun_sink import RerunSink
from tests.viz.test_rerun_sink import read_rrd

ITERS = 4


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    from nerfels.data import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("rr_ev")
    seq = open_sequence(write_synthetic_sequence(root / "seq", SynthConfig(frames=3, width=160, height=120),
                                                 progress=False))
    ref, query = seq[0], seq[1]
    T_gt = relative_pose(ref.T_world_cam, query.T_world_cam)
    method = get_method("planar", MethodContext(features="gt", keypoint_noise_px=1.0,
                                                options={"iters": ITERS, "n_select": 4}))
    rec = Recorder(wants={"matches"})
    out = root / "planar.rrd"
    with RerunSink(out, patches=False) as sink:
        sink.log_scene(ref, query, T_query_ref_gt=T_gt)
        res = method.estimate(ref, query, observers=[rec, sink])
    assert res.status == "ok"
    return rec, res, out


def _static_points(path: Path) -> dict[str, np.ndarray]:
    out = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        if chunk.is_static and "/evidence/" in chunk.entity_path:
            row = chunk.to_record_batch().to_pylist()[0]
            for key in ("Points2D:positions", "LineStrips2D:strips"):
                if row.get(key) is not None:
                    out[chunk.entity_path] = row[key]
    return out


def test_matches_grid_and_chosen_keypoints_are_static_entities(recorded):
    rec, res, out = recorded
    m = next(e for e in rec.events if isinstance(e, PnPMatches))
    pts = _static_points(out)
    for cam, xy in (("/world/ref/image", m.xy_ref), ("/world/query_est/image", m.xy_query)):
        np.testing.assert_allclose(np.array(pts[f"{cam}/evidence/inliers"]), xy[m.inliers] + 0.5, atol=1e-4)
        assert len(pts[f"{cam}/evidence/outliers"]) == int((m.valid & ~m.inliers).sum())
    assert len(pts["/world/ref/image/evidence/grid"]) == 7 + 5  # the 8 x 6 grid's inner borders
    np.testing.assert_allclose(np.array(pts["/world/ref/image/evidence/chosen"]), res.extras["selected"] + 0.5,
                               atol=1e-4)
    logs = []
    for c in rr.chunk.RrdReader(out).stream():
        if c.entity_path == "/log":
            b = c.to_record_batch()
            logs += [str(x) for x in b.column("TextLog:text").to_pylist()]
    assert any(f"pnp: {res.n_matches} matches" in x and f"{res.n_inliers} inliers" in x for x in logs), logs


def test_each_inliers_residual_line_per_refine_step(recorded):
    rec, res, out = recorded
    m = next(e for e in rec.events if isinstance(e, PnPMatches))
    _, rows = read_rrd(out)
    lines = rows[("/world/query_est/image/evidence/residuals", "refine_step")]
    steps = rec.steps("refine")
    assert [s for s, _ in lines] == [s.step for s in steps]
    X, xy = m.points_ref[m.inliers], m.xy_query[m.inliers]
    for (_, row), s in zip(lines, steps):
        strips = np.array(row["LineStrips2D:strips"])  # [N, 2, 2]
        p = (X @ s.T_query_ref[:3, :3].T + s.T_query_ref[:3, 3]) @ m.K_query.T
        np.testing.assert_allclose(strips[:, 0], xy + 0.5, atol=1e-4)  # from the observed keypoint
        np.testing.assert_allclose(strips[:, 1], p[:, :2] / p[:, 2:] + 0.5, atol=1e-4)  # to its projection
