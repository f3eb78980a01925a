"""``JointConfig.lm_fd_step`` / ``lm_fd_schedule`` (docs/results.md §3.46): LM's central-
difference Jacobian over a finite step (a secant), and secant stages run coarse to fine
before the solve by every photometric method."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.numpy_ops import pose_errors_np, se3_exp_np
from nerfels.geometry.se3 import se3_exp, se3_log
from nerfels.methods import MethodContext, get_method
from nerfels.methods.stages import GivenMatcher, RefinementCapture
from nerfels.solve.joint import JointConfig, refine_pose
from nerfels.solve.patches import PlanarPatches, image_tensor

from ..solve.conftest import make_wall_pair
from .test_refine_methods import WallMatches

F64 = torch.float64


@pytest.fixture(scope="module")
def wall():
    return make_wall_pair()


def test_the_options_parse_and_bad_values_name_the_field():
    m = get_method("planar", MethodContext(features="gt", options={
        "preset": "noise", "lm_fd_schedule": "0.004,0.001", "lm_fd_step": "0.002"}))
    assert m.joint.lm_fd_schedule == (0.004, 0.001) and m.joint.lm_fd_step == 0.002
    assert JointConfig().lm_fd_step == 1e-6 and JointConfig().lm_fd_schedule == ()
    for bad in ({"lm_fd_step": 0.0}, {"lm_fd_step": -1e-3}, {"lm_fd_step": float("nan")}, {"lm_fd_step": 0.5},
                {"lm_fd_schedule": (0.004, 0.0)}, {"lm_fd_schedule": (float("inf"),)}, {"lm_fd_schedule": (True,)}):
        name = next(iter(bad))
        with pytest.raises(ConfigError, match=name):
            JointConfig.preset("noise", **bad)


def test_a_schedule_has_at_most_eight_stages():
    """Each stage is a whole LM solve: session 15's probe of 10000 stages ran past 3 minutes;
    8 (``FD_SCHEDULE_MAX``) is far above the 1-3 of docs/results.md, and refused at 9 before
    anything runs, through the option as typed too."""
    from nerfels.solve.joint import FD_SCHEDULE_MAX

    assert FD_SCHEDULE_MAX == 8
    assert len(JointConfig.preset("noise", lm_fd_schedule=(0.01,) * 8).lm_fd_schedule) == 8
    with pytest.raises(ConfigError, match=r"lm_fd_schedule must be a tuple of at most 8 finite numbers"):
        JointConfig.preset("noise", lm_fd_schedule=(0.01,) * 9)
    with pytest.raises(ConfigError, match=r"lm_fd_schedule must be a tuple of at most 8") as e:
        get_method("planar", MethodContext(features="gt", options={"lm_fd_schedule": ",".join(["0.01"] * 10000)}))
    assert str(e.value).endswith("got 10000") and len(str(e.value)) < 200  # not the 10000 values on one line


class _Recorded:
    """A patch model that records every pose it is asked to predict at."""

    def __init__(self, model):
        self.model, self.poses = model, []

    def __getattr__(self, name):
        return getattr(self.model, name)

    def predict(self, T):
        self.poses.append(T.detach().clone())
        return self.model.predict(T)


def _wall_planar(wall):
    """Six 16 x 16 planar patches at exact wall keypoints, their points and projections."""
    xy, X, xq, _ = wall.matches(6, 0.0, 0)
    cam = PinholeCamera.from_K(wall.ref.K, wall.ref.width, wall.ref.height)
    return cam, PlanarPatches(image_tensor(wall.ref.rgb), xy, X[:, 2], cam, cam, 16), X, xq


@pytest.mark.parametrize("h", [1e-6, 3e-3])
def test_central_differences_are_taken_over_lm_fd_step(wall, h):
    """With ``lm_jacobian=central-differences`` the Jacobian's renders lie exactly
    ``exp(+-h e_j) T`` from the linearisation pose: the step the config names."""
    cam, planar, X, xq = _wall_planar(wall)
    model = _Recorded(planar)
    cfg = JointConfig.preset("noise", iters=1, lm_jacobian="central-differences", lm_fd_step=h)
    refine_pose(wall.T_gt, X, xq, cam, image_tensor(wall.query.rgb), model, cfg)
    T0 = torch.from_numpy(wall.T_gt)
    steps = [se3_log(T @ torch.linalg.inv(T0)) for T in model.poses]
    hits = {(int(s.abs().argmax()), float(torch.sign(s[s.abs().argmax()]))) for s in steps
            if abs(float(s.abs().max()) - h) < 1e-6 * h and int((s.abs() > 1e-9 * h).sum()) == 1}
    assert hits == {(j, sign) for j in range(6) for sign in (-1.0, 1.0)}, hits

def test_a_schedule_runs_secant_stages_warm_started_and_reaches_the_truth(wall, scheduled):
    """``planar`` on the exact wall, photometric only, from PnP's noisy start: a secant
    stage per step (in order, each with its own iterations) and then the solve; every
    schedule ends at the plain solve's minimum."""
    matcher = GivenMatcher(WallMatches(wall, n=30, noise_px=3.0))
    opts = {"preset": "noise", "reprojection": "false", "ransac_px": 12, "accept_max_ambiguity": 1.0}
    plain = get_method("planar", MethodContext(features="gt", options=opts, matcher=matcher)).estimate(
        wall.ref, wall.query)
    sched = scheduled[0]  # the same options with lm_fd_schedule=0.004,0.001 (the spies only record)
    assert plain.status == sched.status == "ok" and "warm_starts" not in plain.extras
    adam_opts = {"ransac_px": 12, "accept_max_ambiguity": 1.0, "iters": 3, "solver": "adam", "lm_fd_schedule": "0.004"}
    adam = get_method("planar", MethodContext(features="gt", options=adam_opts, matcher=matcher)).estimate(
        wall.ref, wall.query)
    assert adam.status == "ok" and "warm_starts" not in adam.extras  # a gradient solver: no Jacobian to take
    warm = sched.extras["warm_starts"]
    assert [w["lm_fd_step"] for w in warm] == [0.004, 0.001] and all(w["iterations"] > 0 for w in warm)
    # each stage says how it stopped and where it ended; the solve starts at the last stage's end
    assert all(isinstance(w["converged"], str) and w["rejected"] >= 0 for w in warm), warm
    assert not np.allclose(warm[0]["T_query_ref"], sched.T_query_ref_init)
    cap = RefinementCapture()
    again = get_method("planar", MethodContext(features="gt", options={**opts, "lm_fd_schedule": "0.004,0.001"},
                                               matcher=matcher, refinement_capture=cap)).estimate(wall.ref, wall.query)
    np.testing.assert_array_equal(cap.st.pnp.T_query_ref, np.asarray(warm[-1]["T_query_ref"]))
    np.testing.assert_array_equal(again.T_query_ref, sched.T_query_ref)
    np.testing.assert_allclose(cap.st.pnp_pose, sched.T_query_ref_init)  # sigma_px still measured at PnP's pose
    assert sched.extras["iterations"] == sum(w["iterations"] for w in warm) + sched.extras["refine"]["iterations"]
    start = pose_errors_np(sched.T_query_ref_init, wall.T_gt)
    t_p, r_p = pose_errors_np(plain.T_query_ref, wall.T_gt)
    t_s, r_s = pose_errors_np(sched.T_query_ref, wall.T_gt)
    assert start[0] > 5e-3, start  # PnP starts centimetres off
    assert t_p < start[0] / 3 and r_p < start[1] / 3, (start, t_p, r_p)
    # the same minimum: the secant stages end in the basin the exact derivative then settles
    assert abs(t_s - t_p) < 1e-5 and abs(r_s - r_p) < 1e-3, (t_p, t_s, r_p, r_s)


