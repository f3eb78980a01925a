"""``nerfels.solve.information.pose_cost``: the objective a solve minimised, evaluated anywhere.

On the analytic textured plane of ``test_information`` (float64), with a brightness change
and pixel noise of the query (so the per-patch affine fit matters) and the Student-t kernel whose scale the
solver re-estimates at every accepted step:
- the cost ``pose_cost`` reports at each step's pose, at the scale the solver held there,
  is the solver's own recorded cost (its history, the final one included), for planar
  patches and for the splat (the splat with ``reselect_px=0``, so the solver too chooses
  the neighbours at every pose), on a fresh problem built like the solved one;
- the brightness ``pose_cost`` reports is the least-squares optimum at that pose: central
  differences of the fit's squared error in each gain and bias vanish, and the error rises
  on both sides;
- the profiled Student-t score is minimal at the scale it reports (differences in sigma)
  and, at a fixed scale, an affine function of the solver's cost (the ordering of poses is
  the solver's);
- the problem's own state (scales) is left as it was.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nerfels.geometry.se3 import se3_exp, transform_points
from nerfels.solve.events import StepState
from nerfels.solve.information import pose_cost, student_nll
from nerfels.solve.joint import JointConfig, JointOptimizer
from nerfels.solve.patches import PlanarPatches, sample_bilinear
from nerfels.solve.splat import SplatConfig, SplatPatches

W, H = 160, 120
Z0 = 2.0


def _scene():
    from tests.solve.test_information import CAM, _plane_images, _T_true

    T_true = _T_true()
    ref, query = _plane_images(T_true.numpy())
    noise = torch.from_numpy(np.random.default_rng(3).normal(0.0, 0.02, tuple(query.shape)))
    # an exposure change (the affine fit has work to do) and pixel noise (the scale is above its floor)
    query = (0.8 * query + 0.05 + noise).clamp(0, 1)
    return CAM, T_true, ref, query


XY_REF = np.array([[40, 30], [80, 30], [120, 30], [40, 90], [80, 90], [120, 90]], np.float64)
CFG = JointConfig.preset("noise", reprojection=False, brightness="patch", robust_photo="student-t", iters=30)


def _start(T_true):
    return se3_exp(torch.tensor([0.004, -0.003, 0.002, 0.01, -0.008, 0.006], dtype=torch.float64)) @ T_true


def _planar(cam, ref):
    return PlanarPatches(ref, XY_REF, np.full(len(XY_REF), Z0), cam, cam, size=9)


def _splat(cam, ref, T0):
    depth = np.full((H, W), Z0)
    points = cam.unproject(torch.from_numpy(XY_REF), torch.full((len(XY_REF),), Z0, dtype=torch.float64)).numpy()
    return SplatPatches(ref, depth, points, cam, cam, SplatConfig(radius=0.15, patch_size=8, reselect_px=0.0),
                        T_query_ref_init=T0)


def _problem(kind: str, T0, observers=()):
    cam, T_true, ref, query = _scene()
    model = _planar(cam, ref) if kind == "planar" else _splat(cam, ref, T0)
    X = np.zeros((0, 3))
    return JointOptimizer(T0, X, np.zeros((0, 2)), cam, query, model, CFG, observers, sigma_px=0.5), T_true


class _Poses:
    """An observer keeping each step's pose."""

    def __init__(self):
        self.T = []

    def on_event(self, event):
        if isinstance(event, StepState):
            self.T.append(np.asarray(event.T_query_ref, np.float64))


@pytest.mark.parametrize("kind", ["planar", "splat"])
def test_cost_at_each_step_is_the_solvers_own(kind):
    """Stepped by hand, the scale recorded before each step: every evaluation the solver
    recorded (its history) is ``pose_cost`` at that step's pose and the scale it held there
    -- at the last step, an accepted trial's evaluation reused, the scale held while that
    trial was tried (the update after it comes later) -- on a fresh problem built like it."""
    cam, T_true, _, _ = _scene()
    T0 = _start(T_true)
    poses = _Poses()
    problem, _ = _problem(kind, T0, [poses])
    sigma0, held = problem.sigma_photo, []
    while not problem.done:
        held.append(problem.sigma_photo)
        problem.step()
    res = problem.result()
    assert res.info["sigma_photo_updates"] >= 3 and len(set(held)) >= 3  # the scale did move
    hist = res.history["total"]
    assert len(hist) == len(poses.T) == len(held) and hist[-1] < hist[0]
    np.testing.assert_allclose(poses.T[-1], res.T_query_ref, rtol=0, atol=0)
    fresh, _ = _problem(kind, T0)
    assert fresh.sigma_photo == sigma0
    accepted = res.history["accepted"]
    for k, T in enumerate(poses.T):
        last = k == len(poses.T) - 1
        sigma = held[k - 1] if last and accepted[k - 1] else held[k]
        assert pose_cost(fresh, T, sigma).total == pytest.approx(hist[k], rel=1e-12, abs=0), k
    assert pose_cost(fresh, T0).total == pytest.approx(hist[0], rel=1e-12, abs=0)  # the start's own scale
    assert fresh.sigma_photo == sigma0  # the problem's state untouched
    # on the solved problem itself too, and another scale is another objective
    assert pose_cost(problem, res.T_query_ref, sigma).total == pytest.approx(hist[-1], rel=1e-12, abs=0)
    assert problem.sigma_photo == res.info["sigma_photo"]
    assert abs(pose_cost(fresh, res.T_query_ref, 2 * sigma).total - hist[-1]) > 1e-6 * hist[-1]


