"""Is a RANSAC pose worth trusting?  The confidence test run after PnP + RANSAC.

RANSAC always returns its best hypothesis; on a pair with few true matches that can be a
pose 180 degrees off supported by a handful of chance inliers.  ``measure_confidence``
describes the final pose's support by numbers, and ``ConfidenceConfig.check`` turns them
into a verdict with the reason in words:

- ``n_inliers`` and ``inlier_ratio``: inliers of the final pose, and their share of the
  usable 2D-3D matches (finite, lifted with depth) RANSAC saw;
- ``cells``: how many cells of a ``grid_cols x grid_rows`` grid over the query image hold
  at least one inlier (``coverage`` = their share), and ``hull_fraction``: the area of the
  inliers' convex hull over the image's (1 for inliers spread over the whole image);
- ``behind_fraction``: the share of *all* usable matches whose 3D point lies behind the
  query camera at the final pose.  Every inlier is in front of both cameras by
  construction (reference points are lifted from positive depth, and a point behind the
  query camera has an infinite reprojection error, ``pnp.reprojection_errors``), so
  cheirality is checked on the matches: a pose turned around puts the scene behind it;
- ``second_inliers`` and ``margin``: the inliers of the best pose RANSAC finds on the
  matches that are *not* inliers of the first (a second, independent hypothesis), and
  ``n_inliers / max(second_inliers, 1)``.  A true pose stands far above what chance
  consensus among outliers reaches; a chance pose does not.
- ``ambiguity``: how well the best pose at least ``ambiguity_deg`` (10 degrees) of
  rotation away from the returned one that the matches do not rule out explains the
  same usable matches, as a share of the returned pose's own support
  (``far_pose_support``).  Support is the soft inlier score ``sum max(0, 1 - (e / s)^2)``
  over the reprojection errors ``e`` (MSAC's truncated quadratic), ``s`` 3x the returned
  pose's RMS inlier error within [0.5 px, ransac_px] (``support_scale``: on real matches
  ``ransac_px``), so a pose that fits the matches at 1 px counts more than one that fits
  them at 3 px.  The far poses are P3P solutions of random triples of the matches; a far
  hypothesis competes when it is a *separate local optimum*: descended (Gauss-Newton on
  its own inliers, unconstrained) it stays far.  One that climbs back to the returned
  pose is the rim of that pose's own basin, and its support there measures the kernel's
  width in angle (``s / f``: 4 px is 1.75 degrees at a 160 px wide image's f = 131 and
  0.39 degrees at f = 585), not the matches: it competes only when the basin itself is
  wide, ``ambiguity_deg`` within ``WIDE_BASIN_SIGMAS`` (3) of the rotation's standard
  deviation that the inliers predict at their own noise (``rotation_std_deg``).  Both
  tests are in the matches' own terms (optima, and the noise measured in pixels), so one
  threshold serves every resolution.  Near 0: no pose that much off fits; near or above
  1: the matches do not tell the returned pose from one 10 degrees or more away (a small
  planar patch seen in a narrow field of view, repeated structure), so the returned pose
  may be that far off.

The default thresholds were measured on real pairs (docs/results.md §7, "A pose is ok
only when it deserves it"), not guessed; each field's docstring gives its measurement.
Measured over 291 PnP poses of sift, disk and aliked+lightglue on the HoloLens and
redkitchen pair files (273 within 10 degrees of the ground truth, 18 further off): 14 of
the 18 gross poses are chance consensus of 6-44 inliers packed into a small part of the
image (hull 0.4-3.9 % of the image, 2-5 of the 48 cells), and inlier count, inlier
ratio, margin and cheirality do not separate them from accurate poses: only the spread
does.  The other 4 (aliked+lightglue on HoloLens pairs 63-130 degrees apart: 19-81
inliers over 6-12 cells) pass every other criterion; the ambiguity (0.878-0.977, each a
separate optimum 11-13 degrees away) fails them (§7.4, §7.5).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from nerfels._config import check_fields


@dataclass(frozen=True)
class ConfidenceConfig:
    """Thresholds of the confidence test (``PnPConfig.accept``; ``--option accept_<field>=V``).

    A pose passes when every criterion holds; ``enabled=False`` reports the numbers and
    accepts every pose RANSAC returns (the behaviour before the test existed).

    Attributes:
        enabled: apply the thresholds (the numbers are measured either way).
        min_inliers: fewer inliers fail.  6, ``PnPConfig.min_inliers``: gross poses had
            6-44 inliers and accurate ones as few as 6 (HoloLens sift 0.67 deg with 7),
            so any higher default loses accurate poses without removing a gross one the
            spread keeps.  COLMAP's ``abs_pose_min_num_inliers`` (30, for registering an
            image into a model) would drop 49 of the 273 accurate poses and keep 4 gross.
        min_inlier_ratio: a lower ``n_inliers / usable matches`` fails.  0: gross poses
            had ratios 0.29-0.75, accurate ones from 0.22; COLMAP's
            ``abs_pose_min_inlier_ratio`` 0.25 removes no gross pose and loses 2 accurate.
        grid_cols, grid_rows: the grid of ``cells`` (the selection's 8 x 6 grid).
        min_cells: fewer occupied grid cells fail.  4 of 48: the chance-consensus poses
            occupied 2-5 cells; 2 of the 273 accurate poses occupy fewer than 4.
        min_hull_fraction: a smaller convex-hull area of the inliers over the image area
            fails.  0.02: every chance-consensus pose with 4 or more cells had a hull
            under 2 % (at most 1.9 %); the one with a larger hull (3.9 %) had 3 cells.
            Together with ``min_cells``: 4 of the 273 accurate poses fail.
        max_behind_fraction: a larger share of usable matches behind the query camera
            fails.  0.5: no measured pose, accurate or gross, had a single match behind
            the camera; a pose that puts most of the matched scene behind itself
            contradicts the depth it was lifted with (a safety net, not a measured cut).
        min_margin: a smaller ``n_inliers / max(second_inliers, 1)`` fails.  1: a second
            pose among the left-over matches with more support than the returned one means
            RANSAC missed the best consensus (a logical bound: gross poses had margins
            1.5-6, accurate ones from 1.29, so no measured cut separates them).
        second_iterations: RANSAC iterations of the second hypothesis (0: not run, and
            the margin criterion is skipped).
        max_ambiguity: a larger ``ambiguity`` (the soft support of the best far pose the
            matches do not rule out, over the returned pose's) fails.  0.87, measured
            (docs/results.md §7.5): the four aliked+lightglue poses 14.9-87.4 deg off on
            HoloLens read 0.878-0.977 and the accurate poses of the seven sets at most
            0.862 but 8 of 269 (0.887-0.995), so 0.87 sits in the gap (0.016 wide: a
            measured cut, not a wide margin).  Since session 8 only separate far optima
            and the rim of a wide basin compete (``far_pose_support``); the test suite's
            160x120 synthetic pairs, whose far poses were the rim of a narrow basin (0.65-
            0.89 by session 7's rule), read 0, so one threshold serves both resolutions.
            Disable the criterion with ``ambiguity_trials=0``.
        ambiguity_deg: how far (rotation angle, degrees) a pose must be from the returned
            one to count as "far": 10, the accuracy the test guards.
        ambiguity_trials: random triples of matches whose P3P solutions are the far
            poses tried (0: not measured, and the ambiguity criterion is skipped).
    """

    enabled: bool = True
    min_inliers: int = 6
    min_inlier_ratio: float = 0.0
    grid_cols: int = 8
    grid_rows: int = 6
    min_cells: int = 4
    min_hull_fraction: float = 0.02
    max_behind_fraction: float = 0.5
    min_margin: float = 1.0
    second_iterations: int = 1000
    max_ambiguity: float = 0.87
    ambiguity_deg: float = 10.0
    ambiguity_trials: int = 2000

    def __post_init__(self) -> None:
        check_fields(self, [
            ("min_inliers", isinstance(self.min_inliers, int) and self.min_inliers >= 0, "an integer >= 0"),
            ("min_inlier_ratio", 0 <= self.min_inlier_ratio <= 1, "in [0, 1]"),
            ("grid_cols", isinstance(self.grid_cols, int) and 1 <= self.grid_cols <= 1000, "an integer in [1, 1000]"),
            ("grid_rows", isinstance(self.grid_rows, int) and 1 <= self.grid_rows <= 1000, "an integer in [1, 1000]"),
            ("min_cells", isinstance(self.min_cells, int) and 0 <= self.min_cells <= self.grid_cols * self.grid_rows,
             "an integer in [0, grid_cols * grid_rows]"),
            ("min_hull_fraction", 0 <= self.min_hull_fraction <= 1, "in [0, 1]"),
            ("max_behind_fraction", 0 <= self.max_behind_fraction <= 1, "in [0, 1]"),
            ("min_margin", self.min_margin >= 0, ">= 0"),
            ("second_iterations", isinstance(self.second_iterations, int) and 0 <= self.second_iterations <= 10**6,
             "an integer in [0, 1000000]"),
            ("max_ambiguity", self.max_ambiguity >= 0, ">= 0"),
            ("ambiguity_deg", 0 < self.ambiguity_deg <= 180, "in (0, 180] degrees"),
            # Each trial keeps up to 4 poses of [M, 3] work: 10^5 trials is minutes already.
            ("ambiguity_trials", isinstance(self.ambiguity_trials, int) and 0 <= self.ambiguity_trials <= 10**5,
             "an integer in [0, 100000]"),
        ])

    def check(self, c: "PoseConfidence") -> str:
        """``""`` when ``c`` passes every threshold (or the test is off), else the reason:
        ``"low confidence: 8 of 24 inliers (33%), ...; needs ..."`` naming what failed."""
        if not self.enabled:
            return ""
        needs = []
        if c.n_inliers < self.min_inliers:
            needs.append(f"at least {self.min_inliers} inliers (accept_min_inliers)")
        if c.inlier_ratio < self.min_inlier_ratio:
            needs.append(f"an inlier ratio of at least {self.min_inlier_ratio:.0%} (accept_min_inlier_ratio)")
        if c.cells < self.min_cells:
            needs.append(f"inliers in at least {self.min_cells} of the {self.grid_cols}x{self.grid_rows} grid cells "
                         f"(accept_min_cells)")
        if c.hull_fraction < self.min_hull_fraction:
            needs.append(f"an inlier hull of at least {self.min_hull_fraction:.0%} of the image "
                         f"(accept_min_hull_fraction)")
        if c.behind_fraction > self.max_behind_fraction:
            needs.append(f"at most {self.max_behind_fraction:.0%} of the matches behind the camera "
                         f"(accept_max_behind_fraction)")
        if c.second_inliers is not None and c.margin < self.min_margin:
            needs.append(f"{self.min_margin:g}x the inliers of the second-best pose (accept_min_margin)")
        if c.ambiguity is not None and c.ambiguity > self.max_ambiguity:
            needs.append(f"no pose {self.ambiguity_deg:g} degrees or more away explaining the matches more than "
                         f"{self.max_ambiguity:.0%} as well (accept_max_ambiguity)")
        if not needs:
            return ""
        return f"low confidence: {c.describe()}; needs {', '.join(needs)}"


@dataclass(frozen=True)
class PoseConfidence:
    """The criteria values of one pose (see the module docstring).

    ``second_inliers`` is None when no second hypothesis was run (``margin`` is then inf);
    ``ambiguity`` None when it was not measured (``ambiguity_trials=0``, or a record
    written before it existed).
    """

    n_inliers: int
    n_usable: int
    inlier_ratio: float
    cells: int
    grid_cells: int
    coverage: float
    hull_fraction: float
    behind_fraction: float
    second_inliers: int | None
    margin: float
    ambiguity: float | None = None
    ambiguity_deg: float = 10.0

    def describe(self) -> str:
        """``"8 of 24 inliers (33%), spread over 4% of the image (3 of 48 grid cells), 0% of
        the matches behind the camera, 1.1x the second-best pose's 7"`` (the hull's share
        with one decimal under 10 %)."""
        hull = f"{self.hull_fraction:.1%}" if self.hull_fraction < 0.0995 else f"{self.hull_fraction:.0%}"
        text = (f"{self.n_inliers} of {self.n_usable} inliers ({self.inlier_ratio:.0%}), spread over "
                f"{hull} of the image ({self.cells} of {self.grid_cells} grid cells), "
                f"{self.behind_fraction:.0%} of the matches behind the camera")
        if self.second_inliers is not None:
            text += f", {self.margin:.1f}x the second-best pose's {self.second_inliers}"
        if self.ambiguity is not None:
            text += (f", a pose {self.ambiguity_deg:g} degrees or more away explains the matches "
                     f"{self.ambiguity:.0%} as well")
        return text

    def to_dict(self) -> dict[str, Any]:
        return {"n_inliers": self.n_inliers, "n_usable": self.n_usable, "inlier_ratio": self.inlier_ratio,
                "cells": self.cells, "grid_cells": self.grid_cells, "coverage": self.coverage,
                "hull_fraction": self.hull_fraction,
                "behind_fraction": self.behind_fraction, "second_inliers": self.second_inliers,
                "margin": self.margin, "ambiguity": self.ambiguity, "ambiguity_deg": self.ambiguity_deg}


def describe_confidence(values: dict[str, Any]) -> str:
    """``PoseConfidence.describe`` of a ``to_dict()`` (as ``PoseResult.confidence`` and
    results.json hold it)."""
    return PoseConfidence(**values).describe()


def convex_hull_area(xy: np.ndarray) -> float:  # xy [N, 2]
    """Area of the convex hull of ``xy`` (0 for fewer than 3 points or collinear ones):
    Andrew's monotone chain, then the shoelace formula."""
    pts = np.unique(np.asarray(xy, np.float64), axis=0)
    if len(pts) < 3:
        return 0.0
    pts = pts[np.lexsort((pts[:, 1], pts[:, 0]))]

    def half(points: np.ndarray) -> list:
        chain: list = []
        for p in points:
            while len(chain) >= 2:
                (ax, ay), (bx, by) = chain[-2], chain[-1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) > 0:
                    break
                chain.pop()
            chain.append(p)
        return chain

    hull = np.array(half(pts)[:-1] + half(pts[::-1])[:-1])
    if len(hull) < 3:
        return 0.0
    x, y = hull[:, 0], hull[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def occupied_cells(xy: np.ndarray, width: int, height: int, cols: int, rows: int) -> int:  # xy [N, 2]
    """How many of the ``cols x rows`` cells over the image ``[-0.5, W - 0.5] x [-0.5, H -
    0.5]`` (docs/conventions.md) hold at least one of ``xy``; points outside count nowhere."""
    xy = np.asarray(xy, np.float64)
    u = np.floor((xy[:, 0] + 0.5) * cols / width).astype(np.int64)
    v = np.floor((xy[:, 1] + 0.5) * rows / height).astype(np.int64)
    inside = (u >= 0) & (u < cols) & (v >= 0) & (v < rows)
    return int(len(np.unique(v[inside] * cols + u[inside])))


def grid_coverage(xy: np.ndarray, width: int, height: int, cols: int, rows: int) -> float:  # xy [N, 2]
    """``occupied_cells`` as a share of the ``cols x rows`` cells."""
    return occupied_cells(xy, width, height, cols, rows) / (cols * rows)


def behind_fraction(T_query_ref: np.ndarray, points_ref: np.ndarray) -> float:  # [4, 4], [M, 3]
    """Share of ``points_ref`` whose depth in the query camera is not positive."""
    if len(points_ref) == 0:
        return 0.0
    z = points_ref @ T_query_ref[2, :3] + T_query_ref[2, 3]
    return float(np.mean(z <= 1e-9))


def measure_confidence(
    T_query_ref: np.ndarray,  # [4, 4]
    points_ref: np.ndarray,  # [M, 3] the usable matches RANSAC saw
    xy_query: np.ndarray,  # [M, 2]
    inliers: np.ndarray,  # [M] bool
    width: int,
    height: int,
    config: ConfidenceConfig = ConfidenceConfig(),
    second_inliers: int | None = None,
    ambiguity: float | None = None,
) -> PoseConfidence:
    """The criteria values of the pose ``T_query_ref`` with ``inliers`` among the usable
    matches (``second_inliers``: the second hypothesis's inlier count, if one was run;
    ``ambiguity``: ``far_pose_support``'s ratio, if measured)."""
    inliers = np.asarray(inliers, bool)
    n_inl, n = int(inliers.sum()), len(inliers)
    xy_in = np.asarray(xy_query, np.float64)[inliers]
    margin = float("inf") if second_inliers is None else n_inl / max(int(second_inliers), 1)
    cells = occupied_cells(xy_in, width, height, config.grid_cols, config.grid_rows)
    grid_cells = config.grid_cols * config.grid_rows
    return PoseConfidence(
        n_inliers=n_inl,
        n_usable=n,
        inlier_ratio=n_inl / n if n else 0.0,
        cells=cells,
        grid_cells=grid_cells,
        coverage=cells / grid_cells,
        hull_fraction=convex_hull_area(xy_in) / float(width * height),
        behind_fraction=behind_fraction(np.asarray(T_query_ref, np.float64), np.asarray(points_ref, np.float64)),
        second_inliers=None if second_inliers is None else int(second_inliers),
        margin=margin,
        ambiguity=None if ambiguity is None else float(ambiguity),
        ambiguity_deg=float(config.ambiguity_deg),
    )


def soft_support(errors: np.ndarray, threshold_px: float) -> float:  # errors [M]
    """``sum max(0, 1 - (e / threshold_px)^2)`` over the reprojection errors (inf, behind
    the camera, counts 0): MSAC's truncated quadratic as a score, 1 per exact match."""
    e = np.asarray(errors, np.float64)
    e = np.where(np.isfinite(e), e, np.inf)
    return float(np.clip(1.0 - (e / threshold_px) ** 2, 0.0, None).sum())


def support_scale(errors: np.ndarray, threshold_px: float, floor_px: float = 0.5) -> float:  # errors [M]
    """The soft support's scale for a pose whose reprojection errors are ``errors``: 3x
    the RMS error of its inliers (errors <= ``threshold_px``), within ``[floor_px,
    threshold_px]``.  "Explains the matches as well" is judged at the precision the pose
    itself reaches: on exact matches a far pose 1 px off everywhere explains nothing, on
    real matches (RMS 1.4-2.5 px) it is mostly the RANSAC threshold."""
    e = np.asarray(errors, np.float64)
    inl = np.isfinite(e) & (e <= threshold_px)
    if not inl.any():
        return float(threshold_px)
    rms = float(np.sqrt(np.mean(e[inl] ** 2)))
    return float(min(max(3.0 * rms, floor_px), threshold_px))


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:  # [..., 3, 3], [3, 3] -> [...]
    """Angle of ``R_a R_b^T`` in degrees."""
    c = (np.einsum("...ij,ij->...", R_a, R_b) - 1.0) / 2.0  # trace(R_a R_b^T)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def _errors(R: np.ndarray, t: np.ndarray, X: np.ndarray, xy: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Reprojection errors ``[P, M]`` of the poses ``R [P, 3, 3], t [P, 3]``; inf behind the camera."""
    p = X @ np.swapaxes(R, 1, 2) + t[:, None, :]  # [P, M, 3]
    z = p[..., 2]
    front = z > 1e-9
    zs = np.where(front, z, 1.0)
    u = K[0, 0] * p[..., 0] / zs + K[0, 1] * p[..., 1] / zs + K[0, 2]
    v = K[1, 1] * p[..., 1] / zs + K[1, 2]
    err = np.hypot(u - xy[None, :, 0], v - xy[None, :, 1])
    return np.where(front, err, np.inf)


def _p3p(bearings: np.ndarray, X: np.ndarray, xy: np.ndarray, K: np.ndarray, solver: str) -> list:
    """``[(R, t)]``: the P3P solutions of three matches (poselib's, or OpenCV's)."""
    if solver == "poselib":
        import poselib

        return [(np.asarray(p.R, np.float64), np.asarray(p.t, np.float64)) for p in poselib.p3p(bearings, X)]
    import cv2

    try:
        n, rvecs, tvecs = cv2.solveP3P(X.astype(np.float64), xy.astype(np.float64), K.astype(np.float64), None,
                                       flags=cv2.SOLVEPNP_P3P)
    except cv2.error:  # a degenerate triple
        return []
    return [(cv2.Rodrigues(r)[0], np.asarray(t, np.float64).ravel()) for r, t in zip(rvecs[:n], tvecs[:n])]


def _refine(R: np.ndarray, t: np.ndarray, X: np.ndarray, xy: np.ndarray, K: np.ndarray, scale_px: float,
            iterations: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton with Cauchy weights (scale ``scale_px``) on the reprojection errors of
    ``X -> xy`` from ``(R, t)``, the pose perturbed on the left (``exp(xi) T``)."""
    from scipy.spatial.transform import Rotation

    for _ in range(iterations):
        if not ((X @ R.T + t)[:, 2] > 1e-9).all():
            break
        uv, J = _jacobian(R, t, X, K)  # [N, 2], [N, 2, 6]
        r = uv - xy  # [N, 2]
        w = 1.0 / (1.0 + (r**2).sum(-1) / scale_px**2)  # Cauchy IRLS weight
        A = np.einsum("n,nij,nik->jk", w, J, J)
        g = np.einsum("n,nij,ni->j", w, J, r)
        try:
            xi = -np.linalg.solve(A, g)
        except np.linalg.LinAlgError:
            break
        dR = Rotation.from_rotvec(xi[:3]).as_matrix()
        R, t = dR @ R, dR @ t + xi[3:]  # exp(xi) ~ (dR, v) for the small steps of the end game
        if np.linalg.norm(xi) < 1e-10:
            break
    return R, t


def _jacobian(R: np.ndarray, t: np.ndarray, X: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(uv [N, 2], J [N, 2, 6])``: the projections of ``X`` at ``(R, t)`` and their
    Jacobian in the left perturbation ``exp(xi) T``, ``xi = (omega, v)`` (every point in
    front of the camera)."""
    p = X @ R.T + t
    x, y, z = p.T
    fx, fy, s = K[0, 0], K[1, 1], K[0, 1]
    uv = np.stack([(fx * x + s * y) / z + K[0, 2], fy * y / z + K[1, 2]], -1)
    Jp = np.zeros((len(p), 2, 3))
    Jp[:, 0, 0], Jp[:, 0, 1], Jp[:, 0, 2] = fx / z, s / z, -(fx * x + s * y) / z**2
    Jp[:, 1, 1], Jp[:, 1, 2] = fy / z, -fy * y / z**2
    dp = np.zeros((len(p), 3, 6))  # d(p) / d(omega, v) = [-[p]x, I]
    dp[:, 0, 1], dp[:, 0, 2], dp[:, 1, 0], dp[:, 1, 2], dp[:, 2, 0], dp[:, 2, 1] = z, -y, -z, x, y, -x
    dp[:, :, 3:] = np.eye(3)
    return uv, np.einsum("nij,njk->nik", Jp, dp)


WIDE_BASIN_SIGMAS = 3.0
"""A basin is wide when ``far_deg`` is within this many of ``rotation_std_deg``: then its own
poses that far compete in ``far_pose_support`` (3: a 10 degree error at 3 sigma)."""


def rotation_std_deg(T_query_ref: np.ndarray, points_ref: np.ndarray, xy_query: np.ndarray, K: np.ndarray,
                     threshold_px: float) -> float:  # [4, 4], [M, 3], [M, 2], [3, 3]
    """The rotation's standard deviation (degrees, along its worst-determined axis) that
    the pose's inliers (errors <= ``threshold_px``) predict at their own noise: the
    rotation block of ``sigma^2 (J^T J)^-1`` (Gauss-Newton at the pose, the translation
    marginalised), ``sigma^2`` the inliers' squared error per coordinate over ``2N - 6``
    degrees of freedom.  inf with fewer than 4 inliers or a singular ``J^T J``."""
    T = np.asarray(T_query_ref, np.float64)
    X = np.asarray(points_ref, np.float64)
    xy = np.asarray(xy_query, np.float64)
    K = np.asarray(K, np.float64)
    err = _errors(T[None, :3, :3], T[None, :3, 3], X, xy, K)[0]
    inl = np.isfinite(err) & (err <= threshold_px)
    n = int(inl.sum())
    if n < 4:
        return float("inf")
    _, J = _jacobian(T[:3, :3], T[:3, 3], X[inl], K)
    sigma2 = float((err[inl] ** 2).sum()) / max(2 * n - 6, 1)
    A = np.einsum("nij,nik->jk", J, J)
    try:
        cov = np.linalg.inv(A) * sigma2
    except np.linalg.LinAlgError:
        return float("inf")
    top = np.linalg.eigvalsh(0.5 * (cov[:3, :3] + cov[:3, :3].T))[-1]
    return float(np.degrees(np.sqrt(max(top, 0.0)))) if np.isfinite(top) else float("inf")


def _rotations(w: np.ndarray) -> np.ndarray:  # [P, 3] -> [P, 3, 3]
    """``exp([w]x)`` of each rotation vector (Rodrigues; the series below 1e-8 rad)."""
    th = np.linalg.norm(w, axis=-1)[:, None, None]
    W = np.zeros((len(w), 3, 3))
    W[:, 0, 1], W[:, 0, 2], W[:, 1, 0], W[:, 1, 2], W[:, 2, 0], W[:, 2, 1] = (-w[:, 2], w[:, 1], w[:, 2], -w[:, 0],
                                                                              -w[:, 1], w[:, 0])
    small = th < 1e-8
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(ths) / ths)
    b = np.where(small, 0.5, (1.0 - np.cos(ths)) / ths**2)
    return np.eye(3) + a * W + b * (W @ W)


def _descend(R: np.ndarray, t: np.ndarray, X: np.ndarray, xy: np.ndarray, K: np.ndarray, threshold_px: float,
             rounds: int = 5, iterations: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """The local optima reached from the poses ``R [P, 3, 3], t [P, 3]``, all at once:
    rounds of Gauss-Newton with Cauchy weights (scale ``threshold_px / 2``, the step of
    ``_refine``) on each pose's matches within ``threshold_px``, re-selected each round
    until they no longer change (a pose with fewer than 4 stays where it is).
    Unconstrained: a hypothesis on the slope of another pose's basin ends at that pose."""
    R, t = np.array(R, np.float64), np.array(t, np.float64)
    P = len(R)
    inl = np.zeros((P, len(X)), bool)
    active = np.ones(P, bool)
    fx, fy, s = K[0, 0], K[1, 1], K[0, 1]
    for _ in range(rounds):
        now = _errors(R, t, X, xy, K) <= threshold_px  # [P, M]
        active &= (now.sum(-1) >= 4) & (now != inl).any(-1)
        if not active.any():
            break
        inl[active] = now[active]
        for _ in range(iterations):
            Ra, ta, m = R[active], t[active], inl[active]
            p = X @ np.swapaxes(Ra, 1, 2) + ta[:, None, :]  # [A, M, 3]
            x, y, z = p[..., 0], p[..., 1], p[..., 2]
            m = m & (z > 1e-9)
            z = np.where(m, z, 1.0)
            r = np.stack([(fx * x + s * y) / z + K[0, 2] - xy[:, 0], fy * y / z + K[1, 2] - xy[:, 1]], -1)
            J = np.zeros(p.shape[:2] + (2, 6))  # d(u, v) / d(omega, v), left perturbation
            du = np.stack([fx / z, s / z, -(fx * x + s * y) / z**2], -1)  # d(u) / d(p)
            dv = np.stack([np.zeros_like(z), fy / z, -fy * y / z**2], -1)
            for row, d in ((0, du), (1, dv)):  # d(p) / d(omega) = -[p]x, d(p) / d(v) = I
                J[..., row, 0] = d[..., 2] * y - d[..., 1] * z
                J[..., row, 1] = d[..., 0] * z - d[..., 2] * x
                J[..., row, 2] = d[..., 1] * x - d[..., 0] * y
                J[..., row, 3:] = d
            w = m / (1.0 + (r**2).sum(-1) / (threshold_px / 2) ** 2)  # [A, M] Cauchy IRLS weights
            Jf = J.reshape(len(J), -1, 6)  # [A, 2M, 6]: matrix products, not einsum's loops
            JwT = np.swapaxes(Jf * np.repeat(w, 2, axis=1)[..., None], 1, 2)  # [A, 6, 2M]
            A = JwT @ Jf
            g = (JwT @ r.reshape(len(r), -1, 1))[..., 0]
            A += 1e-12 * np.trace(A, axis1=1, axis2=2)[:, None, None] * np.eye(6)
            xi = -np.linalg.solve(A, g[..., None])[..., 0]
            dR = _rotations(xi[:, :3])
            R[active], t[active] = dR @ Ra, (dR @ ta[..., None])[..., 0] + xi[:, 3:]
            if np.abs(xi).max() < 1e-12:  # converged to rounding: further steps change nothing
                break
    return R, t


def far_pose_support(
    T_query_ref: np.ndarray,  # [4, 4]
    points_ref: np.ndarray,  # [M, 3]
    xy_query: np.ndarray,  # [M, 2]
    K: np.ndarray,  # [3, 3]
    threshold_px: float,
    far_deg: float = 10.0,
    trials: int = 2000,
    seed: int = 0,
    solver: str = "poselib",
    starts: int = 16,
) -> tuple[float, np.ndarray | None]:
    """``(ambiguity, T_far)``: the soft support (``soft_support`` at ``support_scale`` of
    ``T_query_ref``'s errors) of the best pose at least ``far_deg`` of rotation away from
    ``T_query_ref`` that the matches do not rule out, over that pose's own, and the far
    pose (None when there is none: ambiguity 0).

    The far hypotheses are the P3P solutions of ``trials`` random triples of the matches
    (seeded).  The ``starts`` best supported are descended (``_descend``: Gauss-Newton on
    their own inliers, unconstrained); those that stay ``far_deg`` away are separate
    local optima, and compete.  Those that climb back sat on the rim of the returned
    pose's own basin: their support there is the kernel's width in angle, which grows as
    the image shrinks, so they compete only when the basin is wide (``far_deg`` within
    ``WIDE_BASIN_SIGMAS`` of ``rotation_std_deg``): then the best far hypothesis, refined
    on its inliers while it stays far and its support grows, is the rim's pose."""
    X = np.asarray(points_ref, np.float64)
    xy = np.asarray(xy_query, np.float64)
    K = np.asarray(K, np.float64)
    T = np.asarray(T_query_ref, np.float64)
    own_err = _errors(T[None, :3, :3], T[None, :3, 3], X, xy, K)[0]
    scale = support_scale(own_err, threshold_px)
    own = soft_support(own_err, scale)
    M = len(X)
    if M < 4 or trials <= 0 or own <= 0:
        return 0.0, None
    rng = np.random.default_rng(seed)
    rays = np.concatenate([xy, np.ones((M, 1))], -1) @ np.linalg.inv(K).T
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    triples = rng.integers(0, M, (trials, 3))  # triples with a repeated match are skipped
    triples = triples[(triples[:, 0] != triples[:, 1]) & (triples[:, 0] != triples[:, 2])
                      & (triples[:, 1] != triples[:, 2])]
    Rs, ts = [], []
    for i in triples:
        for R, t in _p3p(rays[i], X[i], xy[i], K, solver):
            Rs.append(R)
            ts.append(t)
    if not Rs:
        return 0.0, None
    R_all, t_all = np.asarray(Rs), np.asarray(ts)
    finite = np.isfinite(R_all).all((1, 2)) & np.isfinite(t_all).all(1)
    R_all, t_all = R_all[finite], t_all[finite]
    far = rotation_angle_deg(R_all, T[:3, :3]) >= far_deg
    if not far.any():
        return 0.0, None
    R_far, t_far = R_all[far], t_all[far]
    scores = np.concatenate([np.clip(1.0 - (_errors(R_far[k:k + 256], t_far[k:k + 256], X, xy, K) / scale) ** 2,
                                     0.0, None).sum(-1) for k in range(0, len(R_far), 256)])  # [256, M] at a time
    best, R_b, t_b = 0.0, None, None
    top = np.argsort(-scores, kind="stable")[:starts]  # the best-supported far hypotheses, each descended
    R_d, t_d = _descend(R_far[top], t_far[top], X, xy, K, threshold_px)
    ok = np.isfinite(R_d).all((1, 2)) & np.isfinite(t_d).all(1)
    ok[ok] = rotation_angle_deg(R_d[ok], T[:3, :3]) >= far_deg  # else it climbed back: no competitor
    if ok.any():
        d_scores = np.clip(1.0 - (_errors(R_d[ok], t_d[ok], X, xy, K) / scale) ** 2, 0.0, None).sum(-1)
        j = int(np.argmax(d_scores))
        best, R_b, t_b = float(d_scores[j]), R_d[ok][j], t_d[ok][j]
    if rotation_std_deg(T, X, xy, K, threshold_px) * WIDE_BASIN_SIGMAS >= far_deg:
        # A wide basin: its own poses far_deg away are not ruled out by the noise, so they
        # compete too (the best far hypothesis, refined while it stays far).
        j = int(np.argmax(scores))
        R_r, t_r, rim = R_far[j], t_far[j], float(scores[j])
        for _ in range(3):  # refine on its own inliers, re-selected, while it stays far and improves
            inl = _errors(R_r[None], t_r[None], X, xy, K)[0] <= threshold_px
            if inl.sum() < 4:
                break
            R_n, t_n = _refine(R_r, t_r, X[inl], xy[inl], K, threshold_px / 2)
            if not (np.isfinite(R_n).all() and np.isfinite(t_n).all()) or rotation_angle_deg(R_n, T[:3, :3]) < far_deg:
                break
            score = soft_support(_errors(R_n[None], t_n[None], X, xy, K)[0], scale)
            if score <= rim:
                break
            rim, R_r, t_r = score, R_n, t_n
        if rim > best:
            best, R_b, t_b = rim, R_r, t_r
    if R_b is None:
        return 0.0, None
    T_far = np.eye(4)
    T_far[:3, :3], T_far[:3, 3] = R_b, t_b
    return best / own, T_far


__all__ = ["ConfidenceConfig", "PoseConfidence", "measure_confidence", "describe_confidence", "convex_hull_area",
           "grid_coverage", "occupied_cells", "behind_fraction", "far_pose_support", "soft_support", "support_scale",
           "rotation_angle_deg", "rotation_std_deg", "WIDE_BASIN_SIGMAS"]
