"""A Nerfel fitted to several views (``stack_views``, ``invert_keypoints(..., views=)``,
``nerfels.methods.nerfels.ViewSource``; docs/results.md §3.83): the stacked loss is the sum of each
view's own loss, a single view is bit for bit the inversion and the memo key as before, on
an exact closed-form plane a Nerfel fitted to three views ends nearer the truth and renders
held-out views better than one fitted to the reference alone, and a planted wrong pose on
one view is measurable, and on the synthetic room the query frame is never a view (a
candidate list holding it is refused)."""

import math

import numpy as np
import pytest
import torch

from nerfels.geometry import PinholeCamera
from nerfels.geometry.se3 import se3_exp, se3_inverse
from nerfels.methods.nerfels import ViewConfig, candidate_frames, choose_views
from nerfels.render import RenderConfig, render_nerfels, render_rays
from nerfels.render.crops import INSIDE
from nerfels.solve.inversion import (_LATER_FIELDS, InversionConfig, NerfelInversion, inversion_key, invert_keypoints,
                                     invert_nerfel, reference_crop, stack_views)

from .test_inversion_lean import key_as_stored_then

pytestmark = pytest.mark.usefixtures("one_torch_thread")
f64 = torch.float64
PLANE_RADIUS = 0.3  # test_inversion.RADIUS


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """The session's tiny room model (``tests/methods/conftest.py``: 8 Nerfels, 12 x 12 crops,
    a 3 x 64 decoder trained 400 steps), its mined set and its sequence (exact poses and depth)."""
    from nerfels.data.readers import open_sequence
    from nerfels.train.checkpoint import load_model
    from tests.helpers import tiny_room
    from tests.methods.conftest import make_nerfels_scene

    scene = make_nerfels_scene(tmp_path_factory.getbasetemp())
    _, mined = tiny_room(tmp_path_factory.getbasetemp())
    return mined, load_model(scene.model), open_sequence(scene.seq)


def _crop_at(seq, name, centre_world, mined):
    """The crop of frame ``name`` around the sphere at ``centre_world`` (its projection), the
    frame's camera and ``T_world_cam``; None when the sphere is not entirely in front."""
    f = seq[name]
    cam = PinholeCamera.from_K(f.K, f.width, f.height)
    T_cw = np.linalg.inv(f.T_world_cam)
    c = T_cw[:3, :3] @ centre_world + T_cw[:3, 3]
    xy = np.array([cam.fx * c[0] / c[2] + cam.cx, cam.fy * c[1] / c[2] + cam.cy])
    try:
        return reference_crop(f.rgb, f.depth, cam, xy, float(c[2]), mined.radius, mined.crop_size), cam, f.T_world_cam
    except ValueError:
        return None


def _views_of(mined, seq, n, min_inside=20):
    """Frames whose crop of Nerfel ``n``'s sphere has at least ``min_inside`` inside pixels:
    ``[(name, crop, T_world_cam)]`` in sequence order."""
    centre = mined.T_world_nerfel[n][:3, 3]
    out = []
    for name in seq.names:
        got = _crop_at(seq, name, centre, mined)
        if got is not None and int((got[0].classes == INSIDE).sum()) >= min_inside:
            out.append((name, got[0], np.asarray(got[2], np.float64)))
    return out


def _stacked(views, wrong=None):
    """The first view as the reference stacked with the others (``wrong``: a twist applied to
    the last view's pose in the reference camera, the planted error)."""
    T_ref_w = np.linalg.inv(views[0][2])
    T = [T_ref_w @ v[2] for v in views]
    T[0] = np.eye(4)
    if wrong is not None:
        T[-1] = se3_exp(torch.as_tensor(wrong, dtype=f64)).numpy() @ T[-1]
    return stack_views([v[1] for v in views], T, [v[0] for v in views])


# ---------------------------------------------------------------- the loss over several views


