"""scripts/mean_ends.py's averages against closed forms: the chordal mean of rotations spread
symmetrically about one is that one, of one rotation is itself; the mean pose's centre is the mean
of the centres (not of the translations); the distance of a pose from itself is 0 and from a known
offset is that offset."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation


def _script():
    path = Path(__file__).resolve().parents[1] / "scripts" / "mean_ends.py"
    spec = importlib.util.spec_from_file_location("mean_ends", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _pose(R: np.ndarray, centre: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ centre
    return T


def test_symmetric_rotations_average_to_their_centre():
    m = _script()
    R0 = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    d = Rotation.from_rotvec([0.0, 0.02, -0.01]).as_matrix()
    Rs = np.stack([R0 @ d, R0 @ d.T])
    assert np.allclose(m.rotation_mean(Rs), R0, atol=1e-12)
    assert np.allclose(m.rotation_mean(R0[None]), R0, atol=1e-12)
    # an asymmetric set does not average to R0 (the test can fail)
    assert not np.allclose(m.rotation_mean(np.stack([R0 @ d, R0])), R0, atol=1e-6)


def test_mean_pose_takes_the_mean_centre():
    m = _script()
    R1 = Rotation.from_rotvec([0.01, 0.0, 0.0]).as_matrix()
    R2 = Rotation.from_rotvec([-0.01, 0.0, 0.0]).as_matrix()
    c1, c2 = np.array([0.1, 0.2, 0.3]), np.array([0.3, -0.2, 0.1])
    T = m.pose_mean(np.stack([_pose(R1, c1), _pose(R2, c2)]))
    assert np.allclose(T[:3, :3], np.eye(3), atol=1e-12)
    assert np.allclose(-T[:3, :3].T @ T[:3, 3], (c1 + c2) / 2, atol=1e-12)
    # the mean of the translations would differ here: the rotations differ
    t_mean = (_pose(R1, c1)[:3, 3] + _pose(R2, c2)[:3, 3]) / 2
    assert not np.allclose(T[:3, 3], t_mean, atol=1e-6)


def test_distance_reads_a_known_offset():
    m = _script()
    R = Rotation.from_rotvec([0.2, 0.1, -0.3]).as_matrix()
    A = _pose(R, np.array([0.5, 0.0, 1.0]))
    B = _pose(Rotation.from_rotvec(np.radians(0.7) * np.array([0, 0, 1.0])).as_matrix() @ R, np.array([0.5, 0.03, 1.0]))
    r, t = m.distance(A, A)
    assert r == 0.0 and t == 0.0
    r, t = m.distance(A, B)
    assert np.isclose(r, 0.7, atol=1e-9) and np.isclose(t, 3.0, atol=1e-9)
