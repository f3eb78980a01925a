"""Properties of the Levenberg-Marquardt pieces (nerfels.solve.lm, nerfels.solve.optim)
that a test on an identity Hessian, a square camera or a unit-scale problem cannot see:

- the damped step against numpy on a Hessian with a diagonal spread over six orders of
  magnitude, and Marquardt's invariance to rescaling the variables (Levenberg's
  ``H + mu I`` is not invariant);
- the whole LM run invariant to scaling the residuals: the same iterations, the same
  steps, the same stop reason (a relative cost tolerance; an absolute one is not);
- the robust kernels and a block's cost and normal equations against numpy by hand;
- the reprojection Jacobian with ``fx != fy`` and an off-centre principal point.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.se3 import se3_exp, transform_points
from nerfels.solve.joint import JointConfig, refine_pose, robust_loss
from nerfels.solve.lm import ResidualBlock, damped_step, normal_equations, reprojection_jacobian, robust_weight
from nerfels.solve.optim import LevenbergMarquardt

F64 = torch.float64
# a camera whose axes differ: a swapped fx/fy or cx/cy changes every projection
CAM = PinholeCamera(fx=310.0, fy=236.0, cx=171.3, cy=104.6, width=320, height=240)


def _spd(n: int, seed: int) -> np.ndarray:
    """A symmetric positive-definite ``[n, n]`` with diagonal entries from ~1e-2 to ~1e4."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3 * n, n)) * np.logspace(-1, 2, n)
    return A.T @ A


@pytest.mark.parametrize("mu", [1e-4, 1e-1, 1.0, 30.0])
def test_damped_step_is_marquardts_on_a_non_identity_diagonal(mu):
    H = _spd(6, 0)
    assert H.diagonal().max() / H.diagonal().min() > 1e4
    g = np.random.default_rng(1).normal(size=6) * 10
    delta = damped_step(torch.from_numpy(H), torch.from_numpy(g), mu).numpy()
    expected = -np.linalg.solve(H + mu * np.diag(H.diagonal()), g)
    np.testing.assert_allclose(delta, expected, rtol=1e-9, atol=1e-14)
    levenberg = -np.linalg.solve(H + mu * np.eye(6), g)
    if mu >= 0.1:  # the two differ here
        assert not np.allclose(delta, levenberg, rtol=1e-2)


def test_damped_step_is_invariant_to_rescaling_the_variables():
    """x = D y: the problem in y has H' = D H D, g' = D g, and Marquardt's step in y is
    D^-1 times the step in x (radians and metres are damped alike)."""
    H, g = _spd(6, 2), np.random.default_rng(3).normal(size=6)
    D = np.diag(np.logspace(-1, 1, 6))
    for mu in (1e-3, 0.5, 20.0):
        dx = damped_step(torch.from_numpy(H), torch.from_numpy(g), mu).numpy()
        dy = damped_step(torch.from_numpy(D @ H @ D), torch.from_numpy(D @ g), mu).numpy()
        np.testing.assert_allclose(D @ dy, dx, rtol=1e-8, atol=1e-14)
    # very large damping: a gradient step scaled by the diagonal
    dx = damped_step(torch.from_numpy(H), torch.from_numpy(g), 1e9).numpy()
    np.testing.assert_allclose(dx, -g / (1e9 * H.diagonal()), rtol=1e-4)


def test_lm_step_norm_and_damping_on_a_non_identity_hessian():
    H, g = _spd(6, 4), np.random.default_rng(5).normal(size=6)
    lm = LevenbergMarquardt(damping=0.3)
    seen = []
    info = lm.step(torch.from_numpy(H), torch.from_numpy(g), 1.0, lambda d: seen.append(d.numpy()) or 0.5)
    expected = -np.linalg.solve(H + 0.3 * np.diag(H.diagonal()), g)
    np.testing.assert_allclose(seen[0], expected, rtol=1e-9)
    assert info.step_norm == pytest.approx(np.linalg.norm(expected), rel=1e-9)
    assert info.accepted and info.damping == 0.3 and lm.mu == pytest.approx(0.03)