def test_the_stacked_loss_is_the_sum_of_each_views_loss(room):
    """Every hypothesis's terms on a stacked crop (all loss pixels of every view) equal the sum
    of the terms of each view's crop alone with the Nerfel moved into that view's camera
    (``T_v_ref @ T_ref_nerfel``): an independent computation of the same loss."""
    mined, model, seq = room
    views = _views_of(mined, seq, 0)[:3]
    assert len(views) == 3
    stacked = _stacked(views)
    cfg = InversionConfig.preset("depth", crop_size=mined.crop_size)
    render = cfg.render_config(model.render_config)
    T0 = torch.as_tensor(np.linalg.inv(views[0][2]) @ mined.T_world_nerfel[0])[None].repeat(2, 1, 1)
    T0[1] = se3_exp(torch.tensor([0.02, -0.01, 0.0, 0.01, 0.0, -0.02], dtype=f64)) @ T0[1]
    code0 = model.codes[:2].double()

    def terms(crop, T):
        inv = NerfelInversion(model.decoder, crop, cfg, render, T, torch.zeros(2, 6, dtype=f64), code0,
                              background=model.config.background)
        with torch.no_grad():
            return inv.render_terms(inv.alive, inv.pixels)[0]

    joint = terms(stacked, T0)
    alone = []
    for name, crop, T_wv in views:
        T_v_ref = torch.as_tensor(np.linalg.inv(T_wv) @ views[0][2])
        alone.append(terms(crop, T_v_ref @ T0))
    for field in ("total", "photometric", "alpha", "depth"):
        want = torch.stack([getattr(a, field) for a in alone]).sum(0).double()
        torch.testing.assert_close(getattr(joint, field).double(), want, rtol=2e-4, atol=1e-6)
    assert stacked.n_views == 3 and stacked.size == mined.crop_size
    assert torch.equal(stacked.reference_view().rays_d, views[0][1].rays_d)


def test_one_view_is_the_inversion_and_the_key_as_before(room):
    """``views`` returning the reference crop itself leaves every Nerfel bit for bit as without
    it, and a single-view crop's key is the key stored before the views existed."""
    mined, model, seq = room
    name, crop, T_wv = _views_of(mined, seq, 0)[0]
    f = seq[name]
    cam = PinholeCamera.from_K(f.K, f.width, f.height)
    c = crop.center_cam.numpy()
    xy = np.array([[cam.fx * c[0] / c[2] + cam.cx, cam.fy * c[1] / c[2] + cam.cy]])
    cfg = InversionConfig.preset("depth", crop_size=mined.crop_size, iters=4)
    plain = invert_keypoints(model, f.rgb, f.depth, cam, xy, c[2:3], cfg)
    same = invert_keypoints(model, f.rgb, f.depth, cam, xy, c[2:3], cfg, views=lambda i, cr: cr)
    assert torch.equal(plain[0].code, same[0].code) and torch.equal(plain[0].T_cam_nerfel, same[0].T_cam_nerfel)
    stored = {k: v for k, v in cfg.to_dict().items() if _LATER_FIELDS.get(k, object()) != v}
    assert inversion_key("m", crop, cfg) == key_as_stored_then("m", crop, stored)
    assert inversion_key("m", _stacked(_views_of(mined, seq, 0)[:2]), cfg) != inversion_key("m", crop, cfg)


