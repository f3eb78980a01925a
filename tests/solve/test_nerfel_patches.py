"""NerfelPatches: the pixels cover each sphere's image (exact bounding box), the predicted
colours are ``render_nerfels`` / ``render_baked`` at ``T_query_ref @ T_ref_nerfel``
composited over the background, masked by alpha, and differentiable in the pose
(autograd vs float64 central differences)."""

import math

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry import PinholeCamera, make_pose, se3_exp, se3_inverse
from nerfels.render import RenderConfig, render_nerfels
from nerfels.render.baked import BakeConfig, BakedGrid, render_baked
from nerfels.solve.joint import JointConfig, refine_pose
from nerfels.solve.nerfel_patches import NerfelPatches, bake_nerfels, patch_pixels, sphere_bbox

f64 = torch.float64
R_S = 0.3


# Small renders: one intra-op thread is faster than two fighting over shared cores.
pytestmark = pytest.mark.usefixtures("one_torch_thread")


class BlobField:
    """Closed-form "decoder": a soft opaque ball of radius 0.55 (normalised units) whose
    colour varies smoothly with position and is scaled per channel by the code."""

    def __call__(self, x, d, code, *, fine=False, density_noise=None):
        sigma = 40.0 * torch.sigmoid((0.55 - torch.linalg.vector_norm(x, dim=-1)) / 0.05)
        pat = torch.stack([torch.sin(4.0 * x[..., 0] + 1.0), torch.cos(3.0 * x[..., 1]),
                           torch.sin(2.5 * (x[..., 0] + x[..., 2]))], -1)
        return sigma, 0.5 + 0.4 * code[..., :3] * pat


def _scene():
    """Three Nerfels 1.6-2.2 m in front of the reference camera; the query 10 cm right,
    5 cm up, turned 3 degrees."""
    cam = PinholeCamera(150.0, 150.0, 79.5, 59.5, 160, 120)
    origins = torch.tensor([[0.0, 0.0, 1.8], [-0.45, 0.2, 2.2], [0.4, -0.25, 1.6]], dtype=f64)
    R = torch.as_tensor(np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0]), np.eye(3)[[1, 0, 2]] * [[1], [1], [-1]]]))
    T_ref_nerfel = make_pose(R, origins)
    codes = torch.nn.functional.normalize(torch.tensor([[0.9, 0.5, 0.3], [0.2, 0.8, 0.6], [0.5, 0.5, 0.9]],
                                                       dtype=f64), dim=-1)
    T_qr = se3_exp(torch.tensor([0.0, math.radians(3.0), 0.0, -0.1, -0.05, 0.0], dtype=f64))
    return cam, T_ref_nerfel, codes, T_qr


def test_sphere_bbox_is_the_exact_box_of_the_projected_sphere():
    cam = PinholeCamera(150.0, 140.0, 79.5, 59.5, 160, 120)
    c = np.array([[0.3, -0.2, 1.5], [-0.6, 0.4, 2.0], [0.0, 0.0, 0.9]])
    box = sphere_bbox(c, R_S, cam)
    rng = np.random.default_rng(0)
    for k in range(len(c)):
        s = rng.normal(size=(20000, 3))
        p = c[k] + R_S * s / np.linalg.norm(s, axis=1, keepdims=True)  # on the sphere
        u, v = cam.fx * p[:, 0] / p[:, 2] + cam.cx, cam.fy * p[:, 1] / p[:, 2] + cam.cy
        u0, u1, v0, v1 = box[k]
        assert u.min() >= u0 - 1e-9 and u.max() <= u1 + 1e-9 and v.min() >= v0 - 1e-9 and v.max() <= v1 + 1e-9
        # tight: the sampled silhouette reaches the box within a small fraction of its size
        assert max(u.min() - u0, u1 - u.max()) < 0.02 * (u1 - u0)
        assert max(v.min() - v0, v1 - v.max()) < 0.02 * (v1 - v0)
    with pytest.raises(ValueError, match="in front"):
        sphere_bbox(np.array([[0.0, 0.0, 0.2]]), R_S, cam)


