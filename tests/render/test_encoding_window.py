"""The coarse-to-fine window of the point encoding (BARF; ``nerfels.render.encoding``,
``WindowedDecoder``, ``NerfelPatches.windowed``, docs/results.md §3.45): BARF's weights,
band ``k`` exactly zero for ``alpha <= k``, the identity at ``alpha = L`` (a bit-identical
render), and the windowed MLP's pose Jacobian against central differences at an
intermediate ``alpha``."""

from __future__ import annotations

import math

import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry import PinholeCamera, make_pose, random_rotation, se3_exp, se3_inverse
from nerfels.render import DecoderConfig, NerfelDecoder, RenderConfig, render_nerfels
from nerfels.render.baked import BakeConfig
from nerfels.render.decoder import WindowedDecoder
from nerfels.render.encoding import frequency_window, positional_encoding
from nerfels.solve.nerfel_patches import NerfelPatches, bake_nerfels

f64 = torch.float64
R_S = 0.3

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _decoder(seed=0, n_freqs=4):
    torch.manual_seed(seed)
    dec = NerfelDecoder(DecoderConfig(width=32, depth=3, skips=(0,), view_width=16, n_freqs_xyz=n_freqs,
                                      n_freqs_dir=2, code_dim=8, texture_res=8)).double().eval().requires_grad_(False)
    g = torch.Generator().manual_seed(seed + 1)
    codes = torch.nn.functional.normalize(torch.randn(3, 8, generator=g, dtype=f64), dim=-1)
    tex = torch.randn(3, 8 * 8 * 3, generator=g, dtype=f64)
    return dec, torch.cat([codes, tex], -1)


def _patches(dec, lat, **kw):
    cam = PinholeCamera(120.0, 120.0, 39.5, 29.5, 80, 60)
    R = random_rotation((3,), generator=torch.Generator().manual_seed(5), dtype=f64)
    T_rn = make_pose(R, torch.tensor([[0.0, 0.0, 1.0], [0.25, 0.05, 1.3], [-0.25, -0.05, 1.1]], dtype=f64))
    T_qr = se3_exp(torch.tensor([0.0, math.radians(2.0), 0.0, -0.04, 0.0, 0.0], dtype=f64))
    grid = bake_nerfels(dec, lat, T_rn, BakeConfig(resolution=16, radius=R_S))
    render = RenderConfig(radius=R_S, n_coarse=16, n_fine=0)
    return NerfelPatches(dec, lat, T_rn, T_qr, cam, render, baked=grid, patch_size=6, background=0.25, **kw), T_qr


def test_window_weights_are_barfs():
    L = 6
    for alpha in (0.0, 0.3, 1.0, 2.5, 4.75, 6.0, 9.0):
        w = frequency_window(alpha, L)
        for k in range(L):
            x = min(max(alpha - k, 0.0), 1.0)
            assert math.isclose(float(w[k]), (1 - math.cos(math.pi * x)) / 2, abs_tol=1e-15)
            if alpha <= k:
                assert float(w[k]) == 0.0
            if alpha >= k + 1:
                assert float(w[k]) == 1.0


def test_band_k_is_zero_below_alpha_k_and_identity_at_L():
    g = torch.Generator().manual_seed(0)
    p = torch.rand(5, 7, 3, generator=g, dtype=f64) * 2 - 1
    L, D = 5, 3
    plain = positional_encoding(p, L)
    assert torch.equal(positional_encoding(p, L, alpha=float(L)), plain)  # bit for bit
    assert torch.equal(positional_encoding(p, L, alpha=L + 3.5), plain)
    assert torch.equal(positional_encoding(p, L, alpha=None), plain)
    for alpha in (0.0, 1.0, 2.4, 3.0):
        enc = positional_encoding(p, L, alpha=alpha)
        assert torch.equal(enc[..., :D], p)  # the raw input is never windowed
        sin, cos = enc[..., D:D + L * D], enc[..., D + L * D:]
        for k in range(L):
            band = slice(k * D, (k + 1) * D)
            w = (1 - math.cos(math.pi * min(max(alpha - k, 0.0), 1.0))) / 2
            if alpha <= k:
                assert float(sin[..., band].abs().max()) == 0.0 and float(cos[..., band].abs().max()) == 0.0
            torch.testing.assert_close(sin[..., band], w * plain[..., D + k * D:D + (k + 1) * D], rtol=0, atol=1e-15)
            torch.testing.assert_close(cos[..., band], w * plain[..., D + L * D + k * D:D + L * D + (k + 1) * D],
                                       rtol=0, atol=1e-15)


