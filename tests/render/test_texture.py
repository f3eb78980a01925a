"""Textured Nerfels: texture lookup against grid_sample, its adjoint splat, gradients, and the
textured decoder through the renderer (latents vs lookup tables vs per-ray copies)."""

import math

import pytest
import torch
import torch.nn.functional as F

from nerfels.geometry.se3 import make_pose, se3_exp
from nerfels.render import DecoderConfig, NerfelDecoder, RenderConfig, render_nerfels, render_rays
from nerfels.render.texture import TextureLookup, residual_texture, splat_texture, split_latent, texture_side


def _table(K, R, seed=0, dtype=torch.float64):
    return torch.randn(K, R, R, 3, generator=torch.Generator().manual_seed(seed), dtype=dtype)


def _points(shape, seed=1, dtype=torch.float64):
    return 2.2 * torch.rand(*shape, 3, generator=torch.Generator().manual_seed(seed), dtype=dtype) - 1.1


def test_lookup_equals_grid_sample_with_aligned_corners():
    K, R = 3, 7
    table = _table(K, R)
    x = _points((K, 50))
    got = TextureLookup(table, torch.arange(K)[:, None]).sample(x)  # [K, 50, 3]
    ref = F.grid_sample(table.permute(0, 3, 1, 2), x[:, :, None, :2], mode="bilinear", padding_mode="border",
                        align_corners=True)[..., 0].permute(0, 2, 1)
    torch.testing.assert_close(got, ref, rtol=0, atol=1e-12)


def test_texel_centres_read_exactly():
    R = 5
    table = _table(1, R)
    s = torch.linspace(-1, 1, R, dtype=torch.float64)
    yy, xx = torch.meshgrid(s, s, indexing="ij")
    x = torch.stack([xx, yy, torch.zeros_like(xx)], -1).reshape(1, -1, 3)
    got = TextureLookup(table, torch.zeros(1, 1, dtype=torch.long)).sample(x).reshape(R, R, 3)
    torch.testing.assert_close(got, table[0], rtol=0, atol=1e-12)


def test_lookup_gradcheck_table_and_points():
    table = _table(2, 4).requires_grad_(True)
    x = (0.9 * (2 * torch.rand(2, 6, 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64) - 1)
         ).requires_grad_(True)
    idx = torch.tensor([[1], [0]])
    assert torch.autograd.gradcheck(lambda t, p: TextureLookup(t, idx).sample(p), (table, x))


