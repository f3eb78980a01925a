"""Batched renderer against the per-ray reference (values and gradients), analytic fields, gradcheck."""

import math

import pytest
import torch
from torch import nn

from nerfels.errors import ConfigError
from nerfels.geometry import make_pose, random_rotation, se3_inverse
from nerfels.render import DecoderConfig, NerfelDecoder, RenderConfig, render_nerfels, render_rays
from nerfels.render.reference import render_nerfels_reference, render_rays_reference

f64 = torch.float64


def _tiny_decoder(seed=0, separate_fine=True, code_dim=4):
    torch.manual_seed(seed)
    cfg = DecoderConfig(code_dim=code_dim, width=12, depth=3, skips=(0,), view_width=6, n_freqs_xyz=3,
                        n_freqs_dir=2, separate_fine=separate_fine)
    dec = NerfelDecoder(cfg).double()
    with torch.no_grad():
        for p in dec.parameters():
            p.normal_(0.0, 0.6)  # far from the default init: strong, varied densities
    return dec


def _scene(seed=0):
    """Camera at the origin looking along +z and four Nerfels (radius 0.3):
    A at z = 1, B overlapping A, C containing the camera centre, D seen by no ray."""
    g = torch.Generator().manual_seed(seed)
    centres = torch.tensor([[0.0, 0.0, 1.0], [0.25, 0.05, 1.3], [0.05, 0.0, 0.1], [3.0, 3.0, 1.0]], dtype=f64)
    R = random_rotation((4,), generator=g, dtype=f64)
    T_nerfel_cam = se3_inverse(make_pose(R, centres))
    codes = torch.randn(4, 4, generator=g, dtype=f64)
    d = torch.tensor([[0.0, 0.0, 1.0],  # A, B, C
                      [0.18, 0.03, 1.0],  # through the A/B overlap
                      [0.3, 0.0, 1.0],  # B and C only
                      [-0.2, 0.1, 1.0],  # A's rim and C
                      [0.0, 0.0, 1.0],  # origin outside everything: misses all
                      [0.3, 0.1, 1.5]], dtype=f64)  # not unit length
    o = torch.zeros_like(d)
    o[4] = torch.tensor([0.0, 2.0, 0.0])
    o[5] = torch.tensor([0.01, -0.02, 0.03])
    return codes, T_nerfel_cam, o, d


@pytest.mark.parametrize("n_fine, separate_fine", [(0, False), (5, True), (5, False)])
def test_render_nerfels_matches_reference_values_and_gradients(n_fine, separate_fine, compare_passes):
    dec = _tiny_decoder(separate_fine=separate_fine)
    codes, T, o, d = _scene()
    config = RenderConfig(n_coarse=6, n_fine=n_fine)
    inputs = [x.clone().requires_grad_() for x in (codes, T, o, d)]
    params = list(dec.parameters())
    fast = render_nerfels(dec, *inputs, config)
    ref = render_nerfels_reference(dec, *inputs, config)
    # The scene exercises what it claims: misses, overlaps, an origin inside a sphere.
    hits_per_ray = torch.bincount(fast.coarse.ray_index, minlength=6)
    assert hits_per_ray[4] == 0 and int(hits_per_ray.max()) == 3
    assert 3 not in fast.coarse.nerfel_index.tolist()
    inside = fast.coarse.t_samples[fast.coarse.nerfel_index == 2]  # camera centre inside C: near = 0
    torch.testing.assert_close(inside[:, 0] * 2 * config.n_coarse, inside[:, -1] * 2 * config.n_coarse
                               / (2 * config.n_coarse - 1))
    grads = compare_passes(fast, ref, inputs + params, grad_atol=1e-11)
    assert (n_fine == 0) == ("fine" not in grads)
    for name, g in grads.items():
        f = getattr(fast, name)
        assert float(f.alpha[4].detach()) == 0 and float(f.alpha.detach().max()) > 0.3
        assert float(g[1].abs().sum()) > 0  # poses get gradients


