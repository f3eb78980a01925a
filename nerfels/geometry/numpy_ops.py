"""Small numpy helpers for I/O code and evaluation (float64, no autograd).

The torch functions in ``se3.py`` are the reference; these are the same formulas for
code that lives on arrays read from disk.  Shapes follow the same conventions.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Rigid inverse of ``T [..., 4, 4]``."""
    T = np.asarray(T, dtype=np.float64)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1
    return out


def transform_points_np(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply ``T_a_b [4, 4]`` to ``p_b [..., 3]`` -> ``p_a [..., 3]``."""
    T = np.asarray(T, dtype=np.float64)
    return np.asarray(p) @ T[:3, :3].T + T[:3, 3]


def relative_pose(T_world_ref: np.ndarray, T_world_query: np.ndarray) -> np.ndarray:
    """``T_query_ref = inv(T_world_query) @ T_world_ref`` ``[..., 4, 4]``."""
    return invert_pose(T_world_query) @ np.asarray(T_world_ref, dtype=np.float64)


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Geodesic angle of ``R [..., 3, 3]`` in degrees (atan2 form, accurate near 0 and 180)."""
    R = np.asarray(R, dtype=np.float64)
    s = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1) / 2
    return np.degrees(np.arctan2(np.linalg.norm(s, axis=-1), c))


def pose_errors_np(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[np.ndarray | float, np.ndarray | float]:
    """(translation error, rotation error in degrees) of ``T_est`` against ``T_gt``."""
    T_est = np.asarray(T_est, dtype=np.float64)
    T_gt = np.asarray(T_gt, dtype=np.float64)
    t_err = np.linalg.norm(T_est[..., :3, 3] - T_gt[..., :3, 3], axis=-1)
    r_err = rotation_angle_deg(np.swapaxes(T_est[..., :3, :3], -1, -2) @ T_gt[..., :3, :3])
    if t_err.ndim == 0:
        return float(t_err), float(r_err)
    return t_err, r_err


def is_rigid(T: np.ndarray, tol: float = 1e-3) -> tuple[bool, str]:
    """Whether ``T [4, 4]`` is a finite rigid transform; the reason when it is not."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        return False, f"expected a 4x4 matrix, got shape {T.shape}"
    if not np.all(np.isfinite(T)):
        return False, "contains nan or inf"
    R = T[:3, :3]
    ortho = np.abs(R.T @ R - np.eye(3)).max()
    if ortho > tol:
        return False, f"rotation part is not orthonormal (max |R^T R - I| = {ortho:.2e} > {tol:g})"
    det = np.linalg.det(R)
    if abs(det - 1) > tol:
        return False, f"rotation part has determinant {det:.6f}, expected +1"
    if np.abs(T[3] - [0, 0, 0, 1]).max() > tol:
        return False, f"last row is {T[3].tolist()}, expected [0, 0, 0, 1]"
    return True, ""


def nearest_rigid(T: np.ndarray, tol: float = 1e-3) -> np.ndarray:
    """The rigid transform nearest ``T [4, 4]``: ``[4, 4]`` float64 with the rotation part
    replaced by its nearest rotation in the Frobenius norm (the polar factor ``U V^T`` of
    the SVD ``R = U S V^T``) and the last row set to ``[0, 0, 0, 1]``.

    Pose files store float32 (HoloLens' ``poses.txt``): their rotations are orthonormal
    to about 1e-6 only, which the solvers' rigidity checks (1e-6) refuse.  ``T`` must be
    rigid within ``tol`` (``is_rigid``) already: ValueError with the reason otherwise, so
    a wrong matrix is never silently turned into some rotation.  A matrix rigid to 1e-12
    already (a solver's pose) is returned unchanged, bit for bit.
    """
    ok, why = is_rigid(T, tol=tol)
    if not ok:
        raise ValueError(why)
    T = np.asarray(T, dtype=np.float64)
    if is_rigid(T, tol=1e-12)[0] and (T[3] == [0, 0, 0, 1]).all():
        return T.copy()  # rigid to rounding already (a solver's pose): kept bit for bit
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = np.eye(4)
    out[:3, :3] = U @ Vt  # det(U Vt) = +1: is_rigid checked det(R) ~ 1
    out[:3, 3] = T[:3, 3]
    return out


# ---------------------------------------------------------------- SE(3) exp / log
def hat_np(v: np.ndarray) -> np.ndarray:  # [3] -> [3, 3]
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def se3_exp_np(xi: np.ndarray) -> np.ndarray:  # [6] [omega, v] -> [4, 4]
    """The SE(3) exponential of ``xi = [omega, v]`` (float64)."""
    xi = np.asarray(xi, np.float64)
    w, v = xi[:3], xi[3:]
    th = float(np.linalg.norm(w))
    W = hat_np(w)
    if th < 1e-8:
        R = np.eye(3) + W + 0.5 * W @ W
        V = np.eye(3) + 0.5 * W + W @ W / 6.0
    else:
        R = Rotation.from_rotvec(w).as_matrix()
        V = np.eye(3) + (1 - math.cos(th)) / th ** 2 * W + (th - math.sin(th)) / th ** 3 * W @ W
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, V @ v
    return T


def se3_log_np(T: np.ndarray) -> np.ndarray:  # [4, 4] -> [6]
    """The SE(3) logarithm ``[omega, v]`` of a rigid ``T`` (rotation below pi)."""
    T = np.asarray(T, np.float64)
    w = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    th = float(np.linalg.norm(w))
    W = hat_np(w)
    if th < 1e-8:
        V_inv = np.eye(3) - 0.5 * W + W @ W / 12.0
    else:
        V_inv = np.eye(3) - 0.5 * W + (1 - th * math.sin(th) / (2 * (1 - math.cos(th)))) / th ** 2 * W @ W
    return np.concatenate([w, V_inv @ T[:3, 3]])
