"""Baked Nerfels against the field they were baked from: exact on linear fields, PSNR on
smooth ones, joint compositing of several grids, view modes, pose gradients vs finite
differences."""

import math

import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry import make_pose, random_rotation, se3_exp, se3_inverse
from nerfels.render import RenderConfig, render_nerfels
from nerfels.render.baked import (BakeConfig, BakedGrid, BakedNerfel, bake, ball_vertices, grid_points,
                                  render_baked)

f64 = torch.float64
RADIUS = 0.3


class LinearField:
    """Density and colour affine in the point, one affine map per code row: trilinear
    interpolation reproduces it exactly, so baked and direct renders must agree."""

    def __call__(self, x, d, code, *, fine=False, density_noise=None):
        # code [..., 4]: (sigma0, slope_x, colour shift, unused)
        sigma = 6.0 * (1.0 + 0.5 * code[..., 0]) + 4.0 * code[..., 1] * x[..., 0] + 2.0 * x[..., 2]
        base = torch.stack([0.5 + 0.3 * x[..., 0], 0.5 + 0.2 * x[..., 1], 0.4 - 0.2 * x[..., 2]], -1)
        rgb = base + 0.1 * code[..., 2:3]
        return sigma, rgb.expand(*sigma.shape, 3)


class SmoothField:
    """A smooth, non-linear field: a Gaussian blob of density around a code-dependent
    centre and a low-frequency colour pattern (what a well-trained Nerfel looks like
    at the grid's scale)."""

    def __call__(self, x, d, code, *, fine=False, density_noise=None):
        c = 0.3 * code[..., :3]
        sigma = 40.0 * torch.exp(-((x - c) ** 2).sum(-1) / 0.25)
        k = torch.tensor([1.5, 2.0, 2.5], dtype=x.dtype)
        rgb = 0.5 + 0.4 * torch.sin(math.pi * (x * k).roll(1, -1) + code[..., 3:4])
        return sigma, rgb.expand(*sigma.shape, 3)


class ViewField(SmoothField):
    """SmoothField whose colour also depends (linearly) on the view direction."""

    def __call__(self, x, d, code, *, fine=False, density_noise=None):
        sigma, rgb = super().__call__(x, d, code)
        return sigma, (rgb * 0.6 + 0.2 + 0.2 * d).clamp(0, 1)


def _camera_rays(n=24, fov=0.55):
    """``n x n`` z = 1 rays of a camera at the origin looking along +z."""
    s = torch.linspace(-fov, fov, n, dtype=f64)
    v, u = torch.meshgrid(s, s, indexing="ij")
    d = torch.stack([u, v, torch.ones_like(u)], -1).reshape(-1, 3)
    return torch.zeros_like(d), d


def _poses(centres, seed=0):
    R = random_rotation((len(centres),), generator=torch.Generator().manual_seed(seed), dtype=f64)
    return se3_inverse(make_pose(R, torch.tensor(centres, dtype=f64)))  # T_nerfel_cam


def _psnr(a, b):
    return float(-10 * torch.log10(((a - b) ** 2).mean()))


def test_grid_points_layout_matches_grid_sample():
    # vertex [i, j, k] is the point (x_k, y_j, z_i): what grid_sample reads at (x, y, z)
    p = grid_points(5, RADIUS, f64)
    assert p.shape == (5, 5, 5, 3)
    assert torch.allclose(p[1, 2, 4], torch.tensor([RADIUS, 0.0, -RADIUS / 2], dtype=f64))


