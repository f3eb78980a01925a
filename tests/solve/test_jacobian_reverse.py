"""The LM photometric Jacobian of the Nerfels by reverse mode per ray (issue 21 item 1):
``NerfelPatches.colour_jacobian`` / ``patch_jacobian(how="reverse-per-ray")`` against
float64 central differences (baked grids and the MLP path), against forward mode (the
MLP path, which has a forward-mode rule), and the LM iterates it gives against those
of the central-difference Jacobian."""

import math

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry import PinholeCamera, make_pose, se3_exp, se3_inverse
from nerfels.render import RenderConfig
from nerfels.render.baked import BakeConfig
from nerfels.solve.joint import JointConfig, refine_pose
from nerfels.solve.lm import patch_jacobian
from nerfels.solve.nerfel_patches import NerfelPatches, bake_nerfels

from .test_nerfel_patches import R_S, BlobField, _query_and_start, _scene

f64 = torch.float64
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _model(baked: bool, dtype=f64, size: int = 8):
    cam, T_rn, codes, T_qr = _scene()
    field = BlobField()
    render = RenderConfig(radius=R_S, n_coarse=24, n_fine=0)
    grid = bake_nerfels(field, codes.to(dtype), T_rn, BakeConfig(resolution=24, radius=R_S)) if baked else None
    pm = NerfelPatches(field, codes, T_rn, T_qr, cam, render, baked=grid, patch_size=size, background=0.25)
    return pm, T_qr, cam, codes, T_rn, field, render


def _central(pm, T, h):
    eye = torch.eye(6, dtype=f64)
    with torch.no_grad():
        cols = [(pm.predict(se3_exp(h * eye[j]) @ T).colour - pm.predict(se3_exp(-h * eye[j]) @ T).colour) / (2 * h)
                for j in range(6)]
    return torch.stack(cols, -1)  # [P, S, 3, 6]


def _grazing(pm, T, frac: float = 0.1):
    """``[P, S]``: rays whose chord through some sphere is shorter than ``frac`` of its
    diameter (near the silhouette, where the chord length is not differentiable)."""
    from nerfels.geometry.se3 import rotate_vectors, transform_points
    from nerfels.render.sampling import intersect_sphere

    T_nq = se3_inverse(T @ pm.T_ref_nerfel)
    out = torch.zeros(len(pm.rays_d), dtype=torch.bool)
    for k in range(len(T_nq)):
        o = transform_points(T_nq[k:k + 1], pm.rays_o[:, None])[:, 0]
        d = rotate_vectors(T_nq[k:k + 1], pm.rays_d[:, None])[:, 0]
        near, far, hit = intersect_sphere(o, d, R_S)
        chord = (far - near) * torch.linalg.vector_norm(d, dim=-1)
        out |= hit & (chord < frac * 2 * R_S)
    return out.reshape(pm.uv.shape[:2])


@pytest.mark.parametrize("baked", [False, True])
def test_reverse_per_ray_matches_float64_central_differences(baked):
    pm, T, *_ = _model(baked)
    colour, J = pm.colour_jacobian(T)
    torch.testing.assert_close(colour, pm.predict(T).colour, rtol=0, atol=1e-12)
    J_uv, J_c, how = patch_jacobian(pm, T)
    assert how == "reverse-per-ray" and J_c.shape == (3, 64, 3, 6) and float(J_uv.abs().max()) == 0
    torch.testing.assert_close(J_c, J, rtol=0, atol=0)
    fd = _central(pm, T, 1e-6)
    assert float(J.abs().max()) > 1.0  # the colours do depend on the pose
    if not baked:
        # smooth field: the two agree to the differences' own error, except on rays that
        # graze a sphere (the chord's length has a square-root kink at tangency)
        ok = ~_grazing(pm, T)
        assert int(ok.sum()) > 0.9 * ok.numel()
        torch.testing.assert_close(J[ok], fd[ok], rtol=1e-5, atol=1e-6)
    else:
        # trilinear lookups are piecewise linear: a difference straddling a voxel face is
        # off, rarely; everywhere else the two agree to the differences' error
        err = (J - fd).abs().amax((-1, -2))  # [P, S]
        scale = float(J.abs().max())
        assert float((err < 1e-5 * scale).float().mean()) > 0.9, float((err < 1e-5 * scale).float().mean())
        # every entry within a few percent, and the aggregates J^T w almost exactly
        assert float(err.max()) < 0.05 * scale
        w = torch.rand(J.shape[:-1], generator=torch.Generator().manual_seed(0), dtype=f64)
        torch.testing.assert_close(torch.einsum("psck,psc->k", J, w), torch.einsum("psck,psc->k", fd, w),
                                   rtol=2e-3, atol=1e-6)


def test_reverse_per_ray_equals_forward_mode_on_the_mlp_path():
    pm, T, *_ = _model(baked=False)
    _, J_fwd, how = patch_jacobian(pm, T, how="forward-ad")
    assert how == "forward-ad"
    _, J_rev, how = patch_jacobian(pm, T)
    assert how == "reverse-per-ray"
    torch.testing.assert_close(J_rev, J_fwd, rtol=1e-9, atol=1e-10)


