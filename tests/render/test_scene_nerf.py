"""Scene NeRF renderer against its per-ray reference (values and gradients, float64), the
box clipping against hand-computed chords, bounds from depth, config checks."""

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry import make_pose, random_rotation
from nerfels.render import DecoderConfig, NerfelDecoder, RenderConfig
from nerfels.render.reference import render_scene_reference
from nerfels.render.scene_nerf import SceneBounds, SceneNerf, SceneNerfConfig, box_near_far

f64 = torch.float64


def _tiny(separate_fine: bool, n_fine: int, seed: int = 0) -> SceneNerf:
    torch.manual_seed(seed)
    dec_cfg = DecoderConfig(code_dim=1, width=12, depth=3, skips=(0,), view_width=6, n_freqs_xyz=3, n_freqs_dir=2,
                            separate_fine=separate_fine)
    dec = NerfelDecoder(dec_cfg).double()
    with torch.no_grad():
        for p in dec.parameters():
            p.normal_(0.0, 0.6)  # strong, varied densities
    g = torch.Generator().manual_seed(seed)
    R = random_rotation((), generator=g, dtype=f64)
    T = make_pose(R, torch.tensor([0.3, -0.2, 0.5], dtype=f64)).numpy()
    bounds = SceneBounds(T_scene_world=tuple(map(tuple, T)), half_extent=(1.5, 1.0, 0.7), near=0.2, far=2.5)
    cfg = SceneNerfConfig(decoder=dec_cfg, render=RenderConfig(n_coarse=6, n_fine=n_fine))
    return SceneNerf(cfg, bounds, dec)


def _rays(model: SceneNerf):
    """World rays: from the box centre (near clamp and far clamp active), from outside
    through the box, missing the box, behind, a non-unit direction, and one parallel to
    a box axis (exactly zero scene-frame components)."""
    T = torch.as_tensor(model.bounds.matrix)
    R, t = T[:3, :3], T[:3, 3]
    centre = -(R.T @ t)
    o_s = torch.tensor([[0.0, 0.0, 0.0], [0.2, 0.1, -0.1], [-2.5, 0.2, 0.1], [-4.0, 3.0, 0.0], [4.0, 0.0, 0.0],
                        [0.5, -0.3, 0.2], [0.1, 0.2, 0.0]], dtype=f64)
    d_s = torch.tensor([[0.3, 0.5, 0.8], [1.0, -0.2, 0.1], [1.0, 0.05, 0.02], [1.0, 0.0, 0.0], [1.0, 0.1, 0.0],
                        [-0.7, 1.3, 0.9], [0.0, 0.0, 1.0]], dtype=f64)
    o_w = o_s @ R + centre  # scene -> world: R^T (p - t)
    d_w = d_s @ R
    return o_w, d_w


@pytest.mark.parametrize("n_fine, separate_fine", [(0, False), (5, True), (4, False)])
def test_render_matches_reference_values_and_gradients(n_fine, separate_fine, compare_passes):
    model = _tiny(separate_fine, n_fine)
    o, d = _rays(model)
    o, d = o.clone().requires_grad_(), d.clone().requires_grad_()
    fast = model.render(o, d)
    ref = render_scene_reference(model.decoder, torch.zeros(1, dtype=f64), model.bounds, o, d, model.render_config)
    params = list(model.parameters())
    # the rays exercise what they claim: a miss, hits, the parallel ray
    assert float(fast.coarse.alpha[3].detach()) == 0 and float(fast.coarse.alpha[4].detach()) == 0
    assert float(fast.final.alpha[[0, 1, 2, 5, 6]].detach().min()) > 1e-3
    grads = compare_passes(fast, ref, [o, d] + params, grad_atol=1e-10)
    assert (n_fine == 0) == ("fine" not in grads)
    for g in grads.values():
        assert float(g[0].abs().sum()) > 0  # gradients reach the ray origins (the pose)


class _Constant(torch.nn.Module):
    """Constant density and colour everywhere: alpha = 1 - exp(-sigma L) for chord length L."""

    def __init__(self, sigma: float):
        super().__init__()
        self.sigma = sigma

    def forward(self, x, d, code, *, fine=False, density_noise=None):
        s = torch.full(x.shape[:-1], self.sigma, dtype=x.dtype)
        return s, torch.full((*x.shape[:-1], 3), 0.5, dtype=x.dtype)


