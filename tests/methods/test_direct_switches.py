"""The ``direct`` method's switches toward the patch methods' photometric term (docs/results.md
§3.31): colour residuals (``channels=rgb``), the noise scale held per level
(``sigma_update=start``) and the patch methods' half-pixel-centred patch grid
(``patch_grid=centred``).  Each against an exact reference: float64 central differences of
the RGB Jacobian, grey images run as RGB giving the grey run's pose, an odd centred grid
being the integer grid, a counted noise-scale estimate."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.methods.direct import (DirectConfig, OUTSIDE_S, Problem, _unit_rgb, align, bilinear, build_levels,
                                    patch_samples, photometric_terms, pixel_samples, residual_scale, se3_exp_np)
from nerfels.solve.joint import perturb_pose

from ._direct_checks import assert_jacobians_match_central_differences


@pytest.fixture(scope="module")
def room_pair():
    from nerfels.data.synth import antialiased_room_pair

    return antialiased_room_pair(0, 1)


def test_rgb_jacobian_matches_central_differences(room_pair):
    ref, query, T_gt = room_pair
    samples = pixel_samples(ref, DirectConfig(direct_pixels=300)).with_channels(3)
    assert len(samples) == 900 and (samples.channel[:6] == [0, 1, 2, 0, 1, 2]).all()
    levels = build_levels(_unit_rgb(ref.rgb), _unit_rgb(query.rgb), ref.K, query.K, samples, 2)
    T = perturb_pose(T_gt, 0.01, 0.5, 3)
    ab = np.array([0.1, -0.05])
    for lv, r, valid, uv in assert_jacobians_match_central_differences(levels, samples.points, T, ab, min_smooth=600):
        # each channel's residual is that channel's bilinear read minus the reference's
        ch = samples.channel
        want = np.where(valid, bilinear(lv.query, uv[:, 0], uv[:, 1], ch)[0]
                        - (np.exp(ab[0]) * lv.ref_values + ab[1]), 0.0)
        np.testing.assert_allclose(r, want, atol=1e-15)


def test_grey_images_run_as_rgb_give_the_grey_pose(room_pair):
    """R = G = B: every colour residual is the grey residual, three times; the noise scale
    (median / Student-t fixed point of the same values), the mean cost and so the pose agree."""
    ref, query, T_gt = room_pair
    g = lambda f: np.repeat(np.round(0.299 * f.rgb[..., :1] + 0.587 * f.rgb[..., 1:2]  # noqa: E731
                                     + 0.114 * f.rgb[..., 2:]).astype(np.uint8), 3, -1)
    ref_g = dataclasses.replace(ref, rgb=g(ref))
    q_rgb = g(query)
    T0 = perturb_pose(T_gt, 0.02, 1.0, 1)
    grey_cfg = DirectConfig(direct_pixels=500)
    samples = pixel_samples(ref_g, grey_cfg)
    a = align(ref_g, q_rgb, query.K, T0, samples, grey_cfg)
    b = align(ref_g, q_rgb, query.K, T0, samples, dataclasses.replace(grey_cfg, channels="rgb"))
    assert a.status == b.status == "ok" and b.n_samples == 3 * a.n_samples
    assert pose_errors_np(a.T_query_ref, b.T_query_ref) == pytest.approx((0, 0), abs=1e-9)
    assert b.sigma == pytest.approx(a.sigma, rel=1e-9) and b.iterations == a.iterations
    # and the colour run on the real colours recovers the truth as the grey one does
    c = align(ref, query.rgb, query.K, T0, pixel_samples(ref, grey_cfg), dataclasses.replace(grey_cfg, channels="rgb"))
    t_err, r_err = pose_errors_np(c.T_query_ref, T_gt)
    assert c.status == "ok" and t_err < 2e-3 and r_err < 0.03


def test_centred_patch_grid(room_pair):
    ref, _, _ = room_pair
    centres = np.array([[100.0, 80.0], [200.0, 150.0], [60.0, 200.0]])
    odd = DirectConfig(direct_patches=3, patch_size=15)
    a = patch_samples(ref, centres, odd)
    b = patch_samples(ref, centres, dataclasses.replace(odd, patch_grid="centred"))
    # an odd window about an integer centre: the same pixels either way
    np.testing.assert_array_equal(a.xy, b.xy)
    np.testing.assert_array_equal(a.points, b.points)
    # an even window about a fractional keypoint: offsets i - 7.5, the colour read in between
    frac = centres + [0.3, -0.2]
    cfg = DirectConfig(direct_patches=3, patch_size=16, patch_grid="centred")
    c = patch_samples(ref, frac, cfg)
    first = c.group == 0
    assert c.xy[first].min(0) == pytest.approx(frac[0] - 7.5) and c.xy[first].max(0) == pytest.approx(frac[0] + 7.5)
    iu, iv = np.rint(c.xy[:, 0]).astype(int), np.rint(c.xy[:, 1]).astype(int)
    np.testing.assert_allclose(c.points[:, 2], ref.depth[iv, iu], rtol=1e-6)  # the nearest pixel's depth
    lv = build_levels(np.asarray(ref.rgb[..., 1], np.float64), np.asarray(ref.rgb[..., 1], np.float64),
                      ref.K, ref.K, c, 1)[0]
    u0, v0 = np.floor(c.xy[:, 0]).astype(int), np.floor(c.xy[:, 1]).astype(int)
    fu, fv = c.xy[:, 0] - u0, c.xy[:, 1] - v0
    G = np.asarray(ref.rgb[..., 1], np.float64)
    want = ((1 - fv) * ((1 - fu) * G[v0, u0] + fu * G[v0, u0 + 1]) + fv * ((1 - fu) * G[v0 + 1, u0] + fu * G[v0 + 1, u0 + 1]))
    np.testing.assert_allclose(lv.ref_values, want, rtol=1e-12)
    with pytest.raises(ConfigError, match="patch_grid"):
        DirectConfig(patch_grid="half")
    with pytest.raises(ConfigError, match="channels"):
        DirectConfig(channels="lab")
    with pytest.raises(ConfigError, match="sigma_update"):
        DirectConfig(sigma_update="never")


@pytest.mark.parametrize("update", ["linearisation", "start"])
def test_sigma_update_counts(room_pair, update):
    """``start``: the noise scale is estimated once a level; ``linearisation``: also after every
    accepted step."""
    from nerfels.methods.direct_problem import solve
    from nerfels.solve.events import Emitter

    ref, query, T_gt = room_pair
    cfg = DirectConfig(direct_pixels=300, levels=2, sigma_update=update)
    samples = pixel_samples(ref, cfg)
    from nerfels.methods.direct import grey

    levels = build_levels(grey(ref.rgb), grey(query.rgb), ref.K, query.K, samples, 2)
    calls = []

    def scale(r):
        calls.append(len(r))
        return residual_scale(r, cfg)

    run = solve([Problem(lv, samples, cfg, None) for lv in levels], perturb_pose(T_gt, 0.02, 1.0, 0), np.zeros(2),
                Emitter(()), None, scale, se3_exp_np, OUTSIDE_S)
    accepted = sum(lv["iterations"] - lv["rejected"] for lv in run.log)
    assert len(run.log) == 2 and accepted > 2
    assert len(calls) == (2 if update == "start" else 2 + accepted)
    # the scale is what residual_scale gives on the residuals it was handed (the samples in the image)
    assert all(0 < n <= len(samples) for n in calls)