def test_reverse_per_ray_is_the_derivative_of_moving_the_nerfels_not_the_rays():
    """At a pose other than the one the pixels were chosen at (the LM's iterates), the
    Jacobian of the rays moved by exp(-xi) equals that of the Nerfels moved by exp(xi)."""
    pm, T, *_ = _model(baked=False)
    T2 = se3_exp(torch.tensor([0.01, -0.02, 0.015, 0.03, -0.01, 0.02], dtype=f64)) @ T
    _, J_rev = pm.colour_jacobian(T2)
    ok = ~_grazing(pm, T2)
    torch.testing.assert_close(J_rev[ok], _central(pm, T2, 1e-6)[ok], rtol=1e-5, atol=1e-6)


def test_float32_bake_reverse_mode_is_closer_to_the_float64_truth_than_central_differences():
    """The method bakes in float32: central differences of step 1e-6 then see the pose
    rounded to float32 (about 6e-8), so each column is off by percents; the reverse-mode
    Jacobian of the same float32 grid is exact to float32 rounding."""
    pm32, T, *_ = _model(baked=True, dtype=torch.float32)
    pm64, *_ = _model(baked=True, dtype=f64)
    truth = _central(pm64, T, 1e-6)
    _, J_rev = pm32.colour_jacobian(T)
    _, J_cd, how = patch_jacobian(pm32, T, how="central-differences")
    assert how == "central-differences"
    w = torch.rand(truth.shape[:-1], generator=torch.Generator().manual_seed(1), dtype=f64)
    g_true = torch.einsum("psck,psc->k", truth, w)
    err_rev = float((torch.einsum("psck,psc->k", J_rev, w) - g_true).norm() / g_true.norm())
    err_cd = float((torch.einsum("psck,psc->k", J_cd, w) - g_true).norm() / g_true.norm())
    assert err_rev < 1e-3, err_rev  # the grid's values differ in float32 only
    assert err_rev < 0.2 * err_cd, (err_rev, err_cd)


def test_lm_iterates_agree_between_reverse_mode_and_central_differences():
    """The same LM run (float64 bake: central differences are accurate there) with either
    Jacobian: the same accepted steps and poses within tolerance."""
    cam, T_rn, codes, T_qr, field, render, image, T0 = _query_and_start()
    grid = bake_nerfels(field, codes, T_rn, BakeConfig(resolution=32, radius=R_S))
    runs = {}
    for how in ("reverse-per-ray", "central-differences"):
        pm = NerfelPatches(None, codes, T_rn, T0, cam, render, baked=grid, patch_size=12, background=0.25)
        runs[how] = refine_pose(T0, np.zeros((0, 3)), np.zeros((0, 2)), cam, image, pm,
                                JointConfig(solver="lm", lambda_photo=1.0, iters=8, lm_jacobian=how))
        assert runs[how].info["jacobian"] == how
    a, b = runs["reverse-per-ray"], runs["central-differences"]
    # the same steps while the cost falls (at its floor, 1e-10 relative, the stopping
    # rule may fire one iteration apart)
    n = min(len(a.history["total"]), len(b.history["total"]))
    assert abs(len(a.history["total"]) - len(b.history["total"])) <= 1 and n >= 5
    assert a.history["accepted"][:n - 1].tolist() == b.history["accepted"][:n - 1].tolist()
    np.testing.assert_allclose(a.history["total"][:n], b.history["total"][:n], rtol=1e-3)
    np.testing.assert_allclose(a.loss_final["total"], b.loss_final["total"], rtol=1e-6)
    np.testing.assert_allclose(a.T_query_ref, b.T_query_ref, rtol=0, atol=1e-5)
    assert a.loss_final["total"] < 0.3 * a.loss_initial["total"]  # it did converge somewhere


def test_default_jacobian_and_bad_choice():
    pm, T, *_ = _model(baked=True, size=4)
    assert patch_jacobian(pm, T)[2] == "reverse-per-ray"
    with pytest.raises(ConfigError, match="how must be one of"):
        patch_jacobian(pm, T, how="backward")
    with pytest.raises(ConfigError, match="lm_jacobian"):
        JointConfig(lm_jacobian="backward")
    assert JointConfig().lm_jacobian == "auto" and JointConfig.preset("paper").lm_jacobian == "auto"


def test_predict_with_jacobian_is_predict_and_the_lm_renders_once_per_jacobian():
    """The LM takes the prediction and the Jacobian from one render: the same prediction
    as ``predict`` (colour to the bit, mask), and one render fewer per Jacobian."""
    pm, T, *_ = _model(baked=True)
    pred, J = pm.predict_with_jacobian(T)
    ref = pm.predict(T)
    assert torch.equal(pred.colour, ref.colour) and torch.equal(pred.mask, ref.mask) and torch.equal(pred.uv, ref.uv)
    torch.testing.assert_close(J, pm.colour_jacobian(T)[1], rtol=0, atol=0)

    calls = {"predict": 0}  # renders: predict, or predict_retaining (the LM's, the same values)
    real, real_retaining = pm.predict, pm.predict_retaining

    def counted(T_):
        calls["predict"] += 1
        return real(T_)

    def counted_retaining(T_):
        calls["predict"] += 1
        return real_retaining(T_)

    pm.predict, pm.predict_retaining = counted, counted_retaining
    from nerfels.solve.joint import JointOptimizer

    opt = JointOptimizer(T, np.zeros((0, 3)), np.zeros((0, 2)), pm.camera, torch.rand(3, 120, 160, dtype=f64), pm,
                         JointConfig(solver="lm", lambda_photo=1.0, iters=3))
    calls["predict"] = 0
    opt._terms(opt.T_init, jacobian=True)
    assert calls["predict"] == 0  # the Jacobian's render served as the prediction
    opt._terms(opt.T_init, jacobian=False)
    assert calls["predict"] == 1
