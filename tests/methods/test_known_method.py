"""The ``nerfels-known`` method on a tiny trained model: visibility of the training
Nerfels against a per-Nerfel reference, occlusion by the reference depth, the grid
selection, and that the codes and canonical frames it refines with are exactly the
checkpoint's."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfels.data.readers import open_sequence
from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import invert_pose
from nerfels.methods import MethodContext, available_methods, get_method
from nerfels.methods.known import KnownNerfelSource, select_known_nerfels, visible_nerfels
from nerfels.solve.selection import SelectionConfig, grid_cells
from nerfels.train import load_model

FAST = {"preset": "paper", "iters": 10, "patch_size": 8}  # the paper's Adam: a fixed iteration count


def _visible_reference(T_world_nerfel, T_world_ref, K, depth, radius, tol):
    """One Nerfel at a time, the module docstring's rule written out."""
    H, W = depth.shape
    out = []
    for i, T in enumerate(T_world_nerfel):
        c = (np.linalg.inv(T_world_ref) @ T)[:3, 3]
        if c[2] <= 1.05 * radius:
            continue
        u, v = K[0, 0] * c[0] / c[2] + K[0, 2], K[1, 1] * c[1] / c[2] + K[1, 2]
        if not (-0.5 <= u < W - 0.5 and -0.5 <= v < H - 0.5):
            continue
        d = float(depth[int(min(max(round(v), 0), H - 1)), int(min(max(round(u), 0), W - 1))])
        if d > 0 and abs(d - c[2]) <= tol and _footprint_share_reference(c, K, depth, radius, tol) >= 0.5:
            out.append(i)
    return out


def _footprint_share_reference(c, K, depth, radius, tol):
    """One sample at a time: the disc of ``radius`` through ``c`` facing the camera, 7 x 7
    grid points in it, the share of those at a valid in-image depth not in front of the sphere."""
    H, W = depth.shape
    view = c / np.linalg.norm(c)
    e1 = np.array([view[2], 0.0, -view[0]]) / np.hypot(view[2], view[0])
    e2 = np.cross(view, e1)
    known = seen = 0
    for a in np.linspace(-1, 1, 7):
        for b in np.linspace(-1, 1, 7):
            if a * a + b * b > 1 + 1e-12:
                continue
            p = c + radius * (a * e1 + b * e2)
            u, v = K[0, 0] * p[0] / p[2] + K[0, 2], K[1, 1] * p[1] / p[2] + K[1, 2]
            if not (-0.5 <= u < W - 0.5 and -0.5 <= v < H - 0.5):
                continue
            d = float(depth[int(min(max(round(v), 0), H - 1)), int(min(max(round(u), 0), W - 1))])
            if d > 0:
                known += 1
                seen += d >= c[2] - radius - tol
    return seen / known if known else 1.0


def test_visible_nerfels_match_the_reference(nerfels_scene):
    seq = open_sequence(nerfels_scene.seq)
    model = load_model(nerfels_scene.model)
    T_wn = model.T_world_nerfel.numpy()
    counts = []
    for frame in (seq[0], seq[5], seq[11]):
        vis = visible_nerfels(T_wn, frame.T_world_cam, frame.K, frame.depth, model.radius, 0.1)
        ref = _visible_reference(T_wn, frame.T_world_cam, frame.K, frame.depth, model.radius, 0.1)
        assert vis.index.tolist() == ref
        np.testing.assert_allclose(vis.T_ref_nerfel, invert_pose(frame.T_world_cam) @ T_wn[vis.index], atol=1e-12)
        np.testing.assert_allclose(vis.depth, vis.T_ref_nerfel[:, 2, 3])
        counts.append(len(ref))
    assert min(counts) >= 2 and max(counts) < model.n_nerfels  # some in view, never all of the room


