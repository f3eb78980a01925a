"""The bake's density before or after the activation (``BakeConfig.density``,
docs/results.md §3.51).

On a synthetic Nerfel whose pre-activation density is a plane (``s(x) = a (n . x - c)``,
softplus: a surface 0.5 mm thick) at 32^3, trilinear interpolation of ``s`` is exact, so the
``"raw"`` bake renders the field's own per-ray opacity and termination depth (to 1e-9),
while the default ``"activated"`` bake (interpolating ``softplus(s)``) puts the surface
0.4-2.8 mm nearer the camera (median 1.9 mm), for a camera on either side.  On a curved surface (a
ball of radius 0.2 m) the raw bake's depth error is a quarter of the activated one's.
The default is unchanged bit for bit; ``"raw"`` stores the decoder's own pre-activation
density at the vertices; bad values give one line."""

from __future__ import annotations

import dataclasses

import pytest
import torch
import torch.nn.functional as F

from nerfels.errors import ConfigError
from nerfels.geometry import make_pose, se3_inverse
from nerfels.render import DecoderConfig, NerfelDecoder, RenderConfig, render_nerfels
from nerfels.render.baked import BakeConfig, BakedGrid, bake, ball_vertices, grid_points, render_baked
from nerfels.render.encoding import positional_encoding

f64 = torch.float64
R_S = 0.3
pytestmark = pytest.mark.usefixtures("one_torch_thread")


class _Field:
    """A softplus field with an analytic pre-activation density ``raw(x)`` (x in metres of
    the canonical frame) and a constant grey colour: what ``render_nerfels`` and ``bake``
    call as a decoder."""

    config = DecoderConfig()  # softplus density (the decoders' default)

    def __init__(self, raw):
        self.raw = raw

    def __call__(self, x, d, code, *, fine=False, density_noise=None, **kw):
        s = self.raw(x * R_S)
        return F.softplus(s), torch.full((*s.shape, 3), 0.5, dtype=x.dtype)


def _plane(a=2000.0, n=(0.3, -0.2, 1.0), c=0.0123):
    n = torch.tensor(n, dtype=f64)
    n = n / n.norm()
    return _Field(lambda x: a * ((x * n).sum(-1) - c))


def _ball(a=2000.0, rho=0.2):
    return _Field(lambda x: a * (rho - x.norm(dim=-1)))


def _render(field, baked, T_nc, n=15, fov=0.12, samples=64):
    s = torch.linspace(-fov, fov, n, dtype=f64)
    v, u = torch.meshgrid(s, s, indexing="ij")
    d = torch.stack([u, v, torch.ones_like(u)], -1).reshape(-1, 3)
    o = torch.zeros_like(d)
    cfg = RenderConfig(radius=R_S, n_coarse=samples)
    code = torch.zeros(1, 1, dtype=f64)
    ref = render_nerfels(field, code, T_nc, o, d, cfg).final
    got = render_baked(baked, T_nc, o, d, cfg).final
    return ref, got


def _cameras():
    """Two cameras 0.8 m from the Nerfel's origin, on either side of it (along +z and -z)."""
    front = se3_inverse(make_pose(torch.eye(3, dtype=f64), torch.tensor([0.0, 0.0, 0.8], dtype=f64)))[None]
    flip = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=f64))  # looks along +z of the Nerfel from z = -0.8
    back = se3_inverse(make_pose(flip, torch.tensor([0.0, 0.0, -0.8], dtype=f64) @ flip.T))[None]
    return front, back


def _depths(ref, got):
    opaque = (ref.alpha > 0.99) & (got.alpha > 0.99)
    return (got.expected_t() - ref.expected_t())[opaque], opaque


