"""``nerfels.render.device``: the one check of a device name, and the ``DeviceField``
boundary (a decoder on its device called with CPU tensors).

On the CPU the boundary must be invisible: the same values and gradients, bit for bit,
through everything the test-time code asks of a decoder (``forward`` with a texture
lookup, ``field``, ``parameters``, ``eval``), and an inversion through it returns the
same Nerfel.  The ``cuda`` tests compare a GPU decoder with the same decoder on the
CPU; they skip without a CUDA device.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.render import DecoderConfig, NerfelDecoder, RenderConfig, render_rays
from nerfels.render.device import DeviceField, check_device, field_on, module_device, unwrapped

needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device in this torch / machine")


def _decoder(texture_res: int = 0) -> NerfelDecoder:
    torch.manual_seed(0)
    return NerfelDecoder(DecoderConfig(width=32, depth=3, skips=(0,), view_width=16, n_freqs_xyz=3, n_freqs_dir=2,
                                       code_dim=8, texture_res=texture_res))


def _rays(n: int = 40, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    o = torch.tensor([0.0, 0.0, -1.0]).expand(n, 3) + 0.05 * torch.randn(n, 3, generator=g)
    d = torch.tensor([0.0, 0.0, 1.0]) + 0.2 * torch.randn(n, 3, generator=g)
    return o.contiguous(), d


@pytest.fixture
def no_gpu(monkeypatch):
    """This torch as a CPU-only build would answer, whatever the machine has."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.backends.mps, "is_available", lambda: False)


def test_check_accepts_cpu_and_rejects_what_torch_cannot_use(no_gpu):
    assert check_device("cpu") == torch.device("cpu")
    assert check_device(torch.device("cpu"), "--device") == torch.device("cpu")
    for name, why in (("cuda", "cannot use CUDA (torch.cuda.is_available() is False)"),
                      ("cuda:0", "cannot use CUDA"), ("mps", "cannot use MPS"),
                      ("nope", "not a device name"), ("cuda:x", "not a device name"), ("", "not a device name"),
                      ("meta", "nerfels runs on cpu, cuda, mps, not meta")):
        with pytest.raises(ConfigError) as err:
            check_device(name, "--device")
        msg = str(err.value)
        assert msg.startswith(f"--device {name!r}: ") and why in msg and "\n" not in msg, msg