def test_patch_pixels_are_integer_and_cover_the_box():
    cam = PinholeCamera(150.0, 150.0, 79.5, 59.5, 160, 120)
    c = np.array([[0.1, 0.0, 1.5], [0.0, 0.0, 12.0]])  # a large image and a small (< size px) one
    uv = patch_pixels(c, R_S, cam, 8)
    assert uv.shape == (2, 64, 2) and np.array_equal(uv, np.round(uv))
    (u0, u1, v0, v1), small = sphere_bbox(c, R_S, cam)
    assert uv[0, :, 0].min() == round(u0) and uv[0, :, 0].max() == round(u1)
    assert uv[0, :, 1].min() == round(v0) and uv[0, :, 1].max() == round(v1)
    # the small sphere: 8 consecutive pixels per axis around its box, no duplicates
    assert len({tuple(p) for p in uv[1]}) == 64 and np.ptp(uv[1, :, 0]) == 7
    assert uv[1, :, 0].min() <= small[0] + 0.5 and uv[1, :, 0].max() >= small[1] - 0.5


@pytest.mark.parametrize("baked", [False, True])
def test_prediction_is_the_joint_rendering_at_the_composed_pose(baked):
    cam, T_rn, codes, T_qr = _scene()
    field = BlobField()
    render = RenderConfig(radius=R_S, n_coarse=24, n_fine=8)
    grid = None
    if baked:
        grid = bake_nerfels(field, codes, T_rn, BakeConfig(resolution=24, radius=R_S))
        assert grid.atlas.dtype == f64 and grid.n_nerfels == 3
    pm = NerfelPatches(field, codes, T_rn, T_qr.numpy(), cam, render, baked=grid, patch_size=12, background=0.25)
    assert pm.n_patches == 3 and pm.patch_shape == (12, 12) and pm.codes() is not None
    pred = pm.predict(T_qr)
    assert pred.uv.shape == (3, 144, 2) and pred.colour.shape == (3, 144, 3) and pred.mask.shape == (3, 144)
    # the same rays rendered directly (query camera frame, o = 0, z = 1 directions)
    uv = pred.uv.reshape(-1, 2)
    d = torch.stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy, torch.ones(len(uv), dtype=f64)], -1)
    T_nq = se3_inverse(T_qr @ T_rn)
    if baked:
        out = render_baked(grid, T_nq, torch.zeros_like(d), d, render).final
    else:
        out = render_nerfels(field, codes, T_nq, torch.zeros_like(d), d, render).final
    expect = (out.rgb + (1 - out.alpha[:, None]) * 0.25).reshape(3, 144, 3)
    torch.testing.assert_close(pred.colour, expect, rtol=0, atol=1e-12)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= 159) & (uv[:, 1] >= 0) & (uv[:, 1] <= 119)
    assert torch.equal(pred.mask.reshape(-1), (out.alpha > 0.5) & inside)
    # each Nerfel's pixels see it: a good part of every patch is masked in
    assert bool((pred.mask.float().mean(-1) > 0.2).all())


@pytest.mark.parametrize("baked", [False, True])
def test_colours_are_differentiable_in_the_pose(baked):
    """d(sum_w colour)/d(xi) of ``T = exp(xi) T0`` against central differences (float64)."""
    cam, T_rn, codes, T_qr = _scene()
    field = BlobField()
    render = RenderConfig(radius=R_S, n_coarse=32, n_fine=0)
    grid = bake_nerfels(field, codes, T_rn, BakeConfig(resolution=24, radius=R_S)) if baked else None
    pm = NerfelPatches(field, codes, T_rn, T_qr, cam, render, baked=grid, patch_size=8)
    w = torch.rand(3, 64, 3, generator=torch.Generator().manual_seed(0), dtype=f64)

    def f(xi):
        return (pm.predict(se3_exp(xi) @ T_qr).colour * w).sum()

    xi = torch.zeros(6, dtype=f64, requires_grad=True)
    (g,) = torch.autograd.grad(f(xi), xi)
    eps = 1e-6
    fd = torch.stack([(f(eps * e) - f(-eps * e)) / (2 * eps) for e in torch.eye(6, dtype=f64)])
    assert float(g.abs().max()) > 1.0  # the colours do depend on the pose
    # trilinear lookups are piecewise smooth: a difference straddling a voxel face is off a little
    torch.testing.assert_close(g, fd, rtol=2e-3 if baked else 1e-4, atol=1e-6)


