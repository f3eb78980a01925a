"""Simulated Nerfels (``nerfels.solve.splat``): the splatted wall reproduces the query
image at the true pose and worsens away from it, the fast path equals the dense
reference, pose gradients match float64 central differences, clouds are the exact
sphere contents, and ``refine_pose`` runs with the model unchanged."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.se3 import se3_exp
from nerfels.solve.joint import JointConfig, refine_pose
from nerfels.solve.patches import PatchModel, image_tensor, sample_bilinear
from nerfels.solve.splat import SplatConfig, SplatPatches, extract_clouds, splat, splat_reference

from .conftest import WALL_Z


def _cameras(pair):
    return (PinholeCamera.from_K(pair.ref.K, pair.ref.width, pair.ref.height),
            PinholeCamera.from_K(pair.query.K, pair.query.width, pair.query.height))


def _model(pair, n=6, config=SplatConfig(), T_init=None):
    _, X, _, _ = pair.matches(n, 0.0, 0)
    cr, cq = _cameras(pair)
    return SplatPatches(image_tensor(pair.ref.rgb), pair.ref.depth, X, cr, cq, config,
                        T_query_ref_init=pair.T_gt if T_init is None else T_init)


def _photo(model, pair, T):
    """Mean squared colour error over the mask (the photometric term of Eq. 3)."""
    pred = model.predict(T)
    obs, inside = sample_bilinear(image_tensor(pair.query.rgb), pred.uv)
    m = pred.mask & inside
    return ((pred.colour - obs) ** 2).sum(-1)[m].mean(), m


def test_protocol_and_config_errors(wall_pair):
    m = _model(wall_pair, n=2)
    assert isinstance(m, PatchModel) and m.n_patches == 2 and m.patch_shape == (16, 16)
    assert m.codes() is None and m.config()["model"] == "simulated" and m.config()["radius"] == 0.3
    for bad in ({"radius": 0.0}, {"patch_size": 1}, {"tau": -1.0}, {"neighbours": 0},
                {"sigma_scale": 0.0, "sigma_min_px": 0.0}):
        with pytest.raises(ConfigError, match="SplatConfig"):
            SplatConfig(**bad)
    cr, cq = _cameras(wall_pair)
    with pytest.raises(ValueError, match="reference depth"):
        SplatPatches(image_tensor(wall_pair.ref.rgb), wall_pair.ref.depth[:-1], np.zeros((1, 3)), cr, cq)


def test_clouds_are_the_sphere_contents(wall_pair):
    """On the wall ``z = WALL_Z`` the sphere around a wall point cuts a disc of radius
    r_s: the cloud is exactly the reference pixels whose wall points lie in it, with
    their colours; a big cloud is strided."""
    cr, _ = _cameras(wall_pair)
    centre = np.array([[0.1, -0.05, WALL_Z]])
    img = image_tensor(wall_pair.ref.rgb)
    c = extract_clouds(img, wall_pair.ref.depth, centre, cr, 0.3, 1 << 20)
    v, u = np.mgrid[0:cr.height, 0:cr.width]
    z = wall_pair.ref.depth.astype(np.float64)
    X = np.stack([(u - cr.cx) / cr.fx * z, (v - cr.cy) / cr.fy * z, z], -1)
    inside = ((X - centre[0]) ** 2).sum(-1) <= 0.09
    assert c.n_points[0] == inside.sum() and int(c.stride[0]) == 1
    np.testing.assert_allclose(np.sort(c.points[0, :, 0].numpy()), np.sort(X[inside][:, 0]))
    # disc area / pixel footprint on the wall ((z / f)^2 m^2 per pixel), within 2 %
    assert inside.sum() == pytest.approx(math.pi * 0.09 / (WALL_Z / cr.fx) ** 2, rel=0.02)
    np.testing.assert_allclose(np.sort(c.colour[0, :, 1].numpy()), np.sort(img[1].numpy()[inside]))
    s = extract_clouds(img, wall_pair.ref.depth, centre, cr, 0.3, 500)
    assert int(s.stride[0]) == math.ceil(math.sqrt(inside.sum() / 500)) and s.n_points[0] <= 500 * 1.1


def test_true_pose_reproduces_the_query(wall_pair):
    """At the true pose the splatted wall matches the query image: PSNR 38.7 dB measured
    at 320 x 240 (the 0.7 px footprint blurs a texture already blurred by 1.2 texels);
    asserted > 30 dB.  Most of the sphere's box is covered (disc / box ~ pi / 4)."""
    m = _model(wall_pair)
    mse, mask = _photo(m, wall_pair, torch.from_numpy(wall_pair.T_gt))
    psnr = -10 * math.log10(float(mse) / 3)  # per channel
    assert psnr > 30.0, psnr
    assert 0.5 < float(mask.float().mean()) < 0.85


