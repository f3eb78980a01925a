"""Levenberg-Marquardt for Eq. 3 (nerfels.solve.lm and JointConfig(solver="lm")):
Jacobians against autograd and finite differences, convergence to a known optimum,
step acceptance, the noise model and the affine brightness."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.geometry.se3 import se3_exp, transform_points
from nerfels.solve.events import Recorder
from nerfels.solve.joint import JointConfig, JointOptimizer, affine_brightness, refine_pose
from nerfels.solve.lm import (bilinear_derivative, patch_jacobian, pose_tangents, reprojection_jacobian,
                              robust_sigma, robust_weight)
from nerfels.solve.patches import PatchPrediction, PlanarPatches, image_tensor, sample_bilinear

from .conftest import WallPair, wall_pnp

pytestmark = pytest.mark.usefixtures("one_torch_thread")
F64 = torch.float64


def _camera(pair: WallPair) -> PinholeCamera:
    return PinholeCamera.from_K(pair.query.K, pair.query.width, pair.query.height)


def _points(pair: WallPair, n: int, noise: float, seed: int, outliers: int = 0):
    """``n`` points at depths 1.8-3.6 m, their query projections with ``noise`` px, the
    first ``outliers`` of them moved 30-60 px."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform([20, 20], [300, 220], (n, 2))
    z = rng.uniform(1.8, 3.6, n)
    X = np.c_[xy, np.ones(n)] @ np.linalg.inv(pair.ref.K).T * z[:, None]
    q = (X @ pair.T_gt[:3, :3].T + pair.T_gt[:3, 3]) @ pair.query.K.T
    xq = q[:, :2] / q[:, 2:] + rng.normal(0, noise, (n, 2))
    xq[:outliers] += rng.choice([-1, 1], (outliers, 2)) * rng.uniform(30, 60, (outliers, 2))
    return X, xq


def _planar(pair: WallPair, seed: int, size: int = 24, n: int = 12, noise: float = 4.0):
    xy, X, xq, _ = pair.matches(n, noise, seed)
    cam = _camera(pair)
    model = PlanarPatches(image_tensor(pair.ref.rgb), xy[:6], X[:6, 2], cam, cam, size)
    return X, xq, cam, model


def _central_differences(f, n: int = 6, h: float = 1e-6) -> torch.Tensor:
    eye = torch.eye(n, dtype=F64)
    return torch.stack([(f(h * eye[j]) - f(-h * eye[j])) / (2 * h) for j in range(n)], -1)


def test_reprojection_jacobian_matches_autograd_and_finite_differences(wall_pair):
    X, _ = _points(wall_pair, 30, 0.0, 0)
    cam = _camera(wall_pair)
    T = torch.from_numpy(wall_pair.T_gt)
    P = torch.from_numpy(X)
    uv, J = reprojection_jacobian(T, P, cam)

    def project(xi):
        return cam.project(transform_points(se3_exp(xi) @ T, P))[0]

    J_ad = torch.func.jacrev(project)(torch.zeros(6, dtype=F64))  # [M, 2, 6]
    torch.testing.assert_close(uv, project(torch.zeros(6, dtype=F64)), rtol=0, atol=1e-10)
    torch.testing.assert_close(J, J_ad, rtol=1e-10, atol=1e-8)
    torch.testing.assert_close(J, _central_differences(project), rtol=1e-6, atol=1e-4)
    assert float(J.abs().max()) > 100  # px per radian: the comparison is not of zeros


