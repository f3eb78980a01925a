"""``JointConfig.lm_accept="smoothed"`` (docs/results.md §3.50): a secant LM that accepts its
steps on the cost averaged over the secant's own stencil, the 12 poses ``exp(+-h e_j) T``.

A synthetic photometric term, in the coordinates ``q = (omega, c)`` of a pose (``omega`` its
rotation vector, ``c = -R^T t`` its camera centre): a smooth bowl, residuals ``s_i (q_i -
q*_i)``, plus a fine ripple, one residual ``alpha sin(theta / 2)``, ``theta = k w . q + phi``,
so the cost carries ``alpha^2 sin^2(theta / 2) = alpha^2 (1 - cos theta) / 2``.  Near the
identity rotation the left stencil moves ``q`` by exactly ``+-h e_j`` (a left rotation keeps
the centre; a left translation moves it by ``-R^T v``), so with every ``w_j = +-1`` and ``k h
= pi / 2 + 2 pi m`` the ripple averages out of the stencil's mean exactly (``cos theta cos k h
= 0``): the smoothed cost is the bowl plus a constant, and its minimum is ``q*`` in closed
form (``omega = 0``, ``c = c*``).

The problem is scale-free (only ``d / h``, the ripple's period over ``d`` and its depth
``alpha^2`` over the bowl's fall matter).  Here ``h = 4 mm`` (the §3.46 stage's), the start
``d = 4e-8`` from the minimum along the centre's x, the ripple's period ``4e-10``, its depth
1000x the bowl's fall from the start; ``w = (1, ..., 1)``, so the ripple holds one direction
and the bowl alone the other five.  Any slope taken over ``h`` still sees ``alpha^2 / 2h`` of
the ripple: the secant's direction is noisy by ``(alpha^2 / d^2) (d / h) / 2`` of the bowl's
slope at the start (0.5% here), so the smoothed LM ends near, not exactly at, ``q*``.  The
exact LM keeps a step only where the ripple's phase happens to be low; from some phases it
stops at the start."""""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.se3 import se3_exp
from nerfels.geometry.so3 import so3_log
from nerfels.solve.joint import JointConfig, JointOptimizer
from nerfels.solve.patches import PatchPrediction

W, H = 160, 120
CAM = PinholeCamera(fx=150.0, fy=140.0, cx=79.5, cy=60.5, width=W, height=H)
STEP = 0.004  # the secant's h (rad / m)
KH = math.pi / 2 + 2 * math.pi * 10_000_000  # k h: the ripple leaves the stencil's mean
K = KH / STEP
STIFF = np.ones(6)  # the bowl: isotropic
W_RIPPLE = np.ones(6)  # the ripple's phase moves by k h at each of the 12 stencil poses
C_STAR = np.array([4e-8, 0.0, 0.0])  # the bowl's (and the smoothed cost's) minimum: omega 0, centre c*
ALPHA = math.sqrt(1000.0) * float(np.linalg.norm(C_STAR))  # the ripple's depth alpha^2: 1000x the bowl's fall
PHASES = np.linspace(0.0, 2 * math.pi, 8, endpoint=False)


def _q(T: torch.Tensor) -> torch.Tensor:
    """``[6]`` ``(omega, c)`` of ``T_query_ref``."""
    R, t = T[:3, :3], T[:3, 3]
    return torch.cat([so3_log(R), -R.T @ t])


class BowlRipple:
    """Fixed query pixels (observed colours 0: the residual is the colour); six bowl residuals
    and one ripple residual in the first channels of seven samples, zeros elsewhere."""

    name = "bowl-ripple"
    patch_shape = (2, 2)
    n_patches = 2

    def __init__(self, alpha: float = ALPHA, phase: float = 0.0):
        self.alpha, self.phase = alpha, phase
        self.uv = torch.full((2, 4, 2), 40.0, dtype=torch.float64)
        self.q_star = torch.from_numpy(np.concatenate([np.zeros(3), C_STAR]))

    def predict(self, T: torch.Tensor) -> PatchPrediction:
        q = _q(T)
        theta = K * (torch.from_numpy(W_RIPPLE) @ q) + self.phase
        colour = torch.zeros(8, 3, dtype=torch.float64)
        colour[:6, 0] = torch.from_numpy(STIFF) * (q - self.q_star)
        colour[6, 0] = self.alpha * torch.sin(theta / 2)
        return PatchPrediction(self.uv, colour.reshape(2, 4, 3), torch.ones(2, 4, dtype=torch.bool))

    def config(self) -> dict:
        return {"name": self.name}