def test_raw_bake_of_a_plane_is_the_field():
    code = torch.zeros(1, dtype=f64)
    for T_nc, side in zip(_cameras(), (1.0, -1.0)):  # the empty half-space faces the camera
        field = _plane(n=(0.3 * side, -0.2 * side, side))
        raw = BakedGrid.stack([bake(field, code, BakeConfig(resolution=32, radius=R_S, density="raw"))])
        act = BakedGrid.stack([bake(field, code, BakeConfig(resolution=32, radius=R_S))])
        ref, got = _render(field, raw, T_nc)
        dz, opaque = _depths(ref, got)
        assert int(opaque.sum()) > 150
        # trilinear interpolation of a linear function is exact: opacity and depth are the field's
        assert float((got.alpha - ref.alpha).abs().max()) < 1e-9
        assert float(dz.abs().max()) < 1e-9
        # the activated bake moves the surface toward this camera by millimetres
        ref, got = _render(field, act, T_nc)
        dz, _ = _depths(ref, got)
        assert float(dz.median()) < -1.5e-3 and float(dz.max()) < 0.0


def test_raw_bake_of_a_ball_is_nearer_the_field():
    field = _ball()
    code = torch.zeros(1, dtype=f64)
    raw = BakedGrid.stack([bake(field, code, BakeConfig(resolution=32, radius=R_S, density="raw"))])
    act = BakedGrid.stack([bake(field, code, BakeConfig(resolution=32, radius=R_S))])
    T_nc = _cameras()[0]
    ref, got = _render(field, raw, T_nc)
    dz_raw, _ = _depths(ref, got)
    ref, got = _render(field, act, T_nc)
    dz_act, _ = _depths(ref, got)
    # measured: activated median -1.60 mm (-0.91 to -2.44); raw +0.39 mm (0.08 to 0.70: trilinear
    # interpolation of the concave raw density puts the surface a little inside the ball)
    assert float(dz_act.median()) < -1.2e-3 and float(dz_act.max()) < 0.0
    assert float(dz_raw.abs().median()) < 0.3 * float(dz_act.abs().median())
    assert float(dz_raw.abs().max()) < 1e-3


def test_raw_grid_holds_the_decoders_preactivation():
    torch.manual_seed(0)
    dec = NerfelDecoder(DecoderConfig(width=16, depth=2, skips=(), view_width=8, n_freqs_xyz=2, n_freqs_dir=1,
                                      code_dim=4)).double().eval().requires_grad_(False)
    code = torch.nn.functional.normalize(torch.randn(4, dtype=f64), dim=0)
    G = 6
    b = bake(dec, code, BakeConfig(resolution=G, radius=R_S, density="raw"))
    assert b.density == "raw"
    pts = grid_points(G, R_S, f64).reshape(-1, 3) / R_S
    c = dec.config
    raw, _ = dec.coarse(positional_encoding(pts, c.n_freqs_xyz, c.include_input),
                        positional_encoding(torch.tensor([[0.0, 0.0, -1.0]], dtype=f64).expand_as(pts),
                                            c.n_freqs_dir, c.include_input), code.expand(pts.shape[0], -1))
    read = ball_vertices(G).reshape(-1)
    stored = b.grid[0].reshape(-1)
    torch.testing.assert_close(stored[read], raw.reshape(-1)[read], rtol=1e-9, atol=1e-9)
    # the colour channels are the activated bake's, bit for bit
    a = bake(dec, code, BakeConfig(resolution=G, radius=R_S))
    assert torch.equal(a.grid[1:], b.grid[1:])
    torch.testing.assert_close(F.softplus(stored[read]), a.grid[0].reshape(-1)[read], rtol=1e-12, atol=1e-300)


def test_default_is_the_activated_bake_bit_for_bit():
    field = _ball()
    code = torch.zeros(1, dtype=f64)
    assert BakeConfig().density == "activated"
    old = bake(field, code, BakeConfig(resolution=16, radius=R_S))
    new = bake(field, code, dataclasses.replace(BakeConfig(resolution=16, radius=R_S), density="activated"))
    assert torch.equal(old.grid, new.grid) and old.density == new.density == "activated"
    # the activated field is the lookup clamped at 0, what the bake always rendered
    grid = BakedGrid.stack([old])
    x = torch.tensor([[[0.1, 0.0, 0.05]]], dtype=f64)
    from nerfels.render.baked import BakedField

    sigma, _ = BakedField(grid)(x, x, torch.zeros(1, 1, 1, dtype=f64))
    look = F.grid_sample(grid.atlas, x.reshape(1, 1, 1, 1, 3), mode="bilinear", padding_mode="border",
                         align_corners=True).reshape(4)
    assert torch.equal(sigma.reshape(()), look[0].clamp_min(0.0))


