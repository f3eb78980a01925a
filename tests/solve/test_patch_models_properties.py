"""Patch models with two *different*, anisotropic cameras (nerfels.solve.patches,
nerfels.solve.splat): the existing tests use one square camera for both images, where
a reference camera used in place of the query one, or fx in place of fy, changes
nothing.

- ``PlanarPatches``: query pixels against the plane-induced homography written out by
  hand, ``K_q (R + t n^T / z) K_ref^-1``, with ``K_ref != K_q``;
- ``ColourPatches``: footprints at the query projection plus integer offsets, colours
  from the reference image at the keypoint plus the same offsets;
- ``extract_clouds``: every cloud point is its pixel back-projected through the
  reference camera (``depth_to_points``), inside the sphere, with its pixel's colour.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.ndimage import map_coordinates
from scipy.spatial.transform import Rotation

from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.depth import depth_to_points
from nerfels.solve.patches import ColourPatches, PlanarPatches, image_tensor
from nerfels.solve.splat import extract_clouds

CAM_REF = PinholeCamera(fx=140.0, fy=121.0, cx=83.2, cy=57.4, width=160, height=120)
CAM_Q = PinholeCamera(fx=171.0, fy=186.0, cx=95.7, cy=74.1, width=192, height=144)


def _pose() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("yxz", [7.0, -4.0, 3.0], degrees=True).as_matrix()
    T[:3, 3] = [0.12, -0.05, 0.08]
    return T


def _image(width: int, height: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    from scipy.ndimage import gaussian_filter

    return np.stack([gaussian_filter(rng.uniform(0, 1, (height, width)), 2.0) for _ in range(3)], -1)


def _K(c: PinholeCamera) -> np.ndarray:
    return np.array([[c.fx, 0, c.cx], [0, c.fy, c.cy], [0, 0, 1.0]])


def test_planar_patches_are_the_homography_between_two_cameras():
    T = _pose()
    xy = np.array([[50.3, 40.8], [101.0, 77.5], [120.6, 33.1]])
    z = np.array([2.0, 2.7, 3.4])
    ref = _image(CAM_REF.width, CAM_REF.height)
    model = PlanarPatches(image_tensor(ref), xy, z, CAM_REF, CAM_Q, size=6)
    pred = model.predict(torch.from_numpy(T))
    grid = model.ref_uv.numpy()  # [P, 36, 2]
    np.testing.assert_allclose(grid.mean(1), xy, atol=1e-12)
    for p in range(len(xy)):
        Hm = _K(CAM_Q) @ (T[:3, :3] + np.outer(T[:3, 3], [0, 0, 1.0]) / z[p]) @ np.linalg.inv(_K(CAM_REF))
        q = np.c_[grid[p], np.ones(len(grid[p]))] @ Hm.T
        np.testing.assert_allclose(pred.uv[p].numpy(), q[:, :2] / q[:, 2:], atol=1e-9)
        # colours: the reference image at the patch grid
        want = np.stack([map_coordinates(ref[..., c], [grid[p][:, 1], grid[p][:, 0]], order=1) for c in range(3)], -1)
        np.testing.assert_allclose(pred.colour[p].numpy(), want, atol=1e-12)
    # the mask is the query image's extent (192 x 144), not the reference's
    uv = pred.uv.numpy()
    inside_q = (uv[..., 0] >= 0) & (uv[..., 0] <= CAM_Q.width - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= CAM_Q.height - 1)
    np.testing.assert_array_equal(pred.mask.numpy(), inside_q & model.ref_inside.numpy())


def test_colour_footprints_move_with_the_query_projection():
    T = _pose()
    X = np.array([[0.3, -0.2, 2.5], [-0.4, 0.1, 3.0], [0.05, 0.3, 1.8]])
    p = X @ _K(CAM_REF).T
    xy = p[:, :2] / p[:, 2:]  # the reference keypoints of those points
    ref = _image(CAM_REF.width, CAM_REF.height, 1)
    model = ColourPatches(image_tensor(ref), xy, X, CAM_Q, footprint_radius=1)
    pred = model.predict(torch.from_numpy(T))
    q = (X @ T[:3, :3].T + T[:3, 3]) @ _K(CAM_Q).T
    centre = q[:, :2] / q[:, 2:]
    offsets = np.array([[du, dv] for dv in (-1, 0, 1) for du in (-1, 0, 1)], float)  # rows (v) outer
    np.testing.assert_allclose(pred.uv.numpy(), centre[:, None] + offsets, atol=1e-9)
    for k in range(len(X)):
        at = xy[k] + offsets
        want = np.stack([map_coordinates(ref[..., c], [at[:, 1], at[:, 0]], order=1) for c in range(3)], -1)
        np.testing.assert_allclose(pred.colour[k].numpy(), want, atol=1e-12)


def test_clouds_are_back_projected_through_the_reference_camera():
    """A tilted plane seen by the anisotropic reference camera: the cloud of a centre is
    exactly the pixels (u, v) whose point depth_to_points gives inside the sphere."""
    v, u = np.mgrid[0:CAM_REF.height, 0:CAM_REF.width].astype(np.float64)
    n = np.array([0.2, -0.3, -1.0]) / np.linalg.norm([0.2, -0.3, -1.0])
    rays = np.stack([(u - CAM_REF.cx) / CAM_REF.fx, (v - CAM_REF.cy) / CAM_REF.fy, np.ones_like(u)], -1)
    depth = -2.5 / (rays @ n)  # the plane n . X = -2.5 (z-depth: ray z is 1)
    depth[:10, :20] = 0.0  # a hole
    img = _image(CAM_REF.width, CAM_REF.height, 2)
    P, valid = depth_to_points(torch.from_numpy(depth), CAM_REF)
    P = P.numpy()
    centres = np.array([P[60, 80], P[30, 120], P[14, 24] + [0.0, 0.0, 0.01]])  # the last by the hole
    clouds = extract_clouds(image_tensor(img), depth, centres, CAM_REF, 0.25, 1 << 20)
    for k, c in enumerate(centres):
        inside = valid.numpy() & (((P - c) ** 2).sum(-1) <= 0.25**2)
        assert clouds.n_points[k] == inside.sum() > 50
        got = clouds.points[k][clouds.valid[k]].numpy()
        want = P[inside]
        order_g, order_w = np.lexsort(got.T[::-1]), np.lexsort(want.T[::-1])
        np.testing.assert_allclose(got[order_g], want[order_w], atol=1e-12)
        np.testing.assert_allclose(clouds.colour[k][clouds.valid[k]].numpy()[order_g], img[inside][order_w],
                                   atol=1e-12)