def _exp_fit():
    """Residuals ``a exp(b t_i) - y_i`` of noisy data: the minimum cost is not 0."""
    t = np.linspace(0, 2, 12)
    y = 2.0 * np.exp(-0.7 * t) + np.random.default_rng(0).normal(0, 0.05, 12)

    def residual(x):
        return x[0] * torch.exp(x[1] * torch.from_numpy(t)) - torch.from_numpy(y)

    def jac(x):
        e = torch.exp(x[1] * torch.from_numpy(t))
        return torch.stack([e, x[0] * torch.from_numpy(t) * e], -1)

    return residual, jac


def _run_lm(scale: float, cost_tol: float, step_tol: float = 0.0):
    residual, jac = _exp_fit()
    x = torch.tensor([0.5, 0.3], dtype=F64)
    lm = LevenbergMarquardt(damping=1e-2, step_tol=step_tol, cost_tol=cost_tol)
    cost = float((scale * residual(x)).pow(2).sum())
    infos = []
    while not lm.done and len(infos) < 500:
        r, J = scale * residual(x), scale * jac(x)
        kept = []

        def trial(delta):
            kept[:] = [x + delta]
            return float((scale * residual(kept[0])).pow(2).sum())

        info = lm.step(J.T @ J, J.T @ r, cost, trial)
        infos.append(info)
        if info.accepted:
            x = kept[0]
            cost = float((scale * residual(x)).pow(2).sum())
    return x, cost, infos, lm.converged


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_lm_stops_at_the_same_iteration_when_the_residuals_are_scaled(scale):
    x1, c1, i1, why1 = _run_lm(1.0, cost_tol=1e-6)
    xs, cs, is_, whys = _run_lm(scale, cost_tol=1e-6)
    assert why1 == whys == "cost decrease below lm_cost_tol"
    assert len(i1) == len(is_) and 4 <= len(i1) < 100
    assert [a.accepted for a in i1] == [b.accepted for b in is_]
    assert [a.damping for a in i1] == pytest.approx([b.damping for b in is_], rel=1e-12)
    assert [a.step_norm for a in i1] == pytest.approx([b.step_norm for b in is_], rel=1e-6)
    torch.testing.assert_close(xs, x1, rtol=1e-9, atol=1e-12)
    assert cs == pytest.approx(scale**2 * c1, rel=1e-9)


def _scaled_camera(s: float) -> PinholeCamera:
    return PinholeCamera(CAM.fx * s, CAM.fy * s, CAM.cx * s, CAM.cy * s, CAM.width, CAM.height)


def _reprojection_problem(seed: int, noise: float = 1.0):
    rng = np.random.default_rng(seed)
    X = np.c_[rng.uniform(-1.2, 1.2, (40, 2)), rng.uniform(2.0, 4.0, 40)]
    T = se3_exp(torch.tensor([0.05, -0.1, 0.03, 0.2, -0.05, 0.1], dtype=F64)).numpy()
    uv, _ = CAM.project(transform_points(torch.from_numpy(T), torch.from_numpy(X)))
    xq = uv.numpy() + rng.normal(0, noise, (40, 2))
    T0 = se3_exp(torch.tensor([0.02, 0.03, -0.02, -0.05, 0.04, 0.06], dtype=F64)).numpy() @ T
    return T0, X, xq


