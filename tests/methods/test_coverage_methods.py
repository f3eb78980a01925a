"""``strategy=coverage`` in the patch methods: the centres are the coverage selection of
the reference (not keypoints), lifted with their own depth, the window follows the
method's patch footprint, the options are parsed and checked, and started at the truth
on the exact wall the photometric term alone stays there."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.methods import MethodContext, get_method
from nerfels.methods.stages import GivenMatcher
from nerfels.solve.selection import SelectionConfig, coverage_centres, grey_image

from ..solve.conftest import make_wall_pair
from .test_refine_methods import WallMatches


@pytest.fixture(scope="module")
def wall():
    return make_wall_pair()


@pytest.fixture(autouse=True)
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_options_parsed_window_from_the_footprint_and_checked():
    m = get_method("planar", MethodContext(features="gt", options={"strategy": "coverage", "n_select": "24",
                                                                    "min_spacing": "30", "min_valid": "0.5"}))
    assert (m.selection.strategy, m.selection.n_select, m.selection.min_spacing, m.selection.min_valid) == (
        "coverage", 24, 30.0, 0.5)
    assert m.selection.window == 32  # planar's patch_size
    assert get_method("planar", MethodContext(features="gt", options={
        "strategy": "coverage", "patch_size": 16})).selection.window == 16
    assert get_method("colour", MethodContext(features="gt", options={"strategy": "coverage"})).selection.window == 3
    assert get_method("simulated", MethodContext(features="gt", options={
        "strategy": "coverage", "window": "9"})).selection.window == 9
    assert get_method("planar", MethodContext(features="gt")).selection.strategy == "keypoints"  # the paper's
    with pytest.raises(ConfigError, match="strategy"):
        get_method("planar", MethodContext(features="gt", options={"strategy": "edges"}))
    with pytest.raises(ConfigError, match="min_spacing"):
        get_method("planar", MethodContext(features="gt", options={"strategy": "coverage", "min_spacing": "wide"}))


@pytest.mark.parametrize("name, footprint", [("planar", 32), ("colour", 3), ("simulated", 16)])
def test_centres_are_the_coverage_selection_lifted_with_their_depth(wall, name, footprint):
    on_wall = GivenMatcher(WallMatches(wall))
    options = {"iters": 5, "ransac_px": 12, "strategy": "coverage", "n_select": 12}
    method = get_method(name, MethodContext(features="gt", options=options, matcher=on_wall))
    res = method.estimate(wall.ref, wall.query)
    assert res.status == "ok", res.reason
    from nerfels.methods.refine import in_view

    st = method.pnp.solve(wall.ref, wall.query)
    want = coverage_centres(grey_image(wall.ref.rgb), wall.ref.depth,
                            SelectionConfig(strategy="coverage", n_select=12, window=footprint),
                            allowed=in_view(st.pnp.T_query_ref, wall.ref, wall.query, footprint / 2))
    assert len(want) == 12
    np.testing.assert_array_equal(res.extras["selected"], want.astype(np.float64))
    assert res.extras["n_selected"] == 12
    assert res.extras["selection_config"]["strategy"] == "coverage"
    assert res.extras["selection_config"]["window"] == footprint
    # the keypoints are elsewhere: no centre is a match's reference keypoint
    d = np.sqrt(((want[:, None].astype(float) - st.matches.xy_ref[None]) ** 2).sum(-1))
    assert d.min() > 0.01


def test_lifted_points_and_query_projections(wall):
    """The SelectedKeypoints a builder gets: each centre's point on the wall (z = its depth),
    and its projection at the PnP pose as the 'query keypoint'."""
    from nerfels.methods.refine import choose_centres

    on_wall = GivenMatcher(WallMatches(wall))
    method = get_method("planar", MethodContext(features="gt", options={"ransac_px": 12, "strategy": "coverage"},
                                                matcher=on_wall))
    st = method.pnp.solve(wall.ref, wall.query)
    idx, xy, X, z = choose_centres(method.selection, st, wall.ref, st.inliers)
    assert (idx == -1).all() and len(xy) == 6
    np.testing.assert_allclose(X[:, 2], z)
    np.testing.assert_allclose(z, wall.ref.depth[xy[:, 1].astype(int), xy[:, 0].astype(int)])
    uvw = X @ wall.ref.K.T
    np.testing.assert_allclose(uvw[:, :2] / uvw[:, 2:], xy, atol=1e-9)  # back onto their pixels


def test_from_the_truth_the_photometric_term_alone_stays_on_the_exact_wall(wall):
    """The wall is rendered exactly, so the photometric minimum is the truth: started there
    with the photometric term alone, 24 coverage patches stay within 0.02 deg / 1 mm."""
    on_wall = GivenMatcher(WallMatches(wall))
    options = {"preset": "noise", "reprojection": "false", "ransac_px": 12, "strategy": "coverage",
               "n_select": 24, "patch_size": 16}
    method = get_method("planar", MethodContext(features="gt", start="gt", options=options, matcher=on_wall))
    res = method.estimate(wall.ref, wall.query)
    assert res.status == "ok", res.reason
    t, r = pose_errors_np(res.T_query_ref, wall.T_gt)
    assert r < 0.02 and t < 1e-3, (r, t)
    assert res.extras["n_selected"] == 24


def test_nerfels_coverage_centres_invert_and_refine(nerfels_scene):
    """The nerfels method with coverage centres: every Nerfel is inverted at a coverage
    centre deeper than its sphere, the pair refines, and its extras say which strategy."""
    from nerfels.data.readers import open_sequence

    seq = open_sequence(nerfels_scene.seq)
    ref, query = seq[0], seq[1]
    options = {"iters": 10, "inversion_iters": 6, "inversion_hypotheses": 2, "patch_size": 8,
               "strategy": "coverage", "n_select": 4}
    method = get_method("nerfels", MethodContext(features="gt", keypoint_noise_px=1.0, seed=3,
                                                 model_path=nerfels_scene.model, options=options))
    res = method.estimate(ref, query)
    assert res.status == "ok", res.reason
    from nerfels.methods.refine import in_view

    r = float(method.patches.model.radius)
    st = method.pnp.solve(ref, query)
    want = coverage_centres(grey_image(ref.rgb), ref.depth, method.selection, min_depth=1.05 * r,
                            allowed=in_view(st.pnp.T_query_ref, ref, query, method.selection.window / 2))
    assert len(want) == 4 and method.selection.window == 8
    kept = res.extras["selected"]
    assert res.extras["n_selected"] == len(kept) == len(res.extras["inversion"]) == 4 - len(res.extras["skipped"])
    assert {tuple(p) for p in kept.tolist()} <= {tuple(p) for p in want.astype(float).tolist()}
    assert (ref.depth[kept[:, 1].astype(int), kept[:, 0].astype(int)] > 1.05 * r).all()
    assert res.extras["selection_config"]["strategy"] == "coverage"
    assert np.isfinite(res.T_query_ref).all()


def test_in_view_is_the_part_of_the_reference_the_start_pose_puts_in_the_query(wall):
    """``in_view``: each reference pixel lifted with its depth and projected at the pose lies
    ``margin`` inside the query image exactly where the mask says; the coverage centres of a
    method lie there (half a window in)."""
    from nerfels.geometry.numpy_ops import transform_points_np
    from nerfels.methods.refine import choose_centres, in_view

    mask = in_view(wall.T_gt, wall.ref, wall.query, 8.0)
    assert 0.2 < mask.mean() < 0.95  # the query, 30 cm right and turned, sees part of the reference
    rng = np.random.default_rng(0)
    for v, u in zip(rng.integers(0, wall.ref.height, 300), rng.integers(0, wall.ref.width, 300)):
        X = wall.ref.depth[v, u] * (np.linalg.inv(wall.ref.K) @ np.array([u, v, 1.0]))
        q = wall.query.K @ transform_points_np(wall.T_gt, X)
        uq, vq = q[:2] / q[2]
        want = 8 <= uq <= wall.query.width - 9 and 8 <= vq <= wall.query.height - 9
        assert bool(mask[v, u]) == want
    on_wall = GivenMatcher(WallMatches(wall))
    method = get_method("planar", MethodContext(features="gt", start="gt", matcher=on_wall, options={
        "ransac_px": 12, "strategy": "coverage", "n_select": 24}))
    st = method.pnp.solve(wall.ref, wall.query)
    _, xy, _, _ = choose_centres(method.selection, st, wall.ref, st.inliers, query=wall.query)
    inside = in_view(st.pnp.T_query_ref, wall.ref, wall.query, 16.0)
    assert len(xy) > 6 and inside[xy[:, 1].astype(int), xy[:, 0].astype(int)].all()
    _, xy_all, _, _ = choose_centres(method.selection, st, wall.ref, st.inliers)  # no query: anywhere
    assert not inside[xy_all[:, 1].astype(int), xy_all[:, 0].astype(int)].all()
