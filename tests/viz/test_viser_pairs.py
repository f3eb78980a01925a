"""The viser app's first screen and pair list (``trajectory``, ``panels.pairs``): the
trajectory has one frustum per frame at the dataset's pose, seen from the shown pair's
reference; a click on two cameras (through the frustums' own click callbacks) shows
that pair; the pairs searched in the background are ``search_pairs``' with its
defaults; the list always selects the shown pair (the demo showed the CSV's first row
while another pair was loaded)."""

from __future__ import annotations

import time

import numpy as np
import pytest
import viser

from nerfels.data.pairs import PairRecord, search_pairs, write_pairs_csv
from nerfels.geometry.numpy_ops import invert_pose, relative_pose
from nerfels_viz.viser_app import ViewerApp
from nerfels_viz.viser_app.panels.pairs import NO_PAIR, PairsPanel, pair_label
from nerfels_viz.viser_app.scene import viser_to_pose
from nerfels_viz.viser_app.trajectory import MAX_POINTS, ROOT, trajectory_points

from tests.viz.helpers import tiny_sequence

W, H = 96, 72


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory):
    return tiny_sequence(tmp_path_factory, "viser-pairs", frames=5, width=W, height=H)


def _panel(app) -> PairsPanel:
    return next(p for p in app.panels if isinstance(p, PairsPanel))


def _click(handle) -> None:
    """A click on a scene node, through the callbacks viser would call for it."""
    event = viser.SceneNodePointerEvent(client=None, client_id=0, event="click", target=handle,
                                        ray_origin=(0.0, 0.0, 0.0), ray_direction=(0.0, 0.0, 1.0),
                                        screen_pos=(0.5, 0.5), instance_index=None, modifier=None)
    callbacks = [entry.callback for entry in handle._impl.click_cb]
    assert callbacks, "the node has no click callback"
    for cb in callbacks:
        cb(event)


def _wait_found(panel, timeout=60.0):
    deadline = time.time() + timeout
    while panel.found is None and time.time() < deadline:
        time.sleep(0.05)
    assert panel.found is not None, "the background pair search did not end"


def test_the_first_screen_is_the_trajectory_and_two_clicks_make_a_pair(seq_path):
    from nerfels.data import open_sequence

    seq = open_sequence(seq_path)
    with ViewerApp(seq_path, method="pnp", port=0) as app:
        panel = _panel(app)
        traj = panel.trajectory
        assert app.pair is None and app.gui["pair"].value == NO_PAIR
        # one frustum per frame at its T_world_cam, under /trajectory, which is the first frame's view
        assert sorted(traj.cameras) == list(range(len(seq)))
        for i, h in traj.cameras.items():
            assert h.name == f"{ROOT}/cam/{i}" and isinstance(h, viser.CameraFrustumHandle)
            np.testing.assert_allclose(viser_to_pose(h.wxyz, h.position), seq.poses[i], atol=1e-6)
        np.testing.assert_allclose(traj.T_anchor_world(), invert_pose(seq.poses[0]), atol=1e-6)
        pts, cols, used = trajectory_points(seq)
        # viser sends points as float16: equal to that precision
        np.testing.assert_allclose(traj.nodes[f"{ROOT}/points"].points, pts, rtol=1e-3, atol=1e-4)
        assert used == list(range(len(seq))) and 100 < len(pts) <= MAX_POINTS
        # the points lie where the frames' depth puts them: frame 0's first point, back-projected by hand
        f0 = seq[0]
        v, u = np.argwhere(f0.depth > 0)[0]
        z = float(f0.depth[v, u])
        X = seq.poses[0] @ np.array([(u - f0.K[0, 2]) * z / f0.K[0, 0], (v - f0.K[1, 2]) * z / f0.K[1, 1], z, 1.0])
        assert np.abs(pts - X[:3]).sum(1).min() < 1e-9

        # reference, then query: a pair, its ground truth from the poses, the list showing it
        _click(traj.cameras[3])
        assert traj.picked == 3 and app.pair is None and "frame-000003" in app.gui["pairs_status"].content
        _click(traj.cameras[1])
        assert (app.ref.name, app.query.name) == ("frame-000003", "frame-000001")
        assert (app.gui["ref"].value, app.gui["query"].value) == ("frame-000003", "frame-000001")
        np.testing.assert_allclose(app.T_gt, relative_pose(seq.poses[3], seq.poses[1]), atol=1e-12)
        assert app.gui["pair"].value == pair_label("frame-000003", "frame-000001") == app.gui["pair"].options[0]
        assert traj.picked is None
        np.testing.assert_allclose(traj.T_anchor_world(), invert_pose(seq.poses[3]), atol=1e-6)
        # a click on the picked camera drops it
        _click(traj.cameras[2])
        _click(traj.cameras[2])
        assert traj.picked is None and app.ref.name == "frame-000003"
        # pairs shown by name follow too
        app.set_pair("frame-000000", "frame-000004")
        assert app.gui["pair"].value == pair_label("frame-000000", "frame-000004")
        _wait_found(panel)
        assert panel.found == list(search_pairs(seq, progress=False).pairs)


def test_the_pair_list_selects_the_loaded_pair(seq_path, tmp_path):
    csv = tmp_path / "pairs.csv"
    rows = [PairRecord("frame-000000", "frame-000002", 0.78, 10.0, 0.2),
            PairRecord("frame-000001", "frame-000003", 0.61, 12.0, 0.3)]
    write_pairs_csv(csv, rows)
    labels = [pair_label(p.ref, p.query, p.overlap) for p in rows]
    with ViewerApp(seq_path, pairs_csv=csv, ref="frame-000001", query="frame-000003", method="pnp",
                   port=0) as app:
        g = app.gui
        assert g["pair"].value == labels[1] and list(g["pair"].options) == labels
        assert _panel(app).found is None  # a CSV: no search
        g["pair"].value = labels[0]  # chosen in the list
        assert (app.ref.name, app.query.name) == ("frame-000000", "frame-000002")
        app.set_pair("0", "1")  # not in the CSV: at the head of the list, selected
        assert g["pair"].value == pair_label("frame-000000", "frame-000001")
        assert list(g["pair"].options) == [pair_label("frame-000000", "frame-000001")] + labels
    with ViewerApp(seq_path, pairs_csv=csv, method="pnp", port=0) as app:  # no pair named: the CSV's first
        assert app.gui["pair"].value == labels[0] and app.ref.name == "frame-000000"


def test_on_hololens_every_camera_is_drawn_and_the_searched_pairs_are_nerfels_pairs(shared_data):
    from nerfels.data import open_sequence

    path = shared_data / "hololens-000"
    seq = open_sequence(path)
    with ViewerApp(path, method="pnp", port=0) as app:
        panel = _panel(app)
        assert len(panel.trajectory.cameras) == len(seq) == 187
        for i in (0, 93, 186):
            h = panel.trajectory.cameras[i]
            np.testing.assert_allclose(viser_to_pose(h.wxyz, h.position), seq.poses[i], atol=1e-5)
        assert len(panel.trajectory.nodes[f"{ROOT}/points"].points) <= MAX_POINTS
        _wait_found(panel)
        want = list(search_pairs(seq, progress=False).pairs)
        assert panel.found == want and len(want) > 0
        assert list(app.gui["pair"].options) == [NO_PAIR] + [pair_label(p.ref, p.query, p.overlap) for p in want]