@pytest.mark.parametrize("robust", ["none", "cauchy"])
def test_joint_lm_is_invariant_to_scaling_the_pixels(robust):
    """The same reprojection problem in pixels s times larger (fx, fy, cx, cy and the
    keypoints times s, the kernel's scale too): the residuals scale by s, the cost by
    s^2, and LM takes the same steps to the same pose, stopping for the same reason at
    the same iteration.  Catches a Levenberg damping (H + mu I is not scale-free) and
    an absolute cost tolerance."""
    T0, X, xq = _reprojection_problem(0)
    base = JointConfig(solver="lm", lambda_photo=0.0, iters=60, lm_cost_tol=1e-7, lm_step_tol=0.0, robust=robust,
                       robust_scale_px=2.0)
    ref = refine_pose(T0, X, xq, CAM, None, None, base)
    assert ref.info["converged"] == "cost decrease below lm_cost_tol" and ref.iterations >= 3
    for s in (1e-3, 1e3):
        res = refine_pose(T0, X, s * xq, _scaled_camera(s), None, None, base.replace(robust_scale_px=2.0 * s))
        assert res.info["converged"] == ref.info["converged"] and res.iterations == ref.iterations, s
        np.testing.assert_array_equal(res.history["accepted"], ref.history["accepted"])
        np.testing.assert_allclose(res.history["total"], s**2 * ref.history["total"], rtol=1e-7)
        np.testing.assert_allclose(res.T_query_ref, ref.T_query_ref, atol=1e-9)


def test_robust_kernels_by_hand():
    """rho(r^2) written out: huber r^2 below s, 2 s r - s^2 above; cauchy s^2 log(1 + r^2 / s^2)."""
    r = np.array([0.0, 0.5, 1.9, 2.0, 2.1, 5.0, 40.0])
    s = 2.0
    r2 = torch.from_numpy(r**2)
    huber = np.where(r <= s, r**2, 2 * s * r - s * s)
    cauchy = s * s * np.log1p(r**2 / s**2)
    np.testing.assert_allclose(robust_loss(r2, "none", s).numpy(), r**2, rtol=1e-15)
    np.testing.assert_allclose(robust_loss(r2, "huber", s).numpy(), huber, rtol=1e-14)
    np.testing.assert_allclose(robust_loss(r2, "cauchy", s).numpy(), cauchy, rtol=1e-14)
    np.testing.assert_allclose(robust_weight(r2, "huber", s).numpy(), np.where(r <= s, 1.0, s / np.maximum(r, s)),
                               rtol=1e-14)
    np.testing.assert_allclose(robust_weight(r2, "cauchy", s).numpy(), 1 / (1 + r**2 / s**2), rtol=1e-14)
    # the scale matters: the same residuals under a kernel twice as wide
    assert robust_loss(r2, "cauchy", 4.0)[-1] > 3 * robust_loss(r2, "cauchy", 2.0)[-1]


@pytest.mark.parametrize("kind", ["none", "huber", "cauchy"])
def test_block_cost_and_normal_equations_by_hand(kind):
    rng = np.random.default_rng(7)
    N, d = 30, 3
    r = rng.normal(0, 2.0, (N, d))
    J = rng.normal(size=(N, d, 6)) * np.logspace(-1, 1, 6)
    valid = rng.random(N) > 0.2
    weight, scale = 0.37, 1.5
    block = ResidualBlock(torch.from_numpy(r), torch.from_numpy(valid), weight, kind, scale, torch.from_numpy(J))
    n2 = (r**2).sum(-1)
    rho = {"none": n2, "huber": np.where(n2 <= scale**2, n2, 2 * scale * np.sqrt(n2) - scale**2),
           "cauchy": scale**2 * np.log1p(n2 / scale**2)}[kind]
    w = {"none": np.ones(N), "huber": np.where(n2 <= scale**2, 1.0, scale / np.sqrt(n2)),
         "cauchy": 1 / (1 + n2 / scale**2)}[kind]
    assert float(block.cost()) == pytest.approx(weight * rho[valid].sum(), rel=1e-12)
    H, g = block.normal_equations()
    Jv, rv, wv = J[valid], r[valid], weight * w[valid]
    H_np = sum(wi * Ji.T @ Ji for wi, Ji in zip(wv, Jv))
    g_np = sum(wi * Ji.T @ ri for wi, Ji, ri in zip(wv, Jv, rv))
    np.testing.assert_allclose(H.numpy(), H_np, rtol=1e-11)
    np.testing.assert_allclose(g.numpy(), g_np, rtol=1e-11)
    # g is half the gradient of the cost (IRLS, module docstring of solve.lm)
    xi = torch.zeros(6, dtype=F64, requires_grad=True)
    moved = ResidualBlock(torch.from_numpy(r) + torch.from_numpy(J) @ xi, torch.from_numpy(valid), weight, kind, scale)
    (grad,) = torch.autograd.grad(moved.cost(), xi)
    np.testing.assert_allclose(grad.numpy() / 2, g_np, rtol=1e-10)
    # two blocks add
    H2, g2 = normal_equations([block, block])
    np.testing.assert_allclose(H2.numpy(), 2 * H_np, rtol=1e-11)
    np.testing.assert_allclose(g2.numpy(), 2 * g_np, rtol=1e-11)


