"""Hybrid renderers (``nerfels.render.baked.HybridField``, docs/results.md §3.42): density
from the bake or the MLP, colour from the other.  Both parts baked is ``render_baked``,
both MLP along the rays is ``render_nerfels`` with the decoder (a small textured
``NerfelDecoder``, float64, to rounding); a mixed field's density and colour are exactly
its two sources'; the MLP shaded along the fixed direction reproduces the ``fixed`` bake
at its vertices; ``NerfelPatches``' hybrids' pose Jacobians match central differences."""

from __future__ import annotations

import math

import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry import PinholeCamera, make_pose, random_rotation, se3_exp, se3_inverse
from nerfels.render import DecoderConfig, NerfelDecoder, RenderConfig, render_nerfels
from nerfels.render.baked import (BakeConfig, BakedField, BakedGrid, HybridField, ball_vertices, bake, grid_points,
                                  render_baked, render_hybrid)
from nerfels.solve.nerfel_patches import NerfelPatches, bake_nerfels, view_directions

f64 = torch.float64
R_S = 0.3

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _decoder(seed=0) -> tuple[NerfelDecoder, torch.Tensor]:
    """A small textured decoder in float64 (random weights, view-dependent colour) and the
    latents ``[3, d_c + 3 R^2]`` of three Nerfels (8 x 8 textures of +-1 logits)."""
    torch.manual_seed(seed)
    dec = NerfelDecoder(DecoderConfig(width=32, depth=3, skips=(0,), view_width=16, n_freqs_xyz=3, n_freqs_dir=2,
                                      code_dim=8, texture_res=8)).double().eval().requires_grad_(False)
    g = torch.Generator().manual_seed(seed + 1)
    codes = torch.nn.functional.normalize(torch.randn(3, 8, generator=g, dtype=f64), dim=-1)
    tex = torch.randn(3, 8 * 8 * 3, generator=g, dtype=f64)
    return dec, torch.cat([codes, tex], -1)


def _poses(centres, seed=0):
    R = random_rotation((len(centres),), generator=torch.Generator().manual_seed(seed), dtype=f64)
    return se3_inverse(make_pose(R, torch.tensor(centres, dtype=f64)))  # T_nerfel_cam


def _rays(n=20, fov=0.5):
    s = torch.linspace(-fov, fov, n, dtype=f64)
    v, u = torch.meshgrid(s, s, indexing="ij")
    d = torch.stack([u, v, torch.ones_like(u)], -1).reshape(-1, 3)
    return torch.zeros_like(d), d


def _bake(dec, latents, T_nc, res=12):
    # the Nerfels seen from the origin camera: T_nerfel_cam's inverse is T_cam_nerfel
    return bake_nerfels(dec, latents, se3_inverse(T_nc), BakeConfig(resolution=res, radius=R_S))


def test_pure_parts_are_the_pure_renderers():
    dec, lat = _decoder()
    T = _poses([[0.0, 0.05, 1.0], [0.12, -0.05, 1.2], [-0.1, 0.0, 0.9]])
    o, d = _rays()
    cfg = RenderConfig(radius=R_S, n_coarse=16, n_fine=0)
    grid = _bake(dec, lat, T)
    hb = render_hybrid(dec, grid, lat, T, o, d, cfg, density="baked", colour="baked").final
    pb = render_baked(grid, T, o, d, cfg).final
    hm = render_hybrid(dec, None, lat, T, o, d, cfg, density="mlp", colour="mlp").final
    pm = render_nerfels(dec, lat, T, o, d, cfg).final
    assert float(pm.alpha.max()) > 0.3 and float((pb.rgb - pm.rgb).abs().max()) > 1e-3  # something to tell apart
    for h, p in ((hb, pb), (hm, pm)):
        torch.testing.assert_close(h.rgb, p.rgb, rtol=0, atol=1e-12)
        torch.testing.assert_close(h.alpha, p.alpha, rtol=0, atol=1e-12)


