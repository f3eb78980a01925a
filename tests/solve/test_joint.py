"""Joint PnP + photometric optimisation: the Adam step, robust losses, presets, the
reprojection-only limit vs OpenCV's LM, the planar model on an exact planar scene,
loss gradients vs finite differences, and the never-NaN fallback."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.geometry.se3 import se3_exp
from nerfels.solve.joint import Adam, JointConfig, JointOptimizer, refine_pose, robust_loss
from nerfels.solve.patches import PatchPrediction, PlanarPatches, image_tensor
from nerfels.solve.selection import select_keypoints

from .conftest import WallPair, wall_pnp


def _camera(pair: WallPair) -> PinholeCamera:
    return PinholeCamera.from_K(pair.query.K, pair.query.width, pair.query.height)


def test_adam_equals_torch_adam():
    torch.manual_seed(0)
    A = torch.randn(6, 6, dtype=torch.float64)
    x1 = torch.randn(6, dtype=torch.float64, requires_grad=True)
    x2 = x1.detach().clone().requires_grad_(True)
    ours, theirs = Adam(x1), torch.optim.Adam([x2], lr=0.05)
    for k in range(30):
        lr = 0.05 * 0.8 ** (k / 10)
        (g,) = torch.autograd.grad(((A @ x1) ** 2).sum(), x1)
        ours.step(g, lr)
        theirs.param_groups[0]["lr"] = lr
        theirs.zero_grad()
        ((A @ x2) ** 2).sum().backward()
        theirs.step()
    torch.testing.assert_close(x1.detach(), x2.detach(), rtol=1e-12, atol=1e-14)


def test_robust_losses():
    r2 = torch.tensor([0.0, 1.0, 16.0, 100.0], dtype=torch.float64, requires_grad=True)
    torch.testing.assert_close(robust_loss(r2, "none", 4.0), r2)
    torch.testing.assert_close(robust_loss(r2, "huber", 4.0),
                               torch.tensor([0.0, 1.0, 16.0, 2 * 4 * 10 - 16], dtype=torch.float64))
    torch.testing.assert_close(robust_loss(r2, "cauchy", 4.0), 16 * torch.log1p(r2 / 16))
    for kind in ("huber", "cauchy"):
        (g,) = torch.autograd.grad(robust_loss(r2, kind, 4.0).sum(), r2)
        assert torch.isfinite(g).all() and abs(float(g[0]) - 1.0) < 1e-12  # rho ~ r^2 near 0
    with pytest.raises(ConfigError, match="robust"):
        robust_loss(r2, "tukey", 1.0)


@pytest.mark.parametrize("scale", [0.5, 1.5, 4.0])
def test_huber_against_its_definition_on_both_sides_of_every_threshold(scale):
    """Huber written out independently (module docstring: ``r^2`` for ``r <= s``, else
    ``2 s r - s^2``) with its derivative in ``r^2`` (1, else ``s / r``), on residuals that
    cover the band between ``r^2 = s`` and ``r^2 = s^2`` from both sides: a threshold
    compared with ``s`` instead of ``s^2`` changes the value there, for ``s`` below 1
    (``s^2 < s``) as for ``s`` above 1.  Derivatives are analytic, not finite
    differences of the function under test."""
    s = scale
    r = np.concatenate([np.linspace(0.0, 3.0 * s, 61), [np.sqrt(s), s - 1e-6, s + 1e-6]])
    r2 = torch.tensor(r * r, dtype=torch.float64, requires_grad=True)
    expected = np.where(r <= s, r * r, 2 * s * r - s * s)
    rho = robust_loss(r2, "huber", s)
    np.testing.assert_allclose(rho.detach().numpy(), expected, rtol=1e-12, atol=1e-12)
    (g,) = torch.autograd.grad(rho.sum(), r2)
    np.testing.assert_allclose(g.numpy(), np.where(r <= s, 1.0, s / np.maximum(r, 1e-300)), rtol=1e-9, atol=0)
    # the band between r^2 = s and r^2 = s^2 is really sampled
    assert ((r * r > min(s, s * s)) & (r * r < max(s, s * s))).sum() >= 3


def test_presets_schedule_and_config_errors():
    real, synth = JointConfig.preset("paper-real"), JointConfig.preset("paper-synthetic")
    assert (real.iters, real.lr, real.lambda_photo, real.lr_decay) == (200, 1e-2, 1000.0, 0.8)
    assert (synth.iters, synth.lambda_photo) == (1000, 10000.0)
    assert JointConfig.preset("paper-real", lambda_photo=5.0).lambda_photo == 5.0
    assert real.lr_at(0) == 1e-2 and abs(real.lr_at(100) - 8e-3) < 1e-15 and abs(real.lr_at(200) - 6.4e-3) < 1e-15
    with pytest.raises(ConfigError, match="unknown joint-optimisation preset"):
        JointConfig.preset("quick")
    for bad in ({"lr": 0.0}, {"lambda_photo": -1.0}, {"iters": -1}, {"robust": "l1"}, {"lr_decay": 1.5},
                {"emit_every": 0}, {"lambda_photo": float("nan")}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            JointConfig(**bad)


def _nonplanar_problem(pair: WallPair, seed: int = 0, noise: float = 2.0):
    """40 points at depths 1.8-3.6 m with noisy query keypoints (a well-conditioned PnP)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform([20, 20], [300, 220], (40, 2))
    z = rng.uniform(1.8, 3.6, 40)
    X = np.c_[xy, np.ones(40)] @ np.linalg.inv(pair.ref.K).T * z[:, None]
    q = (X @ pair.T_gt[:3, :3].T + pair.T_gt[:3, 3]) @ pair.query.K.T
    return X, q[:, :2] / q[:, 2:] + rng.normal(0, noise, (40, 2))