def test_reprojection_jacobian_with_distinct_focal_lengths():
    """fx != fy, cx != cy, a non-identity pose: against numpy's projection differentiated
    by central differences along exp(h e_j) T."""
    T0, X, _ = _reprojection_problem(1)
    T = torch.from_numpy(T0)
    uv, J = reprojection_jacobian(T, torch.from_numpy(X), CAM)

    def project_np(Tm):
        p = X @ Tm[:3, :3].T + Tm[:3, 3]
        return np.stack([CAM.fx * p[:, 0] / p[:, 2] + CAM.cx, CAM.fy * p[:, 1] / p[:, 2] + CAM.cy], -1)

    np.testing.assert_allclose(uv.numpy(), project_np(T0), rtol=0, atol=1e-10)
    h = 1e-6
    eye = np.eye(6)
    fd = np.stack([(project_np(se3_exp(torch.from_numpy(h * eye[j])).numpy() @ T0)
                    - project_np(se3_exp(torch.from_numpy(-h * eye[j])).numpy() @ T0)) / (2 * h) for j in range(6)], -1)
    np.testing.assert_allclose(J.numpy(), fd, rtol=1e-6, atol=1e-4)
    # the u rows scale with fx, the v rows with fy
    assert math.isclose(float(J[:, 0, 3].abs().mean() / J[:, 1, 4].abs().mean()), CAM.fx / CAM.fy, rel_tol=0.2)


def test_bilinear_derivative_on_the_last_row_and_column_by_hand():
    """On ``u = W - 1`` (or ``v = H - 1``) the cell is the last one, ``[W - 2, W - 1]``, so
    d/du is the one-sided difference of the two last columns; past the border it is 0.
    A non-square image (W != H) so that the two axes cannot be confused."""
    from nerfels.solve.lm import bilinear_derivative

    rng = np.random.default_rng(3)
    H_, W_ = 7, 11
    img = rng.uniform(0, 1, (3, H_, W_))
    I = torch.from_numpy(img)
    uv = torch.tensor([[W_ - 1, 2.3], [4.6, H_ - 1], [W_ - 1, H_ - 1], [0.0, 0.0], [W_ - 0.5, 3.2], [5.2, -0.3]],
                      dtype=F64)
    du, dv = bilinear_derivative(I, uv)

    def by_hand(u, v):
        u0, v0 = min(int(np.floor(u)), W_ - 2), min(int(np.floor(v)), H_ - 2)
        fu, fv = u - u0, v - v0
        d_u = (1 - fv) * (img[:, v0, u0 + 1] - img[:, v0, u0]) + fv * (img[:, v0 + 1, u0 + 1] - img[:, v0 + 1, u0])
        d_v = (1 - fu) * (img[:, v0 + 1, u0] - img[:, v0, u0]) + fu * (img[:, v0 + 1, u0 + 1] - img[:, v0, u0 + 1])
        return d_u, d_v

    for k in range(4):
        want_u, want_v = by_hand(*uv[k].tolist())
        np.testing.assert_allclose(du[k].numpy(), want_u, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(dv[k].numpy(), want_v, rtol=1e-12, atol=1e-15)
    assert float(du[4].abs().max()) == 0.0 and float(dv[4].abs().max()) > 0  # past the right border in u only
    assert float(dv[5].abs().max()) == 0.0 and float(du[5].abs().max()) > 0  # above the top border in v only