def test_linear_field_is_baked_exactly_for_several_nerfels():
    """Three grids in one atlas, overlapping spheres composited jointly: identical to the
    direct render of the same (trilinear-exact) field."""
    field, cfg = LinearField(), RenderConfig(n_coarse=16, n_fine=16)
    codes = torch.tensor([[0.2, 1.0, 0.5, 0.0], [-0.5, -1.0, -1.0, 0.0], [1.0, 0.3, 0.0, 0.0]], dtype=f64)
    T = _poses([[0.0, 0.0, 1.2], [0.25, 0.1, 1.45], [-0.5, -0.3, 1.6]])
    baked = [bake(field, c, BakeConfig(resolution=5, radius=RADIUS)) for c in codes]
    o, d = _camera_rays()
    ref = render_nerfels(field, codes, T, o, d, cfg)
    out = render_baked(baked, T, o, d, cfg)
    for a, b in ((ref.coarse, out.coarse), (ref.fine, out.fine)):
        assert torch.allclose(a.rgb, b.rgb, atol=1e-9) and torch.allclose(a.alpha, b.alpha, atol=1e-9)
        assert torch.allclose(a.t, b.t, atol=1e-9)
        assert torch.equal(a.mask, b.mask)
    assert int((ref.final.alpha > 0.5).sum()) > 50  # the test sees the Nerfels
    # a prebuilt atlas gives the same result
    again = render_baked(BakedGrid.stack(baked), T, o, d, cfg).final
    assert torch.equal(again.rgb, out.final.rgb)


@pytest.mark.parametrize("G", [2, 3, 5, 16, 32])
def test_ball_vertices_are_the_corners_of_the_cells_the_ball_meets(G):
    """Every corner of the cell of any point of the ball (random points inside, on the
    sphere, on the axes' ends) is in the mask, and every masked vertex is a corner of a
    cell that contains a point of the ball (checked by the cell's nearest point)."""
    mask = ball_vertices(G)
    gen = torch.Generator().manual_seed(0)
    u = torch.randn(20000, 3, generator=gen, dtype=f64)
    u = u / u.norm(dim=-1, keepdim=True)
    r = torch.rand(20000, 1, generator=gen, dtype=f64) ** (1 / 3)
    pts = torch.cat([u * r, u, torch.eye(3, dtype=f64), -torch.eye(3, dtype=f64)])  # [N, 3] (x, y, z)
    cell = ((pts + 1) * 0.5 * (G - 1)).floor().clamp(0, G - 2).long()  # lower corner per axis
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                assert bool(mask[cell[:, 2] + dz, cell[:, 1] + dy, cell[:, 0] + dx].all())
    # each cell's distance to the origin (its nearest point, by brute force over a fine
    # sampling of the cell's faces' coordinates), then each vertex's nearest cell
    v = torch.linspace(-1, 1, G, dtype=f64)
    t = torch.linspace(0, 1, 101, dtype=f64)
    along = v[:-1, None] + (v[1:] - v[:-1])[:, None] * t  # [G - 1, 101] coordinates in each cell
    near = (along ** 2).min(-1).values  # [G - 1] the squared nearest coordinate per axis
    cell_d = near[:, None, None] + near[None, :, None] + near[None, None, :]  # [G-1]^3
    pad = torch.full((G + 1, G + 1, G + 1), math.inf, dtype=f64)
    pad[1:G, 1:G, 1:G] = cell_d
    vertex_d = torch.stack([pad[dz:dz + G, dy:dy + G, dx:dx + G] for dz in (0, 1) for dy in (0, 1)
                            for dx in (0, 1)]).min(0).values  # [G, G, G]
    assert torch.equal(mask, vertex_d <= (1 + 1e-6) ** 2)
    if G == 32:
        assert 0.60 < float(mask.double().mean()) < 0.63  # what bake saves at the default resolution


