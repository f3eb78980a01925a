"""The Nerfel/oracle hybrids (``nerfels.solve.nerfel_patches.ReferenceColourPatches``,
``nerfels.solve.splat.depth_patches``): the Nerfels' geometry with the reference's colour, and the
reference depth's surface with the Nerfels' colour (docs/results.md §3.71).

- In the reference camera itself the reference colour projected onto *any* density is the
  reference image, weighted by the rendered alpha (every sample of a reference ray projects
  to that ray's pixel): a wrong frame or projection breaks it.
- Off the reference view, on a thin opaque plane, the colour is the reference image at the
  reprojection of the ray's hit on the plane (closed form).
- The per-ray reverse Jacobian equals central differences of ``predict``.
- The reference depth's splat coloured by the Nerfels equals the oracle's splat when the
  reference image *is* the Nerfels' render (the colours are looked up at each point's own
  pixel), and ``appearance="reference"`` is the oracle on the Nerfels' centres and pixels.
"""

import math

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry import PinholeCamera, make_pose, se3_exp, se3_inverse
from nerfels.render import RenderConfig, render_nerfels
from nerfels.render.baked import BakeConfig
from nerfels.solve.nerfel_patches import NerfelPatches, ReferenceColourPatches, bake_nerfels, nerfel_reference_colours
from nerfels.solve.splat import SplatConfig, SplatPatches, depth_patches

f64 = torch.float64
R_S = 0.3
pytestmark = pytest.mark.usefixtures("one_torch_thread")


class BlobField:
    """A soft opaque ball (radius 0.55 normalised) with a smooth colour scaled by the code."""

    def __call__(self, x, d, code, *, fine=False, density_noise=None):
        sigma = 40.0 * torch.sigmoid((0.55 - torch.linalg.vector_norm(x, dim=-1)) / 0.05)
        pat = torch.stack([torch.sin(4.0 * x[..., 0] + 1.0), torch.cos(3.0 * x[..., 1]),
                           torch.sin(2.5 * (x[..., 0] + x[..., 2]))], -1)
        return sigma, 0.5 + 0.4 * code[..., :3] * pat


class SlabField:
    """An opaque slab ``|z| < 0.01`` (normalised; 3 mm thick at r_s = 0.3 m) through the
    canonical origin, grey colour: a plane for the closed-form check."""

    def __call__(self, x, d, code, *, fine=False, density_noise=None):
        sigma = 3000.0 * torch.sigmoid((0.01 - x[..., 2].abs()) / 0.002)
        return sigma, torch.full((*x.shape[:-1], 3), 0.5, dtype=x.dtype)


def _cam():
    return PinholeCamera(150.0, 150.0, 79.5, 59.5, 160, 120)


def _image(cam, seed=0):
    """A smooth RGB image ``[3, H, W]`` (sums of low-frequency sines)."""
    v, u = torch.meshgrid(torch.arange(cam.height, dtype=f64), torch.arange(cam.width, dtype=f64), indexing="ij")
    g = torch.Generator().manual_seed(seed)
    a = torch.rand(3, 3, generator=g, dtype=f64)
    return torch.stack([0.5 + 0.3 * torch.sin(0.11 * (1 + a[c, 0]) * u + 0.07 * (1 + a[c, 1]) * v + 6 * a[c, 2])
                        for c in range(3)])


def _two_nerfels():
    """Two separated Nerfels in front of the reference (their images do not overlap)."""
    origins = torch.tensor([[-0.35, 0.0, 1.8], [0.45, 0.1, 2.0]], dtype=f64)
    R = torch.as_tensor(np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0])]))
    codes = torch.tensor([[0.9, 0.5, 0.3], [0.2, 0.8, 0.6]], dtype=f64)
    return make_pose(R, origins), codes


def test_reference_colour_in_the_reference_view_is_the_reference_image():
    cam = _cam()
    T_rn, codes = _two_nerfels()
    render = RenderConfig(radius=R_S, n_coarse=24, n_fine=0)
    I4 = torch.eye(4, dtype=f64)
    base = NerfelPatches(BlobField(), codes, T_rn, I4, cam, render, patch_size=12, background=0.25)
    img = _image(cam)
    pm = ReferenceColourPatches(base, img, cam)
    pred = pm.predict(I4)
    alpha = pm.render_output(I4).alpha.reshape(2, 144)
    u, v = pred.uv[..., 0].long(), pred.uv[..., 1].long()
    expect = alpha[..., None] * img[:, v, u].permute(1, 2, 0) + (1 - alpha[..., None]) * 0.25
    torch.testing.assert_close(pred.colour, expect, rtol=0, atol=1e-12)
    assert bool(pred.mask.any(-1).all())  # both Nerfels render something
    # the mask is the Nerfels' own (the density is theirs)
    assert torch.equal(pred.mask, base.predict(I4).mask)


