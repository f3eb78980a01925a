"""The patch models' own bias at the exact truth (issue 20 item 5).

On exact synthetic data -- an analytic textured plane *slanted* against the reference
camera, both images rendered in closed form, the exact reference depth -- the
photometric term started at the true pose must not want to move: its Gauss-Newton shift
``-H^+ g`` at the truth (``nerfels.solve.information``) must be far below what the
keypoints know.  A fronto-parallel planar patch (the paper's planar ablation) mis-models
a slanted surface and shifts by an order of magnitude more; that is the bias these tests
would have caught (docs/results.md §3.16)."""

from __future__ import annotations

import numpy as np
import torch

from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.se3 import se3_exp
from nerfels.solve.information import pose_information
from nerfels.solve.joint import JointConfig, JointOptimizer
from nerfels.solve.patches import PlanarPatches

W, H = 160, 120
CAM = PinholeCamera(fx=150.0, fy=140.0, cx=79.5, cy=60.5, width=W, height=H)
# The plane n . X = D in the reference camera: tilted about 35 deg from fronto-parallel.
N = np.array([0.45, -0.30, 1.0]) / np.linalg.norm([0.45, -0.30, 1.0])
D = 2.0


def _T_true() -> torch.Tensor:
    return se3_exp(torch.tensor([0.03, -0.05, 0.02, 0.08, -0.03, 0.05], dtype=torch.float64))


def _texture(P: np.ndarray) -> np.ndarray:  # [..., 3] -> [..., 3] smooth colours in [0, 1]
    X, Y, Z = P[..., 0], P[..., 1], P[..., 2]
    return np.stack([0.5 + 0.3 * np.sin(5.1 * X + 2.3 * Y - 1.1 * Z), 0.5 + 0.3 * np.cos(4.3 * Y - 2.7 * X + Z),
                     0.5 + 0.2 * np.sin(3.0 * X + Z) * np.cos(3.9 * Y)], -1)


def _ray_plane(o: np.ndarray, d: np.ndarray) -> np.ndarray:
    lam = (D - o @ N) / (d @ N)
    return o + lam[..., None] * d