def test_depth_decides_visibility(nerfels_scene):
    seq = open_sequence(nerfels_scene.seq)
    model = load_model(nerfels_scene.model)
    f = seq[0]
    T_wn = model.T_world_nerfel.numpy()
    vis = visible_nerfels(T_wn, f.T_world_cam, f.K, f.depth, model.radius, 0.1)
    assert len(vis.index) >= 2
    occluder = np.full_like(f.depth, 0.0)
    occluder[:] = np.maximum(f.depth - 0.5, 0.01)  # a surface half a metre in front of everything
    assert len(visible_nerfels(T_wn, f.T_world_cam, f.K, occluder, model.radius, 0.1).index) == 0
    assert len(visible_nerfels(T_wn, f.T_world_cam, f.K, np.zeros_like(f.depth), model.radius, 0.1).index) == 0
    # A looser tolerance keeps every one the strict one keeps.
    loose = visible_nerfels(T_wn, f.T_world_cam, f.K, f.depth, model.radius, 0.6)
    assert set(vis.index) <= set(loose.index)


K_SYN = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])


def _nerfels_at(centres):
    T = np.tile(np.eye(4), (len(centres), 1, 1))
    T[:, :3, 3] = centres
    return T


def test_a_nerfel_seen_only_at_its_centre_is_refused():
    """A wall at 2 m; Nerfels of radius 0.1 m on it.  A: nothing in front (kept).  B: a
    nearer surface (1.2 m) over its whole footprint but a 3 x 3 hole at the centre pixel, so
    the centre-only test passes it (refused now).  C: the wall gives way to a far background
    (4 m) over its footprint except at the centre (kept: the ray passes through the empty
    part of the sphere, nothing hides it).  D: the occluder over a third of its footprint
    (kept at the default share 0.5, refused at 0.8)."""
    H, W, r = 120, 160, 0.1
    depth = np.full((H, W), 2.0)
    centres = np.array([[0.0, 0.0, 2.0], [0.5, 0.0, 2.0], [-0.5, 0.0, 2.0], [0.0, 0.35, 2.0]])
    uv = centres[:, :2] / centres[:, 2:] * 200.0 + [80, 60]  # (80, 60), (130, 60), (30, 60), (80, 95)
    half = 200.0 * r / 2.0  # the footprint's radius in pixels: 10
    (ub, vb), (uc, vc), (ud, vd) = np.round(uv[1:]).astype(int)
    box = lambda u, v, h: (slice(max(int(v - h), 0), int(v + h) + 1), slice(max(int(u - h), 0), int(u + h) + 1))
    depth[box(ub, vb, half + 1)] = 1.2
    depth[box(ub, vb, 1)] = 2.0
    depth[box(uc, vc, half + 1)] = 4.0
    depth[box(uc, vc, 1)] = 2.0
    depth[vd + 4:, :] = 1.2  # below D's centre: the lower third of its disc
    T_wn = _nerfels_at(centres)
    np.testing.assert_array_equal(visible_nerfels(T_wn, np.eye(4), K_SYN, depth, r, 0.1, share=0).index, [0, 1, 2, 3])
    vis = visible_nerfels(T_wn, np.eye(4), K_SYN, depth, r, 0.1)  # the default share
    np.testing.assert_array_equal(vis.index, [0, 2, 3])
    np.testing.assert_array_equal(visible_nerfels(T_wn, np.eye(4), K_SYN, depth, r, 0.1, share=0.8).index, [0, 2])
    from nerfels.methods.known import footprint_share

    got = footprint_share(centres, K_SYN, depth, r, 0.1)
    want = [_footprint_share_reference(c, K_SYN, depth, r, 0.1) for c in centres]
    np.testing.assert_allclose(got, want, rtol=0, atol=0)
    assert got[0] == got[2] == 1.0 and got[1] < 0.1 and 0.5 <= got[3] < 0.8


def test_footprint_points_lie_on_the_disc_facing_the_camera():
    from nerfels.methods.known import footprint_points

    c = np.array([[0.3, -0.2, 1.5], [0.0, 0.0, 3.0], [-1.0, 0.4, 0.8]])
    P = footprint_points(c, 0.07)
    assert P.shape == (3, 29, 3)
    rel = P - c[:, None]
    view = c / np.linalg.norm(c, axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("nsk,nk->ns", rel, view), 0, atol=1e-15)  # perpendicular to the ray
    dist = np.linalg.norm(rel, axis=-1)
    assert dist.max() <= 0.07 * (1 + 1e-12) and dist.max() == pytest.approx(0.07)  # to the disc's rim
    np.testing.assert_allclose(rel.mean(1), 0, atol=1e-15)  # centred on the centre