@pytest.mark.parametrize("axis", [0, 1, 3, 4])
def test_loss_grows_away_from_the_true_pose(wall_pair, axis):
    """A 1-D sweep of the twist (rotations 0.4 deg, translations 1 cm per step): the
    photometric loss increases monotonically with the distance from the truth."""
    m = _model(wall_pair)
    T = torch.from_numpy(wall_pair.T_gt)
    step = math.radians(0.4) if axis < 3 else 0.01
    losses = []
    for k in range(-3, 4):
        xi = torch.zeros(6, dtype=torch.float64)
        xi[axis] = k * step
        losses.append(float(_photo(m, wall_pair, se3_exp(xi) @ T)[0]))
    left, right = losses[:4], losses[3:]
    assert all(a > b for a, b in zip(left, left[1:])), losses
    assert all(a < b for a, b in zip(right, right[1:])), losses
    assert min(losses[0], losses[-1]) > 3 * losses[3]


def test_fast_path_equals_the_dense_reference(wall_pair):
    """``splat`` (32 nearest points per pixel) vs ``splat_reference`` (all points), at the
    true pose and a perturbed one, values and pose gradients."""
    m = _model(wall_pair, n=3)
    for xi0 in (torch.zeros(6), torch.tensor([0.01, -0.02, 0.005, 0.03, -0.02, 0.05])):
        xi = xi0.double().requires_grad_(True)
        T = se3_exp(xi) @ torch.from_numpy(wall_pair.T_gt)
        cf, af = m.render(T)
        T = se3_exp(xi) @ torch.from_numpy(wall_pair.T_gt)
        cr, ar = m.render(T, reference=True)
        mask = ar > 0.5
        assert float((cf - cr).detach().abs().amax(-1)[mask].max()) < 1e-3
        assert float((af - ar).detach().abs().max()) < 0.02
        w = torch.randn(cf.shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
        (gf,) = torch.autograd.grad((w * cf)[mask].sum() + af.sum(), xi)
        (gr,) = torch.autograd.grad((w * cr)[mask].sum() + ar.sum(), xi)
        np.testing.assert_allclose(gf.numpy(), gr.numpy(), rtol=2e-2, atol=1e-3 * float(gr.abs().max()))


def test_kept_neighbour_choice_matches_choosing_at_every_pose(wall_pair):
    """Along a small pose path, ``reselect_px = 0.25`` (reuse) renders as ``0`` (choose
    at every pose), and a move beyond 0.25 px makes a new choice."""
    fresh = _model(wall_pair, n=3, config=SplatConfig(reselect_px=0.0))
    kept = _model(wall_pair, n=3)
    T = torch.from_numpy(wall_pair.T_gt)
    first = None
    for k in range(6):
        Tk = se3_exp(torch.tensor([0, 0, 0, 0.0004 * k, 0, 0], dtype=torch.float64)) @ T  # ~0.04 px per step
        cf, af = fresh.render(Tk)
        ck, ak = kept.render(Tk)
        first = kept._index if first is None else first
        assert kept._index is first  # not chosen again
        assert float((cf - ck).abs().max()) < 1e-4 and float((af - ak).abs().max()) < 1e-3
    kept.render(se3_exp(torch.tensor([0, 0, 0, 0.01, 0, 0], dtype=torch.float64)) @ T)  # ~1 px
    assert kept._index is not first


def test_splat_of_a_single_point_is_its_gaussian():
    """One point: colour is the point's, coverage ``a / (2 pi sigma^2) exp(-d^2 / 2 sigma^2)``;
    two points at one pixel: the nearer one wins by ``exp(dz / tau)``."""
    pix = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [2.0, 1.0]]], dtype=torch.float64)  # [1, 3, 2]
    uv = torch.tensor([[[0.0, 0.0]]], dtype=torch.float64)
    one = torch.ones(1, 1, dtype=torch.float64)
    col, alpha = splat(pix, uv, 2 * one, torch.tensor([[[0.2, 0.4, 0.6]]], dtype=torch.float64), 0.5 * one,
                       0.3 * one, one.bool(), tau=0.02)
    np.testing.assert_allclose(col[0].numpy(), [[0.2, 0.4, 0.6]] * 3)
    np.testing.assert_allclose(alpha[0].numpy(), 0.3 * np.exp(-np.array([0.0, 1.0, 5.0]) / 1.0))
    uv2 = torch.zeros(1, 2, 2, dtype=torch.float64)
    z2 = torch.tensor([[2.0, 2.03]], dtype=torch.float64)
    c2 = torch.tensor([[[1.0, 0, 0], [0, 1.0, 0]]], dtype=torch.float64)
    col2, _ = splat_reference(pix[:, :1], uv2, z2, c2, torch.full((1, 2), 0.5, dtype=torch.float64),
                              torch.ones(1, 2, dtype=torch.float64), torch.ones(1, 2, dtype=torch.bool), tau=0.02)
    w = 1 / (1 + math.exp(-0.03 / 0.02))
    np.testing.assert_allclose(col2[0, 0].numpy(), [w, 1 - w, 0.0], atol=1e-12)


