"""``nerfels.solve.fidelity``: closed-form PSNR / NCC / gradient correlation, the exact
splat of the query's own pixels, grid spacings and the Gaussian prefilter."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nerfels.geometry.camera import PinholeCamera
from nerfels.solve.fidelity import (grid_spacing, patch_fidelity, prefilter_sigmas, prefiltered_samples)
from nerfels.solve.joint import JointConfig
from nerfels.solve.patches import image_tensor, sample_bilinear
from nerfels.solve.splat import SplatConfig, SplatPatches


def _random(P=3, h=5, w=4, seed=0):
    g = np.random.default_rng(seed)
    return g.uniform(0.2, 0.8, (P, h * w, 3)), np.ones((P, h * w), bool), (h, w)


def test_closed_forms():
    obs, m, shape = _random()
    f = patch_fidelity(obs, obs, m, shape)
    assert np.isinf(f.psnr).all() and np.allclose(f.ncc, 1) and np.allclose(f.grad_corr, 1)
    # a constant offset d: PSNR = -20 log10 d exactly, correlations untouched
    f = patch_fidelity(obs + 0.05, obs, m, shape)
    np.testing.assert_allclose(f.psnr, -20 * math.log10(0.05), rtol=1e-9)
    assert np.allclose(f.ncc, 1) and np.allclose(f.grad_corr, 1) and np.allclose(f.rmse, 0.05)
    # a gain and per-channel offsets keep NCC 1; an inverted image gives -1
    f = patch_fidelity(2 * obs + np.array([0.1, -0.2, 0.3]), obs, m, shape)
    assert np.allclose(f.ncc, 1) and np.allclose(f.grad_corr, 1)
    f = patch_fidelity(1 - obs, obs, m, shape)
    assert np.allclose(f.ncc, -1) and np.allclose(f.grad_corr, -1)
    # the mask: a patch without pixels is NaN, pixels off the mask do not count
    m2 = m.copy()
    m2[0] = False
    bad = obs.copy()
    bad[1, ~np.arange(20).astype(bool)] += 0.5  # pixel 0 of patch 1 wrong ...
    m2[1, 0] = False  # ... and masked out
    f = patch_fidelity(bad, obs, m2, shape)
    assert np.isnan(f.psnr[0]) and np.isnan(f.ncc[0]) and f.n[0] == 0
    assert np.isinf(f.psnr[1]) and f.n[1] == 19
    # a constant prediction has no NCC and no gradient correlation
    f = patch_fidelity(np.full_like(obs, 0.5), obs, m, shape)
    assert np.isnan(f.ncc).all() and np.isnan(f.grad_corr).all()
    with pytest.raises(ValueError, match="S = h\\*w"):
        patch_fidelity(obs, obs, m, (4, 4))


def test_gradient_correlation_sees_structure_not_level():
    """Two images of equal PSNR against the query: one a shifted copy of its structure, one
    with the structure destroyed; the gradient correlation tells them apart."""
    h = w = 8
    u = np.arange(w)[None, :].repeat(h, 0)
    base = 0.5 + 0.2 * np.sin(u * 0.9)  # [h, w]
    obs = np.repeat(base.reshape(1, -1, 1), 3, 2)
    g = np.random.default_rng(1)
    noise = g.normal(0, 1, obs.shape)
    noise *= 0.05 / math.sqrt((noise ** 2).mean())
    m = np.ones((1, h * w), bool)
    f_off = patch_fidelity(obs + 0.05, obs, m, (h, w))
    f_noise = patch_fidelity(obs + noise, obs, m, (h, w))
    assert f_off.psnr[0] == pytest.approx(f_noise.psnr[0], abs=1e-9)
    assert f_off.grad_corr[0] == pytest.approx(1.0) and f_noise.grad_corr[0] < 0.9


def test_splat_of_the_query_itself_is_exact(wall_pair):
    """The reference's own exact RGB-D splatted back into the reference camera (identity
    pose, footprints far below a pixel) reproduces every masked pixel: PSNR above 100 dB,
    NCC and gradient correlation 1 to 1e-9.  With the default footprints (0.5 px) the
    identity still scores above 30 dB and 0.95, and the splat moved 2 cm sideways loses
    more than 5 dB (measured 9.7-14 dB) and its gradient correlation (0.98 -> 0.79-0.89)."""
    ref = wall_pair.ref
    cam = PinholeCamera.from_K(ref.K, ref.width, ref.height)
    _, X, _, _ = wall_pair.matches(3, 0.0, 0)
    cfg = SplatConfig(sigma_scale=0.01, sigma_min_px=0.05, max_points=1 << 16, mask_alpha=0.5)
    sp = SplatPatches(image_tensor(ref.rgb), ref.depth, X, cam, cam, cfg, T_query_ref_init=np.eye(4))
    T = torch.eye(4, dtype=torch.float64)
    pred = sp.predict(T)
    obs, inside = sample_bilinear(image_tensor(ref.rgb), pred.uv)
    m = pred.mask & inside
    assert int(m.sum()) > 300
    f = patch_fidelity(pred.colour, obs, m, sp.patch_shape)
    assert (f.psnr > 100).all(), f.psnr
    assert np.allclose(f.ncc, 1, atol=1e-9) and np.allclose(f.grad_corr, 1, atol=1e-9)
    sd = SplatPatches(image_tensor(ref.rgb), ref.depth, X, cam, cam, SplatConfig(), T_query_ref_init=np.eye(4))
    p0 = sd.predict(T)
    f0 = patch_fidelity(p0.colour, obs, p0.mask & inside, sd.patch_shape)
    T2 = T.clone()
    T2[0, 3] = 0.02
    p2 = sd.predict(T2)
    f2 = patch_fidelity(p2.colour, obs, p2.mask & inside, sd.patch_shape)
    assert (f0.psnr > 30).all() and (f0.grad_corr > 0.95).all(), (f0.psnr, f0.grad_corr)
    assert (f2.psnr < f0.psnr - 5).all() and (f2.grad_corr < f0.grad_corr - 0.07).all(), (f2.psnr, f2.grad_corr)


def test_grid_spacing_and_prefilter():
    h, w = 4, 5
    vv, uu = np.meshgrid(10 + 6.0 * np.arange(h), 20 + 4.0 * np.arange(w), indexing="ij")
    uv = torch.from_numpy(np.stack([uu.reshape(-1), vv.reshape(-1)], -1)[None].repeat(2, 0))
    uv[1] = uv[1] * 0 + uv[1, :1]  # degenerate second patch: every sample on one pixel
    np.testing.assert_allclose(grid_spacing(uv, (h, w)), [5.0, 0.0])
    np.testing.assert_allclose(prefilter_sigmas(uv, (h, w), 0.5), [2.5, 0.0])
    np.testing.assert_allclose(prefilter_sigmas(uv, (h, w), 0.33), [1.75, 0.0])  # 1.65 -> 0.25 px steps
    # a linear ramp is its own Gaussian blur away from the border; a 2 px checkerboard blurs to grey
    H, W = 60, 80
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    ramp = torch.from_numpy(np.stack([0.2 + 0.005 * xx, 0.1 + 0.004 * yy, 0.3 + 0.002 * (xx + yy)]))
    obs, inside = prefiltered_samples(ramp, uv, [2.5, 0.0])
    ref, _ = sample_bilinear(ramp, uv)
    assert bool(inside.all())
    np.testing.assert_allclose(obs.numpy(), ref.numpy(), atol=1e-9)
    cb = torch.from_numpy(np.repeat((((xx + yy) % 2) * 1.0)[None], 3, 0))
    obs, _ = prefiltered_samples(cb, uv, [2.5, 0.0])
    assert np.abs(obs[0].numpy() - 0.5).max() < 1e-3  # blurred: grey
    assert set(np.unique(obs[1].numpy())) <= {0.0, 1.0}  # sigma 0: the pixels as given
    with pytest.raises(ValueError, match="2 patches"):
        prefiltered_samples(cb, uv, [1.0])


def test_query_prefilter_config():
    assert JointConfig().query_prefilter == 0.0
    from nerfels.errors import ConfigError

    with pytest.raises(ConfigError, match="query_prefilter"):
        JointConfig(query_prefilter=-1.0)
    with pytest.raises(ConfigError, match="query_prefilter"):
        JointConfig(query_prefilter=0.5, query_blur_match=(0.0, 1.0))


def test_query_prefilter_is_the_blur_of_each_patchs_spacing():
    """The exact slanted plane of ``test_blur_match`` (planar patches sampling every query
    pixel, spacing 1 px): ``query_prefilter=1`` blurs every patch by 1 px, so its cost,
    Jacobian and noise scale are those of ``query_blur_px=1``; ``query_prefilter=2`` those
    of a 2 px blur; the choices are logged per patch."""
    from nerfels.geometry.se3 import se3_exp
    from tests.solve.test_blur_match import XY, _config, _problem, _T_true

    T = se3_exp(torch.tensor([0.002, -0.001, 0.001, 0.004, 0.002, -0.003], dtype=torch.float64)) @ _T_true()
    for f in (1.0, 2.0):
        a = _problem(_config(query_prefilter=f), T)
        b = _problem(_config(query_blur_px=f), T)
        ta, tb = a._terms(T, jacobian=True), b._terms(T, jacobian=True)
        assert float(ta[0].total) == pytest.approx(float(tb[0].total), rel=1e-12)
        assert torch.allclose(ta[1][-1].J, tb[1][-1].J, rtol=1e-10, atol=1e-14)
        assert a.sigma_photo == pytest.approx(b.sigma_photo, rel=1e-12)
        assert a._blur_log == [[f] * len(XY)]
