"""The ``gt`` preset: matches made from ground-truth depth and poses.

For the paper's synthetic experiment (and real data with exact depth) the matches are
not found but made: reference keypoints are detected (SIFT by default), lifted with the
reference depth, moved into the query camera with the ground-truth relative pose and
projected with the query intrinsics,

    X_ref   = d_ref(u, v) K_ref^-1 [u, v, 1]^T
    X_query = T_query_ref X_ref,        T_query_ref = inv(T_world_query) T_world_ref
    (u', v') = pi(K_query X_query)

and kept only where the query camera can see them: in front of it (``z' > 0``), inside
the image (the nearest pixel ``round(u', v')`` exists), and, when
``depth_rel_tol`` is set, consistent with the query depth there,
``|z' - d_query| <= depth_rel_tol * z'``.  A nearer query depth means the point is
occluded; a farther one that the projection fell off the surface (a depth edge) or the
two depth maps disagree; an invalid query depth (0) cannot vouch for the point.  Both
are dropped.

Reference keypoints are moved to their nearest pixel centre first, so the depth used is
the depth map's own sample rather than an interpolation across a possible depth edge;
that makes the matches exact at zero noise.  With ``keypoint_noise_px = sigma > 0``
every query keypoint gets independent ``N(0, sigma^2)`` offsets in u and v, drawn from
the ``rng`` given to ``match_pair`` (noise-free reference, noisy query, as in the
paper).  Noisy keypoints are not clipped to the image, so the noise stays Gaussian.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from nerfels.data.frame import Frame
from nerfels.errors import ConfigError
from nerfels.features.base import FRAME_FIELDS, FeaturePipeline, Keypoints, PairMatches
from nerfels.geometry.numpy_ops import relative_pose, transform_points_np


@dataclass(frozen=True)
class GtConfig:
    """Settings of the ``gt`` preset.

    Attributes:
        base: the preset whose extractor detects the reference keypoints (``sift``,
            ``disk``, ``aliked+lightglue``, ...); only its keypoints are used.
        base_options: options of that preset (as for ``get_features``), a mapping or
            (name, value) pairs; kept as sorted pairs.
        keypoint_noise_px: std (pixels) of the Gaussian noise on query keypoints.
        depth_rel_tol: relative tolerance of the query-depth visibility check;
            None skips the check (in front and in image only).
    """

    base: str = "sift"
    base_options: Mapping[str, Any] | tuple[tuple[str, Any], ...] = ()
    keypoint_noise_px: float = 0.0
    depth_rel_tol: float | None = 0.05

    def __post_init__(self) -> None:
        # Stored as sorted (name, value) pairs so that the config stays hashable.
        object.__setattr__(self, "base_options", tuple(sorted(dict(self.base_options).items())))
        if self.base == "gt":
            raise ConfigError("gt: base must be an image-feature preset (e.g. 'sift'), not 'gt' itself")
        if not (np.isfinite(self.keypoint_noise_px) and self.keypoint_noise_px >= 0):
            raise ConfigError(f"gt: keypoint_noise_px must be a finite number >= 0, got {self.keypoint_noise_px!r}")
        if self.depth_rel_tol is not None and not 0 < self.depth_rel_tol < 1:
            raise ConfigError(f"gt: depth_rel_tol must be None or in (0, 1), got {self.depth_rel_tol!r}")


def _check_frame(frame: Frame) -> None:
    h, w = frame.rgb.shape[:2]
    if np.shape(frame.depth) != (h, w):
        raise ValueError(f"frame {frame.name!r}: depth {np.shape(frame.depth)} must be [H, W] = ({h}, {w}) like rgb")
    if np.shape(frame.K) != (3, 3) or np.shape(frame.T_world_cam) != (4, 4):
        raise ValueError(
            f"frame {frame.name!r}: K must be [3, 3] and T_world_cam [4, 4], "
            f"got {np.shape(frame.K)} and {np.shape(frame.T_world_cam)}"
        )


def snap_to_pixels(kp: Keypoints, width: int, height: int) -> Keypoints:
    """Keypoints moved to their nearest pixel centre, one per pixel.

    Where several keypoints share a pixel the first is kept (extractors order their
    keypoints strongest first).  Returns a new ``Keypoints`` with integer-valued xy.
    """
    uv = np.rint(kp.xy).astype(np.int64)  # [N, 2]
    uv[:, 0] = np.clip(uv[:, 0], 0, width - 1)
    uv[:, 1] = np.clip(uv[:, 1], 0, height - 1)
    _, first = np.unique(uv[:, 1] * width + uv[:, 0], return_index=True)
    keep = np.sort(first)
    return Keypoints(uv[keep].astype(np.float64), kp.scores[keep], kp.descriptors[keep])


def project_to_query(
    uv_ref: np.ndarray,  # [N, 2] integer pixel centres of the reference image
    depth_ref: np.ndarray,  # [H, W] metres, 0 = invalid
    K_ref: np.ndarray,  # [3, 3]
    T_query_ref: np.ndarray,  # [4, 4]
    K_query: np.ndarray,  # [3, 3]
    depth_query: np.ndarray,  # [H', W'] metres, 0 = invalid
    depth_rel_tol: float | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth positions in the query of reference pixels, and which are visible.

    Returns ``(xy_query [N, 2], visible [N] bool)``; ``xy_query`` is only meaningful
    where ``visible`` (see the module docstring for the tests applied).
    """
    u = uv_ref[:, 0].astype(np.int64)
    v = uv_ref[:, 1].astype(np.int64)
    z = depth_ref[v, u].astype(np.float64)  # [N]
    has_depth = np.isfinite(z) & (z > 0)
    # Lift: X_ref = z K^-1 [u, v, 1]
    rays = np.stack([u, v, np.ones_like(u)], axis=1).astype(np.float64) @ np.linalg.inv(K_ref).T
    X_query = transform_points_np(T_query_ref, rays * z[:, None])  # [N, 3]
    zq = X_query[:, 2]
    in_front = has_depth & (zq > 1e-9)
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = X_query @ np.asarray(K_query, dtype=np.float64).T
        xy = proj[:, :2] / np.where(in_front, proj[:, 2], 1.0)[:, None]
    h, w = depth_query.shape
    # The pixel the projection falls in (pixel centres at integers).
    pu = np.rint(np.where(in_front, xy[:, 0], -1)).astype(np.int64)
    pv = np.rint(np.where(in_front, xy[:, 1], -1)).astype(np.int64)
    visible = in_front & (pu >= 0) & (pu < w) & (pv >= 0) & (pv < h)
    if depth_rel_tol is not None:
        dq = np.zeros(len(u))
        dq[visible] = depth_query[pv[visible], pu[visible]]
        visible &= (dq > 0) & (np.abs(zq - dq) <= depth_rel_tol * zq)
    return xy, visible