def test_reference_colour_on_a_plane_is_the_reprojected_hit():
    """A slab Nerfel (the plane z = 1.5 m facing the reference) seen from a query 12 cm
    aside and turned 4 deg: each covered pixel shows the reference image at the
    reprojection of its ray's hit on the plane."""
    cam = _cam()
    T_rn = make_pose(torch.eye(3, dtype=f64)[None], torch.tensor([[0.05, -0.02, 1.5]], dtype=f64))
    codes = torch.zeros(1, 3, dtype=f64)
    T_qr = se3_exp(torch.tensor([0.01, -math.radians(4.0), -0.005, -0.12, 0.03, 0.02], dtype=f64))
    render = RenderConfig(radius=R_S, n_coarse=400, n_fine=0)
    base = NerfelPatches(SlabField(), codes, T_rn, T_qr, cam, render, patch_size=10, background=0.0)
    img = _image(cam, seed=1)
    pred = ReferenceColourPatches(base, img, cam).predict(T_qr)
    alpha = base.render_output(T_qr).alpha.reshape(1, 100)
    keep = pred.mask & (alpha > 0.999)
    assert int(keep.sum()) > 40
    # closed form: query ray -> the plane z = 1.5 (reference frame) -> the reference pixel
    uv = pred.uv[keep]
    T_rq = se3_inverse(T_qr)
    d_q = torch.stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy, torch.ones(len(uv), dtype=f64)], -1)
    o_r, d_r = T_rq[:3, 3], d_q @ T_rq[:3, :3].T
    X = o_r + ((1.5 - o_r[2]) / d_r[:, 2])[:, None] * d_r
    u_r, v_r = cam.fx * X[:, 0] / X[:, 2] + cam.cx, cam.fy * X[:, 1] / X[:, 2] + cam.cy
    from nerfels.solve.patches import sample_bilinear

    expect, _ = sample_bilinear(img, torch.stack([u_r, v_r], -1))
    # the slab is 3 mm thick: its colour is the image over a 3 mm band of the plane (< 0.3 px here)
    torch.testing.assert_close(pred.colour[keep], expect, rtol=0, atol=4e-3)
    # and not the colour at the query pixel itself (the test sees the reprojection)
    same, _ = sample_bilinear(img, uv)
    assert float((same - expect).abs().max()) > 0.05


@pytest.mark.parametrize("baked", [False, True])
def test_reference_colour_jacobian_matches_central_differences(baked):
    cam = _cam()
    T_rn, codes = _two_nerfels()
    field = BlobField()
    render = RenderConfig(radius=R_S, n_coarse=32, n_fine=0)
    T_qr = se3_exp(torch.tensor([0.0, math.radians(3.0), 0.0, -0.1, -0.05, 0.0], dtype=f64))
    grid = bake_nerfels(field, codes, T_rn, BakeConfig(resolution=24, radius=R_S)) if baked else None
    base = NerfelPatches(field, codes, T_rn, T_qr, cam, render, baked=grid, patch_size=8)
    pm = ReferenceColourPatches(base, _image(cam), cam)
    pred, J = pm.predict_with_jacobian(T_qr)
    torch.testing.assert_close(pred.colour, pm.predict(T_qr).colour, rtol=0, atol=1e-12)
    eps = 1e-6
    fd = torch.stack([(pm.predict(se3_exp(eps * e) @ T_qr).colour - pm.predict(se3_exp(-eps * e) @ T_qr).colour)
                      / (2 * eps) for e in torch.eye(6, dtype=f64)], -1)  # [P, S, 3, 6]
    m = pred.mask
    assert float(J[m].abs().max()) > 0.1
    # bilinear (and trilinear) lookups are piecewise linear: a few differences straddle a cell face
    err = (J[m] - fd[m]).abs()
    assert float(torch.quantile(err.reshape(-1), 0.99)) < 2e-3 * float(fd[m].abs().max())


def test_depth_splat_with_the_nerfels_colour_is_the_oracle_when_the_image_is_their_render():
    cam = _cam()
    T_rn, codes = _two_nerfels()
    render = RenderConfig(radius=R_S, n_coarse=24, n_fine=0)
    I4 = torch.eye(4, dtype=f64)
    T_qr = se3_exp(torch.tensor([0.0, math.radians(2.0), 0.0, -0.08, 0.0, 0.0], dtype=f64))
    base = NerfelPatches(BlobField(), codes, T_rn, T_qr, cam, render, patch_size=10, background=0.25)
    # the reference image: each Nerfel rendered alone in the reference camera (they do not overlap)
    uv = cam.pixel_grid().reshape(-1, 2)
    d = torch.stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy, torch.ones(len(uv), dtype=f64)], -1)
    out = render_nerfels(BlobField(), codes, se3_inverse(I4 @ T_rn), torch.zeros_like(d), d, render).final
    img = (out.rgb + (1 - out.alpha[:, None]) * 0.25).reshape(120, 160, 3).permute(2, 0, 1).contiguous()
    depth = np.full((120, 160), 1.85)  # any surface: the colours are looked up at the points' own pixels
    hyb = depth_patches(base, img, depth, cam, "field")
    orc = depth_patches(base, img, depth, cam, "reference")
    assert int(hyb.clouds.valid.sum()) > 500
    torch.testing.assert_close(hyb.clouds.colour[hyb.clouds.valid], orc.clouds.colour[orc.clouds.valid],
                               rtol=0, atol=1e-9)
    torch.testing.assert_close(hyb.predict(T_qr).colour, orc.predict(T_qr).colour, rtol=0, atol=1e-9)
    # appearance=reference is the oracle splatted on the Nerfels' centres, on their pixels
    sp = SplatPatches(img, depth, T_rn[:, :3, 3].numpy(), cam, cam, SplatConfig(radius=R_S, patch_size=10))
    sp.uv, sp.inside = base.uv.clone(), base.inside.clone()
    a, b = orc.predict(T_qr), sp.predict(T_qr)
    assert torch.equal(a.colour, b.colour) and torch.equal(a.mask, b.mask) and torch.equal(orc.uv, base.uv)
    # with another image the Nerfels' colours are their own, not the image's
    other = depth_patches(base, _image(cam), depth, cam, "field")
    torch.testing.assert_close(other.clouds.colour, hyb.clouds.colour, rtol=0, atol=1e-12)
    col = nerfel_reference_colours(base, hyb.clouds.points, hyb.clouds.valid)
    assert torch.equal(col, hyb.clouds.colour)


