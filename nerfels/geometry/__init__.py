"""Geometry: SO(3)/SE(3), pinhole cameras, rays, depth to points and normals.

Torch functions are batched over leading dimensions and differentiable;
``numpy_ops`` has float64 numpy versions for I/O and evaluation code.
"""

from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.depth import depth_to_normals, depth_to_points
from nerfels.geometry.se3 import (compose, make_pose, pose_errors, random_se3, rotate_vectors, se3_exp,
                                  se3_inverse, se3_log, transform_points)
from nerfels.geometry.so3 import hat, random_rotation, rotation_angle, so3_exp, so3_log, vee

__all__ = [
    "PinholeCamera", "depth_to_points", "depth_to_normals", "compose", "make_pose", "pose_errors", "random_se3",
    "rotate_vectors", "se3_exp", "se3_inverse", "se3_log", "transform_points", "hat", "random_rotation",
    "rotation_angle", "so3_exp", "so3_log", "vee",
]
