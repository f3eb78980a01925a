"""Geometry: SO(3)/SE(3), pinhole cameras, rays, depth to points and normals.

Torch functions are batched over leading dimensions and differentiable;
``numpy_ops`` has float64 numpy versions for I/O and evaluation code.  Names are
resolved lazily (PEP 562) so ``import nerfels.geometry.numpy_ops`` does not pay for
importing torch.
"""

import importlib

_EXPORTS = {
    "PinholeCamera": "camera",
    "depth_to_points": "depth", "depth_to_normals": "depth",
    "compose": "se3", "make_pose": "se3", "pose_errors": "se3", "random_se3": "se3", "rotate_vectors": "se3",
    "se3_exp": "se3", "se3_inverse": "se3", "se3_log": "se3", "transform_points": "se3",
    "hat": "so3", "random_rotation": "so3", "rotation_angle": "so3", "so3_exp": "so3", "so3_log": "so3",
    "vee": "so3",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