def test_windowed_decoder_at_L_renders_bit_identically():
    dec, lat = _decoder()
    L = dec.config.n_freqs_xyz
    R = random_rotation((3,), generator=torch.Generator().manual_seed(2), dtype=f64)
    T = se3_inverse(make_pose(R, torch.tensor([[0.0, 0.05, 1.0], [0.12, -0.05, 1.2], [-0.1, 0.0, 0.9]], dtype=f64)))
    s = torch.linspace(-0.4, 0.4, 16, dtype=f64)
    v, u = torch.meshgrid(s, s, indexing="ij")
    d = torch.stack([u, v, torch.ones_like(u)], -1).reshape(-1, 3)
    o = torch.zeros_like(d)
    cfg = RenderConfig(radius=R_S, n_coarse=16, n_fine=0)
    plain = render_nerfels(dec, lat, T, o, d, cfg).final
    at_L = render_nerfels(WindowedDecoder(dec, L), lat, T, o, d, cfg).final
    assert float(plain.alpha.max()) > 0.3
    assert torch.equal(at_L.rgb, plain.rgb) and torch.equal(at_L.alpha, plain.alpha)
    low = render_nerfels(WindowedDecoder(dec, 1.5), lat, T, o, d, cfg).final
    assert float((low.rgb - plain.rgb).abs().max()) > 1e-3  # the window changes the field below L
    # the patch model: windowed at L renders as the trained one; the same parameters, not a copy
    pm, T_qr = _patches(dec, lat, density="mlp", colour="mlp")
    wl = pm.windowed(float(L))
    assert torch.equal(wl.predict(T_qr).colour, pm.predict(T_qr).colour)
    assert wl.decoder.base is dec and wl.config()["pe_alpha"] == float(L) and "pe_alpha" not in pm.config()
    assert pm.decoder is dec  # the original is untouched


@pytest.mark.parametrize("parts", [("mlp", "mlp"), ("mlp", "baked")])
def test_windowed_patch_jacobian_matches_central_differences(parts):
    dec, lat = _decoder(3)
    density, colour = parts
    pm, T_qr = _patches(dec, lat, density=density, colour=colour)
    wm = pm.windowed(2.4)  # band 2 part-weighted, band 3 off
    pred, J = wm.predict_with_jacobian(T_qr)
    torch.testing.assert_close(pred.colour, wm.predict(T_qr).colour, rtol=0, atol=1e-12)
    assert float((pred.colour - pm.predict(T_qr).colour).abs().max()) > 1e-4
    w = torch.rand(*pred.colour.shape, generator=torch.Generator().manual_seed(0), dtype=f64)
    g = (J * w[..., None]).sum((0, 1, 2))

    def f(xi):
        return float((wm.predict(se3_exp(xi) @ T_qr).colour * w).sum())

    eps = 1e-6 if colour == "mlp" else 1e-7  # trilinear kinks on cell faces: a short step
    fd = torch.tensor([(f(eps * e) - f(-eps * e)) / (2 * eps) for e in torch.eye(6, dtype=f64)], dtype=f64)
    assert float(g.abs().max()) > 0.1
    torch.testing.assert_close(g, fd, rtol=2e-3, atol=1e-5 * float(g.abs().max()))


def test_bad_window_values():
    dec, lat = _decoder()
    for bad in (-1.0, float("nan"), float("inf"), "3"):
        with pytest.raises(ConfigError, match="alpha"):
            WindowedDecoder(dec, bad)
        with pytest.raises(ValueError, match="alpha"):
            frequency_window(bad, 4)
    pm, _ = _patches(dec, lat)  # the bake: density and colour from the grid
    with pytest.raises(ConfigError, match="needs an MLP"):
        pm.windowed(2.0)