def test_reprojection_only_converges_to_the_least_squares_pnp_solution(wall_pair):
    """lambda_photo = 0: the optimum is the least-squares PnP pose; OpenCV's LM refinement
    on the same points is the reference.  Started 2 degrees and 6 cm away."""
    X, xq = _nonplanar_problem(wall_pair)
    K = wall_pair.query.K
    # tvec must be [3, 1]: OpenCV's LM silently keeps a [3] translation fixed.
    rvec, tvec = cv2.Rodrigues(wall_pair.T_gt[:3, :3])[0], wall_pair.T_gt[:3, 3].reshape(3, 1).copy()
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-15)
    rvec, tvec = cv2.solvePnPRefineLM(X, xq, K, None, rvec, tvec, crit)
    T_lm = np.eye(4)
    T_lm[:3, :3], T_lm[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
    delta = se3_exp(torch.tensor([0.02, -0.02, 0.01, 0.04, -0.03, 0.03], dtype=torch.float64)).numpy()
    T0 = delta @ T_lm
    t0, r0 = pose_errors_np(T0, T_lm)
    assert r0 > 1.5 and t0 > 0.05
    cam = _camera(wall_pair)
    res = refine_pose(T0, X, xq, cam, None, None, JointConfig(iters=400, lambda_photo=0.0))
    t_err, r_err = pose_errors_np(res.T_query_ref, T_lm)
    assert res.status == "ok" and res.iterations == 400
    assert r_err < 1e-3 and t_err < 1e-4, (r_err, t_err)
    # the loss it stops at is the LM optimum's (relative 1e-9)
    lm_loss = float(((cv2.projectPoints(X, rvec, tvec, K, None)[0][:, 0] - xq) ** 2).sum())
    assert abs(res.loss_final["reprojection"] - lm_loss) < 1e-9 * lm_loss
    assert res.history["total"][0] > res.history["total"][-1]
    # a patch model with lambda 0 changes nothing but the photometric diagnostics
    model = PlanarPatches(image_tensor(wall_pair.ref.rgb), np.array([[100.0, 100.0]]), np.array([3.0]), cam, cam, 8)
    with_model = refine_pose(T0, X, xq, cam, image_tensor(wall_pair.query.rgb), model,
                             JointConfig(iters=400, lambda_photo=0.0))
    np.testing.assert_allclose(with_model.T_query_ref, res.T_query_ref, atol=1e-12)
    assert with_model.loss_final["photometric"] > 0


@pytest.mark.parametrize("seed", [0, 2])
def test_planar_patches_reduce_the_pose_error_on_a_planar_wall(wall_pair, seed):
    """The paper's synthetic experiment in miniature: 12 matches with 4 px keypoint noise
    on a textured fronto-parallel wall (where planar patches are exact), paper-synthetic
    settings with 500 instead of 1000 iterations (for time; 8 of 8 seeds improve at 500):
    the joint optimisation beats PnP in rotation and translation."""
    xy, X, xq, scores = wall_pair.matches(12, 4.0, seed)
    cam = _camera(wall_pair)
    pnp = wall_pnp(wall_pair, X, xq, ransac_px=12)
    assert pnp.ok and pnp.n_inliers == 12
    sel = select_keypoints(xy, scores, pnp.inliers, cam.width, cam.height)
    assert len(sel) == 6
    model = PlanarPatches(image_tensor(wall_pair.ref.rgb), xy[sel], X[sel, 2], cam, cam, 32)
    res = refine_pose(pnp.T_query_ref, X, xq, cam, image_tensor(wall_pair.query.rgb), model,
                      JointConfig.preset("paper-synthetic", iters=500))
    t0, r0 = pose_errors_np(pnp.T_query_ref, wall_pair.T_gt)
    t1, r1 = pose_errors_np(res.T_query_ref, wall_pair.T_gt)
    assert res.status == "ok"
    assert r1 < 0.75 * r0 and t1 < 0.75 * t0, (r0, r1, t0, t1)
    assert res.loss_final["photometric"] < 0.8 * res.loss_initial["photometric"]
    assert res.loss_final["total"] < res.loss_initial["total"]


def test_total_loss_gradient_matches_finite_differences(wall_pair):
    xy, X, xq, scores = wall_pair.matches(12, 4.0, 0)
    cam = _camera(wall_pair)
    model = PlanarPatches(image_tensor(wall_pair.ref.rgb), xy[:3], X[:3, 2], cam, cam, 6)
    T0 = se3_exp(torch.tensor([0.01, 0.0, -0.01, 0.02, 0.0, 0.01], dtype=torch.float64)).numpy() @ wall_pair.T_gt
    opt = JointOptimizer(T0, X, xq, cam, image_tensor(wall_pair.query.rgb), model,
                         JointConfig(lambda_photo=1e4, robust="huber", robust_scale_px=3.0))

    def loss(xi):
        return opt.evaluate(se3_exp(xi) @ opt.T_init).total

    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(loss(xi), xi)
    h = 1e-8
    fd = torch.stack([(loss(h * e) - loss(-h * e)) / (2 * h) for e in torch.eye(6, dtype=torch.float64)])
    torch.testing.assert_close(g, fd.detach(), rtol=1e-4, atol=1e-3)


class _NaNAfter:
    """Wraps a patch model; from step ``k`` on its colours are NaN."""

    def __init__(self, inner, k: int):
        self.inner, self.k, self.calls = inner, k, 0
        self.name, self.patch_shape, self.n_patches = "nan-after", inner.patch_shape, inner.n_patches

    def predict(self, T):
        pred = self.inner.predict(T)
        self.calls += 1
        if self.calls > self.k:
            return PatchPrediction(pred.uv, pred.colour * float("nan"), pred.mask)
        return pred

    def codes(self):
        return None

    def config(self):
        return {"model": self.name}


@pytest.mark.parametrize("nan_from", [0, 5])
def test_non_finite_values_fall_back_to_the_best_finite_iterate(wall_pair, nan_from):
    xy, X, xq, _ = wall_pair.matches(12, 4.0, 0)
    cam = _camera(wall_pair)
    T0 = wall_pnp(wall_pair, X, xq).T_query_ref
    model = _NaNAfter(PlanarPatches(image_tensor(wall_pair.ref.rgb), xy[:4], X[:4, 2], cam, cam, 8), nan_from)
    res = refine_pose(T0, X, xq, cam, image_tensor(wall_pair.query.rgb), model, JointConfig(iters=50))
    assert res.status == "fallback" and "non-finite" in res.message
    assert np.isfinite(res.T_query_ref).all()
    assert res.iterations == nan_from
    if nan_from == 0:
        np.testing.assert_array_equal(res.T_query_ref, T0)
        assert "initial pose" in res.message
    else:
        finite = res.history["total"][:nan_from]
        assert res.best_step == int(np.argmin(finite)) and res.returned_step == res.best_step
        assert np.isfinite(list(res.loss_final.values())).all()


def test_huge_learning_rate_never_gives_a_nan_pose(wall_pair):
    xy, X, xq, _ = wall_pair.matches(12, 4.0, 1)
    cam = _camera(wall_pair)
    T0 = wall_pnp(wall_pair, X, xq).T_query_ref
    model = PlanarPatches(image_tensor(wall_pair.ref.rgb), xy[:4], X[:4, 2], cam, cam, 8)
    res = refine_pose(T0, X, xq, cam, image_tensor(wall_pair.query.rgb), model, JointConfig(iters=30, lr=1e6))
    assert np.isfinite(res.T_query_ref).all()
    R = res.T_query_ref[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)


def test_optimizer_steps_like_refine_pose_and_validates_inputs(wall_pair):
    X, xq = _nonplanar_problem(wall_pair, seed=3)
    cam = _camera(wall_pair)
    config = JointConfig(iters=7, lambda_photo=0.0)
    opt = JointOptimizer(wall_pair.T_gt, X, xq, cam, None, None, config)
    n = 0
    while opt.step():
        n += 1
    assert n == 7 and opt.done and not opt.step()
    res = opt.result()
    assert res is opt.result()  # the stage ends once
    np.testing.assert_array_equal(res.T_query_ref, refine_pose(wall_pair.T_gt, X, xq, cam, None, None, config).T_query_ref)
    assert len(res.history["total"]) == 8 and len(res.history["lr"]) == 7
    bad = wall_pair.T_gt.copy()
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="rigid"):
        refine_pose(bad, X, xq, cam)
    with pytest.raises(ValueError, match="xy_query"):
        refine_pose(wall_pair.T_gt, X, xq[:-1], cam)
    model = PlanarPatches(image_tensor(wall_pair.ref.rgb), np.array([[100.0, 100.0]]), np.array([3.0]), cam, cam, 8)
    with pytest.raises(ValueError, match="camera"):
        refine_pose(wall_pair.T_gt, X, xq, cam, image_tensor(wall_pair.query.rgb[:100]), model)
    # no iterations: the initial pose, evaluated once
    res0 = refine_pose(wall_pair.T_gt, X, xq, cam, None, None, JointConfig(iters=0))
    np.testing.assert_array_equal(res0.T_query_ref, wall_pair.T_gt)
    assert res0.iterations == 0 and len(res0.history["total"]) == 1