def test_bake_of_the_ball_renders_as_the_whole_grid():
    """``bake`` evaluates only ``ball_vertices``; rendering it equals rendering the grid
    with every vertex evaluated, bit for bit, and the pose gradient too."""
    field, cfg = SmoothField(), RenderConfig(n_coarse=24, n_fine=16)
    codes = torch.tensor([[0.3, -0.2, 0.1, 0.4], [-0.4, 0.3, -0.2, 1.0]], dtype=f64)
    T = _poses([[0.05, 0.0, 1.0], [-0.4, 0.2, 1.3]], seed=1)
    G = 12
    pts = grid_points(G, RADIUS, f64).reshape(-1, 3)
    full = []
    for c in codes:
        sigma, rgb = field(pts / RADIUS, torch.tensor([0.0, 0.0, -1.0], dtype=f64).expand_as(pts), c)
        full.append(BakedNerfel(grid=torch.cat([sigma[:, None], rgb], -1).T.reshape(4, G, G, G).contiguous(),
                                radius=RADIUS))
    masked = [bake(field, c, BakeConfig(resolution=G)) for c in codes]
    mask = ball_vertices(G)
    assert not bool(mask.all()) and bool((masked[0].grid[:, ~mask] == 0).all())
    assert torch.equal(masked[0].grid[:, mask], full[0].grid[:, mask])
    o, d = _camera_rays(32)
    xi = torch.zeros(6, dtype=f64, requires_grad=True)
    outs = []
    for baked in (full, masked):
        out = render_baked(baked, se3_exp(xi) @ T, o, d, cfg).final
        (g,) = torch.autograd.grad(out.rgb.sum() + out.alpha.sum(), [xi])
        outs.append((out.rgb.detach(), out.alpha.detach(), g))
    assert float(outs[0][1].max()) > 0.5  # the rays see the Nerfels
    for a, b in zip(*outs):
        assert torch.equal(a, b)


@pytest.mark.parametrize("resolution, min_psnr, max_alpha", [(32, 56.0, 0.006), (48, 63.0, 0.003)])
def test_smooth_field_psnr(resolution, min_psnr, max_alpha):
    """Measured (this test's rays): 58.9 dB / max |d alpha| 0.004 at 32^3, 66.1 dB / 0.0017
    at 48^3 (16^3: 46.4 dB, 64^3: 71.2 dB); error falls as the vertex spacing squared."""
    field, cfg = SmoothField(), RenderConfig(n_coarse=32, n_fine=32)
    codes = torch.tensor([[0.3, -0.2, 0.1, 0.4], [-0.4, 0.3, -0.2, 1.0]], dtype=f64)
    T = _poses([[0.05, 0.0, 1.0], [-0.4, 0.2, 1.3]], seed=1)
    baked = [bake(field, c, BakeConfig(resolution=resolution)) for c in codes]
    o, d = _camera_rays(32)
    ref = render_nerfels(field, codes, T, o, d, cfg).final
    out = render_baked(baked, T, o, d, cfg).final
    assert _psnr(ref.rgb, out.rgb) > min_psnr
    assert (ref.alpha - out.alpha).abs().max() < max_alpha


def test_view_modes_per_voxel_reproduces_the_reference_view():
    """A view-dependent field seen from the baking camera: per-voxel directions beat one
    fixed direction, and the fixed direction is the ray to the Nerfel origin."""
    field, cfg = ViewField(), RenderConfig(n_coarse=32, n_fine=16)
    code = torch.tensor([0.2, -0.1, 0.0, 0.5], dtype=f64)
    T = _poses([[0.1, -0.05, 0.9]], seed=2)  # close: directions vary across the sphere
    view_origin = T[0, :3, 3]  # camera centre in the Nerfel frame
    o, d = _camera_rays(32, fov=0.6)
    ref = render_nerfels(field, code[None], T, o, d, cfg).final
    fixed = bake(field, code, BakeConfig(colour="fixed"), view_origin=view_origin)
    per_voxel = bake(field, code, BakeConfig(colour="per_voxel"), view_origin=view_origin)
    assert torch.allclose(fixed.view_dir, -view_origin / view_origin.norm())
    p_fixed = _psnr(ref.rgb, render_baked([fixed], T, o, d, cfg).final.rgb)
    p_voxel = _psnr(ref.rgb, render_baked([per_voxel], T, o, d, cfg).final.rgb)
    # measured: fixed 42.2 dB, per-voxel 63.0 dB
    assert p_voxel > p_fixed + 15.0 and p_fixed > 38.0 and p_voxel > 58.0, (p_fixed, p_voxel)
    with pytest.raises(ValueError, match="view_origin"):
        bake(field, code, BakeConfig(colour="per_voxel"))