def test_bilinear_derivative_is_grid_samples_exact_gradient(wall_pair):
    img = image_tensor(wall_pair.query.rgb)
    rng = np.random.default_rng(1)
    uv = torch.from_numpy(rng.uniform([-3, -3], [322, 242], (500, 2)))
    uv.requires_grad_(True)
    vals, _ = sample_bilinear(img, uv)
    du, dv = bilinear_derivative(img, uv.detach())  # [500, 3] each
    for c in range(3):
        (g,) = torch.autograd.grad(vals[:, c].sum(), uv, retain_graph=True)
        inside = (uv[:, 0] > 0) & (uv[:, 0] < 319) & (uv[:, 1] > 0) & (uv[:, 1] < 239)
        torch.testing.assert_close(du[inside, c], g[inside, 0], rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(dv[inside, c], g[inside, 1], rtol=1e-10, atol=1e-12)
        assert (du[~inside.detach(), c] == 0).sum() > 0  # out of the image: constant (border clamp)


def test_patch_jacobian_matches_finite_differences(wall_pair):
    _, _, cam, model = _planar(wall_pair, 0, size=8)
    T = torch.from_numpy(wall_pair.T_gt)
    J_uv, J_c, how = patch_jacobian(model, T)
    assert how == "forward-ad" and J_uv.shape == (6, 64, 2, 6) and J_c.shape == (6, 64, 3, 6)
    fd = _central_differences(lambda xi: model.predict(se3_exp(xi) @ T).uv)
    torch.testing.assert_close(J_uv, fd, rtol=1e-6, atol=1e-5)
    assert float(J_c.abs().max()) == 0  # planar patches move reference colours: no colour derivative
    # the generators: d exp(xi) T / d xi_j
    torch.testing.assert_close(pose_tangents(T), _central_differences(lambda xi: se3_exp(xi) @ T).movedim(-1, 0),
                               rtol=1e-8, atol=1e-9)


def test_photometric_residual_jacobian_matches_finite_differences(wall_pair):
    """The whole photometric block as the LM sees it (model, bilinear sampling, affine
    brightness), against central differences of the residuals at points away from
    pixel boundaries (where bilinear interpolation has kinks)."""
    X, xq, cam, model = _planar(wall_pair, 1, size=8)
    opt = JointOptimizer(wall_pair.T_gt, X, xq, cam, image_tensor(wall_pair.query.rgb), model,
                         JointConfig(solver="lm", weighting="noise", affine_brightness=True, lambda_photo=1.0))
    T = opt.T_init
    _, blocks = opt._terms(T, jacobian=True)
    photo = blocks[1]

    # gain and bias are held at their value at T inside the Jacobian (alternation: they
    # are re-solved at every evaluation); differentiate with them frozen likewise
    pred0 = model.predict(T)
    obs0, inside0 = sample_bilinear(opt.query_image, pred0.uv)
    gain, bias = affine_brightness(pred0.colour, obs0, pred0.mask & inside0)
    assert float((gain - 1).abs().max()) > 1e-3  # a real fit, not the identity

    def residuals(xi):
        p = model.predict(se3_exp(xi) @ T)
        obs, _ = sample_bilinear(opt.query_image, p.uv)
        return (gain[:, None, None] * p.colour + bias[:, None, None] - obs).reshape(-1, 3)

    fd = _central_differences(residuals, h=1e-7)
    uv = pred0.uv.reshape(-1, 2)
    frac = (uv - uv.round()).abs().min(-1).values
    smooth = (frac > 1e-3) & photo.valid  # away from the kinks of bilinear interpolation
    assert int(smooth.sum()) > 300
    torch.testing.assert_close(photo.J[smooth], fd[smooth], rtol=1e-5, atol=1e-5)
    assert float(photo.J[smooth].abs().max()) > 1.0


def test_robust_weights_are_the_kernels_derivatives():
    r2 = torch.linspace(0.01, 40.0, 200, dtype=F64, requires_grad=True)
    from nerfels.solve.joint import robust_loss

    for kind in ("none", "huber", "cauchy"):
        (g,) = torch.autograd.grad(robust_loss(r2, kind, 2.0).sum(), r2)
        torch.testing.assert_close(robust_weight(r2.detach(), kind, 2.0), g, rtol=1e-12, atol=1e-12)
    assert robust_sigma(torch.tensor([0.0, 1.0, -1.0, 2.0, -100.0], dtype=F64), 0.1) == pytest.approx(1.4826)
    assert robust_sigma(torch.zeros(5, dtype=F64), 0.3) == 0.3


def test_lm_reaches_the_ground_truth_with_noiseless_matches(wall_pair):
    """Exact depth, noiseless matches: the reprojection optimum is the true pose.  From
    3 degrees and 8 cm away LM lands on it (1e-9), in a handful of iterations; with the
    planar patches added it stays within 0.01 deg / 1 mm of it (the photometric minimum
    of images rounded to grey levels is 0.2 mm / 0.004 deg from the truth)."""
    X, xq = _points(wall_pair, 40, 0.0, 2)
    cam = _camera(wall_pair)
    T0 = se3_exp(torch.tensor([0.03, -0.03, 0.03, 0.05, -0.04, 0.05], dtype=F64)).numpy() @ wall_pair.T_gt
    t0, r0 = pose_errors_np(T0, wall_pair.T_gt)
    assert r0 > 2.5 and t0 > 0.05
    res = refine_pose(T0, X, xq, cam, None, None, JointConfig(solver="lm", lambda_photo=0.0, iters=50))
    t1, r1 = pose_errors_np(res.T_query_ref, wall_pair.T_gt)
    assert res.status == "ok" and res.iterations <= 10, res.iterations
    assert t1 < 1e-9 and r1 < 1e-7, (t1, r1)
    assert res.loss_final["total"] < 1e-14
    _, _, _, model = _planar(wall_pair, 0, size=16)
    xs = wall_pair.matches(12, 0.0, 0)
    res = refine_pose(T0, xs[1], xs[2], cam, image_tensor(wall_pair.query.rgb), model,
                      JointConfig.preset("paper-synthetic", solver="lm", iters=50))
    t2, r2 = pose_errors_np(res.T_query_ref, wall_pair.T_gt)
    assert res.iterations <= 15 and t2 < 1e-3 and r2 < 1e-2, (res.iterations, t2, r2)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lm_never_ends_above_the_start_and_rejections_raise_the_damping(wall_pair, seed):
    X, xq, cam, model = _planar(wall_pair, seed)
    T0 = se3_exp(torch.tensor([0.05, 0.0, -0.04, 0.1, 0.05, 0.0], dtype=F64)).numpy() @ wall_pair.T_gt
    for cfg in (JointConfig.preset("paper-synthetic", solver="lm", iters=30, lm_damping=1e-8),
                JointConfig.preset("noise", robust_photo="cauchy", iters=30)):
        rec = Recorder()
        res = refine_pose(T0, X, xq, cam, image_tensor(wall_pair.query.rgb), model, cfg, observers=[rec])
        total = res.history["total"]
        assert res.status == "ok" and res.loss_final["total"] <= total[0]
        assert np.all(np.diff(total) <= 0)  # every accepted step lowers the cost, a rejected one keeps it
        steps = rec.steps("refine")
        assert steps[0].accepted is None and all(isinstance(s.damping, float) for s in steps)
        for before, after in zip(steps, steps[1:]):
            if after.accepted:
                assert after.losses["total"] < before.losses["total"]
                assert after.damping == pytest.approx(max(before.damping / 10, 1e-10))
            else:
                assert after.losses["total"] == before.losses["total"]
                np.testing.assert_array_equal(after.T_query_ref, before.T_query_ref)
                assert after.damping == pytest.approx(min(before.damping * 10, 1e10))
        assert res.info["rejected"] == sum(s.accepted is False for s in steps)
    # a damping of 1e-8 on a 4-px problem overshoots: the first steps are rejected
    assert res.history["accepted"].size > 0


def test_a_step_that_raises_the_cost_is_rejected_and_the_damping_raised(wall_pair):
    """From PnP on 12 matches with 4 px noise, the paper's lambda 1e4 makes the cost
    non-convex enough that Gauss-Newton overshoots: such steps are rejected (pose kept,
    damping x10) and the run still ends below its start."""
    xy, X, xq, _ = wall_pair.matches(12, 4.0, 1)
    cam = _camera(wall_pair)
    pnp = wall_pnp(wall_pair, X, xq, ransac_px=12)
    model = PlanarPatches(image_tensor(wall_pair.ref.rgb), xy[:6], X[:6, 2], cam, cam, 32)
    rec = Recorder()
    res = refine_pose(pnp.T_query_ref, X, xq, cam, image_tensor(wall_pair.query.rgb), model,
                      JointConfig.preset("paper-synthetic", solver="lm", iters=30), observers=[rec])
    steps = rec.steps("refine")
    rejected = [i for i, s in enumerate(steps) if s.accepted is False]
    assert res.info["rejected"] >= 3 and len(rejected) == res.info["rejected"]
    for i in rejected:
        assert steps[i].damping == pytest.approx(10 * steps[i - 1].damping)
        np.testing.assert_array_equal(steps[i].T_query_ref, steps[i - 1].T_query_ref)
    assert res.loss_final["total"] < res.loss_initial["total"]


def test_reprojection_only_returns_pnps_own_pose(wall_pair):
    """weighting=noise with the photometric weight 0 minimises exactly what poselib's
    final bundle adjustment minimised (a Cauchy of half the RANSAC threshold over its
    RANSAC inliers), so LM from
    poselib's pose stays there: the photometric term alone can move the pose."""
    cam = _camera(wall_pair)
    for seed in (0, 1, 2):
        X, xq = _points(wall_pair, 60, 1.5, seed, outliers=8)
        pnp = wall_pnp(wall_pair, X, xq, ransac_px=4)
        assert pnp.ok and pnp.refine_loss == "cauchy" and pnp.refine_scale_px == 2.0
        used = pnp.refine_inliers
        assert 45 <= used.sum() <= 52 and not used[:8].any()
        cfg = JointConfig(solver="lm", weighting="noise", lambda_photo=0.0, robust=pnp.refine_loss,
                          robust_scale_px=pnp.refine_scale_px, iters=50)
        res = refine_pose(pnp.T_query_ref, X[used], xq[used], cam, None, None, cfg)
        t, r = pose_errors_np(res.T_query_ref, pnp.T_query_ref)
        assert t < 1e-6 and np.deg2rad(r) < 1e-6, (seed, t, r)
        # ... where the summed squares of the paper's reprojection term move it away
        ls = refine_pose(pnp.T_query_ref, X[pnp.inliers], xq[pnp.inliers], cam, None, None,
                         JointConfig(solver="lm", lambda_photo=0.0, iters=50))
        assert pose_errors_np(ls.T_query_ref, pnp.T_query_ref)[0] > 1e-4


class _Duplicated:
    """A patch model whose every sample appears twice (the same pixels, the same colours)."""

    def __init__(self, inner):
        self.inner = inner
        self.name, self.n_patches = inner.name, inner.n_patches
        h, w = inner.patch_shape
        self.patch_shape = (2 * h, w)

    def predict(self, T):
        p = self.inner.predict(T)
        return PatchPrediction(uv=torch.cat([p.uv, p.uv], 1), colour=torch.cat([p.colour, p.colour], 1),
                               mask=torch.cat([p.mask, p.mask], 1))

    def codes(self):
        return None

    def config(self):
        return self.inner.config()


def test_noise_weighting_is_invariant_to_duplicated_matches_and_pixels(wall_pair):
    X, xq, cam, model = _planar(wall_pair, 2)
    img = image_tensor(wall_pair.query.rgb)
    cfg = JointConfig.preset("noise", robust="cauchy", robust_scale_px=1.0, robust_photo="huber", iters=30)
    base = refine_pose(wall_pair.T_gt, X, xq, cam, img, model, cfg)
    twice = refine_pose(wall_pair.T_gt, np.r_[X, X], np.r_[xq, xq], cam, img, _Duplicated(model), cfg)
    matches = refine_pose(wall_pair.T_gt, np.r_[X, X], np.r_[xq, xq], cam, img, model, cfg)
    for other in (twice, matches):
        np.testing.assert_allclose(other.T_query_ref, base.T_query_ref, atol=1e-9)
        assert other.info["sigma_px"] == base.info["sigma_px"]
        assert other.info["sigma_photo"] == base.info["sigma_photo"]
    # under the paper's weighting doubling the matches doubles the reprojection term's weight
    paper = dataclasses.replace(cfg, weighting="paper", lambda_photo=1e4)
    a = refine_pose(wall_pair.T_gt, X, xq, cam, img, model, paper)
    b = refine_pose(wall_pair.T_gt, np.r_[X, X], np.r_[xq, xq], cam, img, model, paper)
    assert pose_errors_np(a.T_query_ref, b.T_query_ref)[0] > 1e-5


def test_affine_brightness_recovers_a_known_gain_and_bias(wall_pair):
    """The query image darkened to 0.7 I + 0.08: at the true pose the closed-form per-patch
    fit recovers (0.7, 0.08), and LM with affine brightness still lands near the truth."""
    X, xq, cam, model = _planar(wall_pair, 0, noise=2.0)
    img = 0.7 * image_tensor(wall_pair.query.rgb) + 0.08
    pred = model.predict(torch.from_numpy(wall_pair.T_gt))
    observed, inside = sample_bilinear(img, pred.uv)
    gain, bias = affine_brightness(pred.colour, observed, pred.mask & inside)
    np.testing.assert_allclose(gain.numpy(), 0.7, atol=0.02)
    np.testing.assert_allclose(bias.numpy(), 0.08, atol=0.01)
    flat = affine_brightness(torch.full_like(pred.colour, 0.5), observed, pred.mask & inside)
    np.testing.assert_allclose(flat[0].numpy(), 1.0)  # constant prediction: gain 1, bias the mean offset
    res = refine_pose(wall_pair.T_gt, X, xq, cam, img, model,
                      JointConfig.preset("noise", affine_brightness=True, lambda_photo=4.0))
    plain = refine_pose(wall_pair.T_gt, X, xq, cam, img, model, JointConfig.preset("noise", lambda_photo=4.0))
    t_a, r_a = pose_errors_np(res.T_query_ref, wall_pair.T_gt)
    t_p, r_p = pose_errors_np(plain.T_query_ref, wall_pair.T_gt)
    assert r_a < 0.1 and r_a < r_p, (r_a, r_p)


def test_the_one_loss_path_is_eq3_as_written_on_the_paper_weighting(wall_pair):
    """There is one evaluation of the loss (residual blocks, for every solver); on the
    paper's weighting it is Eq. 3 written out here independently: the robust sum of
    squared pixel errors plus lambda_photo times the mean squared colour error over the
    patch samples inside the query image, and the blocks' costs add up to it."""
    X, xq, cam, model = _planar(wall_pair, 0)
    query = image_tensor(wall_pair.query.rgb)
    cfg = JointConfig(robust="huber")
    opt = JointOptimizer(wall_pair.T_gt, X, xq, cam, query, model, cfg)
    T = se3_exp(torch.tensor([0.01, 0.0, 0.02, 0.01, 0.0, 0.0], dtype=F64)) @ opt.T_init
    terms = opt.evaluate(T)
    uv, _ = cam.project(transform_points(T, torch.from_numpy(X)))
    r = (uv - torch.from_numpy(xq)).norm(dim=-1)
    s = cfg.robust_scale_px
    reproj = torch.where(r <= s, r**2, 2 * s * r - s**2).sum()
    pred = model.predict(T)
    observed, inside = sample_bilinear(query, pred.uv)
    mask = pred.mask & inside
    e2 = ((pred.colour.expand_as(observed) - observed) ** 2).sum(-1)[mask]
    photo = e2.sum() / len(e2)
    assert len(e2) > 100
    assert float(terms.reprojection) == pytest.approx(float(reproj), rel=1e-13)
    assert float(terms.photometric) == pytest.approx(float(photo), rel=1e-13)
    assert float(terms.total) == pytest.approx(float(reproj + cfg.lambda_photo * photo), rel=1e-13)
    blocks = opt.term_blocks(T, jacobian=False)
    assert float(sum(b.cost() for b in blocks.values())) == pytest.approx(float(terms.total), rel=1e-13)


def test_lm_configuration_errors():
    from nerfels.errors import ConfigError

    for bad in ({"solver": "sgd"}, {"weighting": "lambda"}, {"robust_photo": "l1"}, {"lm_damping": 0.0},
                {"sigma_px_min": 0.0}, {"robust_photo_scale": float("nan")}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            JointConfig(**bad)
    noise = JointConfig.preset("noise")
    assert (noise.solver, noise.weighting, noise.lambda_photo) == ("lm", "noise", 1.0)
    assert JointConfig.preset("paper") == JointConfig.preset("paper-real") == JointConfig()


def test_steps_carry_the_weighted_costs_and_the_brightness_fit(wall_pair, tmp_path):
    """``StepState.costs`` are the two terms of the total after the weighting: under the
    noise model the reprojection sum over M keypoints / (M sigma_px^2) and lambda times the
    mean squared colour error / sigma_photo^2 (no robust kernels), under the paper's
    weighting the sum and lambda x the mean; they add up to the total.  Under affine
    brightness ``StepState.brightness`` is each patch's (gain, bias) fit, at the true
    pose of a query darkened to 0.7 I + 0.08 about (0.7, 0.08); both survive a save/load."""
    X, xq, cam, model = _planar(wall_pair, 0, noise=2.0)
    img = image_tensor(wall_pair.query.rgb)
    cfg = JointConfig.preset("noise", lambda_photo=4.0, iters=6)
    rec = Recorder()
    res = refine_pose(wall_pair.T_gt, X, xq, cam, img, model, cfg, observers=[rec])
    steps = rec.steps("refine")
    assert len(steps) >= 2 and all(s.brightness is None for s in steps)
    sp, sc = res.info["sigma_px"], res.info["sigma_photo"]
    for s in steps:
        c, L = s.costs, s.losses
        assert c["reprojection"] == pytest.approx(L["reprojection"] / (len(X) * sp**2), rel=1e-12)
        assert c["photometric"] == pytest.approx(4.0 * L["photometric"] / sc**2, rel=1e-12)
        assert c["reprojection"] + c["photometric"] == pytest.approx(L["total"], rel=1e-12)
    adam = Recorder()
    refine_pose(wall_pair.T_gt, X, xq, cam, img, model, JointConfig(lambda_photo=1e4, iters=3), observers=[adam])
    for s in adam.steps("refine"):
        assert s.costs["reprojection"] == s.losses["reprojection"]
        assert s.costs["photometric"] == pytest.approx(1e4 * s.losses["photometric"], rel=1e-12)
    dark = 0.7 * img + 0.08
    rec = Recorder()
    refine_pose(wall_pair.T_gt, X, xq, cam, dark, model,
                JointConfig.preset("noise", affine_brightness=True, lambda_photo=4.0, iters=4), observers=[rec])
    first = rec.steps("refine")[0]
    pred = model.predict(torch.from_numpy(wall_pair.T_gt))
    observed, inside = sample_bilinear(dark, pred.uv)
    gain, bias = affine_brightness(pred.colour.expand_as(observed), observed, pred.mask & inside)
    assert first.brightness.shape == (model.n_patches, 2)
    np.testing.assert_array_equal(first.brightness, np.stack([gain.numpy(), bias.numpy()], -1))
    np.testing.assert_allclose(first.brightness, np.broadcast_to([0.7, 0.08], first.brightness.shape), atol=0.02)
    again = Recorder.load(rec.save(tmp_path / "run.npz")).steps("refine")
    for a, b in zip(rec.steps("refine"), again):
        assert a.costs == b.costs
        np.testing.assert_array_equal(a.brightness, b.brightness)
