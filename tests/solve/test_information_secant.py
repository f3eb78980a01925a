"""``nerfels.solve.information.pose_information(..., fd_step=h)``: the figures with every
Jacobian a secant over ``+-h``, beside the exact ones.

A synthetic photometric term whose colours are a linear function of the pose's twist
``xi`` (about a pose ``T0``) plus a small, fine sinusoid in it, ``c = A xi + b + a sin(k
W xi + phi)`` (``W`` integer, the ripple's period ``2 pi / k`` = 1 mm / 1 mrad): its exact
derivative at ``T0`` is ``A + a k cos(phi) W``, dominated by the ripple (``a k`` ~ 60 against
``A`` ~ 1); over a step ``h`` of whole periods the central difference of the sinusoid
vanishes (``sin(k W h) = 0``), so the secant Jacobian is ``A`` and the secant Hessian,
shift, fisher and sigmas are the smooth part's closed forms.  At a tiny step the secant
figures are the exact ones (float64; tolerance: the central difference's truncation
``(k h)^2 / 6`` and rounding ``eps / h``).  The same on the exact textured plane of
tests/solve/test_information.py with planar patches, and for the keypoint term, which is
smooth: its secant over 1 mm is its derivative to ``O(h^2)``; the Nerfels' secant at a
tiny step is their reverse-mode derivative.  Where the pixels move with the pose
(planar), the secant is the central difference of the block's own residuals, the query
image's samples included, which LM's secant (the pixels differenced, the query's local
gradient) is not."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.se3 import se3_exp, se3_inverse, se3_log
from nerfels.solve.information import pose_information
from nerfels.solve.joint import JointConfig, JointOptimizer
from nerfels.solve.patches import PatchPrediction

from tests.solve.test_information import _planar_problem, _points, _T_true

W, H = 160, 120
CAM = PinholeCamera(fx=150.0, fy=140.0, cx=79.5, cy=60.5, width=W, height=H)
P, S = 3, 4  # patches, samples a patch
PERIOD = 1e-3  # the ripple's period in rad / m of the twist
K = 2 * math.pi / PERIOD
AMP, PHASE = 0.01, 0.7


class RippleModel:
    """Fixed query pixels; colours ``A xi + b + a sin(k W xi + phi)``, ``xi = log(T T0^-1)``."""

    name = "ripple"
    patch_shape = (2, 2)
    n_patches = P

    def __init__(self, T0: torch.Tensor, amp: float = AMP, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.T0_inv = se3_inverse(T0)
        self.A = torch.from_numpy(rng.normal(size=(P, S, 3, 6)))
        self.b = torch.from_numpy(rng.normal(0, 0.1, size=(P, S, 3)))
        self.Wr = torch.from_numpy(rng.integers(-1, 3, size=(P, S, 3, 6)).astype(np.float64))
        self.amp = amp
        self.uv = torch.from_numpy(rng.uniform([20, 20], [W - 20, H - 20], size=(P, S, 2)))

    def predict(self, T: torch.Tensor) -> PatchPrediction:
        xi = se3_log(T @ self.T0_inv)
        colour = self.A @ xi + self.b + self.amp * torch.sin(K * (self.Wr @ xi) + PHASE)
        return PatchPrediction(self.uv, colour, torch.ones(P, S, dtype=torch.bool))

    def config(self) -> dict:
        return {"name": self.name}


def _ripple_problem(amp: float = AMP):
    T0 = _T_true()
    model = RippleModel(T0, amp)
    X, xy = _points(30, 5)
    query = torch.zeros(3, H, W, dtype=torch.float64)  # observed colours 0: the residual is the colour
    cfg = JointConfig.preset("noise", robust_photo="none", lm_jacobian="forward-ad")
    return JointOptimizer(T0, X, xy, CAM, query, model, cfg, sigma_px=0.5), model, T0


def _closed_form(problem, model, J: np.ndarray):  # J [P, S, 3, 6]: the Jacobian at T0
    """The photometric figures at ``T0`` of a term with Jacobian ``J`` (no kernel)."""
    block = problem.term_blocks(_T_true(), jacobian=False)["photometric"]
    a = block.weight / block.norm
    r0 = (model.b + model.amp * math.sin(PHASE)).numpy().reshape(-1)
    Jm = J.reshape(-1, 6)
    JtJ = Jm.T @ Jm
    sigma = problem.noise_scales()[1]
    cov = np.linalg.inv(JtJ / sigma ** 2)
    return {"hessian": 2 * a * JtJ, "gradient": 2 * a * Jm.T @ r0, "shift": -np.linalg.solve(JtJ, Jm.T @ r0),
            "fisher": JtJ / sigma ** 2, "sigma_r_deg": np.degrees(np.sqrt(np.diag(cov)[:3]))}


def test_the_exact_hessian_is_the_ripple_and_the_secant_over_whole_periods_is_the_smooth_part():
    problem, model, T0 = _ripple_problem()
    exact = pose_information(problem, T0)
    assert exact.fd_step is None and "fd_step" not in exact.to_dict()
    J_exact = (model.A + model.amp * K * math.cos(PHASE) * model.Wr).numpy()
    smooth = _closed_form(problem, model, model.A.numpy())
    rippled = _closed_form(problem, model, J_exact)
    pho = exact.terms["photometric"]
    # the exact figures are the rippled derivative's (forward mode through the model)
    np.testing.assert_allclose(pho.hessian, rippled["hessian"], rtol=1e-9)
    np.testing.assert_allclose(pho.shift, rippled["shift"], rtol=1e-6, atol=1e-12)
    # ... and dominated by the ripple: its information is ~1000x the smooth part's
    assert np.trace(pho.hessian) > 300 * np.trace(smooth["hessian"])
    assert (pho.sigma_r_deg < 0.1 * smooth["sigma_r_deg"]).all()
    for n_periods in (3, 5):
        h = n_periods * PERIOD
        sec = pose_information(problem, T0, fd_step=h)
        assert sec.fd_step == h and sec.to_dict()["fd_step"] == h
        s = sec.terms["photometric"]
        np.testing.assert_allclose(s.hessian, smooth["hessian"], rtol=1e-8)
        np.testing.assert_allclose(s.gradient, smooth["gradient"], rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(s.shift, smooth["shift"], rtol=1e-7, atol=1e-12)
        np.testing.assert_allclose(s.fisher, smooth["fisher"], rtol=1e-8)
        np.testing.assert_allclose(s.sigma_r_deg, smooth["sigma_r_deg"], rtol=1e-7)
        # the patches add up to the term, the residuals and costs are the exact run's
        np.testing.assert_allclose(sum(p.hessian for p in sec.patches), s.hessian, rtol=1e-10)
        assert s.cost == pho.cost and s.n == pho.n and sec.sigmas == exact.sigmas
    # a quarter period leaves part of the ripple in the secant (sin(k W h) = sin(W pi / 2) != 0)
    quarter = pose_information(problem, T0, fd_step=0.25 * PERIOD).terms["photometric"]
    assert not np.allclose(quarter.hessian, smooth["hessian"], rtol=1e-3)
    # without the ripple, exact and secant agree at any step (the term is linear in xi)
    flat, model0, _ = _ripple_problem(amp=0.0)
    e0, s0 = pose_information(flat, T0), pose_information(flat, T0, fd_step=0.004)
    np.testing.assert_allclose(s0.terms["photometric"].hessian, e0.terms["photometric"].hessian, rtol=1e-8)
    np.testing.assert_allclose(e0.terms["photometric"].hessian, _closed_form(flat, model0, model0.A.numpy())["hessian"],
                               rtol=1e-10)


def _assert_same(a, b, rtol):
    for name in ("gradient", "hessian", "fisher", "shift"):
        x, y = getattr(a, name), getattr(b, name)
        np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol * np.abs(y).max(), err_msg=name)
    np.testing.assert_allclose(a.sigma_r_deg, b.sigma_r_deg, rtol=rtol)
    np.testing.assert_allclose(a.sigma_t_m, b.sigma_t_m, rtol=rtol)


def test_a_tiny_step_gives_the_exact_figures():
    problem, model, T0 = _ripple_problem()
    exact, sec = pose_information(problem, T0), pose_information(problem, T0, fd_step=1e-8)
    # truncation (k h)^2 / 6 = 7e-10, rounding ~ eps |c| / h ~ 1e-8: rtol 1e-6
    for term in ("reprojection", "photometric", "joint"):
        _assert_same(sec.terms[term], exact.terms[term], 1e-6)
    for a, b in zip(sec.patches, exact.patches):
        _assert_same(a, b, 1e-6)
    # the exact textured plane, planar patches (forward mode against the secant of their pixels)
    plane, T_true = _planar_problem()
    T = se3_exp(torch.tensor([0.004, -0.003, 0.002, 0.01, 0.008, -0.006], dtype=torch.float64)) @ T_true
    exact, sec = pose_information(plane, T), pose_information(plane, T, fd_step=1e-7)
    for term in ("reprojection", "photometric", "joint"):
        _assert_same(sec.terms[term], exact.terms[term], 1e-5)
    # the keypoints are smooth: over 1 mm their secant is their derivative to O(h^2)
    mm = pose_information(plane, T, fd_step=1e-3)
    _assert_same(mm.terms["reprojection"], exact.terms["reprojection"], 1e-4)


def test_the_step_is_checked_and_the_solver_keeps_its_own_jacobian():
    problem, model, T0 = _ripple_problem()
    for bad in (0.0, -1e-3, math.inf, math.nan, 0.5, "1e-3"):
        with pytest.raises(ConfigError, match="fd_step"):
            pose_information(problem, T0, fd_step=bad)
    pose_information(problem, T0, fd_step=3 * PERIOD)
    again = pose_information(problem, T0)  # the secant did not change the problem's own method
    J_exact = (model.A + model.amp * K * math.cos(PHASE) * model.Wr).numpy()
    np.testing.assert_allclose(again.terms["photometric"].hessian, _closed_form(problem, model, J_exact)["hessian"],
                               rtol=1e-9)


def test_the_nerfels_secant_at_a_tiny_step_is_their_reverse_mode_derivative():
    """The Nerfels (a float64 bake of the smooth blob field of tests/solve/test_nerfel_patches.py,
    where central differences are accurate): the exact figures come from reverse mode per
    ray, the secant ones from renders at exp(+-h e_j) T; at h = 1e-6 they agree, and the
    solver's own method is still reverse mode afterwards."""
    from nerfels.render.baked import BakeConfig
    from nerfels.solve.nerfel_patches import NerfelPatches, bake_nerfels

    from tests.solve.test_nerfel_patches import R_S, _query_and_start

    cam, T_rn, codes, T_qr, field, render, image, T0 = _query_and_start()
    grid = bake_nerfels(field, codes, T_rn, BakeConfig(resolution=32, radius=R_S))
    pm = NerfelPatches(None, codes, T_rn, T0, cam, render, baked=grid, patch_size=12, background=0.25)
    problem = JointOptimizer(T0, np.zeros((0, 3)), np.zeros((0, 2)), cam, image, pm,
                             JointConfig(solver="lm", lambda_photo=1.0, iters=8))
    exact = pose_information(problem, T0).terms["photometric"]
    assert problem._jacobian_how == "reverse-per-ray"
    sec = pose_information(problem, T0, fd_step=1e-6).terms["photometric"]
    assert problem._jacobian_how == "reverse-per-ray"
    assert exact.rank == 6 and np.abs(exact.gradient).max() > 0
    # trilinear lookups: a difference straddling a voxel face is off, rarely (1e-3 of the
    # largest entry); the shift, a solve, carries it a little further (5e-3)
    for name, tol in (("gradient", 1e-3), ("hessian", 1e-3), ("shift", 5e-3)):
        x, y = getattr(sec, name), getattr(exact, name)
        np.testing.assert_allclose(x, y, rtol=0, atol=tol * np.abs(y).max(), err_msg=name)
    np.testing.assert_allclose(sec.sigma_r_deg, exact.sigma_r_deg, rtol=1e-3)