@pytest.mark.parametrize("per_ray_codes", [False, True])
def test_render_rays_matches_reference(per_ray_codes, compare_passes):
    dec = _tiny_decoder(1)
    g = torch.Generator().manual_seed(1)
    o = torch.randn(7, 3, generator=g, dtype=f64) * 0.5
    o[0] = torch.tensor([0.05, 0.0, 0.0])  # inside the sphere
    d = torch.randn(7, 3, generator=g, dtype=f64)
    d[1] = -o[1] + torch.tensor([0.1, 0.0, 0.0])  # certainly a hit
    code = torch.randn(7, 4, generator=g, dtype=f64) if per_ray_codes else torch.randn(4, generator=g, dtype=f64)
    config = RenderConfig(n_coarse=5, n_fine=4)
    inputs = [x.clone().requires_grad_() for x in (code, o, d)]
    fast = render_rays(dec, *inputs, config)
    ref = render_rays_reference(dec, *inputs, config)
    grads = compare_passes(fast, ref, inputs, grad_atol=1e-11)
    assert set(grads) == {"coarse", "fine"}
    assert all(g is not None for gs in grads.values() for g in gs)  # code, origins, directions all reach the output
    assert 0 < int(fast.coarse.ray_index.numel()) < 7


def test_batch_shapes_and_single_nerfel_call_agree():
    dec = _tiny_decoder(2)
    codes, T, o, d = _scene(2)
    config = RenderConfig(n_coarse=6, n_fine=3)
    flat = render_nerfels(dec, codes, T, o, d, config).final
    shaped = render_nerfels(dec, codes, T, o.reshape(2, 3, 3), d.reshape(2, 3, 3), config).final
    assert shaped.rgb.shape == (2, 3, 3) and shaped.alpha.shape == (2, 3) and shaped.mask.shape == (2, 3)
    torch.testing.assert_close(shaped.rgb.reshape(6, 3), flat.rgb, rtol=0, atol=1e-14)
    torch.testing.assert_close(shaped.t.reshape(6), flat.t, rtol=0, atol=1e-14)
    # One Nerfel through render_nerfels equals render_rays with the rays moved into its frame.
    one = render_nerfels(dec, codes[:1], T[:1], o, d, config).final
    R, t = T[0, :3, :3], T[0, :3, 3]
    direct = render_rays(dec, codes[0], o @ R.T + t, d @ R.T, config).final
    torch.testing.assert_close(one.rgb, direct.rgb, rtol=0, atol=1e-13)
    torch.testing.assert_close(one.alpha, direct.alpha, rtol=0, atol=1e-13)
    torch.testing.assert_close(one.weights, direct.weights, rtol=0, atol=1e-13)
    # Weights of a ray sum to its alpha; pairs are ordered by ray.
    torch.testing.assert_close(torch.zeros(6, dtype=f64).index_add(0, flat.ray_index, flat.weights.sum(-1)),
                               flat.alpha, rtol=0, atol=1e-13)
    assert bool((flat.ray_index[1:] >= flat.ray_index[:-1]).all())


class ConstantField(nn.Module):
    """sigma = code[3] and rgb = code[:3] everywhere: a field with closed-form renderings."""

    def forward(self, x, d, code, *, fine=False, density_noise=None):
        shape = torch.broadcast_shapes(x.shape[:-1], d.shape[:-1], code.shape[:-1])
        sigma = code[..., 3].expand(shape)
        if density_noise is not None:
            sigma = sigma + density_noise
        return sigma, code[..., :3].expand(*shape, 3)


def test_constant_density_renders_in_closed_form():
    r = 0.3
    config = RenderConfig(n_coarse=64, n_fine=0, radius=r)
    code = torch.tensor([0.2, 0.5, 0.9, 4.0], dtype=f64)
    b = torch.tensor([0.0, 0.1, 0.2, 0.29], dtype=f64)  # offsets from the centre
    o = torch.stack([b, torch.zeros_like(b), torch.full_like(b, -1.0)], -1)
    d = torch.tensor([0.0, 0.0, 2.0], dtype=f64).expand(4, 3)  # |d| = 2: density is per metre
    out = render_rays(ConstantField(), code, o, d, config).final
    chord = 2 * torch.sqrt(r * r - b * b)
    alpha = 1 - torch.exp(-4.0 * chord)
    torch.testing.assert_close(out.alpha, alpha, rtol=0, atol=1e-12)
    torch.testing.assert_close(out.rgb, alpha[:, None] * code[:3], rtol=0, atol=1e-12)
    # Expected depth of the visible surface: z_entry + E[s] with s ~ sigma e^{-sigma s} on [0, chord].
    s_mean = 1 / 4.0 - chord * torch.exp(-4.0 * chord) / alpha
    z_expected = -1 + (1 - chord / 2) + s_mean
    torch.testing.assert_close(out.depth_z(o, d), z_expected, rtol=0, atol=2e-4)
    torch.testing.assert_close(out.expected_t(), (z_expected + 1) / 2, rtol=0, atol=1e-4)
    assert out.mask.tolist() == (alpha > 0.5).tolist()