def test_pose_gradients_match_central_differences(wall_pair):
    """d/dxi of a random linear function of colours and coverage at ``exp(xi) T``, against
    float64 central differences (h = 1e-6), for the dense reference and the fast path
    (whose neighbour choice, made at ``xi0``, is kept within ``reselect_px``: smooth)."""
    m = _model(wall_pair, n=2, T_init=wall_pair.T_gt)
    T0 = torch.from_numpy(wall_pair.T_gt)
    xi0 = torch.tensor([0.004, -0.003, 0.002, 0.01, 0.005, -0.01], dtype=torch.float64)
    c0, a0 = m.render(se3_exp(xi0) @ T0)
    gen = torch.Generator().manual_seed(1)
    wc = torch.randn(c0.shape, generator=gen, dtype=torch.float64)
    wa = torch.randn(a0.shape, generator=gen, dtype=torch.float64)

    for reference, rtol in ((True, 1e-6), (False, 1e-6)):
        def f(xi):
            c, a = m.render(se3_exp(xi) @ T0, reference=reference)
            return (wc * c).sum() + (wa * a).sum()

        xi = xi0.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(f(xi), xi)
        h = 1e-6
        fd = torch.stack([(f(xi0 + h * e) - f(xi0 - h * e)) / (2 * h) for e in torch.eye(6, dtype=torch.float64)])
        np.testing.assert_allclose(g.numpy(), fd.numpy(), rtol=rtol, atol=rtol * float(fd.abs().max()))


def test_refine_pose_photometric_only_recovers_the_wall_pose(wall_pair):
    """Photometric term only (no matches) from a pose 2.6 deg / 5 cm off: 60 Adam steps
    pull it towards the truth.  Measured: photometric 0.0488 -> 0.00085 (the truth's is
    ~0.0004), error 0.053 m / 0.77 deg -> 0.031 m / 0.51 deg; six small patches on one
    plane leave a shallow valley coupling rotation and translation, so the pose error
    falls much less than the loss."""
    _, X, xq, _ = wall_pair.matches(6, 0.0, 3)
    cr, cq = _cameras(wall_pair)
    T_gt = torch.from_numpy(wall_pair.T_gt)
    T_init = (se3_exp(torch.tensor([0.01, -0.008, 0.004, 0.03, -0.02, 0.04], dtype=torch.float64)) @ T_gt).numpy()
    m = SplatPatches(image_tensor(wall_pair.ref.rgb), wall_pair.ref.depth, X, cr, cq)
    res = refine_pose(T_init, X[:0], xq[:0], cq, image_tensor(wall_pair.query.rgb), m,
                      JointConfig(iters=60, lambda_photo=1.0, lr=5e-3))
    from nerfels.geometry.numpy_ops import pose_errors_np

    t0, r0 = pose_errors_np(T_init, wall_pair.T_gt)
    t1, r1 = pose_errors_np(res.T_query_ref, wall_pair.T_gt)
    assert res.status == "ok" and res.loss_final["photometric"] < 0.05 * res.loss_initial["photometric"]
    assert t1 < 0.75 * t0 and r1 < 0.8 * r0, (t0, r0, t1, r1)