def _scene() -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """Reference image, query image at the truth (``[3, H, W]``) and the reference depth ``[H, W]``."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, np.ones_like(u)], -1)
    p_ref = _ray_plane(np.zeros(3), rays)
    T = _T_true().numpy()
    R, t = T[:3, :3], T[:3, 3]
    p_q = _ray_plane(-(R.T @ t), rays @ R)  # query rays expressed in the reference frame
    to = lambda a: torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1)))  # noqa: E731
    return to(_texture(p_ref)), to(_texture(p_q)), p_ref[..., 2]


def _shift(plane: str, query_blur_px: float = 0.0, ref_blur: float = 0.0) -> tuple[float, float]:
    """The photometric term's first-order shift at the truth (deg, m) of six ``plane``
    patches of the slanted plane, their reference image blurred by ``ref_blur`` px and the
    query by ``query_blur_px`` (``JointConfig.query_blur_px``)."""
    ref, query, depth = _scene()
    if ref_blur:
        from nerfels.solve.blur import blur_rgb

        ref = torch.from_numpy(blur_rgb(ref.permute(1, 2, 0).numpy(), ref_blur).transpose(2, 0, 1).copy())
    xy = np.array([[40, 30], [80, 30], [120, 30], [40, 90], [80, 90], [120, 90]], np.float64)
    z = depth[xy[:, 1].astype(int), xy[:, 0].astype(int)]
    patches = PlanarPatches(ref, xy, z, CAM, CAM, size=15, plane=plane, ref_depth=depth)
    cfg = JointConfig.preset("noise", reprojection=False, query_blur_px=query_blur_px)
    X = CAM.unproject(torch.from_numpy(xy), torch.from_numpy(z)).numpy()
    T = _T_true()
    xy_q = CAM.project(torch.from_numpy(X @ T.numpy()[:3, :3].T + T.numpy()[:3, 3]))[0].numpy()
    problem = JointOptimizer(T, X, xy_q, CAM, query, patches, cfg, sigma_px=0.5)
    pho = pose_information(problem, T, patches=False).terms["photometric"]
    return pho.shift_r_deg, pho.shift_t_m


def test_depth_patches_do_not_move_from_the_truth_of_a_slanted_plane():
    r_deg, t_m = _shift("depth")
    assert r_deg < 0.02 and t_m < 1e-3, (r_deg, t_m)


def test_fronto_parallel_patches_are_biased_on_a_slanted_plane():
    # the bias the depth geometry removes: 7x the depth patches' shift (0.085 deg / 3.5 mm
    # against 0.011 deg / 0.48 mm when written)
    r_deg, t_m = _shift("fronto")
    r_depth, t_depth = _shift("depth")
    assert r_deg > 0.05 and t_m > 2.5e-3 and r_deg > 4 * r_depth and t_m > 4 * t_depth, (r_deg, t_m)


def _blurred_shift(query_blur_px: float, sigma: float = 1.5) -> tuple[float, float]:
    """The shift at the truth of depth patches cut from a reference image blurred by
    ``sigma`` px (a prediction smoother than the query, as a splat or a Nerfel renders),
    against the sharp query blurred by ``query_blur_px``."""
    return _shift("depth", query_blur_px=query_blur_px, ref_blur=sigma)


def test_query_blur_matches_a_smooth_prediction():
    r0, t0 = _blurred_shift(0.0)
    r1, t1 = _blurred_shift(1.5)
    assert r1 < 0.5 * r0 and t1 < 0.5 * t0, (r0, t0, r1, t1)


def test_fitted_plane_patches_do_not_move_from_the_truth_of_a_slanted_plane():
    r_deg, t_m = _shift("fit")
    r_fronto, t_fronto = _shift("fronto")
    assert r_deg < 0.02 and t_m < 1e-3 and r_deg < 0.25 * r_fronto, (r_deg, t_m)


def _splat_shift(tau: float) -> tuple[float, float]:
    """The simulated Nerfels' (``SplatPatches``, exact depth) shift at the truth of the slanted plane."""
    from nerfels.solve.splat import SplatConfig, SplatPatches

    ref, query, depth = _scene()
    xy = np.array([[40, 30], [80, 30], [120, 30], [40, 90], [80, 90], [120, 90]], np.float64)
    z = depth[xy[:, 1].astype(int), xy[:, 0].astype(int)]
    X = CAM.unproject(torch.from_numpy(xy), torch.from_numpy(z)).numpy()
    T = _T_true()
    xy_q = CAM.project(torch.from_numpy(X @ T.numpy()[:3, :3].T + T.numpy()[:3, 3]))[0].numpy()
    patches = SplatPatches(ref, depth, X, CAM, CAM, SplatConfig(radius=0.15, tau=tau), T_query_ref_init=T)
    problem = JointOptimizer(T, X, xy_q, CAM, query, patches, JointConfig.preset("noise", reprojection=False),
                             sigma_px=0.5)
    pho = pose_information(problem, T, patches=False).terms["photometric"]
    return pho.shift_r_deg, pho.shift_t_m


def test_splat_soft_z_test_biases_a_slanted_surface():
    # the soft z-test (weights exp(-z / tau)) favours the nearer points of one slanted
    # surface within a pixel's footprint: with the default tau = 0.02 m the splat shifts
    # 0.18 deg / 4.4 mm from the truth, with tau = 1 m (no z-test inside a 0.3 m sphere)
    # 0.013 deg / 0.49 mm, as the depth patches (when written)
    r_sharp, t_sharp = _splat_shift(0.02)
    r_flat, t_flat = _splat_shift(1.0)
    assert r_flat < 0.03 and t_flat < 1e-3, (r_flat, t_flat)
    assert r_sharp > 4 * r_flat and t_sharp > 4 * t_flat, (r_sharp, t_sharp, r_flat, t_flat)


def test_planar_method_plane_option():
    import pytest

    from nerfels.errors import ConfigError
    from nerfels.methods import MethodContext, get_method

    m = get_method("planar", MethodContext(features="gt", options={"plane": "depth"}))
    assert m.patch_options["plane"] == "depth"
    with pytest.raises(ConfigError, match="planar option 'plane': expected one of fronto, depth, fit, got 'tilted'"):
        get_method("planar", MethodContext(features="gt", options={"plane": "tilted"}))