def test_splat_is_the_adjoint_of_lookup():
    R, n = 6, 40
    table = _table(1, R)
    x = _points((n,))
    v = torch.randn(n, 3, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    lhs = (TextureLookup(table, torch.zeros(1, dtype=torch.long)).sample(x) * v).sum()
    acc, _ = splat_texture(x[:, :2], v, R)
    torch.testing.assert_close(lhs, (table[0] * acc).sum(), rtol=1e-12, atol=1e-12)


def test_residual_texture_recovers_a_constant_colour_everywhere_it_is_observed():
    xy = 2 * torch.rand(4000, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64) - 1
    target = torch.full((4000, 3), 0.8, dtype=torch.float64)
    tex = residual_texture(xy, target, 0.5, 8)
    # base 0.5 has logit 0, so the residual is logit(0.8) at every texel
    torch.testing.assert_close(tex, torch.full_like(tex, math.log(0.8 / 0.2)), rtol=0, atol=1e-12)


def test_texture_side_and_split_latent_reject_bad_lengths():
    assert texture_side(3 * 16 * 16) == 16
    with pytest.raises(ValueError, match="3 R"):
        texture_side(50)
    latent = torch.zeros(4, 1, 8 + 3 * 9)
    code, lookup = split_latent(latent, 8, torch.zeros(4, 5, 3))
    assert code.shape == (4, 1, 8) and lookup.table.shape == (4, 3, 3, 3)
    assert lookup.index.expand(4, 5)[2].tolist() == [2] * 5


def _decoders(R=6):
    torch.manual_seed(0)
    tex = NerfelDecoder(DecoderConfig.preset("textured", texture_res=R, code_dim=8)).double()
    plain = NerfelDecoder(DecoderConfig.preset("cpu", code_dim=8)).double()
    plain.load_state_dict(tex.state_dict())
    return tex, plain


def test_zero_texture_renders_the_plain_mlp_and_texture_leaves_density_alone():
    tex, plain = _decoders()
    x = _points((10, 4)) * 0.8
    d = F.normalize(torch.randn(10, 1, 3, dtype=torch.float64), dim=-1)
    code = F.normalize(torch.randn(10, 1, 8, dtype=torch.float64), dim=-1)
    latent0 = torch.cat([code, torch.zeros(10, 1, 3 * 36, dtype=torch.float64)], -1)
    s0, c0 = tex(x, d, latent0)
    s1, c1 = plain(x, d, code)
    torch.testing.assert_close(s0, s1, rtol=0, atol=0)
    torch.testing.assert_close(c0, c1, rtol=0, atol=0)
    latent = torch.cat([code, torch.randn(10, 1, 3 * 36, dtype=torch.float64)], -1)
    s2, c2 = tex(x, d, latent)
    torch.testing.assert_close(s2, s1, rtol=0, atol=0)
    assert (c2 - c1).abs().max() > 1e-2


def test_renderer_lookup_equals_per_nerfel_latent_renders():
    """render_nerfels with a [K, L] latent table (texture lookups by index) equals each
    Nerfel rendered alone from its latent, and render_rays with code_index equals per-ray copies."""
    tex, _ = _decoders()
    K, L = 3, 8 + 3 * 36
    g = torch.Generator().manual_seed(2)
    latents = torch.randn(K, L, generator=g, dtype=torch.float64)
    T_nc = make_pose(torch.eye(3, dtype=torch.float64).expand(K, 3, 3), torch.tensor(
        [[0.8, 0.0, -2.0], [0.0, 0.0, -2.0], [-0.8, 0.05, -2.1]], dtype=torch.float64))
    T_nc = se3_exp(0.05 * torch.randn(K, 6, generator=g, dtype=torch.float64)) @ T_nc
    cfg = RenderConfig(n_coarse=12)
    o = torch.zeros(200, 3, dtype=torch.float64)
    d = torch.cat([0.6 * (2 * torch.rand(200, 2, generator=g, dtype=torch.float64) - 1),
                   torch.ones(200, 1, dtype=torch.float64)], -1)
    joint = render_nerfels(tex, latents, T_nc, o, d, cfg).final
    # The spheres are apart: compare each Nerfel on the rays that meet its sphere alone.
    for k in range(K):
        Rk, tk = T_nc[k, :3, :3], T_nc[k, :3, 3]
        alone = render_rays(tex, latents[k], o @ Rk.T + tk, d @ Rk.T, cfg).final
        only_k = torch.zeros(200, dtype=torch.bool)
        only_k[joint.ray_index[joint.nerfel_index == k]] = True
        for j in range(K):
            if j != k:
                only_k[joint.ray_index[joint.nerfel_index == j]] = False
        assert only_k.sum() > 5
        torch.testing.assert_close(joint.rgb[only_k], alone.rgb[only_k], rtol=1e-10, atol=1e-12)
    idx = torch.randint(0, K, (200,), generator=g)
    o_n, d_n = torch.zeros(200, 3, dtype=torch.float64), d.clone()
    o_n[:, 2] = -1.0
    by_index = render_rays(tex, latents, o_n, d_n, cfg, code_index=idx).final
    by_copy = render_rays(tex, latents[idx], o_n, d_n, cfg).final
    torch.testing.assert_close(by_index.rgb, by_copy.rgb, rtol=0, atol=1e-12)
    torch.testing.assert_close(by_index.alpha, by_copy.alpha, rtol=0, atol=1e-12)


# ------------------------------------------------------------------ resampling and roughness


def _read(table, x):  # table [K, R, R, 3], x [K, n, 3] -> [K, n, 3]
    return TextureLookup(table, torch.arange(table.shape[0])[:, None]).sample(x)


@pytest.mark.parametrize("R_new", [11, 16, 21])
def test_resampled_texture_reads_the_old_one_everywhere_when_its_grid_nests(R_new):
    """R' - 1 a multiple of R - 1 (6 -> 11, 16, 21): every new cell lies in one old cell,
    where the old reading is bilinear, so the new texture reads the same at any point."""
    from nerfels.render.texture import resample_texture

    old = _table(3, 6)
    new = resample_texture(old, R_new)
    assert new.shape == (3, R_new, R_new, 3) and new.dtype == old.dtype
    x = _points((3, 400))  # some beyond the square: both clamp
    torch.testing.assert_close(_read(new, x), _read(old, x), rtol=0, atol=1e-12)


def test_resampled_float32_texture_renders_the_old_one_to_float_rounding():
    from nerfels.render.texture import resample_texture

    old = _table(2, 16, dtype=torch.float32)
    new = resample_texture(old, 31)
    x = _points((2, 300))
    d = (_read(new.double(), x) - _read(old.double(), x)).abs().max()
    assert float(d) < 4 * float(old.abs().max()) * 2.0 ** -23


def test_resampling_at_an_unnested_side_reads_the_old_at_its_own_texels_and_keeps_a_linear_texture():
    """6 -> 8: exact at the new texels; between them only a texture that is linear in
    (x, y) (which bilinear reproduces on any grid) is kept everywhere."""
    from nerfels.render.texture import resample_texture

    old = _table(1, 6)
    new = resample_texture(old, 8)
    s = torch.linspace(-1, 1, 8, dtype=torch.float64)
    yy, xx = torch.meshgrid(s, s, indexing="ij")
    at_texels = torch.stack([xx, yy, torch.zeros_like(xx)], -1).reshape(1, -1, 3)
    torch.testing.assert_close(_read(old, at_texels).reshape(8, 8, 3), new[0], rtol=0, atol=1e-12)
    x = _points((1, 300))
    assert float((_read(new, x) - _read(old, x)).abs().max()) > 1e-3  # a random texture is not kept between
    g = torch.linspace(-1, 1, 6, dtype=torch.float64)
    gy, gx = torch.meshgrid(g, g, indexing="ij")
    lin = torch.stack([0.7 * gx - 0.2 * gy + 0.1, -1.3 * gy, 2.0 * gx], -1)[None]  # [1, 6, 6, 3]
    torch.testing.assert_close(_read(resample_texture(lin, 8), x), _read(lin, x), rtol=0, atol=1e-12)


def test_resample_texture_refuses_bad_shapes_and_sides():
    from nerfels.render.texture import resample_texture

    with pytest.raises(ValueError, match="R >= 2"):
        resample_texture(_table(1, 4), 1)
    with pytest.raises(ValueError, match=r"\[..., R, R, 3\]"):
        resample_texture(torch.zeros(1, 4, 5, 3), 8)


@pytest.mark.parametrize("R", [2, 5, 40])
def test_roughness_of_a_linear_texture_is_its_squared_gradient(R):
    """T_c = a_c x + b_c y + e_c: every difference quotient is a_c (or b_c), so the
    roughness is mean_c (a_c^2 + b_c^2) exactly, at any side."""
    from nerfels.render.texture import texture_roughness

    a, b = torch.tensor([0.5, -2.0, 3.0], dtype=torch.float64), torch.tensor([1.5, 0.0, -0.25], dtype=torch.float64)
    g = torch.linspace(-1, 1, R, dtype=torch.float64)
    gy, gx = torch.meshgrid(g, g, indexing="ij")
    T = gx[..., None] * a + gy[..., None] * b + torch.tensor([0.3, 0.1, -4.0], dtype=torch.float64)
    want = float((a ** 2 + b ** 2).mean())
    assert float(texture_roughness(T)) == pytest.approx(want, rel=1e-12)
    assert float(texture_roughness(torch.stack([T, T]))) == pytest.approx(want, rel=1e-12)  # a mean over Nerfels


def test_roughness_converges_to_the_integral_of_a_smooth_texture():
    """T = sin(pi x) cos(pi y / 2): (1/4) int_{[-1,1]^2} |grad T|^2 = (1/4) (pi^2 int cos^2(pi x)
    int cos^2(pi y / 2) + (pi / 2)^2 int sin^2(pi x) int sin^2(pi y / 2)) = (pi^2 + pi^2 / 4) / 4,
    each of the four integrals over [-1, 1] being 1."""
    from nerfels.render.texture import texture_roughness

    R = 401
    g = torch.linspace(-1, 1, R, dtype=torch.float64)
    gy, gx = torch.meshgrid(g, g, indexing="ij")
    T = (torch.sin(math.pi * gx) * torch.cos(0.5 * math.pi * gy))[..., None]
    assert float(texture_roughness(T)) == pytest.approx((math.pi ** 2 + math.pi ** 2 / 4) / 4, rel=2e-2)


def test_roughness_gradient_against_finite_differences_and_its_closed_form():
    """gradcheck, and the closed form d rough / d T = 2 inv_h^2 (-Lap_x T / n_x - Lap_y T / n_y)
    at an interior texel (n_x = n_y = the number of differences times channels)."""
    from nerfels.render.texture import texture_roughness

    T = _table(2, 5).requires_grad_(True)
    assert torch.autograd.gradcheck(texture_roughness, (T,))
    (g,) = torch.autograd.grad(texture_roughness(T), T)
    R, inv_h = 5, 2.0
    n = 2 * R * (R - 1) * 3
    t = T.detach()
    i, j = 2, 3
    lap_x = 2 * t[0, i, j] - t[0, i, j - 1] - t[0, i, j + 1]
    lap_y = 2 * t[0, i, j] - t[0, i - 1, j] - t[0, i + 1, j]
    torch.testing.assert_close(g[0, i, j], 2 * inv_h ** 2 * (lap_x + lap_y) / n, rtol=1e-12, atol=1e-14)
