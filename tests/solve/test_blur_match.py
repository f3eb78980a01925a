"""The per-patch matched query blur (``JointConfig.query_blur_match``, issue 20).

A patch model whose predictions are smoother than the query (a splat's footprints, a
Nerfel rendered at its crop's resolution) biases the photometric term; how much smoother
differs from patch to patch.  Here the reference of an exact slanted textured plane is
blurred by a known Gaussian *per patch* (each patch's region by its own sigma) while
the query stays sharp: the matched blur must recover each patch's sigma, and remove the
shift and the drift from the truth the mismatch causes (a single global query blur cannot,
since no one sigma fits every patch)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry.se3 import se3_exp
from nerfels.solve.blur import blur_rgb
from nerfels.solve.information import pose_information
from nerfels.solve.joint import JointConfig, JointOptimizer
from nerfels.solve.patches import PlanarPatches
from tests.solve.test_patch_bias import CAM, H, W, _ray_plane, _T_true

XY = np.array([[40, 30], [80, 30], [120, 30], [40, 90], [80, 90], [120, 90]], np.float64)
SIGMAS = (0.0, 1.0, 2.0, 0.5, 1.5, 2.5)  # each patch's reference blur (px)
CANDIDATES = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0)


def _texture(P: np.ndarray) -> np.ndarray:
    """Colours with detail at a few pixels' scale (a ~10-25 px period at 2 m), so that a
    1-2 px blur is seen."""
    X, Y, Z = P[..., 0], P[..., 1], P[..., 2]
    return np.stack([0.5 + 0.2 * np.sin(61.0 * X + 23.0 * Y - 11.0 * Z) + 0.1 * np.sin(27.0 * Y - 9.0 * X),
                     0.5 + 0.2 * np.cos(43.0 * Y - 37.0 * X + Z) + 0.1 * np.cos(19.0 * X + 5.0 * Z),
                     0.5 + 0.25 * np.sin(30.0 * X + 10.0 * Z) * np.cos(39.0 * Y)], -1)


def _problem(config: JointConfig, T_start: torch.Tensor) -> JointOptimizer:
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, np.ones_like(u)], -1)
    p_ref = _ray_plane(np.zeros(3), rays)
    T = _T_true().numpy()
    p_q = _ray_plane(-(T[:3, :3].T @ T[:3, 3]), rays @ T[:3, :3])
    sharp = _texture(p_ref)
    ref = sharp.copy()
    for (x, y), s in zip(XY.astype(int), SIGMAS):  # each patch's region from its own blur
        ref[y - 15:y + 15, x - 18:x + 18] = blur_rgb(sharp, s)[y - 15:y + 15, x - 18:x + 18]
    to = lambda a: torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1)))  # noqa: E731
    depth = p_ref[..., 2]
    z = depth[XY[:, 1].astype(int), XY[:, 0].astype(int)]
    patches = PlanarPatches(to(ref), XY, z, CAM, CAM, size=15, plane="depth", ref_depth=depth)
    X = CAM.unproject(torch.from_numpy(XY), torch.from_numpy(z)).numpy()
    xy_q = CAM.project(torch.from_numpy(X @ T[:3, :3].T + T[:3, 3]))[0].numpy()
    return JointOptimizer(T_start, X, xy_q, CAM, to(_texture(p_q)), patches, config, sigma_px=0.5)


def _config(**kw) -> JointConfig:
    return JointConfig.preset("noise", reprojection=False, **kw)


def _drift(problem: JointOptimizer) -> tuple[float, float]:
    """The pose error (deg, m) of the solved problem against the truth."""
    T = problem.result().T_query_ref
    D = T @ np.linalg.inv(_T_true().numpy())
    return float(np.degrees(np.arccos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1, 1)))), float(np.linalg.norm(D[:3, 3]))


def test_matched_blur_recovers_each_patchs_blur_and_removes_the_bias():
    T = _T_true()
    matched = _problem(_config(query_blur_match=CANDIDATES), T)
    chosen = np.array(matched._info()["query_blur_match"][0])
    assert np.abs(chosen - np.array(SIGMAS)).max() <= 0.5, chosen
    assert np.abs(chosen - np.array(SIGMAS)).mean() <= 0.25, chosen

    def shift(problem):
        pho = pose_information(problem, T, patches=False).terms["photometric"]
        return pho.shift_r_deg, pho.shift_t_m

    r_none, t_none = shift(_problem(_config(), T))  # the sharp query
    r_glob, t_glob = shift(_problem(_config(query_blur_px=1.25), T))  # one blur for all (the mean)
    r_match, t_match = shift(matched)
    # the mismatch biases the truth's shift; matching per patch removes most of it, more
    # than the single blur of the patches' mean sigma does
    assert r_match < 0.3 * r_none and t_match < 0.3 * t_none, (r_none, t_none, r_match, t_match)
    assert r_match < r_glob and t_match < t_glob, (r_glob, t_glob, r_match, t_match)
    assert r_match < 0.02 and t_match < 1e-3, (r_match, t_match)

    # solved to convergence from the truth: the drift the mismatch causes is removed
    dr_none, dt_none = _drift(_problem(_config(), T))
    dr_match, dt_match = _drift(_problem(_config(query_blur_match=CANDIDATES), T))
    assert dr_match < 0.3 * dr_none and dt_match < 0.3 * dt_none, (dr_none, dt_none, dr_match, dt_match)


def test_one_candidate_is_the_global_blur():
    # every patch on the same candidate: the cost, its LM blocks and the Adam gradient are
    # those of query_blur_px (the per-patch sampling only reorders the same samples)
    T = se3_exp(torch.tensor([0.002, -0.001, 0.001, 0.004, 0.002, -0.003], dtype=torch.float64)) @ _T_true()
    a = _problem(_config(query_blur_match=(1.0,)), T)
    b = _problem(_config(query_blur_px=1.0), T)
    ta, tb = a._terms(T, jacobian=True), b._terms(T, jacobian=True)
    assert float(ta[0].total) == pytest.approx(float(tb[0].total), rel=1e-12)
    assert torch.allclose(ta[1][-1].J, tb[1][-1].J, rtol=1e-10, atol=1e-14)
    assert a.sigma_photo == pytest.approx(b.sigma_photo, rel=1e-12)
    adam = dict(solver="adam", weighting="noise", iters=3)
    ra = _problem(JointConfig(reprojection=False, query_blur_match=(1.0,), **adam), T).result()
    rb = _problem(JointConfig(reprojection=False, query_blur_px=1.0, **adam), T).result()
    np.testing.assert_allclose(ra.T_query_ref, rb.T_query_ref, rtol=0, atol=1e-12)
    assert ra.info["query_blur_match"] == [[1.0] * len(XY)]


@pytest.mark.parametrize("bad", [(-1.0,), (float("nan"),), (True,), "1,2"])
def test_query_blur_match_rejects_bad_candidates(bad):
    with pytest.raises(ConfigError, match="query_blur_match"):
        JointConfig(query_blur_match=bad)
