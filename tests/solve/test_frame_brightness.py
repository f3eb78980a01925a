"""The shared (per-frame) brightness models of the joint photometric term
(``JointConfig.brightness = "frame" | "frame-rgb"``, issue 20 item 5).

An analytic textured plane seen by two cameras (exact planar patches, only the query's
bilinear resampling errs) with a planted exposure change of the query (gain 1.3, bias
-0.05) or a per-channel white balance:

- the closed-form fits against ``numpy.linalg.lstsq`` (masked samples only);
- at the exact truth the shared model recovers the planted gain and bias, the
  photometric shift ``-H^-1 g`` is as small as without any exposure change, and LM's
  photometric-only drift from the truth vanishes; without it, it does not;
- the photometric Jacobian against float64 central differences with the fit held
  fixed, projected off the brightness directions by an independent numpy projection,
  and its Gauss-Newton matrix the Schur complement of the joint (pose, brightness)
  one; the gradient (LM's ``J^T e`` and Adam's autograd) against central differences of
  the cost with the fit re-solved at every evaluation;
- ``none`` and ``patch`` keep their old paths (``brightness="patch"`` is
  ``affine_brightness=True`` bit for bit), the options reach the methods, the events
  and the result carry the shared fit.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.geometry.se3 import se3_exp
from nerfels.solve.information import pose_information, term_costs
from nerfels.solve.joint import JointConfig, JointOptimizer, frame_brightness, project_brightness, refine_pose
from nerfels.solve.patches import PlanarPatches, sample_bilinear

from .test_information import CAM, Z0, _plane_images, _points, _T_true

pytestmark = pytest.mark.usefixtures("one_torch_thread")
F64 = torch.float64
GAIN, BIAS = 1.3, -0.05
WB_GAIN, WB_BIAS = torch.tensor([1.2, 1.0, 0.8], dtype=F64), torch.tensor([0.02, -0.03, 0.05], dtype=F64)
XY_REF = np.array([[40, 30], [80, 30], [120, 30], [40, 90], [80, 90], [120, 90]], np.float64)


def _problem(brightness: str, exposure: str = "frame", reprojection: bool = False, **kw):
    T_true = _T_true()
    ref, query = _plane_images(T_true.numpy())
    if exposure == "frame":
        query = GAIN * query + BIAS
    elif exposure == "rgb":
        query = WB_GAIN[:, None, None] * query + WB_BIAS[:, None, None]
    patches = PlanarPatches(ref, XY_REF, np.full(6, Z0), CAM, CAM, size=9)
    X, xy = _points(30, 5)
    cfg = JointConfig.preset("noise", reprojection=reprojection, brightness=brightness, **kw)
    return JointOptimizer(T_true, X, xy, CAM, query, patches, cfg, sigma_px=0.5), T_true


def test_fits_are_the_masked_least_squares_over_all_patches():
    rng = np.random.default_rng(4)
    P, S = 5, 40
    c = rng.uniform(0, 1, (P, S, 3))
    o = c * [1.2, 0.9, 0.7] + [0.03, -0.02, 0.1] + rng.normal(0, 0.02, (P, S, 3))
    mask = rng.uniform(size=(P, S)) > 0.3
    o[~mask] = 5.0  # outside the mask: must not count
    g, b = frame_brightness(torch.from_numpy(c), torch.from_numpy(o), torch.from_numpy(mask))
    A = np.c_[c[mask].reshape(-1), np.ones(3 * mask.sum())]
    (g0, b0), *_ = np.linalg.lstsq(A, o[mask].reshape(-1), rcond=None)
    assert g.shape == (1,) and float(g[0]) == pytest.approx(g0, rel=1e-10) and float(b[0]) == pytest.approx(b0, abs=1e-10)
    g, b = frame_brightness(torch.from_numpy(c), torch.from_numpy(o), torch.from_numpy(mask), per_channel=True)
    assert g.shape == (3,)
    for k in range(3):
        A = np.c_[c[mask][:, k], np.ones(mask.sum())]
        (gk, bk), *_ = np.linalg.lstsq(A, o[mask][:, k], rcond=None)
        assert float(g[k]) == pytest.approx(gk, rel=1e-10) and float(b[k]) == pytest.approx(bk, abs=1e-10)


@pytest.mark.parametrize("model, exposure, want", [("frame", "frame", (GAIN, BIAS)),
                                                    ("frame-rgb", "rgb", (WB_GAIN, WB_BIAS))])
def test_shared_fit_recovers_the_planted_exposure_and_removes_the_shift(model, exposure, want):
    problem, T_true = _problem(model, exposure)
    terms = problem.evaluate(T_true)
    assert terms.brightness is None and terms.frame_brightness.shape == ((1, 2) if model == "frame" else (3, 2))
    # the planar patches resample the reference bilinearly: a few 1e-3 of fit error at most
    np.testing.assert_allclose(terms.frame_brightness[:, 0].numpy(), np.broadcast_to(want[0], (len(terms.frame_brightness),)),
                               atol=5e-3)
    np.testing.assert_allclose(terms.frame_brightness[:, 1].numpy(), np.broadcast_to(want[1], (len(terms.frame_brightness),)),
                               atol=3e-3)
    clean, _ = _problem(model, "none")  # the same model, no exposure change: the resampling's shift
    ref = pose_information(clean, T_true, patches=False).terms["photometric"]
    got = pose_information(problem, T_true, patches=False).terms["photometric"]
    blind = pose_information(_problem("none", exposure)[0], T_true, patches=False).terms["photometric"]
    # the shared model leaves only the resampling's shift (that of no exposure change at all,
    # < 0.5 mm and 0.015 deg here); blind to the exposure the term walks metres away
    assert got.shift_t_m < 1.3 * ref.shift_t_m and got.shift_r_deg < 1.3 * ref.shift_r_deg, (got, ref)
    assert got.shift_t_m < 5e-4 and got.shift_r_deg < 0.015
    assert blind.shift_t_m > 1.0 and blind.shift_r_deg > 10.0, (blind, got)


@pytest.mark.parametrize("exposure, good, bad", [("frame", "frame", "none"), ("rgb", "frame-rgb", "frame"),
                                                 ("rgb", "frame-rgb", "none")])
def test_photometric_only_drift_from_the_truth_vanishes_with_the_right_model(exposure, good, bad):
    def drift(model):
        problem, T_true = _problem(model, exposure)
        res = problem.result()
        assert res.status == "ok"
        return pose_errors_np(res.T_query_ref, T_true.numpy()), res

    (t_good, r_good), res = drift(good)
    (t_bad, r_bad), _ = drift(bad)
    assert t_good < 1e-3 and r_good < 0.03, (t_good, r_good)  # metres, degrees
    assert t_bad > 5 * t_good and r_bad > 5 * r_good, (t_bad, r_bad, t_good, r_good)
    assert res.info["brightness"] == good and len(res.info["frame_brightness"]) == (1 if good == "frame" else 3)


def _central(f, h: float) -> torch.Tensor:
    eye = torch.eye(6, dtype=F64)
    return torch.stack([(f(h * eye[j]) - f(-h * eye[j])) / (2 * h) for j in range(6)], -1)


@pytest.mark.parametrize("model", ["frame", "frame-rgb"])
def test_jacobian_is_the_projected_finite_difference_and_the_schur_complement(model):
    rgb = model == "frame-rgb"
    problem, T_true = _problem(model, "rgb" if rgb else "frame")
    T = se3_exp(torch.tensor([0.004, -0.003, 0.002, 0.01, 0.008, -0.006], dtype=F64)) @ T_true
    block = problem.term_blocks(T)["photometric"]
    pred0 = problem.patch_model.predict(T)
    obs0, inside0 = sample_bilinear(problem.query_image, pred0.uv)
    mask = (pred0.mask & inside0).reshape(-1)
    c0 = pred0.colour.expand_as(obs0)
    gain, bias = frame_brightness(c0, obs0, pred0.mask & inside0, per_channel=rgb)
    assert float((gain - 1).abs().max()) > 0.15  # a real gain, so a dropped one would show

    def residuals(xi):  # the fit held fixed at T
        p = problem.patch_model.predict(se3_exp(xi) @ T)
        o, _ = sample_bilinear(problem.query_image, p.uv)
        return (gain * p.colour.expand_as(o) + bias - o).reshape(-1, 3)

    Jf = _central(residuals, 1e-7).numpy()[mask]  # [N, 3, 6]
    c = c0.reshape(-1, 3).numpy()[mask]  # [N, 3]
    want = np.empty_like(Jf)
    groups = [[0], [1], [2]] if rgb else [[0, 1, 2]]
    A_all = []
    for ch in groups:  # the brightness directions (c, 1) of each channel group, projected off
        A = np.zeros((Jf.shape[0], 3, 2))
        A[:, ch, 0], A[:, ch, 1] = c[:, ch], 1.0
        A2, J2 = A.reshape(-1, 2), Jf.reshape(-1, 6)
        proj = J2 - A2 @ np.linalg.lstsq(A2, J2, rcond=None)[0]
        sel = np.zeros(3, bool)
        sel[ch] = True
        want[:, sel] = proj.reshape(-1, 3, 6)[:, sel]
        A_all.append(A.reshape(-1, 2))
    got = block.J.numpy()[mask]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5 * np.abs(want).max())
    # J^T J = the Schur complement of the brightness in the joint Gauss-Newton matrix
    Jx, Ab = Jf.reshape(-1, 6), np.concatenate(A_all, 1)
    Hxx, Hxb, Hbb = Jx.T @ Jx, Jx.T @ Ab, Ab.T @ Ab
    schur = Hxx - Hxb @ np.linalg.solve(Hbb, Hxb.T)
    JtJ = got.reshape(-1, 6).T @ got.reshape(-1, 6)
    np.testing.assert_allclose(JtJ, schur, rtol=1e-4, atol=1e-6 * np.abs(schur).max())
    # the unprojected matrix would be larger: the projection matters here
    assert np.linalg.norm(Hxx - schur) > 1e-2 * np.linalg.norm(schur)

    # the gradient: LM's J^T W e and Adam's autograd, against the cost with the fit re-solved
    def cost(xi):
        return term_costs(problem, se3_exp(torch.from_numpy(xi)) @ T)["photometric"]

    e6, h = np.eye(6), 1e-6
    g_fd = np.array([(cost(h * e6[j]) - cost(-h * e6[j])) / (2 * h) for j in range(6)])
    g_lm = pose_information(problem, T, patches=False).terms["photometric"].gradient
    np.testing.assert_allclose(g_lm, g_fd, rtol=1e-4, atol=1e-4 * np.abs(g_fd).max())
    xi = torch.zeros(6, dtype=F64, requires_grad=True)
    adam = JointOptimizer(T_true, problem.points.numpy(), problem.xy.numpy(), CAM, problem.query_image,
                          problem.patch_model, JointConfig(reprojection=False, brightness=model))
    total = adam.evaluate(se3_exp(xi) @ T).total  # the paper weighting: lambda x mean
    total.backward()
    mean_cost = lambda x: float(adam.evaluate(se3_exp(torch.from_numpy(x)) @ T).total)  # noqa: E731
    g_adam_fd = np.array([(mean_cost(h * e6[j]) - mean_cost(-h * e6[j])) / (2 * h) for j in range(6)])
    np.testing.assert_allclose(xi.grad.numpy(), g_adam_fd, rtol=1e-4, atol=1e-4 * np.abs(g_adam_fd).max())


def test_project_brightness_leaves_masked_out_rows_and_flat_colours_alone():
    rng = np.random.default_rng(1)
    J = torch.from_numpy(rng.normal(size=(2, 7, 3, 6)))
    mask = torch.ones(2, 7, dtype=torch.bool)
    mask[1, 3:] = False
    flat = torch.full((2, 7, 3), 0.4, dtype=F64)  # no variance: only the constant direction
    out = project_brightness(J, flat, mask)
    Jm = J.numpy()[mask.numpy()].reshape(-1, 6)
    np.testing.assert_allclose(out.numpy()[mask.numpy()].reshape(-1, 6), Jm - Jm.mean(0), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(out[~mask].numpy(), J[~mask].numpy())


def test_none_and_patch_keep_their_paths_bit_for_bit():
    """``brightness="patch"`` is ``affine_brightness=True`` and ``"none"`` the default, pose
    and history identical; only the shared models fill ``frame_brightness``."""
    for a, b in [({"brightness": "patch"}, {"affine_brightness": True}), ({"brightness": "none"}, {})]:
        ra = _problem(exposure="frame", reprojection=True, iters=6, **a)[0].result()
        rb = _problem(exposure="frame", reprojection=True, iters=6, brightness=b.pop("brightness", "none"),
                      **b)[0].result()
        np.testing.assert_array_equal(ra.T_query_ref, rb.T_query_ref)
        for k in ra.history:
            np.testing.assert_array_equal(ra.history[k], rb.history[k])
        assert "frame_brightness" not in ra.info
    terms = _problem("patch")[0].evaluate(_T_true())
    assert terms.brightness.shape == (6, 2) and terms.frame_brightness is None


def test_events_carry_the_shared_fit():
    class Rec:
        def __init__(self):
            self.steps = []

        def on_event(self, e):
            if type(e).__name__ == "StepState":
                self.steps.append(e)

    rec = Rec()
    problem, T_true = _problem("frame-rgb", "rgb")
    JointOptimizer(T_true, problem.points.numpy(), problem.xy.numpy(), CAM, problem.query_image, problem.patch_model,
                   problem.config, observers=[rec]).result()
    assert rec.steps and all(s.frame_brightness.shape == (3, 2) and s.brightness is None for s in rec.steps)
    np.testing.assert_allclose(rec.steps[-1].frame_brightness[:, 0], WB_GAIN.numpy(), atol=5e-3)


def test_config_and_method_options():
    with pytest.raises(ConfigError, match="brightness"):
        JointConfig(brightness="channel")
    with pytest.raises(ConfigError, match="affine_brightness=True is brightness=patch"):
        JointConfig(affine_brightness=True, brightness="frame")
    assert JointConfig(affine_brightness=True).brightness_model == "patch"
    assert JointConfig(brightness="frame-rgb").brightness_model == "frame-rgb"
    for name in ("paper", "paper-real", "paper-synthetic"):  # the paper presets model no brightness
        assert JointConfig.preset(name).brightness_model == "none"
    from nerfels.methods import MethodContext, get_method

    m = get_method("planar", MethodContext(features="gt", options={"brightness": "frame-rgb"}))
    assert m.joint.brightness == "frame-rgb"
