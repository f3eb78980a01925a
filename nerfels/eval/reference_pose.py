"""A reference relative pose re-estimated from the two depth maps alone (issue 20, docs/results.md §3.36).

The dataset's ground truth is measurably off on HoloLens (§3.32: the SIFT matches contradict
it depth-free on 22 of 22 pairs), so a drift "from the truth" mixes the methods' error with
the truth's.  ``refine_reference`` starts at the file's relative pose and refines it with
data no evaluated photometric method reads, **the query's depth**, and nothing else:
point-to-plane ICP between the reference depth map's points (source, reference camera) and
the query depth map's points (target, query camera, normals from its neighbours), geometry
only (no colour, no keypoints), coarse to fine over ``max_distance_m`` with a Tukey kernel.
ICP maps source onto target, so its transform is ``T_query_ref`` (docs/conventions.md).

Depth pixels next to a depth edge (a 4-neighbour whose depth differs by more than
``edge_rel`` of the pixel's) are dropped: the flying pixels of a sensor's depth and the
occluding contours, where the two views' surfaces do not correspond.

``info`` holds the shift from the start (``shift_r_deg``, ``shift_t_m``), ICP's fitness
(the share of source points with a target within the last distance) and inlier RMSE, the
number of correspondences, the formal per-axis standard deviations of the estimate
(``sigma_r_deg``, ``sigma_t_m``: ``s^2 (J^T J)^-1`` of the point-to-plane residuals at the
result, ``s`` their ``1.4826 MAD``, the left twist ``[omega, v]`` in the query frame; depth
noise is correlated across neighbouring pixels, so these are lower bounds), and, with
``check_reverse``, the same ICP run the other way (query onto reference, from the start's
inverse): ``reverse_r_deg`` / ``reverse_t_m`` is its distance from the forward result, a
repeatability figure that the formal sigma does not capture; over ``max_reverse_r_deg`` /
``max_reverse_t_m`` the pair falls back (measured on HoloLens: ICP wandered 8.3 deg on a pair
whose directions disagreed by 3.5 deg; the other pairs agree within 0.1 deg / 0.5 cm).

A result that fails (too few valid depth points, fitness under ``min_fitness``, a
non-rigid transform) returns the start with ``info["status"] = "fallback"`` and the reason.

Tests: tests/eval/test_reference_pose.py (the synthetic room's exact depth and poses: from
the truth it stays within 0.01 deg / 0.5 mm; from a truth carrying a planted 0.3 deg / 1 cm
error it returns to the truth within 0.02 deg / 1 mm; the reverse check agrees; bad input).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from nerfels.data.frame import Frame
from nerfels.geometry.numpy_ops import invert_pose, is_rigid, nearest_rigid, pose_errors_np


@dataclass(frozen=True)
class ReferenceConfig:
    """Point-to-plane ICP on the two depth maps (module docstring)."""

    max_distance_m: tuple[float, ...] = (0.08, 0.04, 0.02, 0.01)  # correspondence distance per stage
    iterations: int = 50  # per stage
    voxel_m: float = 0.01  # both clouds voxel-downsampled (0: no downsampling)
    normal_radius_m: float = 0.05  # target normals from neighbours within this radius
    normal_max_nn: int = 30
    depth_min: float = 0.1
    depth_max: float = 10.0
    edge_rel: float = 0.03  # a pixel whose 4-neighbour differs by more than this share is dropped
    min_points: int = 500
    min_fitness: float = 0.3
    check_reverse: bool = True
    max_reverse_r_deg: float = 0.25  # the two directions disagree by more: fallback (ICP wandered)
    max_reverse_t_m: float = 0.01

    def __post_init__(self):
        if not self.max_distance_m or any(not (d > 0) for d in self.max_distance_m):
            raise ValueError(f"ReferenceConfig.max_distance_m must be positive distances, got {self.max_distance_m}")
        if self.iterations < 1 or self.voxel_m < 0 or self.edge_rel <= 0:
            raise ValueError(f"ReferenceConfig: bad iterations / voxel_m / edge_rel: {self}")


def depth_points(frame: Frame, config: ReferenceConfig = ReferenceConfig()) -> np.ndarray:  # [N, 3] camera frame
    """The frame's valid depth pixels away from depth edges, back-projected into its camera."""
    d = np.asarray(frame.depth, np.float64)
    if d.ndim != 2 or d.shape != (frame.height, frame.width):
        raise ValueError(f"frame {frame.name}: depth has shape {d.shape}, expected {(frame.height, frame.width)}")
    ok = np.isfinite(d) & (d >= config.depth_min) & (d <= config.depth_max)
    dz = np.where(ok, d, np.nan)
    edge = np.zeros_like(ok)
    for axis in (0, 1):
        diff = np.abs(np.diff(dz, axis=axis))  # NaN next to an invalid pixel: treated as an edge
        bad = ~(diff <= config.edge_rel * np.fmin(np.take(dz, range(dz.shape[axis] - 1), axis),
                                                  np.take(dz, range(1, dz.shape[axis]), axis)))
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        edge[tuple(lo)] |= bad
        edge[tuple(hi)] |= bad
    keep = ok & ~edge
    v, u = np.nonzero(keep)
    z = d[v, u]
    K = np.asarray(frame.K, np.float64)
    x = (u - K[0, 2] - K[0, 1] * (v - K[1, 2]) / K[1, 1]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], 1)