def _moved_plane():
    """The exact textured plane's problem and a pose a little off its truth."""
    plane, T_true = _planar_problem()
    return plane, se3_exp(torch.tensor([0.004, -0.003, 0.002, 0.01, 0.008, -0.006], dtype=torch.float64)) @ T_true


def _slope_of_residuals(problem, T, h: float, term: str) -> torch.Tensor:  # [N, C, 6]
    """The central difference over ``+-h`` of ``term``'s residuals, from the cost's own blocks
    at ``exp(+-h e_j) T`` (written out here, sharing no code with the secant)."""
    eye = torch.eye(6, dtype=torch.float64)
    cols = [(problem.term_blocks(se3_exp(h * eye[j]) @ T, jacobian=False)[term].r
             - problem.term_blocks(se3_exp(-h * eye[j]) @ T, jacobian=False)[term].r) / (2 * h) for j in range(6)]
    return torch.stack(cols, -1)


def test_moving_pixels_the_secant_is_the_slope_of_the_residuals_query_included():
    """Planar patches (pixels that move with the pose, the query sampled there): the secant
    Jacobian of the photometric block is the central difference of its own residuals,
    computed here from the cost's blocks at exp(+-h e_j) T (no brightness model, so the
    residuals are the colour differences), query image included; LM's secant
    (``patch_jacobian``'s central differences of the pixels times the query's local
    gradient) is a different matrix over a step of several pixels."""
    from nerfels.solve.lm import bilinear_derivative, patch_jacobian

    plane, T, h = *_moved_plane(), 0.004
    blk = plane.term_blocks(T, fd_step=h)["photometric"]
    J = _slope_of_residuals(plane, T, h, "photometric")  # [N, 3, 6]
    ok = blk.valid
    torch.testing.assert_close(blk.J[ok], J[ok], rtol=1e-10, atol=1e-10)
    # LM's secant: the pixels differenced, the query's gradient local
    J_uv, _, _ = patch_jacobian(plane.patch_model, T, h, how="central-differences")
    du, dv = bilinear_derivative(plane.query_image, plane.patch_model.predict(T).uv)
    J_lm = -(du[..., None] * J_uv[..., 0:1, :] + dv[..., None] * J_uv[..., 1:2, :]).reshape(-1, 3, 6)
    gap = float((J_lm[ok] - J[ok]).abs().max() / J[ok].abs().max())
    assert gap > 1e-3, gap


def test_the_keypoints_secant_is_the_slope_of_their_residuals_not_their_derivative():
    """Session 15's plant: the keypoints' secant replaced by their exact Jacobian passed every
    test, whose steps (1e-8 to 1 mm) make the two agree to O(h^2).  Over 0.05 rad / m the
    reprojection block's secant is the central difference of its own residuals, computed here
    from the cost's blocks at exp(+-h e_j) T, and it differs from the derivative measurably."""
    plane, T, h = *_moved_plane(), 0.05
    blk = plane.term_blocks(T, fd_step=h)["reprojection"]
    J = _slope_of_residuals(plane, T, h, "reprojection")  # [M, 2, 6]
    torch.testing.assert_close(blk.J, J, rtol=1e-10, atol=1e-10)
    exact = plane.term_blocks(T)["reprojection"].J
    gap = float((exact - J).abs().max() / J.abs().max())
    assert gap > 1e-4, gap
