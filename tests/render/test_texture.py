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