def test_mixed_field_takes_each_part_from_its_source():
    dec, lat = _decoder(1)
    T = _poses([[0.0, 0.0, 1.0], [0.2, 0.0, 1.0], [-0.2, 0.0, 1.0]])
    grid = _bake(dec, lat, T)
    g = torch.Generator().manual_seed(3)
    x = torch.nn.functional.normalize(torch.randn(3, 7, 3, generator=g, dtype=f64), dim=-1) * 0.9 * torch.rand(
        3, 7, 1, generator=g, dtype=f64)  # [P, S, 3] in the ball
    d = torch.nn.functional.normalize(torch.randn(3, 1, 3, generator=g, dtype=f64), dim=-1)
    idx = torch.tensor([2.0, 0.0, 1.0], dtype=f64)[:, None, None]  # [P, 1, 1]
    sb, cb = BakedField(grid)(x, d, idx)
    sm, cm = dec(x, d, lat[idx[:, 0, 0].long()][:, None, :])
    for dens, col, s_want, c_want in (("baked", "mlp", sb, cm), ("mlp", "baked", sm, cb)):
        s, c = HybridField(dec, grid, lat, density=dens, colour=col)(x, d, idx)
        torch.testing.assert_close(s, s_want, rtol=0, atol=1e-12)
        torch.testing.assert_close(c, c_want, rtol=0, atol=1e-12)
    assert float((sb - sm).abs().max()) > 1e-3 and float((cb - cm).abs().max()) > 1e-3


def test_mlp_along_the_fixed_direction_is_the_fixed_bake_at_its_vertices():
    dec, lat = _decoder(2)
    T_cn = se3_inverse(_poses([[0.05, 0.0, 0.8], [0.1, -0.1, 1.1], [-0.2, 0.1, 1.0]], seed=4))  # T_cam_nerfel
    G = 9
    grid = bake_nerfels(dec, lat, T_cn, BakeConfig(resolution=G, radius=R_S))
    dirs = view_directions(T_cn)
    origins = se3_inverse(T_cn)[:, :3, 3]
    torch.testing.assert_close(dirs, -origins / origins.norm(dim=-1, keepdim=True), rtol=0, atol=1e-15)
    read = ball_vertices(G).reshape(-1)
    pts = (grid_points(G, R_S, f64).reshape(-1, 3)[read] / R_S)  # [n, 3] normalised vertices
    for k in range(3):
        x = pts[None]  # [1, n, 3]
        code = torch.full((1, 1, 1), float(k), dtype=f64)
        field = HybridField(dec, None, lat, density="mlp", colour="mlp", view_dirs=dirs)
        _, c = field(x, torch.zeros(1, 1, 3, dtype=f64), code)  # the ray direction is ignored
        block = grid.atlas[0, 1:, :, :, k * G:(k + 1) * G].permute(1, 2, 3, 0).reshape(-1, 3)[read]
        torch.testing.assert_close(c[0], block, rtol=0, atol=1e-12)


def _patches(dec, lat, **kw):
    cam = PinholeCamera(120.0, 120.0, 39.5, 29.5, 80, 60)
    T_rn = se3_inverse(_poses([[0.0, 0.0, 1.0], [0.25, 0.05, 1.3], [-0.25, -0.05, 1.1]], seed=5))
    T_qr = se3_exp(torch.tensor([0.0, math.radians(2.0), 0.0, -0.04, 0.0, 0.0], dtype=f64))
    grid = bake_nerfels(dec, lat, T_rn, BakeConfig(resolution=16, radius=R_S))
    render = RenderConfig(radius=R_S, n_coarse=16, n_fine=0)
    return NerfelPatches(dec, lat, T_rn, T_qr, cam, render, baked=grid, patch_size=6, background=0.25, **kw), T_qr, T_rn


@pytest.mark.parametrize("parts", [("baked", "mlp", False), ("mlp", "baked", False), ("mlp", "mlp", True),
                                   ("baked", "mlp", True)])