def _problem(T0, model=None, **kw):
    model = model or BowlRipple()
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-1, 1, (8, 2)), rng.uniform(2, 4, 8)]
    xy = CAM.project(torch.from_numpy(X))[0].numpy()
    cfg = JointConfig.preset("noise", reprojection=False, robust_photo="none", lm_jacobian="secant",
                             lm_fd_step=STEP, lm_cost_tol=0.0, **kw)
    return JointOptimizer(T0, X, xy, CAM, torch.zeros(3, H, W, dtype=torch.float64), model, cfg, sigma_px=0.5)


def _start() -> np.ndarray:
    return np.eye(4)  # q = 0: d = 4e-8 from the minimum


def _T_star() -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = -C_STAR  # R = I: t = -c
    return T


def _stencil_mean(problem: JointOptimizer, T: np.ndarray, h: float = STEP) -> float:
    """The mean of ``problem.evaluate`` over ``exp(+h e_j) T``, ``exp(-h e_j) T``, computed directly."""
    Tt, eye = torch.from_numpy(T), torch.eye(6, dtype=torch.float64)
    with torch.no_grad():
        vals = [float(problem.evaluate(se3_exp(s * h * eye[j]) @ Tt).total) for j in range(6) for s in (1.0, -1.0)]
    return sum(vals) / len(vals)


def _centre_distance(T: np.ndarray) -> float:
    return float(np.linalg.norm(_q(torch.from_numpy(T))[3:].numpy() - C_STAR))


@pytest.fixture(scope="module")
def runs():
    """Each acceptance from the same start, one run per ripple phase."""
    return {accept: [_problem(_start(), BowlRipple(phase=ph), lm_accept=accept).result() for ph in PHASES]
            for accept in ("exact", "smoothed")}


def test_the_smoothed_cost_is_the_bowl_and_its_minimum_is_closed_form():
    """The premise: the stencil's mean has no ripple (the bowl plus a constant), the exact cost does."""
    p = _problem(_start())
    flat = _problem(_start(), BowlRipple(alpha=0.0))
    rng = np.random.default_rng(1)
    for _ in range(5):
        T = _T_star()
        T[:3, 3] += rng.normal(0, 3 * C_STAR[0], 3)
        diff = _stencil_mean(p, T) - _stencil_mean(flat, T)
        # the ripple's mean over the stencil is alpha^2 / 2 (weighted as the cost weighs it), whatever T
        w = p.term_blocks(torch.from_numpy(T), jacobian=False)["photometric"].weight
        assert diff == pytest.approx(w * ALPHA**2 / 2, rel=1e-6)
    # the exact cost ripples by alpha^2 across half the ripple's period along w
    T1, T2 = _T_star(), _T_star()
    T2[:3, 3] -= math.pi / K * W_RIPPLE[3:] / 3
    with torch.no_grad():
        e1, e2 = (float(p.evaluate(torch.from_numpy(T)).total) for T in (T1, T2))
    assert abs(e1 - e2) > 0.1 * w * ALPHA**2