def _ls_error(colour, observed, mask, gain, bias, p):
    e = gain * colour[p] + bias - observed[p]
    return float(((e**2).sum(-1) * mask[p]).sum())


def test_brightness_is_the_least_squares_optimum_at_the_pose():
    cam, T_true, _, _ = _scene()
    problem, _ = _problem("planar", _start(T_true))
    T = se3_exp(torch.tensor([0.002, 0.001, -0.003, -0.004, 0.003, 0.002], dtype=torch.float64)) @ T_true
    c = pose_cost(problem, T)
    assert c.brightness.shape == (len(XY_REF), 2)
    assert np.all(np.abs(c.brightness[:, 0] - 0.8) < 0.2)  # near the planted gain of 0.8
    pred = problem.patch_model.predict(T)
    observed, inside = sample_bilinear(problem.query_image, pred.uv)
    mask = (pred.mask & inside).to(torch.float64)
    colour = pred.colour.expand_as(observed)
    h = 1e-6
    for p, (g, b) in enumerate(c.brightness):
        e0 = _ls_error(colour, observed, mask, g, b, p)
        dg = (_ls_error(colour, observed, mask, g + h, b, p) - _ls_error(colour, observed, mask, g - h, b, p)) / (2 * h)
        db = (_ls_error(colour, observed, mask, g, b + h, p) - _ls_error(colour, observed, mask, g, b - h, p)) / (2 * h)
        n = float(mask[p].sum())
        assert abs(dg) < 1e-7 * n and abs(db) < 1e-7 * n  # stationary (the curvature is ~n)
        for dgb in ((1e-3, 0), (-1e-3, 0), (0, 1e-3), (0, -1e-3)):
            assert _ls_error(colour, observed, mask, g + dgb[0], b + dgb[1], p) > e0


def test_profiled_student_score():
    cam, T_true, _, _ = _scene()
    problem, _ = _problem("planar", _start(T_true))
    nu = CFG.photo_student_nu
    for T in (T_true, _start(T_true)):
        c = pose_cost(problem, T)
        _, blocks = problem.terms_at(T)
        e = blocks["photometric"].r[blocks["photometric"].valid]
        s = c.sigma_profiled
        # the reported scale is the minimum of the score over the scale
        for f in (0.99, 1.01):
            assert student_nll(e, nu, s * f) > c.profiled
        assert c.profiled == pytest.approx(student_nll(e, nu, s), rel=1e-14)
        # at a fixed scale the score is d log s + (nu + d) / (2 nu) x the solver's cost (lambda 1)
        for sig in (0.01, 0.03):
            cost = pose_cost(problem, T, sig).terms["photometric"]
            assert student_nll(e, nu, sig) == pytest.approx(3 * math.log(sig) + (nu + 3) / (2 * nu) * cost, rel=1e-12)


@pytest.mark.parametrize("robust", ["student-t", "huber", "none"])
def test_many_scales_from_one_evaluation(robust):
    """``pose_costs`` (one render, the scale applied to the weight and the kernel) equals
    ``pose_cost`` evaluated at each scale, for each kernel."""
    import dataclasses

    from nerfels.solve.information import pose_costs

    cam, T_true, _, _ = _scene()
    problem, _ = _problem("planar", _start(T_true))
    problem.config = dataclasses.replace(CFG, robust_photo=robust)
    sigmas = [None, 0.01, 0.02, 0.05]
    many = pose_costs(problem, T_true, sigmas)
    for s, c in zip(sigmas, many):
        one = pose_cost(problem, T_true, s)
        assert c.total == pytest.approx(one.total, rel=1e-12) and c.sigma_photo == one.sigma_photo
    assert len({c.total for c in many}) == len(sigmas)  # each scale its own value