def _query_and_start():
    """The scene of :func:`_scene` with its query image rendered by the Nerfels at the true
    pose (background 0.25) and a start 1 deg / 2 cm off: ``(cam, T_rn, codes, T_qr, field,
    render, image [3, H, W], T0)``."""
    cam, T_rn, codes, T_qr = _scene()
    field = BlobField()
    render = RenderConfig(radius=R_S, n_coarse=24, n_fine=0)
    uv = cam.pixel_grid().reshape(-1, 2)
    d = torch.stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy, torch.ones(len(uv), dtype=f64)], -1)
    out = render_nerfels(field, codes, se3_inverse(T_qr @ T_rn), torch.zeros_like(d), d, render).final
    image = (out.rgb + (1 - out.alpha[:, None]) * 0.25).reshape(120, 160, 3).permute(2, 0, 1)
    T0 = se3_exp(torch.tensor([0.01, -0.012, 0.008, 0.02, -0.015, 0.01], dtype=f64)) @ T_qr
    return cam, T_rn, codes, T_qr, field, render, image, T0


def test_refinement_with_nerfel_patches_recovers_a_perturbed_pose():
    """Query image rendered by the same Nerfels at the true pose: from a pose 1 deg / 2 cm
    off, the photometric term alone (no keypoints' pull) moves the pose most of the way back."""
    cam, T_rn, codes, T_qr, field, render, image, T0 = _query_and_start()
    # float32 baking, as the method does with a trained decoder (about 4x faster than float64)
    grid = bake_nerfels(field, codes.float(), T_rn, BakeConfig(resolution=32, radius=R_S))
    pm = NerfelPatches(None, codes, T_rn, T0, cam, render, baked=grid, patch_size=12, background=0.25)
    res = refine_pose(T0, np.zeros((0, 3)), np.zeros((0, 2)), cam, image, pm,
                      JointConfig(iters=150, lr=5e-3, lr_decay=0.5, lambda_photo=1.0))
    from nerfels.geometry.numpy_ops import pose_errors_np

    t0, r0 = pose_errors_np(T0.numpy(), T_qr.numpy())
    t1, r1 = pose_errors_np(res.T_query_ref, T_qr.numpy())
    assert res.status == "ok" and res.loss_final["photometric"] < 0.3 * res.loss_initial["photometric"]
    # measured: 2.7 cm / 1.01 deg -> 1.6 cm / 0.47 deg (three soft blobs pin the rotation
    # better than the translation along the viewing axis)
    assert t1 < 0.7 * t0 and r1 < 0.6 * r0, (t0, r0, t1, r1)


def test_bad_arguments():
    cam, T_rn, codes, T_qr = _scene()
    render = RenderConfig(radius=R_S)
    with pytest.raises(ConfigError, match="patch_size"):
        NerfelPatches(BlobField(), codes, T_rn, T_qr, cam, render, patch_size=1)
    with pytest.raises(ValueError, match="T_ref_nerfel"):
        NerfelPatches(BlobField(), codes, T_rn[:2], T_qr, cam, render)
    with pytest.raises(ValueError, match="decoder or baked"):
        NerfelPatches(None, codes, T_rn, T_qr, cam, render)
    grid = BakedGrid(atlas=torch.zeros(1, 4, 2, 2, 4, dtype=f64), n_nerfels=2, radius=R_S)
    with pytest.raises(ValueError, match="baked holds 2"):
        NerfelPatches(None, codes, T_rn, T_qr, cam, render, baked=grid)