def test_lm_jacobian_secant_differences_the_residuals_the_query_samples_included(wall):
    """``lm_jacobian=secant``: the solver's photometric Jacobian is the central difference
    of its own residuals over ``+-lm_fd_step`` (``term_blocks(fd_step=)``, the query image
    sampled at the moved pixels); ``central-differences`` differences the planar patches'
    pixels only and keeps the query's local gradient, so over 4 mm the two differ."""
    from nerfels.solve.joint import JointOptimizer

    cam, planar, X, xq = _wall_planar(wall)
    T = wall.T_gt @ np.asarray(se3_exp_np(np.array([0.002, -0.001, 0.001, 0.003, 0.002, -0.004])))
    image = image_tensor(wall.query.rgb)
    h = 4e-3

    def problem(**kw):
        cfg = JointConfig.preset("noise", reprojection=False, **kw)
        return JointOptimizer(T, X, xq, cam, image, planar, cfg, sigma_px=0.5)

    Tt = torch.from_numpy(T)
    secant = problem(lm_jacobian="secant", lm_fd_step=h).term_blocks(Tt)["photometric"]
    p = problem()
    eye = torch.eye(6, dtype=F64)
    cols = [(p.term_blocks(se3_exp(h * eye[j]) @ Tt, jacobian=False)["photometric"].r
             - p.term_blocks(se3_exp(-h * eye[j]) @ Tt, jacobian=False)["photometric"].r) / (2 * h) for j in range(6)]
    ref = torch.stack(cols, -1)  # [N, 3, 6]
    ok = secant.valid
    torch.testing.assert_close(secant.J[ok], ref[ok], rtol=1e-6, atol=1e-8)
    pixels = problem(lm_jacobian="central-differences", lm_fd_step=h).term_blocks(Tt)["photometric"]
    assert float((pixels.J[ok] - secant.J[ok]).abs().max()) > 0.05 * float(secant.J[ok].abs().max())