def test_exact_acceptance_stops_in_a_dip_and_smoothed_acceptance_reaches_the_smoothed_minimum(runs):
    d0 = _centre_distance(_start())
    exact = np.array([_centre_distance(r.T_query_ref) for r in runs["exact"]]) / d0
    smooth = np.array([_centre_distance(r.T_query_ref) for r in runs["smoothed"]]) / d0
    assert all(r.status == "ok" for rs in runs.values() for r in rs)
    # exact acceptance: most steps rejected; from some phases it stops at the start
    assert sum(r.info["rejected"] for r in runs["exact"]) > 0.5 * sum(r.iterations for r in runs["exact"])
    assert all(r.info["lm_accept"] == "exact" for r in runs["exact"])
    assert all("smoothed_initial" not in r.info and "smoothed" not in r.history for r in runs["exact"])
    assert (exact > 0.5).sum() >= 1, exact
    # smoothed acceptance: within 1% of the way of the closed-form minimum from every phase, nearer than exact
    assert smooth.max() < 0.01, smooth
    assert (smooth <= exact).all() and np.median(exact) > 3 * np.median(smooth), (exact, smooth)
    for r in runs["smoothed"]:
        assert float(torch.linalg.norm(_q(torch.from_numpy(r.T_query_ref))[:3])) < 0.01 * C_STAR[0]
        assert r.info["lm_accept"] == "smoothed"
        # every accepted step lowered the smoothed cost; the history is the cost LM saw
        s = r.history["smoothed"]
        assert (np.diff(s) <= 0).all() and s[-1] < s[0]
        assert r.info["smoothed_initial"] == s[0] and r.info["smoothed_final"] == s[-1]


def test_the_smoothed_cost_reported_is_the_stencil_mean_computed_directly(runs):
    for ph, r in zip(PHASES[:2], runs["smoothed"][:2]):
        p = _problem(_start(), BowlRipple(phase=ph))  # the same objective (the noise scale measured at the start)
        assert r.info["smoothed_initial"] == _stencil_mean(p, _start())
        assert r.info["smoothed_final"] == _stencil_mean(p, r.T_query_ref)
        # the end's smoothed cost is the closed-form minimum's, to rounding
        assert r.info["smoothed_final"] == pytest.approx(_stencil_mean(p, _T_star()), rel=1e-12, abs=0)


def test_the_smoothed_path_takes_the_exact_secants_step():
    """At one pose the blocks (the step's normal equations) are the exact secant's, bit for bit;
    only the cost differs: the stencil's mean against the pose's own."""
    T = torch.from_numpy(_start())
    a, b = _problem(_start()), _problem(_start(), lm_accept="smoothed")
    terms_a, blocks_a = a._terms(T, jacobian=True)
    terms_b, blocks_b, mean = b._smoothed_terms(T)
    for x, y in zip(blocks_a, blocks_b, strict=True):
        assert torch.equal(x.r, y.r) and torch.equal(x.J, y.J) and x.weight == y.weight
    assert float(terms_a.total) == float(terms_b.total)
    assert mean == _stencil_mean(a, _start()) and mean != float(terms_a.total)
    ev = b.objective(0, last=False, jacobian=False)  # a trial: the Jacobian comes with it
    assert ev.has_jacobian and float(ev.cost) == mean and all(bl.J is not None for bl in ev.blocks)
    ev_a = a.objective(0, last=False, jacobian=False)
    assert not ev_a.has_jacobian and float(ev_a.cost) == float(terms_a.total)


def test_exact_is_the_default_and_bad_values_name_the_option():
    assert JointConfig().lm_accept == "exact" and JointConfig.preset("noise").lm_accept == "exact"
    with pytest.raises(ConfigError, match="lm_accept") as e:
        JointConfig.preset("noise", lm_accept="smooth")
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="lm_accept=smoothed .*lm_jacobian=secant or lm_fd_schedule") as e:
        JointConfig.preset("noise", lm_accept="smoothed")
    assert "\n" not in str(e.value)
    JointConfig.preset("noise", lm_accept="smoothed", lm_fd_schedule=(0.004,))  # a schedule is a secant
    # without a secant in the solve (only in the stages) the solve keeps the exact cost
    p = JointOptimizer(_start(), np.zeros((0, 3)), np.zeros((0, 2)), CAM, torch.zeros(3, H, W, dtype=torch.float64),
                       BowlRipple(), JointConfig.preset("noise", reprojection=False, lm_accept="smoothed",
                                                        lm_fd_schedule=(0.004,)), sigma_px=0.5)
    assert not p._smoothed
    r = p.result()
    assert "lm_accept" not in r.info and "smoothed" not in r.history


