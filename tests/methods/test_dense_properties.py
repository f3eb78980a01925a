"""The ``dense`` method against computations of our own, on a synthetic room pair with
``fx != fy`` and an off-centre principal point (every other dense test has fx = fy):

- Open3D's odometry recovers the true pose of that pair (a swapped fx/fy, or cx/cy, in
  the intrinsic handed to Open3D does not);
- the reported energy equals numpy's: correspondences found as Open3D's
  ``compute_correspondence`` defines them (each reference pixel moved by the pose,
  rounded to the query pixel, depths within ``depth_diff_max``), intensities ``(0.299 R + 0.587 G + 0.114 B) / 255``, at two poses.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("open3d", reason="the dense method needs the 'dense' extra (open3d-cpu)")

from nerfels.data.frame import Frame  # noqa: E402
from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose  # noqa: E402
from nerfels.methods.dense import LAMBDA_HYBRID_DEPTH, DenseConfig, refine_dense  # noqa: E402
from nerfels.solve.joint import perturb_pose  # noqa: E402

W, H = 240, 180
K = np.array([[250.0, 0.0, 124.3], [0.0, 205.0, 86.1], [0.0, 0.0, 1.0]])  # fx != fy, cx != cy
ROOM = DenseConfig(depth_max=6.0)


@pytest.fixture(scope="module")
def anisotropic_pair() -> tuple[Frame, Frame, np.ndarray]:
    from nerfels.data.synth import SynthConfig, build_room, render_frame, room_trajectory

    config = SynthConfig(frames=60, width=W, height=H)
    scene = build_room(config)
    poses, _ = room_trajectory(scene, config)
    frames = []
    for i in (0, 1):
        rgb, depth, _ = render_frame(scene, K, poses[i], W, H)
        frames.append(Frame(f"frame-{i:06d}", rgb, depth, K.copy(), poses[i]))
    return frames[0], frames[1], relative_pose(poses[0], poses[1])


@pytest.mark.parametrize("seed", [0, 1])
def test_recovers_the_true_pose_with_distinct_focal_lengths(anisotropic_pair, seed):
    ref, query, T_gt = anisotropic_pair
    T0 = perturb_pose(T_gt, 0.02, 1.0, seed)
    res = refine_dense(ref, query, T0, ROOM)
    assert res.status == "ok", res.message
    t_err, r_err = pose_errors_np(res.T_query_ref, T_gt)
    assert t_err < 3e-3 and r_err < 0.1, (t_err, r_err)


def _intensity(rgb: np.ndarray) -> np.ndarray:
    rgb = rgb.astype(np.float64)
    return (0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]) / 255.0


def _energy_by_hand(ref: Frame, query: Frame, T: np.ndarray, config: DenseConfig) -> dict:
    """The hybrid energy over correspondences computed here (module docstring)."""
    def usable(d):
        d = np.asarray(d, np.float64)
        return np.where(np.isfinite(d) & (d > 0) & (d >= config.depth_min) & (d <= config.depth_max), d, 0.0)

    ds, dt = usable(ref.depth), usable(query.depth)
    v, u = np.nonzero(ds > 0)
    z = ds[v, u]
    X = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)
    p = X @ T[:3, :3].T + T[:3, 3]
    ut = np.floor(K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2] + 0.5).astype(np.int64)  # the nearest pixel centre
    vt = np.floor(K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2] + 0.5).astype(np.int64)
    ok = (ut >= 0) & (ut < W) & (vt >= 0) & (vt < H)
    ok[ok] &= dt[vt[ok], ut[ok]] > 0
    ok[ok] &= np.abs(p[ok, 2] - dt[vt[ok], ut[ok]]) <= config.depth_diff_max
    keep = np.flatnonzero(ok)  # every such source pixel (measured: Open3D 0.20 lets two share a query pixel)
    Is, It = _intensity(ref.rgb), _intensity(query.rgb)
    photo = np.mean((Is[v[keep], u[keep]] - It[vt[keep], ut[keep]]) ** 2)
    geo = np.mean((p[keep, 2] - dt[vt[keep], ut[keep]]) ** 2)
    return {"photometric": photo, "geometric": geo, "n_correspondences": len(keep),
            "total": 0.032 * photo + 0.968 * geo}


def test_reported_energy_is_numpys_at_two_poses(anisotropic_pair):
    ref, query, T_gt = anisotropic_pair
    assert LAMBDA_HYBRID_DEPTH == 0.968
    T0 = perturb_pose(T_gt, 0.03, 1.5, 3)
    res = refine_dense(ref, query, T0, ROOM)
    assert res.status == "ok"
    for T, got in ((T0, res.loss_initial), (res.T_query_ref, res.loss_final)):
        want = _energy_by_hand(ref, query, T, ROOM)
        assert got["n_correspondences"] == want["n_correspondences"]
        assert want["n_correspondences"] > 0.3 * W * H
        for key in ("photometric", "geometric", "total"):
            assert got[key] == pytest.approx(want[key], rel=1e-6), key
    # the two terms differ by orders of magnitude: swapped weights would be far off
    assert res.loss_initial["photometric"] > 10 * res.loss_initial["geometric"]
    assert res.loss_final["total"] < res.loss_initial["total"]
