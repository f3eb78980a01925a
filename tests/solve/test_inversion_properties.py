"""The inversion's crop geometry with an anisotropic, off-centre camera and an off-centre
keypoint (nerfels.solve.inversion): the existing checks use fx = fy and a keypoint at
the principal point, where a swapped axis changes nothing.

- ``reference_crop``: the sphere centre is the keypoint back-projected through the
  camera (fx for u, fy for v) and projects to the crop's centre pixel;
- ``depth_pose`` on a tilted plane: +z is the plane's normal (facing the camera) and the
  origin lies on the plane, near the keypoint's point.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from nerfels.geometry.camera import PinholeCamera
from nerfels.solve.inversion import depth_pose, reference_crop

CAM = PinholeCamera(fx=74.0, fy=57.0, cx=29.2, cy=35.7, width=72, height=60)
NORMAL = np.array([0.35, -0.25, -1.0]) / np.linalg.norm([0.35, -0.25, -1.0])  # plane n . X = -2, facing the camera


def _plane_depth() -> np.ndarray:
    v, u = np.mgrid[0:CAM.height, 0:CAM.width].astype(np.float64)
    rays = np.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, np.ones_like(u)], -1)
    return (-2.0 / (rays @ NORMAL)).astype(np.float32)  # z-depth: the rays have z = 1


def test_reference_crop_and_depth_pose_with_an_anisotropic_camera():
    depth = _plane_depth()
    rgb = np.full((CAM.height, CAM.width, 3), 128, np.uint8)
    for xy in (np.array([22.6, 41.3]), np.array([47.1, 24.8])):
        z = float(depth[int(round(xy[1])), int(round(xy[0]))])
        crop = reference_crop(rgb, depth, CAM, xy, z, 0.3, 24)
        c = crop.center_cam.numpy()
        np.testing.assert_allclose(c, [(xy[0] - CAM.cx) / CAM.fx * z, (xy[1] - CAM.cy) / CAM.fy * z, z], atol=1e-12)
        fx, fy, cx, cy = crop.K_crop
        np.testing.assert_allclose([fx * c[0] / c[2] + cx, fy * c[1] / c[2] + cy], [11.5, 11.5], atol=1e-9)
        assert math.isclose(fx / fy, CAM.fx / CAM.fy, rel_tol=1e-9)  # one scale for both axes
        T = depth_pose(crop)
        assert T is not None
        n = torch.as_tensor(NORMAL)
        assert math.degrees(math.acos(min(1.0, float(T[:3, 2] @ n)))) < 0.5
        # the origin lies on the plane (to the resampled crop depth's ~0.3 mm)
        assert abs(float(T[:3, 3] @ n) + 2.0) < 1e-3
        assert float(torch.linalg.vector_norm(T[:3, 3] - crop.center_cam)) < 0.1