def _look_from(angle_deg: float, origin: np.ndarray) -> np.ndarray:
    """``T_ref_cam``: the reference camera turned by ``angle_deg`` about the vertical through
    ``origin`` (a camera on a circle around the Nerfel, looking at it)."""
    a = math.radians(angle_deg)
    R = np.array([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, origin - R @ origin
    return T


def _plane_view(scene, T_ref_cam):
    """The crop around the plane Nerfel's origin in the camera ``T_ref_cam`` (rendered exactly,
    its depth the render's: ``PlaneScene``'s frame seen from there)."""
    cam = scene.camera
    T_cam_nerfel = torch.as_tensor(np.linalg.inv(T_ref_cam)) @ scene.T_gt
    o, d = cam.rays(cam.pixel_grid().reshape(-1, 2), normalize=False)
    out = render_nerfels(scene.field, scene.code[None], se3_inverse(T_cam_nerfel)[None], o, d, scene.render).final
    H, W = cam.height, cam.width
    rgb = (out.rgb.reshape(H, W, 3).numpy() * 255).round().astype(np.uint8)
    depth = torch.where(out.alpha > 0.5, out.expected_t(), torch.full_like(out.t, 5.0)).reshape(H, W).float().numpy()
    c = T_cam_nerfel[:3, 3]
    xy = cam.project(c)[0].numpy()
    return reference_crop(rgb, depth, cam, xy, float(c[2]), PLANE_RADIUS, 32)


def test_three_views_of_the_exact_plane_fit_nearer_and_a_wrong_pose_shows():
    """The closed-form plane Nerfel (``test_inversion.PlaneScene``, exact colour, depth and
    poses; the keypoint at its origin) seen from the reference and from cameras turned 12 and
    -12 degrees about it: fitted to those three views (the ``cpu`` preset, 16 hypotheses, up
    known) its origin ends nearer the truth than fitted to the reference alone (measured 2.05
    against 2.37 cm) and it renders four held-out views (6, -6, 18, -18 degrees) with a lower
    mean error (0.00291 against 0.00330; each within 1.05x of the one view's, three of four
    lower).  With the -12 degree view's pose moved by 2 degrees and 3 cm (a planted wrong
    pose) the fit ends with 6.7x the final loss and renders every held-out view worse."""
    from .test_inversion import PlaneScene, _codes

    scene = PlaneScene()
    origin = scene.T_gt[:3, 3].numpy()
    scene.keypoint = scene.T_gt[:3, 3].clone()  # the crops centred on the origin: the truth is the optimum
    angles = (0.0, 12.0, -12.0, 6.0, -6.0, 18.0, -18.0)
    T = [_look_from(a, origin) for a in angles]
    crops = [_plane_view(scene, t) for t in T]
    cfg = InversionConfig.preset("cpu")
    render = RenderConfig(radius=PLANE_RADIUS, n_coarse=32, n_fine=0)

    def invert(crop):
        return invert_nerfel(scene.field, crop, cfg, render, up_cam=scene.up, code0=_codes(16),
                             T_cam_nerfel_gt=scene.T_gt)

    def held_out(res):  # the photometric error of each held-out view at the fitted code and pose
        out = []
        for crop, t in zip(crops[3:], T[3:]):
            T_v = torch.as_tensor(np.linalg.inv(t)) @ res.T_cam_nerfel
            out.append(invert_nerfel(scene.field, crop, cfg.replace(iters=0), render, T0=T_v[None],
                                     xi0=torch.zeros(1, 6, dtype=f64), code0=res.code[None].double()).photometric_error)
        return np.array(out)

    one = invert(crops[0])
    three = invert(stack_views(crops[:3], [np.eye(4), T[1], T[2]]))
    moved = se3_exp(torch.tensor([0.0, 0.035, 0.0, 0.03, 0.0, 0.0], dtype=f64)).numpy() @ T[2]
    wrong = invert(stack_views(crops[:3], [np.eye(4), T[1], moved]))
    e1, e3, ew = held_out(one), held_out(three), held_out(wrong)
    assert three.translation_error < one.translation_error
    assert e3.mean() < e1.mean() and (e3 < 1.05 * e1).all() and (e3 < e1).sum() >= 3
    assert wrong.loss_final > 3 * three.loss_final and (ew > e3).all()


# ---------------------------------------------------------------- never the query


def test_the_query_is_never_a_candidate_and_a_planted_query_is_refused(room):
    """``candidate_frames`` leaves out the reference, the query and every frame within
    ``exclude`` positions of it; ``choose_views`` refuses a list with the query planted in it,
    and what it chooses passes the visibility test and lies within ``max_deg`` of the
    reference's view."""
    mined, model, seq = room
    names = list(seq.names)
    ref, query = names[2], names[7]
    for exclude in (0, 1, 3):
        cand = candidate_frames(names, ref, query, exclude)
        q = names.index(query)
        assert query not in cand and ref not in cand
        assert all(abs(names.index(c) - q) > exclude for c in cand)
        assert len(cand) == len(names) - 1 - sum(abs(i - q) <= exclude for i in range(len(names)))
    poses = {n: np.asarray(seq.poses[i], np.float64) for i, n in enumerate(names)}
    cfg = ViewConfig(views=3, exclude=1)
    centre = mined.T_world_nerfel[0][:3, 3]
    args = (centre, poses[ref])
    rest = (poses, seq.K, seq.width, seq.height, mined.radius, cfg, query, lambda n: seq[n].depth)
    chosen = choose_views(*args, candidate_frames(names, ref, query, 1), *rest)
    assert query not in chosen and len(chosen) <= 2
    with pytest.raises(ValueError, match="query"):
        choose_views(*args, candidate_frames(names, ref, query, 1) + [query], *rest)
    with pytest.raises(ValueError, match="query"):
        choose_views(*args, [query], *rest)

