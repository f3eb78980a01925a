"""Properties of the joint refinement's objective (nerfels.solve.joint) that the
planar-patch tests cannot see, because planar patches' colours do not depend on the
pose and a darkened query is the only place a gain appears:

- the photometric block's Jacobian with an affine brightness gain != 1 on a patch
  model whose colours *do* depend on the pose, against central differences; the
  central-difference fallback of ``patch_jacobian`` against autograd;
- both weightings' costs against numpy by hand (scipy's bilinear sampling, the kernels
  written out, the noise scales as 1.4826 MAD), for every robust kernel;
- ``weighting=noise`` invariant to scaling every colour by k (the robust kernel's
  scale is in units of the estimated sigma_photo);
- ``perturb_pose`` moves the pose on the left (query frame): the perturbation
  ``R' R^T`` and ``t' - t`` do not depend on the pose perturbed, and ``R' R^T`` is the
  rotation by the requested angle about the seeded axis.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.ndimage import map_coordinates
from scipy.spatial.transform import Rotation

from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.numpy_ops import pose_errors_np, rotation_angle_deg
from nerfels.geometry.se3 import se3_exp
from nerfels.solve.joint import JointConfig, JointOptimizer, affine_brightness, perturb_pose, refine_pose
from nerfels.solve.lm import patch_jacobian
from nerfels.solve.patches import PatchPrediction, PlanarPatches, image_tensor, sample_bilinear

from .conftest import WallPair

pytestmark = pytest.mark.usefixtures("one_torch_thread")
F64 = torch.float64


class Shaded:
    """Planar patches whose predicted colours depend on the pose: the reference colours
    times a smooth shading of the query pixel they land on (forward-mode differentiable)."""

    def __init__(self, inner, through_grid_sample: torch.Tensor | None = None):
        self.inner = inner
        self.name, self.n_patches, self.patch_shape = "shaded", inner.n_patches, inner.patch_shape
        self.shade_image = through_grid_sample  # [1, H, W]: the shading sampled by grid_sample instead

    def predict(self, T):
        p = self.inner.predict(T)
        if self.shade_image is None:
            shade = 0.75 + 0.2 * torch.cos(p.uv[..., :1] / 23.0) * torch.sin(p.uv[..., 1:] / 17.0)
        else:
            shade = sample_bilinear(self.shade_image, p.uv)[0]
        return PatchPrediction(uv=p.uv, colour=p.colour * shade, mask=p.mask)

    def codes(self):
        return None

    def config(self):
        return {"model": self.name}


def _camera(pair: WallPair) -> PinholeCamera:
    return PinholeCamera.from_K(pair.query.K, pair.query.width, pair.query.height)


def _planar(pair: WallPair, seed: int, size: int = 10, n: int = 12, noise: float = 2.0):
    xy, X, xq, _ = pair.matches(n, noise, seed)
    cam = _camera(pair)
    return X, xq, cam, PlanarPatches(image_tensor(pair.ref.rgb), xy[:6], X[:6, 2], cam, cam, size)


def _central(f, h: float) -> torch.Tensor:
    eye = torch.eye(6, dtype=F64)
    return torch.stack([(f(h * eye[j]) - f(-h * eye[j])) / (2 * h) for j in range(6)], -1)


def _smooth(uv: torch.Tensor) -> torch.Tensor:  # [..., 2] -> [...]: away from bilinear kinks
    frac = (uv - uv.round()).abs().min(-1).values
    return frac > 2e-3


def test_photometric_jacobian_with_a_gain_on_pose_dependent_colours(wall_pair):
    """e = gain c(T) + bias - I(uv(T)): d e / d xi = gain J_c - grad I J_uv.  The query is
    darkened (0.6 I + 0.1) and the shaded colours change with the pose, so a dropped or
    misplaced gain changes the Jacobian by ~40 % of its colour part."""
    X, xq, cam, planar = _planar(wall_pair, 3)
    model = Shaded(planar)
    query = 0.6 * image_tensor(wall_pair.query.rgb) + 0.1
    T = se3_exp(torch.tensor([0.004, -0.003, 0.002, 0.01, -0.008, 0.005], dtype=F64)) @ torch.from_numpy(wall_pair.T_gt)
    opt = JointOptimizer(T.numpy(), X, xq, cam, query, model,
                         JointConfig(solver="lm", weighting="noise", affine_brightness=True, lambda_photo=1.0))
    _, blocks = opt._terms(T, jacobian=True)
    photo = blocks[1]
    pred0 = model.predict(T)
    obs0, inside0 = sample_bilinear(query, pred0.uv)
    gain, bias = affine_brightness(pred0.colour, obs0, pred0.mask & inside0)
    assert float((gain - 1).abs().mean()) > 0.2  # real gains, far from 1

    def residuals(xi):  # gain and bias frozen at T, as the LM linearises them
        p = model.predict(se3_exp(xi) @ T)
        obs, _ = sample_bilinear(query, p.uv)
        return (gain[:, None, None] * p.colour + bias[:, None, None] - obs).reshape(-1, 3)

    fd = _central(residuals, 1e-7)
    ok = _smooth(pred0.uv.reshape(-1, 2)) & photo.valid
    assert int(ok.sum()) > 300
    torch.testing.assert_close(photo.J[ok], fd[ok], rtol=1e-5, atol=1e-5)
    # the colour part alone is large: the test sees the gain
    J_uv, J_c, how = patch_jacobian(model, T)
    assert how == "forward-ad" and float(J_c.abs().max()) > 0.5


def test_patch_jacobian_central_difference_fallback_matches_autograd(wall_pair):
    """A model whose colours go through grid_sample (no forward-mode rule, like the baked
    Nerfels) gets central differences along exp(+-h e_j) T: against reverse-mode autograd."""
    from scipy.ndimage import gaussian_filter

    X, xq, cam, planar = _planar(wall_pair, 4, size=6)
    rng = np.random.default_rng(0)
    shade = gaussian_filter(rng.uniform(0.5, 1.0, (cam.height, cam.width)), 6.0)
    model = Shaded(planar, torch.from_numpy(shade)[None])
    T = torch.from_numpy(wall_pair.T_gt)
    J_uv, J_c, how = patch_jacobian(model, T)
    assert how == "central-differences"

    ok = _smooth(model.predict(T).uv)  # [P, S]: away from the kinks of the bilinear shading
    rng = np.random.default_rng(1)
    for _ in range(3):  # J^T w by reverse mode for random weights w: one backward pass each
        w = torch.from_numpy(rng.normal(size=J_c.shape[:-1])) * ok[..., None]
        xi = torch.zeros(6, dtype=F64, requires_grad=True)
        p = model.predict(se3_exp(xi) @ T)
        g_c, = torch.autograd.grad((w * p.colour).sum(), xi)
        torch.testing.assert_close(torch.einsum("psck,psc->k", J_c, w), g_c, rtol=1e-5, atol=1e-7)
        w_uv = torch.from_numpy(rng.normal(size=J_uv.shape[:-1]))
        xi = torch.zeros(6, dtype=F64, requires_grad=True)
        g_uv, = torch.autograd.grad((w_uv * model.predict(se3_exp(xi) @ T).uv).sum(), xi)
        torch.testing.assert_close(torch.einsum("psck,psc->k", J_uv, w_uv), g_uv, rtol=1e-6, atol=1e-6)
    assert float(J_c.abs().max()) > 1e-3


def _bilinear_np(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """``[N, 3]``: scipy's order-1 interpolation of ``image [3, H, W]`` at ``uv [N, 2]``."""
    return np.stack([map_coordinates(image[c], [uv[:, 1], uv[:, 0]], order=1, mode="nearest") for c in range(3)], -1)