def test_depth_patches_choices():
    cam = _cam()
    T_rn, codes = _two_nerfels()
    base = NerfelPatches(BlobField(), codes, T_rn, torch.eye(4, dtype=f64), cam, RenderConfig(radius=R_S),
                         patch_size=8)
    img, depth = _image(cam), np.full((120, 160), 1.85)
    with pytest.raises(ConfigError, match="appearance must be one of field, reference"):
        depth_patches(base, img, depth, cam, "query")
    with pytest.raises(ValueError, match="radius and patch size"):
        depth_patches(base, img, depth, cam, "field", SplatConfig(radius=R_S, patch_size=12))


def test_reference_colour_of_oblique_nerfels_in_a_camera_with_distinct_focal_lengths():
    """The reference-view identity again with what the first test's inputs could not tell
    apart: Nerfels turned about oblique axes (a frame read transposed moves every sample;
    the first test's rotations are symmetric matrices) and ``fx != fy``, ``cx != cy`` (a
    projection with one focal length for both axes)."""
    cam = PinholeCamera(150.0, 128.0, 82.0, 57.0, 160, 120)
    origins = torch.tensor([[-0.35, 0.05, 1.8], [0.45, -0.1, 2.0]], dtype=f64)
    R = torch.stack([se3_exp(torch.tensor([0.5, -0.7, 0.3, 0, 0, 0], dtype=f64))[:3, :3],
                     se3_exp(torch.tensor([-0.2, 0.9, 0.6, 0, 0, 0], dtype=f64))[:3, :3]])
    assert float((R - R.transpose(-1, -2)).abs().max()) > 0.3
    T_rn = make_pose(R, origins)
    codes = torch.tensor([[0.9, 0.5, 0.3], [0.2, 0.8, 0.6]], dtype=f64)
    render = RenderConfig(radius=R_S, n_coarse=24, n_fine=0)
    I4 = torch.eye(4, dtype=f64)
    base = NerfelPatches(BlobField(), codes, T_rn, I4, cam, render, patch_size=12, background=0.25)
    img = _image(cam, seed=2)
    pm = ReferenceColourPatches(base, img, cam)
    pred = pm.predict(I4)
    alpha = pm.render_output(I4).alpha.reshape(2, 144)
    u, v = pred.uv[..., 0].long(), pred.uv[..., 1].long()
    expect = alpha[..., None] * img[:, v, u].permute(1, 2, 0) + (1 - alpha[..., None]) * 0.25
    assert float(alpha.max()) > 0.9
    torch.testing.assert_close(pred.colour, expect, rtol=0, atol=1e-12)


def test_depth_patches_keep_the_nerfels_pixels_whatever_pose_is_evaluated_first():
    """The splat takes the Nerfels' query pixels (chosen at their start pose), also when its
    first evaluation is at another pose (``pose_cost`` at the truth, a restart): a splat that
    chose its own would choose them there."""
    cam = _cam()
    T_rn, codes = _two_nerfels()
    T_qr = se3_exp(torch.tensor([0.0, math.radians(2.0), 0.0, -0.08, 0.0, 0.0], dtype=f64))
    base = NerfelPatches(BlobField(), codes, T_rn, T_qr, cam, RenderConfig(radius=R_S), patch_size=10)
    other = se3_exp(torch.tensor([0.02, -0.03, 0.01, 0.06, 0.04, -0.05], dtype=f64))
    for appearance in ("reference", "field"):
        sp = depth_patches(base, _image(cam), np.full((120, 160), 1.85), cam, appearance)
        pred = sp.predict(other)
        assert torch.equal(pred.uv, base.uv) and torch.equal(sp.inside, base.inside)
    assert not torch.equal(NerfelPatches(BlobField(), codes, T_rn, other, cam, RenderConfig(radius=R_S),
                                         patch_size=10).uv, base.uv)  # the pose does choose other pixels