def test_selection_is_one_per_cell_nearest_anchor_first(nerfels_scene):
    seq = open_sequence(nerfels_scene.seq)
    model = load_model(nerfels_scene.model)
    f = seq[0]
    vis = visible_nerfels(model.T_world_nerfel.numpy(), f.T_world_cam, f.K, f.depth, model.radius, 0.1)
    anchors = vis.xy_ref[:1] + 0.5  # one keypoint next to the first visible Nerfel
    cfg = SelectionConfig(n_select=3, grid=(2, 2))
    rows, dist = select_known_nerfels(vis, np.eye(4), f.width, f.height, f.K, anchors, f.width, f.height,
                                      model.radius, cfg)
    assert 1 <= len(rows) <= 3 and rows[0] == 0 and dist[0] == pytest.approx(np.sqrt(0.5))
    assert (np.diff(dist) >= 0).all()
    cells = grid_cells(vis.xy_ref[rows], f.width, f.height, cfg.grid)
    assert len(set(cells.tolist())) == len(rows)
    # Behind the query camera at the initial pose: nothing can be rendered there.
    behind = np.diag([1.0, 1.0, -1.0, 1.0]) @ np.diag([1.0, -1.0, 1.0, 1.0])  # a proper rotation by pi about x
    rows, _ = select_known_nerfels(vis, behind, f.width, f.height, f.K, anchors, f.width, f.height, model.radius, cfg)
    assert len(rows) == 0


def test_refines_with_exactly_the_checkpoint_codes_and_frames(nerfels_scene, monkeypatch):
    assert "nerfels-known" in available_methods()
    seq = open_sequence(nerfels_scene.seq)
    ref, query = seq[0], seq[1]
    method = get_method("nerfels-known", MethodContext(features="gt", keypoint_noise_px=1.0, seed=3,
                                                       model_path=nerfels_scene.model, options=FAST))
    assert isinstance(method.patches, KnownNerfelSource)
    seen = {}
    inner = KnownNerfelSource.nerfel_patches

    def spy(self, st, cam, codes, poses, stage):
        seen.update(codes=[c.clone() for c in codes], poses=[p.clone() for p in poses])
        return inner(self, st, cam, codes, poses, stage)

    monkeypatch.setattr(KnownNerfelSource, "nerfel_patches", spy)
    res = method.estimate(ref, query)
    assert res.status == "ok", res.reason
    assert set(res.seconds) == {"features", "pnp", "select", "bake", "refine"}
    ex = res.extras
    idx = np.asarray(ex["nerfel_index"])
    assert 1 <= ex["n_selected"] == len(idx) == len(seen["codes"]) <= 6 and ex["n_visible"] >= len(idx)
    ckpt = load_model(nerfels_scene.model)
    for i, c, T in zip(idx, seen["codes"], seen["poses"]):
        assert torch.equal(c, ckpt.codes[i])  # the training code, bit for bit
        np.testing.assert_allclose(T.numpy(), invert_pose(ref.T_world_cam) @ ckpt.T_world_nerfel[i].numpy(),
                                   atol=1e-12)
    vis = visible_nerfels(ckpt.T_world_nerfel.numpy(), ref.T_world_cam, ref.K, ref.depth, ckpt.radius, 0.1)
    assert set(idx.tolist()) <= set(vis.index.tolist())
    pnp = get_method("pnp", MethodContext(features="gt", keypoint_noise_px=1.0, seed=3)).estimate(ref, query)
    np.testing.assert_array_equal(res.T_query_ref_init, pnp.T_query_ref)
    assert ex["iterations"] == 10 and ex["refine"]["status"] == "ok" and ex["loss_initial"]["photometric"] > 0


