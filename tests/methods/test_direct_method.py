"""The ``direct`` method (photometric alignment of the reference's RGB-D to the query's
colour): its analytic Jacobians against central differences in float64, recovery of a
known pose on a synthetic room with exact depth from a perturbed start, invariance to an
affine change of the query's brightness, a query whose depth must never be read, the
observer events, the sample selections, and its options."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from nerfels.data.frame import Frame
from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.geometry.se3 import se3_exp
from nerfels.methods import MethodContext, available_methods, get_method
from nerfels.methods.direct import (DirectConfig, align, build_levels, grey, level_K, n_levels, photometric_terms,
                                    pixel_samples, reprojection_terms, se3_exp_np, select_gradient_pixels,
                                    valid_depth)
from nerfels.methods.stages import GivenMatcher
from nerfels.solve.events import Recorder, StageEnd, StageStart, StepState
from nerfels.solve.joint import perturb_pose

from ._direct_checks import assert_jacobians_match_central_differences

from ._matches import TrueMatches  # exact 2D-3D matches for the PnP stage


@pytest.fixture(scope="module")
def room_pair() -> tuple[Frame, Frame, np.ndarray]:
    """Frames 0 and 1 of the 60-frame synthetic room at 320 x 240 (exact depth; the query
    6.8 cm and 5.4 degrees from the reference) and the true ``T_query_ref``.  Colours are
    rendered at 640 x 480 and averaged over each pixel's 2 x 2 (an antialiased image):
    point-sampled textures alias, which moves the photometric optimum off the true pose
    (measured with 2000 samples: 2.5 mm, 0.04 degrees point-sampled; 0.25-0.9 mm, 0.007-0.014
    degrees with 2 x 2, depending on the draw of the samples)."""
    from nerfels.data.synth import antialiased_room_pair

    return antialiased_room_pair(0, 1)


class Tripwire:
    """Stands where the query's depth would be: any use of it fails the test."""

    def __getattr__(self, name):
        raise AssertionError(f"the query's depth was read (.{name})")

    def __getitem__(self, key):
        raise AssertionError("the query's depth was read ([...])")

    def __array__(self, *a, **kw):
        raise AssertionError("the query's depth was read (as an array)")


def _method(T_gt, **options):
    return get_method("direct", MethodContext(features="gt", options=options, matcher=GivenMatcher(TrueMatches(T_gt))))


def test_se3_exp_np_is_se3_exp():
    rng = np.random.default_rng(0)
    for scale in (1e-9, 1e-4, 0.3, 2.5):
        xi = rng.normal(size=6) * scale
        np.testing.assert_allclose(se3_exp_np(xi), se3_exp(torch.from_numpy(xi)).numpy(), rtol=0, atol=1e-14)


def test_level_cameras_follow_the_pixel_centre_convention():
    K = np.array([[500.0, 0.0, 319.5], [0.0, 490.0, 239.5], [0.0, 0.0, 1.0]])
    p = np.array([0.3, -0.2, 2.0])
    uv = (K @ p)[:2] / p[2]
    for level in (1, 2, 3):
        s = 0.5**level
        got = (level_K(K, level) @ p)[:2] / p[2]
        np.testing.assert_allclose(got, s * (uv + 0.5) - 0.5, atol=1e-12)  # docs/conventions.md's scaling


