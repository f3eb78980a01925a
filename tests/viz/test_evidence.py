"""``nerfels_viz.evidence``: the evidence image's pixels (each mark in its colour at its
place) and the inliers' residuals against an exact projection."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels_viz.evidence import COLOURS, GAP, Layers, evidence_image, inlier_residuals

W, H = 100, 80


def _pair():
    ref = np.zeros((H, W, 3), np.uint8)
    query = np.zeros((H, W, 3), np.uint8)
    xy_ref = np.array([[20.0, 20.0], [60.0, 60.0], [80.0, 10.0]])
    xy_query = np.array([[30.0, 30.0], [70.0, 50.0], [85.0, 15.0]])
    inliers = np.array([True, False, False])
    valid = np.array([True, True, False])
    return ref, query, xy_ref, xy_query, inliers, valid


def test_each_layer_in_its_colour_at_its_place():
    ref, query, xy_ref, xy_query, inliers, valid = _pair()
    residuals = (np.array([0]), np.array([[40.0, 30.0]]))  # inlier 0 projects 10 px right of its keypoint
    img = evidence_image(ref, query, xy_ref, xy_query, inliers, valid, selected=np.array([0]), grid=(2, 2),
                         residuals=residuals, width=W)
    assert img.shape == (2 * H + GAP, W, 3)
    q0 = H + GAP  # the query's first row
    px = lambda x, y: tuple(int(c) for c in img[y, x])  # noqa: E731
    assert px(20, 20) == COLOURS["inlier"]  # the inlier's reference keypoint
    assert px(60, 60) == COLOURS["outlier"] and px(70, q0 + 50) == COLOURS["outlier"]  # the outlier, both ends
    assert px(80, 10) == COLOURS["no_depth"] and px(85, q0 + 15) == COLOURS["no_depth"]
    # the residual: the inlier colour along row 30 of the query from x = 30 to 40, the projection white
    for x in range(32, 40):
        assert px(x, q0 + 30) == COLOURS["inlier"], x
    assert px(40, q0 + 30) == COLOURS["projected"]
    assert px(45, q0 + 30) == (0, 0, 0) and px(35, q0 + 33) == (0, 0, 0)  # nothing beside it
    # the chosen Nerfel's ring (radius 5 around its reference keypoint), the grid's borders at u, v = 49.5 / 39.5
    assert px(25, 20) == COLOURS["chosen"] and px(20, 15) == COLOURS["chosen"]
    assert px(50, 5) == COLOURS["grid"] and px(5, 40) == COLOURS["grid"] and px(5, q0 + 40) == (0, 0, 0)
    # the gap between the images stays white
    assert (img[H:q0] == 255).all()


def test_layers_toggle_and_the_gain_lengthens_the_residual():
    ref, query, xy_ref, xy_query, inliers, valid = _pair()
    residuals = (np.array([0]), np.array([[40.0, 30.0]]))
    off = evidence_image(ref, query, xy_ref, xy_query, inliers, valid, selected=np.array([0]), grid=(2, 2),
                         residuals=residuals, width=W, layers=Layers(inliers=False, outliers=False, grid=False,
                                                                     chosen=False, residuals=False))
    assert (off[:H] == 0).all() and (off[H + GAP:] == 0).all()  # nothing drawn
    long = evidence_image(ref, query, xy_ref, xy_query, inliers, valid, residuals=residuals, width=W,
                          residual_gain=2.0, layers=Layers(inliers=False, outliers=False))
    q0 = H + GAP
    assert tuple(long[q0 + 30, 48]) == COLOURS["inlier"] and tuple(long[q0 + 30, 50]) == COLOURS["projected"]
    # matches: a line from the reference keypoint down to the query keypoint
    m = evidence_image(ref, query, xy_ref[:1], xy_query[:1], inliers[:1], width=W,
                       layers=Layers(matches=True, inliers=False, residuals=False))
    mid = (np.array([20.0, 20.0]) + np.array([30.0, q0 + 30.0])) / 2
    assert tuple(m[int(round(mid[1])), int(round(mid[0]))]) == COLOURS["match"]


def test_a_half_width_image_maps_pixel_centres():
    ref, query, xy_ref, xy_query, inliers, valid = _pair()
    img = evidence_image(ref, query, xy_ref, xy_query, inliers, valid, width=W // 2)
    # u -> 0.5 (u + 0.5) - 0.5: (20, 20) -> (9.75, 9.75), drawn at (10, 10)
    assert img.shape == (2 * (H // 2) + GAP, W // 2, 3) and tuple(img[10, 10]) == COLOURS["inlier"]


def test_inlier_residuals_against_the_projection():
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    X = np.array([[0.1, 0.0, 1.0], [0.0, 0.2, 2.0], [np.nan, np.nan, np.nan], [0.0, 0.0, -1.0]])
    xy_q = np.array([[61.0, 40.0], [50.0, 50.0], [0.0, 0.0], [0.0, 0.0]])
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.0]
    idx, proj, px = inlier_residuals(xy_q, X, np.array([True, True, True, True]), K, T)
    # the NaN point and the one behind the camera are left out
    np.testing.assert_array_equal(idx, [0, 1])
    np.testing.assert_allclose(proj, [[60.0, 40.0], [50.0, 50.0]])
    np.testing.assert_allclose(px, [1.0, 0.0])
    T[:3, 3] = [0.1, 0.0, 0.0]  # moves the first point to x = 0.2: u = 70
    _, proj, px = inlier_residuals(xy_q, X, np.array([True, False, False, False]), K, T)
    np.testing.assert_allclose(proj, [[70.0, 40.0]]) and np.testing.assert_allclose(px, [9.0])
    idx, _, _ = inlier_residuals(xy_q, X, np.ones(4, bool), K, np.full((4, 4), np.nan))
    assert len(idx) == 0


def test_shape_mismatch_is_an_error():
    ref, query, xy_ref, xy_query, inliers, valid = _pair()
    with pytest.raises(ValueError, match="inliers"):
        evidence_image(ref, query, xy_ref, xy_query, inliers[:2], valid)


def test_coverage_centres_are_drawn_as_chosen_rings():
    """A coverage centre is no match (its index is -1): it is drawn from its own pixel
    (``centres``), where before the evidence layer drew nothing for it."""
    ref, query, xy_ref, xy_query, inliers, valid = _pair()
    img = evidence_image(ref, query, xy_ref, xy_query, inliers, valid, selected=np.zeros(0, np.int64),
                         centres=np.array([[40.0, 50.0]]), width=W)
    px = lambda x, y: tuple(int(c) for c in img[y, x])  # noqa: E731
    assert px(45, 50) == COLOURS["chosen"] and px(40, 45) == COLOURS["chosen"] and px(40, 50) == (0, 0, 0)
    off = evidence_image(ref, query, xy_ref, xy_query, inliers, valid, centres=np.array([[40.0, 50.0]]), width=W,
                         layers=Layers(chosen=False))
    assert tuple(int(c) for c in off[50, 45]) == (0, 0, 0)


def test_a_coverage_selection_tells_its_centres(tmp_path):
    """``strategy=coverage``: the Selection event carries the centres' reference pixels,
    which are the patches the method reports (``extras["selected"]``), and a saved
    history keeps them."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence
    from nerfels.methods import MethodContext
    from nerfels.pipeline import MethodSpec, open_pair, prepare_pair
    from nerfels.solve.events import Recorder, Selection

    write_synthetic_sequence(tmp_path / "seq", SynthConfig(frames=3, width=160, height=120), progress=False)
    pair = open_pair(tmp_path / "seq", "0", "1")
    spec = MethodSpec("planar", MethodContext(features="gt", options={"strategy": "coverage", "iters": 2}))
    rec = Recorder(wants={"matches"})
    result = prepare_pair(pair, spec).estimate(observers=[rec])
    sel = next(e for e in rec.events if isinstance(e, Selection))
    assert len(sel.selected) == 0 and sel.centres_ref is not None and len(sel.centres_ref) > 0
    assert result.extras["n_selected"] == len(sel.centres_ref)
    np.testing.assert_array_equal(sel.centres_ref, np.asarray(result.extras["selected"]))
    back = next(e for e in Recorder.load(rec.save(tmp_path / "h.npz")).events if isinstance(e, Selection))
    np.testing.assert_array_equal(back.centres_ref, sel.centres_ref)