def test_options_are_checked(nerfels_scene):
    ctx = dict(features="gt", model_path=nerfels_scene.model)
    m = get_method("nerfels-known", MethodContext(**ctx, options={"visible_depth_tol": "0.2", "n_select": 3,
                                                                  "reprojection": "false"}))
    assert m.patches.depth_tol == 0.2 and m.selection.n_select == 3 and m.joint.reprojection is False
    assert m.patches.visible_share == 0.5
    assert get_method("nerfels-known", MethodContext(**ctx, options={"visible_share": "0"})).patches.visible_share == 0
    with pytest.raises(ConfigError, match="visible_depth_tol"):
        get_method("nerfels-known", MethodContext(**ctx, options={"visible_depth_tol": 0}))
    for bad in ("1.5", "-0.1"):
        with pytest.raises(ConfigError, match="'visible_share': expected a number in \\[0, 1\\], got"):
            get_method("nerfels-known", MethodContext(**ctx, options={"visible_share": bad}))
    with pytest.raises(ConfigError, match="'visible_share': must be a number, not NaN"):
        get_method("nerfels-known", MethodContext(**ctx, options={"visible_share": "nan"}))
    with pytest.raises(ConfigError, match="nerfels-known method's own options"):
        get_method("nerfels-known", MethodContext(**ctx, options={"inversion_iters": 5}))  # nothing is inverted
    with pytest.raises(ConfigError, match="needs a trained model"):
        get_method("nerfels-known", MethodContext(features="gt"))
    with pytest.raises(ConfigError, match="option 'strategy': 'coverage' is not one"):
        get_method("nerfels-known", MethodContext(**ctx, options={"strategy": "coverage"}))  # training Nerfels only


def test_a_model_of_another_scene_fails_the_pair_with_the_reason(nerfels_scene):
    """Every training Nerfel moved 100 m away (as a model of another scene sits): no
    Nerfel is visible, and the pair fails saying so instead of an `ok` PnP pose."""
    from dataclasses import replace

    seq = open_sequence(nerfels_scene.seq)
    method = get_method("nerfels-known", MethodContext(features="gt", keypoint_noise_px=1.0, seed=3,
                                                       model_path=nerfels_scene.model, options=FAST))
    T = method.patches.model.T_world_nerfel.clone()
    T[:, :3, 3] += 100.0
    method.patches.model = replace(method.patches.model, T_world_nerfel=T)
    res = method.estimate(seq[0], seq[1])
    assert res.status == "failed" and "none of the model's" in res.reason and "visible in reference" in res.reason


def test_no_selectable_nerfel_fails_the_pair_instead_of_a_pnp_ok(nerfels_scene):
    """Issue 24's probe, tried again: a model of another scene whose few Nerfels pass the
    reference's depth test by chance had none in front of the query, selected 0 Nerfels
    and reported PnP's pose as `ok`.  Here the PnP pose turns the query 180 degrees, so
    every visible Nerfel is behind it: the pair fails, saying so."""
    from types import SimpleNamespace

    from nerfels.methods.refine import PatchStage
    from nerfels.methods.stages import PairFailed

    seq = open_sequence(nerfels_scene.seq)
    method = get_method("nerfels-known", MethodContext(features="gt", keypoint_noise_px=1.0, seed=3,
                                                       model_path=nerfels_scene.model, options=FAST))
    source, ref, query = method.patches, seq[0], seq[1]
    model = source.model
    vis = visible_nerfels(model.T_world_nerfel.numpy(), ref.T_world_cam, ref.K, ref.depth, float(model.radius),
                          source.depth_tol)
    assert len(vis.index) > 0  # visible in the reference: the earlier check passes
    flip = np.diag([-1.0, 1.0, -1.0, 1.0])  # 180 degrees about y: everything behind the query
    st = SimpleNamespace(matches=SimpleNamespace(xy_ref=vis.xy_ref), inliers=np.arange(len(vis.index)),
                         pnp=SimpleNamespace(T_query_ref=flip))
    with pytest.raises(PairFailed, match=rf"none of the {len(vis.index)} training Nerfels visible in reference "
                                         rf"{ref.name} lies in front of query {query.name}"):
        source.select(st, ref, query, SelectionConfig(), PatchStage.quiet())