def _lower_median(a: np.ndarray) -> float:
    """torch.median's median: the lower of the two middle values of an even count."""
    return float(np.sort(a.reshape(-1))[(a.size - 1) // 2])


def _rho(n2: np.ndarray, kind: str, s: float) -> np.ndarray:
    if kind == "none":
        return n2
    if kind == "huber":
        return np.where(n2 <= s * s, n2, 2 * s * np.sqrt(n2) - s * s)
    return s * s * np.log1p(n2 / (s * s))


def _by_hand(pair: WallPair, T: np.ndarray, X, xq, cam, model, query: torch.Tensor):
    """Reprojection residuals ``[M, 2]`` and masked colour residuals ``[n, 3]`` by numpy."""
    p = X @ T[:3, :3].T + T[:3, 3]
    uv = np.stack([cam.fx * p[:, 0] / p[:, 2] + cam.cx, cam.fy * p[:, 1] / p[:, 2] + cam.cy], -1)
    pred = model.predict(torch.from_numpy(T))
    puv = pred.uv.reshape(-1, 2).numpy()
    H, W = query.shape[1:]
    inside = (puv[:, 0] >= 0) & (puv[:, 0] <= W - 1) & (puv[:, 1] >= 0) & (puv[:, 1] <= H - 1)
    mask = pred.mask.reshape(-1).numpy() & inside
    e = pred.colour.expand(*pred.uv.shape[:-1], 3).reshape(-1, 3).numpy() - _bilinear_np(query.numpy(), puv)
    return uv - xq, e[mask]


@pytest.mark.parametrize("kind", ["none", "huber", "cauchy"])
def test_noise_weighted_costs_by_hand(wall_pair, kind):
    """Under ``noise``: reprojection mean of rho(r^2; s_px) / sigma_px^2, photometric
    lambda x mean of rho(|e|^2; c sigma_photo) / sigma_photo^2, sigmas 1.4826 MAD."""
    X, xq, cam, planar = _planar(wall_pair, 5, noise=1.5)
    query = image_tensor(wall_pair.query.rgb)
    T0 = perturb_pose(wall_pair.T_gt, 0.01, 0.4, 3)
    cfg = JointConfig.preset("noise", lambda_photo=2.5, robust="cauchy", robust_scale_px=1.5, robust_photo=kind,
                             robust_photo_scale=0.7)
    opt = JointOptimizer(T0, X, xq, cam, query, planar, cfg)
    r, e = _by_hand(wall_pair, T0, X, xq, cam, planar, query)
    sigma_px = max(1.4826 * _lower_median(np.abs(r)), cfg.sigma_px_min)
    sigma_photo = max(1.4826 * _lower_median(np.abs(e)), cfg.sigma_photo_min)
    assert opt.sigma_px == pytest.approx(sigma_px, rel=1e-9) and opt.sigma_photo == pytest.approx(sigma_photo, rel=1e-6)
    assert sigma_photo > 5 * cfg.sigma_photo_min  # the floor does not decide
    terms = opt.evaluate(torch.from_numpy(T0))
    reproj = _rho((r**2).sum(-1), "cauchy", 1.5).sum() / (len(r) * sigma_px**2)
    photo = 2.5 * _rho((e**2).sum(-1), kind, 0.7 * sigma_photo).sum() / (len(e) * sigma_photo**2)
    assert float(terms.costs[0]) == pytest.approx(reproj, rel=1e-9)
    assert float(terms.costs[1]) == pytest.approx(photo, rel=1e-5)
    assert float(terms.total) == pytest.approx(reproj + photo, rel=1e-5)
    if kind != "none":  # the kernel bites at this scale: some samples lie past it
        assert (np.sqrt((e**2).sum(-1)) > 0.7 * sigma_photo).mean() > 0.2


@pytest.mark.parametrize("kind", ["none", "huber"])
def test_paper_weighted_costs_by_hand(wall_pair, kind):
    """Under ``paper``: summed rho(r^2; s_px) + lambda x mean rho(|e|^2; c) (c in colour units)."""
    X, xq, cam, planar = _planar(wall_pair, 6, noise=1.5)
    query = image_tensor(wall_pair.query.rgb)
    T0 = perturb_pose(wall_pair.T_gt, 0.01, 0.4, 4)
    cfg = JointConfig(lambda_photo=300.0, robust="huber", robust_scale_px=1.0, robust_photo=kind, robust_photo_scale=0.03)
    terms = JointOptimizer(T0, X, xq, cam, query, planar, cfg).evaluate(torch.from_numpy(T0))
    r, e = _by_hand(wall_pair, T0, X, xq, cam, planar, query)
    reproj = _rho((r**2).sum(-1), "huber", 1.0).sum()
    photo = 300.0 * _rho((e**2).sum(-1), kind, 0.03).mean()
    assert float(terms.costs[0]) == pytest.approx(reproj, rel=1e-9)
    assert float(terms.costs[1]) == pytest.approx(photo, rel=1e-5)
    assert float(terms.total) == pytest.approx(reproj + photo, rel=1e-5)


@pytest.mark.parametrize("kind", ["huber", "cauchy"])
def test_noise_weighting_is_invariant_to_scaling_the_colours(wall_pair, kind):
    """Both images' colours times k: sigma_photo scales by k, residuals by k, the kernel's
    scale (in sigma units) by k, so every cost and the returned pose are unchanged."""
    X, xq, cam, _ = _planar(wall_pair, 7)
    xy = wall_pair.matches(12, 2.0, 7)[0]
    T0 = perturb_pose(wall_pair.T_gt, 0.04, 1.5, 1)
    cfg = JointConfig.preset("noise", robust_photo=kind, robust_photo_scale=0.5, lambda_photo=3.0, iters=12,
                             sigma_photo_min=1e-4)
    out = {}
    for k in (1.0, 0.4):
        ref_img, query = k * image_tensor(wall_pair.ref.rgb), k * image_tensor(wall_pair.query.rgb)
        model = PlanarPatches(ref_img, xy[:6], X[:6, 2], cam, cam, 10)
        out[k] = refine_pose(T0, X, xq, cam, query, model, cfg)
    a, b = out[1.0], out[0.4]
    assert b.info["sigma_photo"] == pytest.approx(0.4 * a.info["sigma_photo"], rel=1e-9)
    assert b.info["sigma_photo"] > 3 * cfg.sigma_photo_min  # the floor does not decide
    np.testing.assert_allclose(b.history["total"], a.history["total"], rtol=1e-8)
    np.testing.assert_allclose(b.T_query_ref, a.T_query_ref, atol=1e-9)
    assert pose_errors_np(a.T_query_ref, T0)[0] > 1e-3  # it moved


def test_affine_brightness_is_the_masked_least_squares_fit():
    rng = np.random.default_rng(2)
    P, S = 4, 50
    c = rng.uniform(0, 1, (P, S, 3))
    o = 0.8 * c + 0.05 + rng.normal(0, 0.02, (P, S, 3))
    o[:, :10] = rng.uniform(0, 1, (P, 10, 3))  # outside the mask: must not count
    mask = np.ones((P, S), bool)
    mask[:, :10] = False
    mask[3] = False  # an empty patch
    gain, bias = affine_brightness(torch.from_numpy(c), torch.from_numpy(o), torch.from_numpy(mask))
    for p in range(3):
        A = np.c_[c[p][mask[p]].reshape(-1), np.ones(3 * mask[p].sum())]
        (g, b), *_ = np.linalg.lstsq(A, o[p][mask[p]].reshape(-1), rcond=None)
        assert float(gain[p]) == pytest.approx(g, rel=1e-9) and float(bias[p]) == pytest.approx(b, abs=1e-10)
    assert (float(gain[3]), float(bias[3])) == (1.0, 0.0)
    flat = affine_brightness(torch.full((1, 5, 3), 0.3, dtype=F64), torch.full((1, 5, 3), 0.5, dtype=F64),
                             torch.ones(1, 5, dtype=torch.bool))
    assert float(flat[0]) == 1.0 and float(flat[1]) == pytest.approx(0.2)


def _pose(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    return T


@pytest.mark.parametrize("rotation_deg", [0.0, 3.0, 25.0, 180.0])
def test_perturb_pose_moves_the_pose_on_the_left(rotation_deg):
    """R' = dR R and t' = t + d: the same seed moves two different poses by the same dR
    and d (a right-multiplied rotation, R dR, would give R^T R' constant instead), and
    dR is the rotation by exactly ``rotation_deg`` about the seeded unit axis."""
    A, B = _pose(0), _pose(1)
    for seed in range(4):
        PA, PB = perturb_pose(A, 0.07, rotation_deg, seed), perturb_pose(B, 0.07, rotation_deg, seed)
        dRA, dRB = PA[:3, :3] @ A[:3, :3].T, PB[:3, :3] @ B[:3, :3].T
        np.testing.assert_allclose(dRA, dRB, atol=1e-12)
        np.testing.assert_allclose(PA[:3, 3] - A[:3, 3], PB[:3, 3] - B[:3, 3], atol=1e-12)
        axis = np.random.default_rng(seed).normal(size=(2, 3))[0]
        axis /= np.linalg.norm(axis)
        np.testing.assert_allclose(dRA, Rotation.from_rotvec(np.deg2rad(rotation_deg) * axis).as_matrix(), atol=1e-12)
        assert rotation_angle_deg(dRA) == pytest.approx(rotation_deg, abs=1e-6)
        t, r = pose_errors_np(PA, A)
        assert t == pytest.approx(0.07, abs=1e-12) and r == pytest.approx(rotation_deg, abs=1e-6)
        np.testing.assert_allclose(PA[3], [0, 0, 0, 1])


@pytest.mark.parametrize("weighting", ["noise", "paper"])
def test_lm_gradient_is_half_the_autograd_gradient_of_the_whole_cost(wall_pair, weighting):
    """The LM's ``g = sum a w J^T r`` over both blocks equals half the reverse-mode gradient of
    the total cost the Adam path differentiates, with every piece switched on (robust
    kernels on both terms, affine brightness with gains != 1, pose-dependent colours):
    one identity that sees a wrong weight, kernel weight, gain or Jacobian sign anywhere."""
    from nerfels.solve.lm import normal_equations

    X, xq, cam, planar = _planar(wall_pair, 8, noise=2.0)
    model = Shaded(planar)
    query = 0.7 * image_tensor(wall_pair.query.rgb) + 0.05
    T = torch.from_numpy(perturb_pose(wall_pair.T_gt, 0.01, 0.5, 2))
    cfg = JointConfig(solver="lm", weighting=weighting, lambda_photo=2.0 if weighting == "noise" else 500.0,
                      robust="huber", robust_scale_px=1.5, robust_photo="cauchy",  # scales != 1: s^2 != s
                      robust_photo_scale=0.5 if weighting == "noise" else 0.02, affine_brightness=True)
    opt = JointOptimizer(T.numpy(), X, xq, cam, query, model, cfg)
    terms, blocks = opt._terms(T, jacobian=True)
    assert float((terms.brightness[:, 0] - 1).abs().mean()) > 0.1
    _, g = normal_equations(blocks)
    xi = torch.zeros(6, dtype=F64, requires_grad=True)
    (grad,) = torch.autograd.grad(opt._terms(se3_exp(xi) @ T)[0].total, xi)
    # both take the bilinear cell of floor(uv), so no kink exception is needed here
    torch.testing.assert_close(g, grad / 2, rtol=2e-4, atol=1e-8)
    assert float(g.abs().max()) > 1e-3
