"""Decoder layer sizes (paper preset), forward against an explicit concatenating MLP, configs."""

import pytest
import torch
import torch.nn.functional as F

from nerfels.errors import ConfigError
from nerfels.render.decoder import DecoderConfig, NerfelDecoder
from nerfels.render.encoding import positional_encoding


def _sizes(layer):
    return (layer.in_features, layer.out_features)


def test_paper_preset_has_the_papers_layer_sizes():
    cfg = DecoderConfig.preset("paper")
    assert (cfg.code_dim, cfg.n_freqs_xyz, cfg.n_freqs_dir, cfg.include_input) == (64, 10, 4, True)
    dec = NerfelDecoder(cfg)
    assert dec.fine is not None  # two networks, as NeRF
    for mlp in (dec.coarse, dec.fine):
        # 63 (encoded point) + 64 (code) = 127 in; skip after layer 4 (0-based) re-feeds it.
        assert [_sizes(l) for l in mlp.trunk] == [(127, 256), (256, 256), (256, 256), (256, 256), (256, 256),
                                                   (383, 256), (256, 256), (256, 256)]
        assert _sizes(mlp.density_head) == (256, 1)
        assert _sizes(mlp.feature) == (256, 256)
        assert _sizes(mlp.view) == (256 + 27, 128)
        assert _sizes(mlp.rgb_head) == (128, 3)


def test_cpu_preset_is_the_default_and_shares_one_network():
    assert DecoderConfig() == DecoderConfig.preset("cpu")
    dec = NerfelDecoder()
    assert dec.fine is None
    assert [_sizes(l) for l in dec.coarse.trunk] == [(127, 64), (64, 64), (64, 64), (64 + 127, 64)]
    assert _sizes(dec.coarse.view) == (64 + 27, 32)
    x, d, c = torch.rand(5, 3), F.normalize(torch.randn(5, 3), dim=-1), torch.randn(5, 64)
    assert torch.equal(dec(x, d, c)[0], dec(x, d, c, fine=True)[0])


def _explicit_forward(mlp, x, d, code, skips):
    """The NeRF MLP with real concatenations (nerf-pytorch's loop)."""
    cfg = mlp.config
    inp = torch.cat([positional_encoding(x, cfg.n_freqs_xyz), code], -1)
    h = inp
    for i, layer in enumerate(mlp.trunk):
        h = torch.relu(layer(h))
        if i in skips:
            h = torch.cat([h, inp], -1)
    raw = mlp.density_head(h)[..., 0]
    v = torch.relu(mlp.view(torch.cat([mlp.feature(h), positional_encoding(d, cfg.n_freqs_dir)], -1)))
    return raw, torch.sigmoid(mlp.rgb_head(v))


@pytest.mark.parametrize("activation", ["relu", "softplus"])
def test_forward_matches_explicit_concatenation(activation):
    torch.manual_seed(0)
    cfg = DecoderConfig(code_dim=8, width=32, depth=5, skips=(1, 3), view_width=16, density_activation=activation,
                        separate_fine=True)
    dec = NerfelDecoder(cfg).double()
    x = torch.rand(4, 6, 3, dtype=torch.float64) * 2 - 1
    d = F.normalize(torch.randn(4, 6, 3, dtype=torch.float64), dim=-1)
    code = torch.randn(4, 6, 8, dtype=torch.float64)
    noise = torch.randn(4, 6, dtype=torch.float64)
    for fine, mlp in ((False, dec.coarse), (True, dec.fine)):
        raw, rgb = _explicit_forward(mlp, x, d, code, cfg.skips)
        act = torch.relu if activation == "relu" else F.softplus
        sigma, rgb_fast = dec(x, d, code, fine=fine, density_noise=noise)
        torch.testing.assert_close(sigma, act(raw + noise), rtol=0, atol=1e-12)
        torch.testing.assert_close(rgb_fast, rgb, rtol=0, atol=1e-12)
    assert not torch.allclose(dec(x, d, code)[1], dec(x, d, code, fine=True)[1])


def test_code_and_direction_broadcast_over_samples():
    torch.manual_seed(1)
    dec = NerfelDecoder(DecoderConfig(code_dim=4, width=16, depth=3, skips=(0,), view_width=8)).double()
    x = torch.rand(3, 7, 3, dtype=torch.float64)
    d = F.normalize(torch.randn(3, 1, 3, dtype=torch.float64), dim=-1)
    code = torch.randn(3, 1, 4, dtype=torch.float64)
    sigma, rgb = dec(x, d, code)
    sigma_e, rgb_e = dec(x, d.expand(3, 7, 3), code.expand(3, 7, 4))
    assert sigma.shape == (3, 7) and rgb.shape == (3, 7, 3)
    torch.testing.assert_close(sigma, sigma_e, rtol=0, atol=1e-13)
    torch.testing.assert_close(rgb, rgb_e, rtol=0, atol=1e-13)
    sigma, rgb = sigma.detach(), rgb.detach()
    assert float(sigma.min()) >= 0 and 0 <= float(rgb.min()) and float(rgb.max()) <= 1


def test_gradcheck_tiny_decoder():
    torch.manual_seed(2)
    dec = NerfelDecoder(DecoderConfig(code_dim=3, width=8, depth=3, skips=(0,), view_width=4, n_freqs_xyz=2,
                                      n_freqs_dir=1)).double()
    x = (torch.rand(4, 3, dtype=torch.float64) - 0.5).requires_grad_()
    d = F.normalize(torch.randn(4, 3, dtype=torch.float64), dim=-1).requires_grad_()
    code = torch.randn(4, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda *a: torch.cat([dec(*a)[0][..., None], dec(*a)[1]], -1), (x, d, code))


def test_bad_configs_and_inputs_name_the_field():
    with pytest.raises(ConfigError, match="skips"):
        DecoderConfig(depth=4, skips=(3,))
    with pytest.raises(ConfigError, match="width"):
        DecoderConfig(width=0)
    with pytest.raises(ConfigError, match="density_activation"):
        DecoderConfig(density_activation="exp")
    with pytest.raises(ConfigError, match="unknown decoder preset 'nerf'"):
        DecoderConfig.preset("nerf")
    dec = NerfelDecoder()
    with pytest.raises(ValueError, match="code_dim"):
        dec(torch.zeros(2, 3), torch.zeros(2, 3), torch.zeros(2, 5))
    with pytest.raises(ValueError, match=r"\[..., 3\]"):
        dec(torch.zeros(2, 2), torch.zeros(2, 3), torch.zeros(2, 64))
    assert DecoderConfig().replace(width=64).width == 64


def test_split_linear_equals_linear_of_the_broadcast_concatenation():
    from nerfels.render.decoder import _split_linear

    torch.manual_seed(3)
    layer = torch.nn.Linear(2 + 5 + 3, 4).double()
    small = torch.randn(6, 1, 2, dtype=torch.float64)  # first part broadcast: the sum cannot be in place
    big = torch.randn(6, 7, 5, dtype=torch.float64)
    mid = torch.randn(6, 1, 3, dtype=torch.float64)
    expected = layer(torch.cat([small.expand(6, 7, 2), big, mid.expand(6, 7, 3)], -1))
    torch.testing.assert_close(_split_linear(layer, [small, big, mid]), expected, rtol=0, atol=1e-13)
    with pytest.raises(ValueError, match="layer expects 10"):
        _split_linear(layer, [small, big])