def test_check_names_the_cuda_devices_there_are(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert check_device("cuda:1") == torch.device("cuda:1") and check_device("cuda") == torch.device("cuda")
    with pytest.raises(ConfigError, match=r"^device 'cuda:2': this machine has 2 CUDA device\(s\), cuda:0 to cuda:1$"):
        check_device("cuda:2")


def test_field_on_the_cpu_is_the_decoder_itself():
    dec = _decoder()
    assert field_on(dec, "cpu") is dec
    wrapped = DeviceField(dec)
    assert field_on(wrapped, "cpu") is dec and unwrapped(wrapped) is dec and unwrapped(dec) is dec
    assert module_device(dec) == torch.device("cpu") and wrapped.device == torch.device("cpu")
    assert wrapped.config is dec.config
    assert [id(p) for p in wrapped.parameters()] == [id(p) for p in dec.parameters()]
    wrapped.eval()
    assert not dec.training
    wrapped.train()
    assert dec.training


@pytest.mark.parametrize("texture_res", [0, 4])
def test_boundary_is_invisible_on_the_cpu(texture_res):
    """Values and gradients (codes or latents, ray origins, weights) through the
    DeviceField equal the decoder's own to the last bit; the texture lookup and
    ``field`` pass through it."""
    dec = _decoder(texture_res).eval()
    cfg = RenderConfig(n_coarse=8, n_fine=4, radius=0.3)
    o, d = _rays()
    n_lat = 8 + 3 * texture_res ** 2
    table = torch.randn(3, n_lat, generator=torch.Generator().manual_seed(2))
    index = torch.arange(o.shape[0]) % 3
    outs = []
    for field in (dec, DeviceField(dec)):
        lat = table.clone().requires_grad_(True)
        oo = o.clone().requires_grad_(True)
        out = render_rays(field, lat, oo, d, cfg, code_index=index).final
        loss = (out.rgb * torch.linspace(0, 1, 3)).sum() + out.alpha.sum() + out.t.sum()
        grads = torch.autograd.grad(loss, [lat, oo, dec.coarse.trunk[0].weight])
        x = torch.rand(5, 3, generator=torch.Generator().manual_seed(3)) - 0.5
        sigma, logit = field.field(x, torch.nn.functional.normalize(x, dim=-1), table[:1, :8].expand(5, 8))
        outs.append((out.rgb, out.alpha, out.t, *grads, sigma, logit))
    assert all(torch.equal(a, b) for a, b in zip(*outs))
    assert float(outs[0][3].abs().sum()) > 0 and float(outs[0][4].abs().sum()) > 0  # the gradients are not all zero


def test_inversion_through_the_boundary_returns_the_same_nerfel():
    """``invert_nerfel`` (pose, code, the texture fit's ``field`` cache) through a
    DeviceField on the CPU gives the plain decoder's result, bit for bit."""
    from nerfels.geometry import PinholeCamera
    from nerfels.solve.inversion import InversionConfig, invert_nerfel, reference_crop

    W = H = 48
    cam = PinholeCamera(50.0, 50.0, 23.5, 23.5, W, H)
    v, u = np.mgrid[0:H, 0:W]
    depth = (1.5 + 0.004 * u).astype(np.float32)  # a tilted wall
    rgb = np.stack([(u * 5) % 256, (v * 7) % 256, ((u + v) * 3) % 256], -1).astype(np.uint8)
    crop = reference_crop(rgb, depth, cam, np.array([23.5, 23.5]), float(depth[23, 23]), 0.3, 12)
    dec = _decoder(texture_res=4).eval().requires_grad_(False)
    cfg = InversionConfig.preset("depth", crop_size=12, iters=5, texture_res=6, texture_iters=3, ray_budget=64)
    render = RenderConfig(n_coarse=8, n_fine=0, radius=0.3)
    a = invert_nerfel(dec, crop, cfg, render, background=0.5)
    b = invert_nerfel(DeviceField(dec), crop, cfg, render, background=0.5)
    assert a.texture.shape == (6, 6, 3) and float(a.texture.abs().max()) > 0  # the texture fit ran
    for x, y in ((a.code, b.code), (a.T_cam_nerfel, b.T_cam_nerfel), (a.texture, b.texture)):
        assert torch.equal(x, y)
    np.testing.assert_array_equal(a.loss_history, b.loss_history)
    assert a.photometric_error == b.photometric_error and a.photometric_error_base == b.photometric_error_base


@needs_cuda
@pytest.mark.parametrize("texture_res", [0, 4])
def test_cuda_field_matches_the_cpu_decoder(texture_res):
    import copy

    dec = _decoder(texture_res).eval()
    gpu = DeviceField(copy.deepcopy(dec).cuda())
    cfg = RenderConfig(n_coarse=8, n_fine=4, radius=0.3)
    o, d = _rays()
    table = torch.randn(3, 8 + 3 * texture_res ** 2, generator=torch.Generator().manual_seed(2))
    index = torch.arange(o.shape[0]) % 3
    res = []
    for field in (dec, gpu):
        lat = table.clone().requires_grad_(True)
        out = render_rays(field, lat, o, d, cfg, code_index=index).final
        (g,) = torch.autograd.grad(out.rgb.sum() + out.alpha.sum(), [lat])
        res.append((out.rgb, out.alpha, out.t, g))
    for a, b in zip(*res):
        assert b.device.type == "cpu"  # the caller's device
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