def _offsets(poses: list[torch.Tensor], h: float, window: int = 16) -> set[tuple[int, float]]:
    """The ``(j, sign)`` of every recorded pose that lies exactly ``exp(+-h e_j)`` (left) from
    one of the ``window`` poses recorded before it (a render of a central difference over ``h``)."""
    P = np.stack([p.numpy() for p in poses])  # [N, 4, 4]
    if len(P) < 2:
        return set()
    inv = np.linalg.inv(P)
    steps = {(j, sign): se3_exp_np(sign * h * np.eye(6)[j]) for j in range(6) for sign in (-1.0, 1.0)}
    hits = set()
    for lag in range(1, min(window, len(P) - 1) + 1):
        D = P[lag:] @ inv[:-lag]  # [N - lag, 4, 4]: each pose against the one lag before it
        for key, E in steps.items():
            if key not in hits and (np.abs(D - E).max(axis=(1, 2)) < 1e-9).any():
                hits.add(key)
    return hits


@pytest.fixture(scope="module")
def scheduled(wall):
    """``planar`` with ``lm_fd_schedule=0.004,0.001`` on the wall, with two spies that call
    through: every pose the planar patches are rendered at, and every refinement stage's
    step, start and returned pose and the renders it made, in order."""
    import nerfels.methods.refine as refine_mod

    renders, stages = [], []
    real_predict, real_refine = PlanarPatches.predict, refine_mod.JointRefinement.refine

    def spy_predict(self, T):
        renders.append(T.detach().clone())
        return real_predict(self, T)

    def spy_refine(self, st, *args, **kw):
        first = len(renders)
        r = real_refine(self, st, *args, **kw)
        stages.append((self.joint.lm_fd_step, st.pnp.T_query_ref.copy(), r.T_query_ref.copy(), renders[first:]))
        return r

    matcher = GivenMatcher(WallMatches(wall, n=30, noise_px=3.0))
    opts = {"preset": "noise", "reprojection": "false", "ransac_px": 12, "accept_max_ambiguity": 1.0,
            "lm_fd_schedule": "0.004,0.001"}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(PlanarPatches, "predict", spy_predict)
        mp.setattr(refine_mod.JointRefinement, "refine", spy_refine)
        res = get_method("planar", MethodContext(features="gt", options=opts, matcher=matcher)).estimate(
            wall.ref, wall.query)
    assert res.status == "ok"
    return res, stages


def test_each_schedule_stage_differences_over_its_step_and_the_solve_takes_its_own(scheduled):
    """Each secant stage renders the patches at ``exp(+-h e_j) T`` for every ``j`` and sign at
    its own step ``h`` (its Jacobian a difference over ``h``) and at no other stage's; the
    solve after them takes the config's own Jacobian (``auto``: no difference at either)."""
    _, stages = scheduled
    assert [s[0] for s in stages] == [0.004, 0.001, 1e-6]
    every = {(j, sign) for j in range(6) for sign in (-1.0, 1.0)}
    for k, h in enumerate((0.004, 0.001)):
        assert _offsets(stages[k][3], h) == every, (h, _offsets(stages[k][3], h))
        assert not _offsets(stages[k][3], 0.005 - h)  # the other stage's step
    assert stages[2][3] and not _offsets(stages[2][3], 0.004) and not _offsets(stages[2][3], 0.001)


def test_each_stage_starts_where_the_last_ended(scheduled):
    """Warm starts chain: stage k + 1 (and then the solve) starts at stage k's returned pose,
    bit for bit; the first at PnP's pose; the method returns the solve's pose."""
    res, stages = scheduled
    np.testing.assert_array_equal(stages[0][1], res.T_query_ref_init)
    for (_, _, end, _), (_, start, _, _) in zip(stages, stages[1:]):
        np.testing.assert_array_equal(start, end)
    assert all(np.abs(s[2] - s[1]).max() > 0 for s in stages[:2])  # each secant stage moved the pose
    np.testing.assert_array_equal(res.T_query_ref, stages[-1][2])