def test_box_clipping_gives_exact_chord_lengths():
    bounds = SceneBounds(T_scene_world=tuple(map(tuple, np.eye(4))), half_extent=(2.0, 1.0, 0.5), near=0.3, far=3.0)
    cfg = SceneNerfConfig(render=RenderConfig(n_coarse=8, n_fine=0))
    model = SceneNerf(cfg, bounds)
    model.decoder = _Constant(0.7)
    o = torch.tensor([[0.0, 0.0, 0.0], [-5.0, 0.0, 0.0], [-5.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 3.0, 0.0]], dtype=f64)
    d = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], dtype=f64)
    # metric chords: [0.3, 2] (near clamp); x from -5: box [3, 7] but far 3 -> empty; the same
    # with |d| = 2; z from the centre: [0.3, 0.5]; parallel to the box outside its y slab: miss
    expected = torch.tensor([1.7, 0.0, 0.0, 0.2, 0.0], dtype=f64)
    t0, t1, hit = box_near_far(o, d, bounds.half_extent, bounds.near, bounds.far)
    torch.testing.assert_close((t1 - t0) * torch.linalg.vector_norm(d, dim=-1), expected, rtol=0, atol=1e-12)
    assert hit.tolist() == [True, False, False, True, False]
    out = model.render(o, d).final
    torch.testing.assert_close(out.alpha, 1 - torch.exp(-0.7 * expected), rtol=0, atol=1e-12)
    # far beyond the box: from x = -2.5 the box spans metric [0.5, 4.5], far clips at 3.0
    t0, t1, _ = box_near_far(torch.tensor([[-2.5, 0.0, 0.0]], dtype=f64), torch.tensor([[1.0, 0, 0]], dtype=f64),
                             bounds.half_extent, bounds.near, bounds.far)
    assert (float(t0), float(t1)) == pytest.approx((0.5, 3.0))


def test_bounds_from_depth_recover_a_rotated_box():
    rng = np.random.default_rng(0)
    R = random_rotation((), generator=torch.Generator().manual_seed(3), dtype=f64).numpy()
    c = np.array([1.0, -2.0, 0.5])
    half = np.array([3.0, 1.5, 0.6])
    q = rng.uniform(-1, 1, (20000, 3)) * half  # points in the box frame
    P = q @ R.T + c
    L = rng.uniform(0.5, 4.0, len(P))
    b = SceneBounds.from_points(P, L, quantile=0.0, margin=0.0, min_margin_m=0.0)
    np.testing.assert_allclose(sorted(b.half_extent), sorted(half), rtol=0.02)  # PCA axes of samples: ~0.5 deg off
    assert b.half_extent[0] == max(b.half_extent)  # largest spread first
    Tq = (P - 0) @ b.matrix[:3, :3].T + b.matrix[:3, 3]
    assert np.all(np.abs(Tq) <= np.array(b.half_extent) + 1e-9)  # every point inside the box
    assert b.near == pytest.approx(0.8 * L.min()) and b.far == pytest.approx(1.2 * L.max())
    # from depth maps: a fronto-parallel wall 2 m away seen by one camera
    K = np.array([[50.0, 0, 15.5], [0, 50.0, 11.5], [0, 0, 1]])
    depth = np.full((24, 32), 2.0, np.float32)
    depth[:4] = 0  # invalid rows are ignored
    b2 = SceneBounds.from_depth([depth], [K], [np.eye(4)], stride=1, quantile=0.0, margin=0.0, min_margin_m=0.05)
    centre = -b2.matrix[:3, :3].T @ b2.matrix[:3, 3]
    assert centre[2] == pytest.approx(2.0, abs=1e-6)
    assert min(b2.half_extent) == pytest.approx(0.05, abs=1e-6)  # the wall's thickness is the margin
    assert b2.near == pytest.approx(0.8 * 2.0, rel=1e-3) and b2.far > 1.2 * 2.0  # rays off-centre are longer


def test_configs_and_bounds_refuse_bad_values():
    with pytest.raises(ConfigError, match="code_dim"):
        SceneNerfConfig(decoder=DecoderConfig())
    with pytest.raises(ConfigError, match="unknown scene NeRF preset"):
        SceneNerfConfig.preset("huge")
    with pytest.raises(ConfigError, match="near < far"):
        SceneBounds(T_scene_world=tuple(map(tuple, np.eye(4))), half_extent=(1, 1, 1), near=2.0, far=1.0)
    with pytest.raises(ConfigError, match="rigid"):
        SceneBounds(T_scene_world=tuple(map(tuple, 2 * np.eye(4))), half_extent=(1, 1, 1), near=0.0, far=1.0)
    with pytest.raises(ConfigError, match="half_extent"):
        SceneBounds(T_scene_world=tuple(map(tuple, np.eye(4))), half_extent=(1, 0, 1), near=0.0, far=1.0)
    with pytest.raises(ConfigError, match="surface points"):
        SceneBounds.from_points(np.zeros((3, 3)), np.ones(3))
    cfg = SceneNerfConfig.preset("paper")
    assert SceneNerfConfig.from_dict(cfg.to_dict()) == cfg
    b = SceneBounds(T_scene_world=tuple(map(tuple, np.eye(4))), half_extent=(1, 2, 3), near=0.1, far=5.0)
    assert SceneBounds.from_dict(b.to_dict()) == b


def test_capacity_matches_the_nerfel_decoder_presets():
    for name in ("cpu", "paper"):
        scene = SceneNerf(SceneNerfConfig.preset(name), SceneBounds(tuple(map(tuple, np.eye(4))), (1, 1, 1), 0, 1))
        nerfel = NerfelDecoder(DecoderConfig.preset(name))
        n_nerfel = sum(p.numel() for p in nerfel.parameters())
        # the same MLP less the 63 unused code columns of the first layer and of each skip layer
        c = DecoderConfig.preset(name)
        n_mlps = 2 if c.separate_fine else 1
        assert scene.n_params == n_nerfel - n_mlps * (1 + len(c.skips)) * 63 * c.width
        assert scene.n_params / n_nerfel > (0.94 if name == "paper" else 0.75)