def test_bad_density_modes_give_one_line():
    with pytest.raises(ConfigError, match="BakeConfig.density must be one of"):
        BakeConfig(density="pre")
    relu = NerfelDecoder(DecoderConfig(width=8, depth=2, skips=(), view_width=4, n_freqs_xyz=1, n_freqs_dir=1,
                                       code_dim=2, density_activation="relu")).double()
    with pytest.raises(ConfigError, match="softplus decoder; this decoder's density_activation is 'relu'"):
        bake(relu, torch.zeros(2, dtype=f64), BakeConfig(resolution=4, density="raw"))
    field, code = _ball(), torch.zeros(1, dtype=f64)
    a = bake(field, code, BakeConfig(resolution=4, radius=R_S))
    b = bake(field, code, BakeConfig(resolution=4, radius=R_S, density="raw"))
    with pytest.raises(ValueError, match="bake them with one BakeConfig"):
        BakedGrid.stack([a, b])


def test_method_option_bake_density():
    """``--option bake_density=raw`` reaches the method's ``BakeConfig`` and is reported; the
    default stays ``activated``; a wrong value is one line naming the option."""
    from pathlib import Path

    from nerfels.methods import MethodContext, get_method

    model = Path(__file__).resolve().parents[2] / "assets" / "demo" / "model.pt"
    default = get_method("nerfels", MethodContext(features="gt", model_path=model))
    assert default.patches.bake_config.density == "activated" and "bake_density" not in default.patches.report()
    raw = get_method("nerfels", MethodContext(features="gt", model_path=model, options={"bake_density": "raw"}))
    assert raw.patches.bake_config.density == "raw" and raw.patches.report()["bake_density"] == "raw"
    assert dataclasses.replace(raw.patches.bake_config, density="activated") == default.patches.bake_config
    with pytest.raises(ConfigError, match="option 'bake_density': expected one of activated, raw, got 'pre'"):
        get_method("nerfels", MethodContext(features="gt", model_path=model, options={"bake_density": "pre"}))


@pytest.mark.parametrize("renderer, option, refused", [
    ("mlp", "bake_density=raw", True), ("baked-colour", "bake_density=raw", True),
    ("baked-density", "bake_density=raw", False), ("baked", "bake_density=raw", False),
    ("mlp", "bake_colour=per_voxel", True), ("baked-density", "bake_colour=per_voxel", True),
    ("baked-colour", "bake_colour=per_voxel", False), ("mlp", "bake_density=activated", False)])
def test_a_bake_option_the_renderer_does_not_use_is_refused(renderer, option, refused):
    """Session 15's probe: ``renderer=mlp --option bake_density=raw`` ran and changed nothing
    (the MLP gives that renderer's density).  A bake option away from its default under a
    renderer that takes that part from the MLP is one line naming both; the default value
    and a renderer that bakes the part are taken."""
    from pathlib import Path

    from nerfels.methods import MethodContext, get_method

    model = Path(__file__).resolve().parents[2] / "assets" / "demo" / "model.pt"
    key, value = option.split("=")
    ctx = MethodContext(features="gt", model_path=model, options={"renderer": renderer, key: value})
    if not refused:
        assert getattr(get_method("nerfels", ctx).patches.bake_config, key.removeprefix("bake_")) == value
        return
    what = key.removeprefix("bake_")
    with pytest.raises(ConfigError, match=rf"nerfels option '{key}={value}' shapes the baked grid's {what}, which "
                                          rf"renderer={renderer} does not use \(its {what} is the MLP's\)"):
        get_method("nerfels", ctx)