def test_a_real_patch_model_on_the_exact_wall_records_the_smoothed_cost_of_each_stage():
    """``planar`` on the synthetic room's exact wall, photometric only, from PnP's noisy start,
    with a 4 mm secant stage and the solve a 1 mm secant, both accepting on the smoothed cost:
    each stage records it, lowers it, and the run ends nearer the truth than it started."""
    from nerfels.geometry.numpy_ops import pose_errors_np
    from nerfels.methods import MethodContext, get_method
    from nerfels.methods.stages import GivenMatcher

    from tests.methods.test_refine_methods import WallMatches
    from tests.solve.conftest import make_wall_pair

    wall = make_wall_pair()
    matcher = GivenMatcher(WallMatches(wall, n=30, noise_px=3.0))
    opts = {"preset": "noise", "reprojection": "false", "ransac_px": 12, "accept_max_ambiguity": 1.0, "iters": 12,
            "lm_fd_schedule": "0.004", "lm_jacobian": "secant", "lm_fd_step": "0.001", "lm_accept": "smoothed"}
    sm = get_method("planar", MethodContext(features="gt", options=opts, matcher=matcher)).estimate(wall.ref, wall.query)
    assert sm.status == "ok"
    (stage,) = sm.extras["warm_starts"]
    assert stage["lm_accept"] == "smoothed" and stage["smoothed_final"] < stage["smoothed_initial"]
    solve = sm.extras["refine"]
    assert solve["lm_accept"] == "smoothed" and solve["smoothed_final"] <= solve["smoothed_initial"]
    assert sm.extras["joint_config"]["lm_accept"] == "smoothed"
    t0, r0 = pose_errors_np(sm.T_query_ref_init, wall.T_gt)
    t1, r1 = pose_errors_np(sm.T_query_ref, wall.T_gt)
    assert t0 > 5e-3 and t1 < t0 / 3 and r1 < r0 / 3, (t0, t1, r0, r1)


def test_the_best_iterate_is_the_lowest_smoothed_cost_not_the_lowest_exact_one():
    """Session 15's plant: the best iterate chosen on the exact cost under ``lm_accept=smoothed``
    passed every test (each returned the final pose).  With ``returned=best`` the pose returned
    is the one of least stencil-mean cost; on the ripple the exact cost's least is elsewhere
    along the same path (checked, so the test can tell the two apart)."""
    told_apart = 0
    for ph in PHASES:
        r = _problem(_start(), BowlRipple(phase=ph), lm_accept="smoothed", returned="best").result()
        s, exact = np.asarray(r.history["smoothed"]), np.asarray(r.history["total"])
        assert r.status == "ok" and r.best_step == int(np.argmin(s)), (ph, r.best_step, s)
        assert r.returned_step == r.best_step
        told_apart += int(np.argmin(exact)) != int(np.argmin(s))
    assert told_apart >= 2, told_apart


def test_an_accepted_trial_gives_the_next_step_its_jacobian_with_no_new_evaluation():
    """Session 15's plant: an accepted trial's stencil Jacobian thrown away (so each accepted
    step rendered the 12-pose stencil twice) changed no pose and passed every test.  Counted:
    under ``smoothed`` only the first evaluation asks for a Jacobian, every later one is a
    trial whose renders give it; under ``exact`` each accepted step asks for one anew."""
    asked = {}
    for accept in ("smoothed", "exact"):
        p = _problem(_start(), BowlRipple(phase=PHASES[1]), lm_accept=accept)
        calls, objective = [], p.objective

        def spy(k, *, last, jacobian, _calls=calls, _objective=objective):
            _calls.append(jacobian)
            return _objective(k, last=last, jacobian=jacobian)

        p.objective = spy
        r = p.result()
        accepted = r.iterations - r.info["rejected"]
        assert accepted >= 2, (accept, r.iterations, r.info["rejected"])
        asked[accept] = (sum(calls), accepted)
    assert asked["smoothed"][0] == 1, asked
    # exact: the first, and one after each accepted step but the last (the run's last
    # evaluation needs none): the spy sees a Jacobian asked anew
    assert asked["exact"][0] >= 2, asked