def test_two_nerfels_on_a_ray_composite_nearest_first():
    config = RenderConfig(n_coarse=16, n_fine=0)
    codes = torch.tensor([[1.0, 0.0, 0.0, 2.0], [0.0, 1.0, 0.0, 3.0]], dtype=f64)  # red near... once sorted
    centres = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 1.0]], dtype=f64)  # the green one is nearer
    T = se3_inverse(make_pose(random_rotation((2,), dtype=f64), centres))
    o, d = torch.zeros(1, 3, dtype=f64), torch.tensor([[0.0, 0.0, 1.0]], dtype=f64)
    out = render_nerfels(ConstantField(), codes, T, o, d, config).final
    a_red, a_green = 1 - math.exp(-2.0 * 0.6), 1 - math.exp(-3.0 * 0.6)
    expected = torch.tensor([[(1 - a_green) * a_red, a_green, 0.0]], dtype=f64)
    torch.testing.assert_close(out.rgb, expected, rtol=0, atol=1e-12)
    torch.testing.assert_close(out.alpha, torch.tensor([1 - (1 - a_red) * (1 - a_green)], dtype=f64),
                               rtol=0, atol=1e-12)


class SmoothField(nn.Module):
    """A tanh MLP of (x, d, code): like the decoder but without ReLU kinks, which finite
    differences can straddle (a kink within eps of a sample spoils gradcheck, not the code)."""

    def __init__(self, code_dim=2, width=10):
        super().__init__()
        torch.manual_seed(11)
        self.net = nn.Sequential(nn.Linear(6 + code_dim, width), nn.Tanh(), nn.Linear(width, 4)).double()
        with torch.no_grad():
            self.net[0].weight.mul_(3.0)

    def forward(self, x, d, code, *, fine=False, density_noise=None):
        shape = torch.broadcast_shapes(x.shape[:-1], d.shape[:-1], code.shape[:-1])
        h = self.net(torch.cat([x.expand(*shape, 3), d.expand(*shape, 3), code.expand(*shape, code.shape[-1])], -1))
        return 5 * nn.functional.softplus(h[..., 0]), torch.sigmoid(h[..., 1:])


@pytest.mark.parametrize("field", ["smooth", "decoder"])
def test_gradcheck_coarse_renderer(field):
    # Coarse only: the fine samples follow the (stopped-gradient) pdf, so finite
    # differences of the fine pass see sample moves that autograd deliberately ignores.
    # The seeded decoder case was checked to have no ReLU kink within eps of a sample.
    dec = SmoothField() if field == "smooth" else _tiny_decoder(3, separate_fine=False, code_dim=2)
    codes, T, o, d = _scene(0 if field == "smooth" else 2)
    codes = codes[:, :2].contiguous()
    config = RenderConfig(n_coarse=4, n_fine=0)

    def fn(codes, T, o, d):
        out = render_nerfels(dec, codes, T, o, d, config).final
        return torch.cat([out.rgb.reshape(-1), out.alpha, out.t])

    args = tuple(x.clone().requires_grad_() for x in (codes, T, o, d))
    assert float(fn(*args).detach()[18:24].max()) > 0.3  # something is rendered
    assert torch.autograd.gradcheck(fn, args, eps=1e-6, atol=1e-7)