def _cloud(o3d, pts: np.ndarray, config: ReferenceConfig, normals: bool):
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(pts, np.float64)))
    if config.voxel_m > 0:
        pc = pc.voxel_down_sample(config.voxel_m)
    if normals:
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=config.normal_radius_m,
                                                                 max_nn=config.normal_max_nn))
        pc.orient_normals_towards_camera_location(np.zeros(3))
    return pc


def _icp(o3d, src, tgt, T0: np.ndarray, config: ReferenceConfig):
    reg = o3d.pipelines.registration
    T = T0.copy()
    res = None
    for dist in config.max_distance_m:
        est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=dist))
        res = reg.registration_icp(src, tgt, dist, T, est,
                                   reg.ICPConvergenceCriteria(relative_fitness=1e-9, relative_rmse=1e-9,
                                                              max_iteration=config.iterations))
        T = np.array(res.transformation, np.float64)
    return T, res


def _formal_sigma(src_pts: np.ndarray, tgt, T: np.ndarray, dist: float) -> dict:
    """Per-axis standard deviations of the point-to-plane estimate at ``T`` (module docstring)."""
    from scipy.spatial import cKDTree

    q = np.asarray(tgt.points)
    n = np.asarray(tgt.normals)
    p = src_pts @ T[:3, :3].T + T[:3, 3]  # [N, 3] in the query camera
    dd, idx = cKDTree(q).query(p, distance_upper_bound=dist)
    m = np.isfinite(dd)
    if m.sum() < 6:
        return {"sigma_r_deg": [math.nan] * 3, "sigma_t_m": [math.nan] * 3, "residual_scale_m": math.nan}
    p, qq, nn = p[m], q[idx[m]], n[idx[m]]
    r = np.einsum("ij,ij->i", nn, p - qq)
    J = np.concatenate([np.cross(p, nn), nn], 1)  # [M, 6] d r / d [omega, v] (left twist)
    s = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    w = (np.abs(r) < 3 * max(s, 1e-9)).astype(np.float64)  # the Tukey kernel's inliers, roughly
    H = (J * w[:, None]).T @ J
    try:
        cov = s ** 2 * np.linalg.inv(H)
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.nan)
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    return {"sigma_r_deg": np.degrees(sd[:3]).tolist(), "sigma_t_m": sd[3:].tolist(), "residual_scale_m": s,
            "n_sigma_points": int(w.sum())}


def refine_reference(ref_frame: Frame, query_frame: Frame, T_init: np.ndarray,  # [4, 4] T_query_ref
                     config: ReferenceConfig = ReferenceConfig()) -> tuple[np.ndarray, dict]:
    """``T_query_ref`` refined from ``T_init`` by point-to-plane ICP of the reference depth's
    points onto the query depth's (module docstring); ``(T [4, 4] float64, info)``."""
    from nerfels.methods.dense import _open3d

    T0 = nearest_rigid(np.asarray(T_init, np.float64))
    o3d = _open3d()
    info: dict = {"config": asdict(config), "status": "ok", "message": ""}
    ps, pq = depth_points(ref_frame, config), depth_points(query_frame, config)
    info["n_points_ref"], info["n_points_query"] = int(len(ps)), int(len(pq))

    def fallback(why: str):
        info.update(status="fallback", message=why, shift_r_deg=0.0, shift_t_m=0.0)
        return T0.copy(), info

    if min(len(ps), len(pq)) < config.min_points:
        return fallback(f"too few valid depth points off the depth edges ({len(ps)} reference, {len(pq)} query; "
                        f"min_points {config.min_points})")
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        src, tgt = _cloud(o3d, ps, config, normals=False), _cloud(o3d, pq, config, normals=True)
        T, res = _icp(o3d, src, tgt, T0, config)
        ok, why = is_rigid(T, tol=1e-6)
        if not ok:
            return fallback(f"ICP returned a non-rigid transform ({why})")
        T = nearest_rigid(T)
        info.update(fitness=float(res.fitness), inlier_rmse_m=float(res.inlier_rmse),
                    n_correspondences=int(len(np.asarray(res.correspondence_set))))
        if res.fitness < config.min_fitness:
            return fallback(f"ICP fitness {res.fitness:.3f} under min_fitness {config.min_fitness}")
        info.update(_formal_sigma(np.asarray(src.points), tgt, T, config.max_distance_m[-1]))
        if config.check_reverse:
            src_r, tgt_r = _cloud(o3d, pq, config, normals=False), _cloud(o3d, ps, config, normals=True)
            T_rev, res_r = _icp(o3d, src_r, tgt_r, invert_pose(T0), config)
            t_d, r_d = pose_errors_np(invert_pose(nearest_rigid(T_rev, tol=1e-5)), T)
            info.update(reverse_r_deg=float(r_d), reverse_t_m=float(t_d), reverse_fitness=float(res_r.fitness))
            if not (r_d <= config.max_reverse_r_deg and t_d <= config.max_reverse_t_m):
                return fallback(f"ICP's two directions disagree by {r_d:.3f} deg / {100 * t_d:.2f} cm (max "
                                f"{config.max_reverse_r_deg} deg / {100 * config.max_reverse_t_m:.2f} cm)")
    t_s, r_s = pose_errors_np(T, T0)
    info.update(shift_r_deg=float(r_s), shift_t_m=float(t_s))
    return T, info