def test_jacobians_match_central_differences(room_pair):
    ref, query, T_gt = room_pair
    cfg = DirectConfig(direct_pixels=400)
    samples = pixel_samples(ref, cfg)
    levels = build_levels(grey(ref.rgb), grey(query.rgb), ref.K, query.K, samples, 3)
    T = perturb_pose(T_gt, 0.01, 0.5, 3)
    ab = np.array([0.1, -0.05])
    assert_jacobians_match_central_differences(levels, samples.points, T, ab, min_smooth=300)
    h = 1e-6
    X = samples.points[:50]
    xy = np.random.default_rng(1).normal(size=(50, 2)) * 3 + (query.K @ (X @ T_gt[:3, :3].T + T_gt[:3, 3]).T).T[:, :2] \
        / (X @ T_gt[:3, :3].T + T_gt[:3, 3])[:, 2:]
    e, Je = reprojection_terms(X, xy, query.K, T)
    fd = np.zeros((50, 2, 6))
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        fd[..., j] = (reprojection_terms(X, xy, query.K, se3_exp_np(d) @ T, False)[0]
                      - reprojection_terms(X, xy, query.K, se3_exp_np(-d) @ T, False)[0]) / (2 * h)
    np.testing.assert_allclose(Je, fd, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_the_true_pose_from_a_perturbed_start(room_pair, seed):
    ref, query, T_gt = room_pair
    cfg = DirectConfig()
    T0 = perturb_pose(T_gt, 0.03, 1.5, seed)  # 3 cm, 1.5 degrees off
    res = align(ref, query.rgb, query.K, T0, pixel_samples(ref, cfg), cfg)
    assert res.status == "ok", res.message
    t_err, r_err = pose_errors_np(res.T_query_ref, T_gt)
    # measured: 0.79 mm, 0.013 degrees from every seed (the optimum of these 2000 samples: bilinear
    # interpolation of the query compresses the contrast at the selected edges; other draws of 2000
    # give 0.76-0.91 mm, 4000 0.15 mm, every pixel 0.37 mm)
    assert t_err < 1.5e-3 and r_err < 0.02
    assert res.loss_final["total"] < 0.5 * res.loss_initial["total"] and res.n_samples == 2000
    assert [lv["level"] for lv in res.levels] == [3, 2, 1, 0]


def test_the_method_end_to_end_never_reads_the_query_depth(room_pair):
    ref, query, T_gt = room_pair
    method = _method(T_gt, init_perturb_m="0.03", init_perturb_deg="1.5")
    for depth in (None, Tripwire()):
        blind = dataclasses.replace(query, depth=depth)
        rec = Recorder(wants={"patches"})
        res = method.estimate(ref, blind, observers=[rec])
        assert res.status == "ok", res.reason
        assert pose_errors_np(res.T_query_ref_init, T_gt) == pytest.approx((0.03, 1.5), abs=1e-4)  # PnP is exact
        t_err, r_err = pose_errors_np(res.T_query_ref, T_gt)
        assert t_err < 1.5e-3 and r_err < 0.02
    assert set(res.seconds) == {"features", "pnp", "select", "direct"}
    ex = res.extras
    assert ex["direct"]["status"] == "ok" and ex["n_samples"] == 2000 and ex["samples"] == "gradient"
    assert ex["loss_final"]["total"] < ex["loss_initial"]["total"]
    # events: one stage, a step before every LM update and the final pose
    kinds = [type(e) for e in rec.events]
    assert kinds[0] is StageStart and kinds[-1] is StageEnd and set(kinds[1:-1]) == {StepState}
    steps = rec.steps("direct")
    assert [s.step for s in steps] == list(range(ex["iterations"] + 1))
    assert [s.level for s in steps] == sorted(s.level for s in steps) and steps[-1].level == 3
    np.testing.assert_array_equal(steps[0].T_query_ref, res.T_query_ref_init)
    np.testing.assert_array_equal(steps[-1].T_query_ref, res.T_query_ref)
    np.testing.assert_array_equal(rec.events[-1].T_query_ref, res.T_query_ref)
    assert steps[-1].losses["total"] == pytest.approx(ex["loss_final"]["total"])
    assert all(s.damping is not None for s in steps[:-1]) and steps[-1].brightness.shape == (1, 2)
    assert steps[-1].reprojection_px.shape == (res.n_inliers,) and float(np.median(steps[-1].reprojection_px)) < 0.1
    # a pixel set's residual map: the reference image at a stride of 2 (at most ~160 cells wide), each
    # sample in its cell, its query pixel at full resolution
    maps = steps[-1].patches
    assert maps.mask.shape == (1, 120, 160) and 1500 < maps.mask.sum() <= 2000
    np.testing.assert_allclose(maps.residual[maps.mask], (maps.rendered - maps.observed)[maps.mask])
    assert (maps.uv[maps.mask][:, 0] >= 0).all() and (maps.uv[maps.mask][:, 0] <= ref.width - 1).all()


def test_affine_brightness_invariance(room_pair):
    """Query grey levels a I + b (the luma is linear in RGB): the gain and bias absorb the
    change, the whitened residuals are the same, and so is the pose."""
    ref, query, T_gt = room_pair
    cfg = DirectConfig()
    samples = pixel_samples(ref, cfg)
    T0 = perturb_pose(T_gt, 0.03, 1.5, 0)
    plain = align(ref, query.rgb, query.K, T0, samples, cfg)
    a, b = 0.6, 0.15
    dimmed = query.rgb.astype(np.float64) / 255 * a + b  # float colours in [0.15, 0.75]
    got = align(ref, dimmed, query.K, T0, samples, cfg)
    assert got.status == plain.status == "ok"
    assert pose_errors_np(got.T_query_ref, plain.T_query_ref) == pytest.approx((0, 0), abs=1e-7)
    np.testing.assert_allclose(got.brightness, [a * plain.brightness[0], a * plain.brightness[1] + b], rtol=1e-6)
    assert got.sigma == pytest.approx(a * plain.sigma, rel=1e-6)
    # without the affine model the same change moves the pose (the invariance is the model's doing)
    fixed = DirectConfig(affine_brightness=False)
    moved = pose_errors_np(align(ref, dimmed, query.K, T0, samples, fixed).T_query_ref,
                           align(ref, query.rgb, query.K, T0, samples, fixed).T_query_ref)
    assert moved[0] > 1e-4 or moved[1] > 1e-2


def test_patches_and_the_reprojection_term(room_pair):
    ref, query, T_gt = room_pair
    rec = Recorder(wants={"patches"})
    res = _method(T_gt, direct_patches="48", init_perturb_m="0.02", init_perturb_deg="1").estimate(ref, query, [rec])
    P = res.extras["n_patches"]  # one per 8 x 6 cell holding an inlier: 47 of the 48 here
    assert res.status == "ok" and res.extras["samples"] == "patches" and 45 <= P <= 48
    assert 40 * 16 * 16 < res.extras["n_samples"] <= P * 16 * 16
    t_err, r_err = pose_errors_np(res.T_query_ref, T_gt)
    assert t_err < 3e-3 and r_err < 0.05  # measured 1.2 mm, 0.02 degrees
    last = rec.steps("direct")[-1]
    assert last.patches.mask.shape == (P, 16, 16) and last.patch_counts.sum() == last.patches.mask.sum()
    assert last.patch_losses.shape == (P,)
    # the residual map is the rendered minus the observed grey level where the mask is set
    m = last.patches.mask
    np.testing.assert_allclose(last.patches.residual[m], (last.patches.rendered - last.patches.observed)[m])
    # Six patches alone leave the translation nearly free (measured: 2.1 cm from the 2 cm start,
    # the rotation 1 -> 0.33 degrees); the reprojection term of exact matches beside them fixes it.
    six = _method(T_gt, direct_patches="6", init_perturb_m="0.02", init_perturb_deg="1").estimate(ref, query)
    assert pose_errors_np(six.T_query_ref, T_gt)[1] < 0.5
    both = _method(T_gt, direct_patches="6", reprojection="true", init_perturb_m="0.02",
                   init_perturb_deg="1").estimate(ref, query)
    assert both.status == "ok" and both.extras["direct"]["loss_final"]["reprojection"] < 1.0
    t_err, r_err = pose_errors_np(both.T_query_ref, T_gt)
    assert t_err < 1e-3 and r_err < 0.02


def test_sample_selection(room_pair):
    ref, _, _ = room_pair
    cfg = DirectConfig()
    valid = valid_depth(ref.depth, cfg)
    image = grey(ref.rgb)
    for n in (100, 2000):
        idx = select_gradient_pixels(image, valid, n, cfg.min_gradient)
        assert len(idx) == n == len(np.unique(idx)) and valid.reshape(-1)[idx].all()
    every = select_gradient_pixels(image, valid, 0, cfg.min_gradient)
    np.testing.assert_array_equal(every, np.flatnonzero(valid))
    assert pixel_samples(ref, DirectConfig(direct_pixels=0)).kind == "all"
    # the gradient selection prefers strong gradients: its median is well above all valid pixels'
    gy, gx = np.gradient(image)
    mag = np.hypot(gx, gy).reshape(-1)
    assert np.median(mag[select_gradient_pixels(image, valid, 2000, cfg.min_gradient)]) > 2 * np.median(mag[every])
    # occlusion boundaries are not valid: a depth step of 50% invalidates both sides
    d = np.full((10, 10), 2.0, np.float32)
    d[:, 5:] = 3.0
    v = valid_depth(d, cfg)
    assert not v[:, 4:6].any() and v[1:-1, 1:4].all() and v[1:-1, 6:9].all()
    assert n_levels(cfg, (240, 320)) == 4 and n_levels(cfg, (40, 60)) == 2 and n_levels(cfg, (10, 10)) == 1


def test_no_valid_depth_falls_back_to_the_start(room_pair):
    ref, query, T_gt = room_pair
    cfg = DirectConfig(depth_max=1.0)  # the room is 1.6-4.3 m away
    T0 = perturb_pose(T_gt, 0.02, 1.0, 0)
    res = align(ref, query.rgb, query.K, T0, pixel_samples(ref, cfg), cfg)
    assert res.status == "fallback" and "no reference pixel with valid depth" in res.message
    np.testing.assert_array_equal(res.T_query_ref, T0)


def test_registered_options_parsed_and_checked():
    assert "direct" in available_methods()
    m = get_method("direct", MethodContext(features="gt", options={
        "direct_pixels": "500", "grid": "16x12", "robust": "huber", "reprojection": "true", "ransac_px": "6"}))
    assert m.config == DirectConfig(direct_pixels=500, grid=(16, 12), robust="huber", reprojection=True)
    assert m.pnp.pnp_config.ransac_px == 6.0
    bad = [({"direct_pixels": "-1"}, "DirectConfig.direct_pixels must be an integer >= 0"),
           ({"direct_pixels": "many"}, "direct option 'direct_pixels': expected an integer"),
           ({"robust": "cauchy"}, "DirectConfig.robust must be one of student-t, huber, none"),
           ({"levels": "0"}, r"DirectConfig.levels must be an integer in \[1, 8\]"),
           ({"grid": "8"}, "direct option 'grid': expected 2 ints such as '3x3'"),
           ({"student_nu": "nan"}, "direct option 'student_nu': must be a number, not NaN"),
           ({"lambda_photo": "1"}, "or one of the direct method's own options: direct_pixels")]
    for options, match in bad:
        with pytest.raises(ConfigError, match=match) as info:
            get_method("direct", MethodContext(features="gt", options=options))
        assert "\n" not in str(info.value)


def test_compare_prepares_direct_beside_the_other_methods(room_pair):
    """``nerfels record --method A --method B`` and the viewer's Compare tab build their runs
    through ``pipeline.prepare_compare``: ``direct`` is one of them through the registry."""
    from nerfels.pipeline import MethodSpec, Pair, prepare_compare

    ref, query, T_gt = room_pair
    pair = Pair.of(ref, query)
    context = MethodContext(features="gt", matcher=None)
    runs = prepare_compare(pair, MethodSpec("direct", context), ["pnp", "direct", "planar"],
                           options={"direct": {"iters": 5}, "planar": {"iters": 2}})
    assert list(runs) == ["pnp", "direct", "planar"]
    results = {m: r.estimate() for m, r in runs.items()}
    assert all(r.status == "ok" for r in results.values())
    np.testing.assert_array_equal(results["direct"].T_query_ref_init, results["pnp"].T_query_ref)
    np.testing.assert_array_equal(results["planar"].T_query_ref_init, results["pnp"].T_query_ref)
    t_err, r_err = pose_errors_np(results["direct"].T_query_ref, T_gt)  # PnP is exact here: direct stays near it
    assert t_err < 1e-3 and r_err < 0.02


def test_a_huge_log_gain_in_a_trial_is_finite_not_an_overflow(room_pair):
    """An LM trial can propose a log-gain past exp's range (redkitchen frame-000280 ->
    frame-000330 with six patches raised OverflowError): the residuals stay finite and huge."""
    ref, query, T_gt = room_pair
    cfg = DirectConfig(direct_pixels=200)
    samples = pixel_samples(ref, cfg)
    lv = build_levels(grey(ref.rgb), grey(query.rgb), ref.K, query.K, samples, 1)[0]
    r, valid, J, _ = photometric_terms(lv, samples.points, T_gt, np.array([1000.0, 0.0]))
    assert valid.any() and np.isfinite(r).all() and np.isfinite(J).all()
    assert np.abs(r[valid & (lv.ref_values > 0.05)]).min() > 1e18  # a cost any accepted step beats