class GtPipeline:
    """Ground-truth matcher: base-extractor keypoints projected with depth and pose."""

    name = "gt"
    reads = FRAME_FIELDS  # colour (the base keypoints), depth, intrinsics and poses of both

    def __init__(self, config: GtConfig = GtConfig(), base: FeaturePipeline | None = None):
        """``base`` overrides the extractor built from ``config.base`` (e.g. a shared one)."""
        self.config = config
        if base is None:
            from nerfels.features import get_features

            base = get_features(config.base, **dict(config.base_options))
        self.base = base

    def extract(self, frame: Frame) -> Keypoints:
        """The base extractor's keypoints, moved to pixel centres (see ``snap_to_pixels``)."""
        return snap_to_pixels(self.base.extract(frame), frame.width, frame.height)

    def match_pair(self, ref: Frame, query: Frame, rng: np.random.Generator | None = None) -> PairMatches:
        """Reference keypoints and their ground-truth (optionally noisy) query positions.

        ``kp_query`` holds only the matched points, so ``idx_query`` is ``0..M-1``;
        match scores are 1.  ``rng`` is required when ``keypoint_noise_px > 0``.
        """
        sigma = self.config.keypoint_noise_px
        if sigma > 0 and rng is None:
            raise ValueError("gt: keypoint_noise_px > 0 needs an rng (numpy Generator) passed to match_pair")
        _check_frame(ref)
        _check_frame(query)
        kp_ref = self.extract(ref)
        xy, visible = project_to_query(
            kp_ref.xy.astype(np.int64),
            ref.depth,
            ref.K,
            relative_pose(ref.T_world_cam, query.T_world_cam),
            query.K,
            query.depth,
            self.config.depth_rel_tol,
        )
        idx_ref = np.flatnonzero(visible).astype(np.int64)
        xy_query = xy[idx_ref]
        if sigma > 0:
            xy_query = xy_query + rng.normal(0.0, sigma, size=xy_query.shape)
        kp_query = Keypoints(xy_query, kp_ref.scores[idx_ref], kp_ref.descriptors[idx_ref])
        m = len(idx_ref)
        return PairMatches(kp_ref, kp_query, idx_ref, np.arange(m, dtype=np.int64), np.ones(m, np.float32))