def test_hybrid_patch_jacobians_match_central_differences(parts):
    dec, lat = _decoder(3)
    density, colour, fixed = parts
    pm, T_qr, T_rn = _patches(dec, lat)
    vd = view_directions(T_rn) if fixed else None
    pm = NerfelPatches(dec, lat, T_rn, T_qr, pm.camera, pm.render, baked=pm.baked, patch_size=6, background=0.25,
                       density=density, colour=colour, view_dirs=vd)
    assert pm.pure is None and pm.config()["density"] == density and pm.config()["colour"] == colour
    pred, J = pm.predict_with_jacobian(T_qr)
    torch.testing.assert_close(pred.colour, pm.predict(T_qr).colour, rtol=0, atol=1e-12)
    w = torch.rand(*pred.colour.shape, generator=torch.Generator().manual_seed(0), dtype=f64)
    g = (J * w[..., None]).sum((0, 1, 2))

    def f(xi):
        return float((pm.predict(se3_exp(xi) @ T_qr).colour * w).sum())

    eps = 1e-7  # trilinear kinks on cell faces: a short step (tests/render/test_baked.py)
    fd = torch.tensor([(f(eps * e) - f(-eps * e)) / (2 * eps) for e in torch.eye(6, dtype=f64)], dtype=f64)
    assert float(g.abs().max()) > 0.1
    torch.testing.assert_close(g, fd, rtol=2e-3, atol=1e-5 * float(g.abs().max()))


def test_fixed_direction_changes_only_a_view_dependent_colour():
    """Shaded along the fixed reference direction, the MLP colour differs from the one along
    the query's rays (this decoder is view dependent) and the density does not."""
    dec, lat = _decoder(4)
    pm, T_qr, T_rn = _patches(dec, lat, density="mlp", colour="mlp")
    fixed = NerfelPatches(dec, lat, T_rn, T_qr, pm.camera, pm.render, baked=None, patch_size=6, background=0.25,
                          view_dirs=view_directions(T_rn))
    assert pm.pure == "mlp" and fixed.pure is None
    a, b = pm.render_output(T_qr), fixed.render_output(T_qr)
    torch.testing.assert_close(a.alpha, b.alpha, rtol=0, atol=1e-12)
    assert float((a.rgb - b.rgb).abs().max()) > 1e-4


def test_bad_arguments():
    dec, lat = _decoder()
    pm, T_qr, T_rn = _patches(dec, lat)
    with pytest.raises(ConfigError, match="density"):
        HybridField(dec, pm.baked, lat, density="grid")
    with pytest.raises(ValueError, match="needs the baked grid"):
        HybridField(dec, None, lat, density="baked", colour="mlp")
    with pytest.raises(ValueError, match="needs the decoder"):
        HybridField(None, pm.baked, lat, density="baked", colour="mlp")
    with pytest.raises(ValueError, match="view_dirs"):
        HybridField(dec, None, lat, density="mlp", colour="mlp", view_dirs=torch.zeros(2, 3, dtype=f64))
    with pytest.raises(ValueError, match="needs the baked Nerfels"):
        NerfelPatches(dec, lat, T_rn, T_qr, pm.camera, pm.render, density="baked", colour="mlp")
    with pytest.raises(ValueError, match="needs the decoder"):
        NerfelPatches(None, lat, T_rn, T_qr, pm.camera, pm.render, baked=pm.baked, density="baked", colour="mlp")
    with pytest.raises(ConfigError, match="colour"):
        NerfelPatches(dec, lat, T_rn, T_qr, pm.camera, pm.render, baked=pm.baked, colour="voxel")
    with pytest.raises(ValueError, match="origin"):
        view_directions(torch.eye(4, dtype=f64)[None])
    grid = BakedGrid.stack([bake(dec, lat[0], BakeConfig(resolution=4, radius=0.5))])
    with pytest.raises(ConfigError, match="radius"):
        render_hybrid(dec, grid, lat[:1], T_rn[:1], *_rays(4), RenderConfig(radius=R_S), density="baked")