def test_training_mode_is_seeded_and_stays_in_the_sphere():
    dec = _tiny_decoder(4)
    codes, T, o, d = _scene(4)
    config = RenderConfig(n_coarse=6, n_fine=5)
    a = render_nerfels(dec, codes, T, o, d, config, train=True, generator=torch.Generator().manual_seed(0))
    b = render_nerfels(dec, codes, T, o, d, config, train=True, generator=torch.Generator().manual_seed(0))
    c = render_nerfels(dec, codes, T, o, d, config, train=True, generator=torch.Generator().manual_seed(1))
    e = render_nerfels(dec, codes, T, o, d, config)
    assert torch.equal(a.fine.rgb, b.fine.rgb) and not torch.equal(a.fine.rgb, c.fine.rgb)
    assert not torch.allclose(a.fine.rgb, e.fine.rgb)
    assert a.fine.t_samples.shape[-1] == config.n_fine_pass_samples == 11
    # Samples lie inside each pair's [near, far]: their points are in the sphere.
    P = a.fine.ray_index
    pts_cam = o[P][:, None] + a.fine.t_samples[..., None] * d[P][:, None]
    Tn = T[a.fine.nerfel_index]
    pts = pts_cam @ Tn[:, :3, :3].transpose(-1, -2) + Tn[:, None, :3, 3]
    assert float(pts.norm(dim=-1).max()) <= config.radius + 1e-12
    # Noise-free constant field: training only moves samples, the closed form holds anyway.
    codes_c = torch.tensor([[0.2, 0.5, 0.9, 4.0]], dtype=f64)
    quiet = config.replace(density_noise_std=0.0)
    out = render_nerfels(ConstantField(), codes_c, T[:1], o, d, quiet, train=True,
                         generator=torch.Generator().manual_seed(0)).final
    ref = render_nerfels(ConstantField(), codes_c, T[:1], o, d, quiet).final
    torch.testing.assert_close(out.alpha, ref.alpha, rtol=0, atol=1e-12)


def test_no_hits_gives_zeros_and_still_backpropagates():
    dec = _tiny_decoder(5)
    codes = torch.randn(2, 4, dtype=f64, requires_grad=True)
    T = se3_inverse(make_pose(torch.eye(3, dtype=f64).expand(2, 3, 3), torch.tensor([[5.0, 0, 1], [-5.0, 0, 1]],
                                                                                      dtype=f64)))
    o, d = torch.zeros(3, 3, dtype=f64), torch.tensor([[0.0, 0, 1]], dtype=f64).expand(3, 3)
    out = render_nerfels(dec, codes, T, o, d, RenderConfig(n_coarse=4, n_fine=2)).final
    assert out.rgb.shape == (3, 3) and float(out.alpha.detach().abs().max()) == 0 and out.weights.shape == (0, 6)
    assert not bool(out.mask.any()) and float(out.depth_z(o, d).detach().abs().max()) == 0
    (out.rgb.sum() + out.alpha.sum()).backward()
    assert codes.grad is None or float(codes.grad.abs().max()) == 0


def test_presets_and_bad_input():
    paper = RenderConfig.preset("paper")
    assert (paper.n_coarse, paper.n_fine, paper.density_noise_std, paper.radius) == (64, 128, 0.2, 0.3)
    assert RenderConfig() == RenderConfig.preset("cpu")
    with pytest.raises(ConfigError, match="radius"):
        RenderConfig(radius=0)
    with pytest.raises(ConfigError, match="n_coarse"):
        RenderConfig(n_coarse=0)
    with pytest.raises(ConfigError, match="unknown render preset"):
        RenderConfig.preset("fast")
    dec = NerfelDecoder()
    with pytest.raises(ValueError, match="rays_o and rays_d"):
        render_rays(dec, torch.zeros(64), torch.zeros(4, 3), torch.zeros(4, 2), RenderConfig())
    with pytest.raises(ValueError, match="zero-length"):
        render_rays(dec, torch.zeros(64), torch.zeros(4, 3), torch.zeros(4, 3), RenderConfig())
    with pytest.raises(ValueError, match="code must be"):
        render_rays(dec, torch.zeros(3, 64), torch.zeros(4, 3), torch.ones(4, 3), RenderConfig())
    with pytest.raises(ValueError, match=r"T_nerfel_cam \[K, 4, 4\]"):
        render_nerfels(dec, torch.zeros(2, 64), torch.eye(4).expand(3, 4, 4), torch.zeros(4, 3), torch.ones(4, 3),
                       RenderConfig())