def test_pose_gradient_matches_finite_differences():
    """d(loss)/d(xi) of the baked render, T = exp(xi) T0, against central differences."""
    field, cfg = SmoothField(), RenderConfig(n_coarse=24, n_fine=0)
    codes = torch.tensor([[0.3, -0.2, 0.1, 0.4], [-0.4, 0.3, -0.2, 1.0]], dtype=f64)
    T0 = _poses([[0.0, 0.0, 1.0], [0.3, 0.1, 1.2]], seed=3)
    grid = BakedGrid.stack([bake(field, c, BakeConfig(resolution=24)) for c in codes])
    o, d = _camera_rays(16)
    target = torch.rand(o.shape[0], 3, generator=torch.Generator().manual_seed(0), dtype=f64)

    def loss(xi):  # [2, 6]
        out = render_baked(grid, se3_exp(xi) @ T0, o, d, cfg).final
        return ((out.rgb + (1 - out.alpha[:, None]) * 0.5 - target) ** 2).sum()

    xi = torch.tensor([[0.01, -0.02, 0.015, 0.01, 0.005, -0.01], [0.0, 0.01, -0.01, -0.02, 0.01, 0.0]], dtype=f64,
                      requires_grad=True)
    g = torch.autograd.grad(loss(xi), xi)[0]
    # Trilinear interpolation has kinks on cell faces; a sample lies within 1e-6 of one
    # here (the one-sided differences disagree at 1e-6 and agree at 1e-7), so step 1e-7.
    eps, num = 1e-7, torch.zeros_like(g)
    for k in range(2):
        for j in range(6):
            e = torch.zeros_like(xi)
            e[k, j] = eps
            num[k, j] = (loss(xi.detach() + e) - loss(xi.detach() - e)) / (2 * eps)
    assert g.abs().max() > 1.0  # the loss does depend on the poses
    assert torch.allclose(g, num, rtol=1e-4, atol=1e-5 * float(g.abs().max()))


def test_float32_grid_renders_float64_rays():
    field, cfg = LinearField(), RenderConfig(n_coarse=8, n_fine=0)
    code = torch.tensor([0.2, 1.0, 0.5, 0.0])
    baked = bake(field, code, BakeConfig(resolution=4))
    assert baked.grid.dtype == torch.float32 and baked.grid.shape == (4, 4, 4, 4)
    T = _poses([[0.0, 0.0, 1.0]])
    o, d = _camera_rays(8)
    out = render_baked([baked], T, o, d, cfg).final
    ref = render_nerfels(field, code[None].double(), T, o, d, cfg).final
    assert out.rgb.dtype == f64 and torch.allclose(out.rgb, ref.rgb, atol=1e-5)


def test_bad_input_is_named():
    with pytest.raises(ConfigError, match="resolution"):
        BakeConfig(resolution=1)
    with pytest.raises(ConfigError, match="colour"):
        BakeConfig(colour="mean")
    with pytest.raises(ConfigError, match="preset"):
        BakeConfig.preset("gpu")
    with pytest.raises(ValueError, match="grid"):
        BakedNerfel(grid=torch.zeros(3, 4, 4, 4), radius=0.3)
    baked = bake(LinearField(), torch.zeros(4), BakeConfig(resolution=3))
    o, d = _camera_rays(4)
    with pytest.raises(ValueError, match="T_nerfel_cam"):
        render_baked([baked], torch.eye(4, dtype=f64).expand(2, 4, 4), o, d, RenderConfig())
    with pytest.raises(ConfigError, match="radius"):
        render_baked([baked], torch.eye(4, dtype=f64)[None], o, d, RenderConfig(radius=0.5))
    with pytest.raises(ValueError, match="resolution"):
        BakedGrid.stack([baked, bake(LinearField(), torch.zeros(4), BakeConfig(resolution=4))])