def test_a_splat_cost_does_not_depend_on_the_poses_evaluated_before():
    """With the solver's reuse of a neighbour choice (``reselect_px`` 0.25 px) and few
    neighbours (the choice matters), the cost at a pose is the same after an evaluation at a
    pose 0.1 px away as on a fresh problem: ``pose_cost`` chooses afresh at every pose."""
    cam, T_true, ref, query = _scene()
    T0 = _start(T_true)
    depth = np.full((H, W), Z0)
    points = cam.unproject(torch.from_numpy(XY_REF), torch.full((len(XY_REF),), Z0, dtype=torch.float64)).numpy()

    def problem():
        sp = SplatPatches(ref, depth, points, cam, cam, SplatConfig(radius=0.15, patch_size=8, neighbours=3),
                          T_query_ref_init=T0)
        return JointOptimizer(T0, np.zeros((0, 3)), np.zeros((0, 2)), cam, query, sp, CFG, (), sigma_px=0.5)

    near = se3_exp(torch.tensor([0.0, 0.0, 0.0, 2e-3, -1e-3, 0.0], dtype=torch.float64)) @ T_true
    a, b = problem(), problem()
    pose_cost(a, T_true)
    pts = a.patch_model.clouds.points[a.patch_model.clouds.valid].to(torch.float64)  # [N, 3]
    moved = float((cam.project(transform_points(near, pts))[0] - cam.project(transform_points(T_true, pts))[0]).abs().max())
    assert moved < 0.25  # within reselect_px: a kept choice would be reused
    after, fresh = pose_cost(a, near), pose_cost(b, near)
    assert after.total == fresh.total and after.n_samples == fresh.n_samples
    # the kept choice differs here: a solver's own render at ``near`` after ``T_true`` is another number
    b.patch_model.forget_neighbours()
    b.patch_model.predict(T_true)
    kept = b.patch_model.predict(near).colour
    b.patch_model.forget_neighbours()
    assert not torch.equal(kept, b.patch_model.predict(near).colour)


def test_the_profiled_scale_is_the_solvers_own_estimate_with_its_floor():
    """Under a floor above the noise (0.05 against 0.02) the profiled scale is the floor,
    as the solver's re-estimate at that pose is (``JointOptimizer._photo_sigma``)."""
    import dataclasses

    cam, T_true, _, _ = _scene()
    problem, _ = _problem("planar", _start(T_true))
    for floor in (CFG.sigma_photo_min, 0.05):
        problem.config = dataclasses.replace(CFG, sigma_photo_min=floor)
        for T in (T_true, _start(T_true)):
            c = pose_cost(problem, T)
            _, blocks = problem.terms_at(T)
            e = blocks["photometric"].r[blocks["photometric"].valid]
            assert c.sigma_profiled == pytest.approx(problem._photo_sigma(e), rel=1e-12)
            assert c.profiled == pytest.approx(student_nll(e, CFG.photo_student_nu, c.sigma_profiled), rel=1e-14)
    assert c.sigma_profiled == 0.05  # the floor binds (the noise is 0.02)


def test_terms_at_refuses_a_scale_that_is_not_a_positive_number():
    cam, T_true, _, _ = _scene()
    problem, _ = _problem("planar", _start(T_true))
    for bad in (0.0, -0.01, math.nan, math.inf):
        with pytest.raises(ValueError, match="sigma_photo must be a finite number > 0"):
            problem.terms_at(T_true, bad)
    assert problem.terms_at(T_true, 1e-6)[0].total > 0  # a small positive scale is one


def test_many_scales_with_keypoints_under_reprojection_false():
    """With matches in the problem and ``reprojection=False``, every scale's total is the
    photometric term alone (the reprojection block is evaluated, not counted), as
    ``pose_cost``'s; with ``reprojection=True`` both count."""
    import dataclasses

    from nerfels.solve.information import pose_costs

    cam, T_true, ref, query = _scene()
    T0 = _start(T_true)
    X = cam.unproject(torch.from_numpy(XY_REF + 3.0), torch.full((len(XY_REF),), Z0, dtype=torch.float64)).numpy()
    uv = cam.project(torch.from_numpy(X) @ T_true[:3, :3].T + T_true[:3, 3])[0].numpy() + 0.7  # 0.7 px off
    for reprojection in (False, True):
        cfg = dataclasses.replace(CFG, reprojection=reprojection)
        problem = JointOptimizer(T0, X, uv, cam, query, _planar(cam, ref), cfg, (), sigma_px=0.5)
        sigmas = [None, 0.01, 0.05]
        for s, c in zip(sigmas, pose_costs(problem, T_true, sigmas)):
            one = pose_cost(problem, T_true, s)
            assert c.terms["reprojection"] > 0 and c.total == pytest.approx(one.total, rel=1e-12)
            want = c.terms["photometric"] + (c.terms["reprojection"] if reprojection else 0.0)
            assert c.total == pytest.approx(want, rel=1e-12)
