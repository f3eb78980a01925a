"""The ablation switches of the joint optimisation: photometric only
(``reprojection=False``: the total is lambda x photometric, the keypoints do not move
the result, a step without samples stops the run) and ``perturb_pose`` (exact initial
errors, deterministic per seed); the defaults keep the reprojection term."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.solve.joint import JointConfig, perturb_pose, refine_pose
from nerfels.solve.patches import PatchPrediction, PlanarPatches, image_tensor

from .conftest import WallPair, wall_pnp
from .test_joint import _NaNAfter


def _setup(pair: WallPair, noise_px: float = 4.0, seed: int = 0):
    xy, X, xq, _ = pair.matches(12, noise_px, seed)
    cam = PinholeCamera.from_K(pair.query.K, pair.query.width, pair.query.height)
    model = PlanarPatches(image_tensor(pair.ref.rgb), xy[:6], X[:6, 2], cam, cam, 16)
    return X, xq, cam, model


def test_default_keeps_the_reprojection_term(wall_pair):
    assert JointConfig().reprojection is True and JointConfig.preset("paper-synthetic").reprojection is True
    X, xq, cam, model = _setup(wall_pair)
    T0 = wall_pnp(wall_pair, X, xq).T_query_ref
    res = refine_pose(T0, X, xq, cam, image_tensor(wall_pair.query.rgb), model, JointConfig(iters=5))
    h = res.history
    np.testing.assert_allclose(h["total"], h["reprojection"] + 1000.0 * h["photometric"], rtol=1e-12)
    assert (h["reprojection"] > 1.0).all()  # 4 px noise on 12 matches: the term is far from 0


def test_photometric_only_total_is_lambda_times_photometric(wall_pair):
    X, xq, cam, model = _setup(wall_pair)
    T0 = perturb_pose(wall_pair.T_gt, 0.02, 1.0, 7)
    cfg = JointConfig(iters=40, lambda_photo=1e4, reprojection=False)
    res = refine_pose(T0, X, xq, cam, image_tensor(wall_pair.query.rgb), model, cfg)
    h = res.history
    assert res.status == "ok" and res.iterations == 40
    np.testing.assert_allclose(h["total"], 1e4 * h["photometric"], rtol=1e-12)
    assert (h["reprojection"] > 1.0).all()  # still reported: the keypoints' error, unoptimised
    # On the exact planar wall the photometric term alone moves the pose towards the truth.
    assert res.loss_final["photometric"] < 0.7 * res.loss_initial["photometric"]
    assert pose_errors_np(res.T_query_ref, wall_pair.T_gt)[1] < pose_errors_np(T0, wall_pair.T_gt)[1]


def test_photometric_only_ignores_the_keypoints(wall_pair):
    X, xq, cam, model = _setup(wall_pair, noise_px=1.0)
    _, _, xq_far, _ = wall_pair.matches(12, 40.0, 0)  # the same points, 40 px keypoint noise
    T0 = perturb_pose(wall_pair.T_gt, 0.02, 1.0, 3)
    img = image_tensor(wall_pair.query.rgb)
    runs = {}
    for reproj in (False, True):
        cfg = JointConfig(iters=25, lambda_photo=1e4, reprojection=reproj)
        runs[reproj] = [refine_pose(T0, X, q, cam, img, model, cfg) for q in (xq, xq_far, xq[::-1].copy())]
    a, b, c = runs[False]
    np.testing.assert_array_equal(a.T_query_ref, b.T_query_ref)  # bit for bit: no gradient from the keypoints
    np.testing.assert_array_equal(a.T_query_ref, c.T_query_ref)
    np.testing.assert_array_equal(a.history["photometric"], b.history["photometric"])
    assert not np.allclose(a.history["reprojection"], b.history["reprojection"])
    full_a, full_b, _ = runs[True]  # with the term, the keypoints do move the pose
    assert pose_errors_np(full_a.T_query_ref, full_b.T_query_ref)[0] > 1e-3


class _Empty(_NaNAfter):
    """A patch model whose samples are all masked out from call ``k`` on."""

    def predict(self, T):
        pred = self.inner.predict(T)
        self.calls += 1
        return PatchPrediction(pred.uv, pred.colour, torch.zeros_like(pred.mask)) if self.calls > self.k else pred


@pytest.mark.parametrize("empty_from", [0, 6])
def test_photometric_only_stops_where_no_pixel_is_covered(wall_pair, empty_from):
    X, xq, cam, model = _setup(wall_pair)
    T0 = perturb_pose(wall_pair.T_gt, 0.02, 1.0, 5)
    img = image_tensor(wall_pair.query.rgb)
    res = refine_pose(T0, X, xq, cam, img, _Empty(model, empty_from), JointConfig(iters=30, reprojection=False))
    assert res.status == "fallback" and "no photometric samples" in res.message
    assert res.iterations == empty_from and np.isfinite(res.T_query_ref).all()
    if empty_from == 0:
        np.testing.assert_array_equal(res.T_query_ref, T0)
        assert "initial pose" in res.message
    else:  # the best step among those with samples, never the empty one (loss 0)
        assert res.best_step == int(np.argmin(res.history["total"][:empty_from])) == res.returned_step
        assert res.history["total"][empty_from] == 0.0
    # The full joint keeps going on the reprojection term alone when the patches are empty.
    full = refine_pose(T0, X, xq, cam, img, _Empty(model, empty_from), JointConfig(iters=30))
    assert full.status == "ok" and full.iterations == 30


def test_photometric_only_config_errors(wall_pair):
    X, xq, cam, _ = _setup(wall_pair)
    with pytest.raises(ConfigError, match="no loss term"):
        JointConfig(reprojection=False, lambda_photo=0.0)
    with pytest.raises(ConfigError, match="reprojection"):
        JointConfig(reprojection="no")
    with pytest.raises(ValueError, match="needs a patch model"):
        refine_pose(wall_pair.T_gt, X, xq, cam, None, None, JointConfig(reprojection=False))


@pytest.mark.parametrize("t_m, r_deg", [(0.0, 0.0), (0.1, 2.0), (0.6, 10.0), (1.5, 179.0), (0.3, 0.0), (0.0, 30.0)])
def test_perturb_pose_gives_exactly_the_requested_errors(wall_pair, t_m, r_deg):
    for seed in (0, 1, (12345, 7)):
        T = perturb_pose(wall_pair.T_gt, t_m, r_deg, seed)
        t, r = pose_errors_np(T, wall_pair.T_gt)
        assert abs(t - t_m) < 1e-12 and abs(r - r_deg) < 1e-6, (t, r)
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0, abs=1e-12) and (T[3] == [0, 0, 0, 1]).all()


def test_perturb_pose_is_deterministic_per_seed(wall_pair):
    a = perturb_pose(wall_pair.T_gt, 0.5, 5.0, (99, 1))
    np.testing.assert_array_equal(a, perturb_pose(wall_pair.T_gt, 0.5, 5.0, (99, 1)))
    b = perturb_pose(wall_pair.T_gt, 0.5, 5.0, (98, 1))
    assert pose_errors_np(a, b)[0] > 1e-3  # another seed, another direction
    # Directions are spread over the sphere: the mean of many unit offsets is near 0.
    d = np.stack([perturb_pose(np.eye(4), 1.0, 0.0, s)[:3, 3] for s in range(400)])
    assert np.linalg.norm(d.mean(0)) < 0.15 and np.allclose(np.linalg.norm(d, axis=1), 1.0)


def test_perturb_pose_rejects_bad_sizes(wall_pair):
    with pytest.raises(ConfigError, match="translation"):
        perturb_pose(wall_pair.T_gt, -0.1, 0.0, 0)
    with pytest.raises(ConfigError, match="rotation"):
        perturb_pose(wall_pair.T_gt, 0.1, 181.0, 0)
    with pytest.raises(ConfigError, match="rotation"):
        perturb_pose(wall_pair.T_gt, 0.1, float("nan"), 0)
    with pytest.raises(ValueError, match="rigid"):
        perturb_pose(np.full((4, 4), np.nan), 0.1, 1.0, 0)


def test_returned_best_gives_the_lowest_loss_iterate(wall_pair):
    """``returned="best"`` returns the recorded lowest-total step; ``"final"`` (default)
    the last; both share the trajectory."""
    X, xq, cam, model = _setup(wall_pair)
    T0 = perturb_pose(wall_pair.T_gt, 0.03, 1.5, 5)
    img = image_tensor(wall_pair.query.rgb)
    # A large rate makes the loss oscillate, so the best step is not the last one.
    final = refine_pose(T0, X, xq, cam, img, model, JointConfig(iters=30, lr=0.05))
    best = refine_pose(T0, X, xq, cam, img, model, JointConfig(iters=30, lr=0.05, returned="best"))
    assert JointConfig().returned == "final"
    np.testing.assert_array_equal(final.history["total"], best.history["total"])
    k = int(np.argmin(final.history["total"]))
    assert best.returned_step == best.best_step == k and final.returned_step == 30
    assert k < 30 and best.history["total"][k] < best.history["total"][-1]
    with pytest.raises(ConfigError, match="returned"):
        JointConfig(returned="last")
