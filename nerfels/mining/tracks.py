"""3D keypoints from per-frame 2D keypoints, ground-truth depth and poses; their selection.

Association (paper, section 4: "matches ... obtained by using the ground-truth poses
and depth").  Every keypoint with valid depth is back-projected to the world.  Two
keypoints ``i`` (frame ``a``) and ``j`` (frame ``b != a``) are linked when

1. their world points are within ``merge_radius`` metres (found with a KD-tree);
2. each reprojects into the other's frame within ``max_reproj_px`` pixels of the other
   keypoint (``|pi_b(X_i) - x_j|`` and ``|pi_a(X_j) - x_i|``);
3. they are mutual nearest neighbours in 3D between the two frames (among the links
   passing 1 and 2), so that two distinct but close keypoints of one frame do not both
   attach to one keypoint of another.

Tracks are the connected components of the links (union-find).  Chains can still join
keypoints that are not themselves close, or put two keypoints of one frame in one
component, so each component is cleaned once: an observation farther than
``merge_radius`` from the component's mean point leaves it (becoming a track of its
own), and of several observations of one frame only the one closest to the mean stays.

Selection (paper, section 4 and supplementary): keep 3D keypoints seen in more than
``t_f`` frames and from a wide spread of directions (largest angle between two viewing
rays at least ``min_view_angle_deg``), with ``t_f`` chosen so that their number is the
closest to ``target_fraction`` times the number of 3D keypoints (tracks seen in at least
two frames) -- the paper's ``N_c ~ 0.2 |K|``.  Then, in order of decreasing track length
(ties: wider angle, stronger detection), a candidate is dropped when a kept one lies
within ``min_spacing`` metres (non-maximum suppression, so spheres do not pile up on one
well-textured spot), and at most ``max_nerfels`` are kept.

:func:`nerfels.mining.reference.associate_reference` is the quadratic loop that
:func:`associate` must equal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import invert_pose


def sample_keypoint_depth(
    depth: np.ndarray,  # [H, W] metres, 0 = invalid
    xy: np.ndarray,  # [N, 2]
    max_rel_jump: float = 0.05,
) -> np.ndarray:
    """Depth at each keypoint's nearest pixel ``[N]``; 0 where it is unreliable.

    A keypoint's depth is unreliable when the pixel is outside the image or invalid,
    or when any valid pixel of its 3x3 neighbourhood differs by more than
    ``max_rel_jump`` (relative): detectors favour corners, which often sit on depth
    edges where the nearest pixel may belong to either side.
    """
    H, W = depth.shape
    iu = np.floor(xy[:, 0] + 0.5).astype(np.int64)
    iv = np.floor(xy[:, 1] + 0.5).astype(np.int64)
    inside = (iu >= 0) & (iu < W) & (iv >= 0) & (iv < H)
    iu, iv = np.clip(iu, 0, W - 1), np.clip(iv, 0, H - 1)
    d = np.where(np.isfinite(depth), depth, 0.0).astype(np.float64)
    z = d[iv, iu]
    ok = inside & (z > 0)
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            nb = d[np.clip(iv + dv, 0, H - 1), np.clip(iu + du, 0, W - 1)]
            ok &= (nb <= 0) | (np.abs(nb - z) <= max_rel_jump * z)
    return np.where(ok, z, 0.0)


def backproject(
    xy: np.ndarray,  # [N, 2]
    z: np.ndarray,  # [N]
    K: np.ndarray,  # [3, 3]
    T_world_cam: np.ndarray,  # [4, 4]
) -> np.ndarray:
    """World points ``[N, 3]`` of pixels ``xy`` at z-depths ``z``."""
    p = np.stack([(xy[:, 0] - K[0, 2]) / K[0, 0] * z, (xy[:, 1] - K[1, 2]) / K[1, 1] * z, z], -1)
    return p @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]


def project(
    X: np.ndarray,  # [E, 3] world points
    K: np.ndarray,  # [E, 3, 3]
    T_cam_world: np.ndarray,  # [E, 4, 4]
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``[E, 2]`` and z-depths ``[E]`` of world points, each in its own camera."""
    p = np.einsum("eij,ej->ei", T_cam_world[:, :3, :3], X) + T_cam_world[:, :3, 3]
    z = p[:, 2]
    zs = np.where(np.abs(z) > 1e-9, z, 1e-9)
    uv = np.stack([K[:, 0, 0] * p[:, 0] / zs + K[:, 0, 2], K[:, 1, 1] * p[:, 1] / zs + K[:, 1, 2]], -1)
    return uv, z


@dataclass(frozen=True)
class AssociationConfig:
    """How keypoints are linked across frames (see the module docstring).

    Attributes:
        merge_radius: metres between two back-projected keypoints to be linked.
        max_reproj_px: pixels between a keypoint and the other's reprojection.
        max_depth_jump: relative depth change in a keypoint's 3x3 neighbourhood above
            which its depth is not trusted (see :func:`sample_keypoint_depth`).
    """

    merge_radius: float = 0.015
    max_reproj_px: float = 2.0
    max_depth_jump: float = 0.05

    def __post_init__(self) -> None:
        for name in ("merge_radius", "max_reproj_px", "max_depth_jump"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ConfigError(f"AssociationConfig.{name} must be a positive number, got {v!r}")


@dataclass(frozen=True, eq=False)
class Tracks:
    """3D keypoints and the observations that make them.

    Observations are sorted by track, then frame; track ``t`` owns observations
    ``offsets[t]:offsets[t + 1]``, at most one per frame.

    Attributes:
        xyz: ``[T, 3]`` world position (mean of its observations' back-projections).
        offsets: ``[T + 1]`` int64.
        obs_frame: ``[O]`` int64 frame index of each observation.
        obs_keypoint: ``[O]`` int64 index of the keypoint within its frame's detections.
        obs_xy: ``[O, 2]`` pixel of the detection.
        obs_xyz: ``[O, 3]`` its back-projection.
        obs_score: ``[O]`` detection score.
    """

    xyz: np.ndarray
    offsets: np.ndarray
    obs_frame: np.ndarray
    obs_keypoint: np.ndarray
    obs_xy: np.ndarray
    obs_xyz: np.ndarray
    obs_score: np.ndarray

    def __len__(self) -> int:
        return len(self.xyz)

    @property
    def n_frames(self) -> np.ndarray:  # [T]
        """Number of frames observing each track."""
        return np.diff(self.offsets)

    @property
    def obs_track(self) -> np.ndarray:  # [O]
        return np.repeat(np.arange(len(self)), self.n_frames)

    def observations(self, t: int) -> slice:
        """The slice of the ``obs_*`` arrays belonging to track ``t``."""
        return slice(int(self.offsets[t]), int(self.offsets[t + 1]))


def _tracks_from_labels(
    labels: np.ndarray,  # [O] track id per observation (any integers)
    frame: np.ndarray,
    keypoint: np.ndarray,
    xy: np.ndarray,
    xyz: np.ndarray,
    score: np.ndarray,
) -> Tracks:
    """Pack labelled observations into :class:`Tracks` (tracks ordered by first observation)."""
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    track = rank[inverse]
    order = np.lexsort((frame, track))
    counts = np.bincount(track, minlength=len(first))
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    sums = np.zeros((len(first), 3))
    np.add.at(sums, track, xyz)
    return Tracks(sums / counts[:, None], offsets, frame[order], keypoint[order], xy[order], xyz[order], score[order])


def _check_inputs(frame, xy, xyz, K, T_world_cam):
    O = len(frame)
    if xy.shape != (O, 2) or xyz.shape != (O, 3):
        raise ValueError(f"expected xy [{O}, 2] and xyz [{O}, 3], got {xy.shape} and {xyz.shape}")
    F = len(T_world_cam)
    if K.shape not in ((3, 3), (F, 3, 3)) or T_world_cam.shape != (F, 4, 4):
        raise ValueError(f"expected K [3, 3] or [{F}, 3, 3] and T_world_cam [F, 4, 4], got {K.shape}, {T_world_cam.shape}")
    if O and (frame.min() < 0 or frame.max() >= F):
        raise ValueError(f"frame indices must be in [0, {F}), got [{frame.min()}, {frame.max()}]")
    return np.broadcast_to(K, (F, 3, 3))


def associate(
    frame: np.ndarray,  # [O] frame index of each keypoint
    xy: np.ndarray,  # [O, 2] pixels
    xyz: np.ndarray,  # [O, 3] world back-projections
    K: np.ndarray,  # [3, 3] or [F, 3, 3]
    T_world_cam: np.ndarray,  # [F, 4, 4]
    config: AssociationConfig = AssociationConfig(),
    keypoint: np.ndarray | None = None,  # [O] index within its frame (default: running index)
    score: np.ndarray | None = None,  # [O]
) -> Tracks:
    """Group keypoints of all frames into 3D keypoint tracks (see the module docstring)."""
    frame = np.asarray(frame, dtype=np.int64)
    xy, xyz = np.asarray(xy, dtype=np.float64), np.asarray(xyz, dtype=np.float64)
    T_world_cam = np.asarray(T_world_cam, dtype=np.float64)
    K = _check_inputs(frame, xy, xyz, np.asarray(K, dtype=np.float64), T_world_cam)
    O = len(frame)
    keypoint = np.arange(O) if keypoint is None else np.asarray(keypoint, dtype=np.int64)
    score = np.ones(O, np.float32) if score is None else np.asarray(score, dtype=np.float32)
    r = config.merge_radius

    pairs = cKDTree(xyz).query_pairs(r, output_type="ndarray") if O else np.zeros((0, 2), np.int64)
    i, j = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
    keep = frame[i] != frame[j]
    i, j = i[keep], j[keep]
    # 2. reprojection both ways
    T_cam_world = invert_pose(T_world_cam)
    uv_ij, z_ij = project(xyz[i], K[frame[j]], T_cam_world[frame[j]])
    uv_ji, z_ji = project(xyz[j], K[frame[i]], T_cam_world[frame[i]])
    tol = config.max_reproj_px
    keep = (z_ij > 0) & (z_ji > 0) & (np.linalg.norm(uv_ij - xy[j], axis=1) <= tol) & (
        np.linalg.norm(uv_ji - xy[i], axis=1) <= tol)
    i, j = i[keep], j[keep]
    # 3. mutual nearest: directed edge a -> b is "best" when b is the closest to a in frame[b]
    a, b = np.concatenate([i, j]), np.concatenate([j, i])
    dist = np.linalg.norm(xyz[a] - xyz[b], axis=1)
    order = np.lexsort((b, dist, frame[b], a))  # by (a, frame[b]), nearest first
    a_s, fb_s = a[order], frame[b][order]
    first = np.ones(len(order), bool)
    first[1:] = (a_s[1:] != a_s[:-1]) | (fb_s[1:] != fb_s[:-1])
    best = np.zeros(len(order), bool)
    best[order[first]] = True
    n = len(i)
    mutual = best[:n] & best[n:]
    i, j = i[mutual], j[mutual]
    # union-find over the links
    graph = coo_matrix((np.ones(len(i)), (i, j)), shape=(O, O))
    _, labels = connected_components(graph, directed=False)
    labels = _clean_components(labels.astype(np.int64), frame, xyz, r)
    return _tracks_from_labels(labels, frame, keypoint, xy, xyz, score)


def _clean_components(labels: np.ndarray, frame: np.ndarray, xyz: np.ndarray, radius: float) -> np.ndarray:
    """One cleaning pass (module docstring): detach far and duplicate-frame observations."""
    O = len(labels)
    if O == 0:
        return labels
    n_comp = int(labels.max()) + 1
    counts = np.bincount(labels, minlength=n_comp)
    mean = np.zeros((n_comp, 3))
    np.add.at(mean, labels, xyz)
    mean /= np.maximum(counts, 1)[:, None]
    d = np.linalg.norm(xyz - mean[labels], axis=1)
    new = labels.copy()
    fresh = n_comp + np.arange(O)  # a unique new label per observation, used when detached
    far = d > radius
    new[far] = fresh[far]
    # among the remaining members, one observation per (component, frame): the closest
    stay = np.flatnonzero(~far)
    order = stay[np.lexsort((stay, d[stay], frame[stay], labels[stay]))]
    dup = np.zeros(len(order), bool)
    dup[1:] = (labels[order][1:] == labels[order][:-1]) & (frame[order][1:] == frame[order][:-1])
    new[order[dup]] = fresh[order[dup]]
    return new


# ------------------------------------------------------------------------ selection


def view_directions(
    tracks: Tracks,
    T_world_cam: np.ndarray,  # [F, 4, 4]
) -> np.ndarray:
    """Unit directions ``[O, 3]`` from each observation's track point toward its camera centre."""
    d = T_world_cam[tracks.obs_frame, :3, 3] - tracks.xyz[tracks.obs_track]
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


def max_view_angle(tracks: Tracks, T_world_cam: np.ndarray) -> np.ndarray:
    """Largest angle in degrees between two viewing rays of each track ``[T]`` (0 for one view).

    Tracks of equal length are stacked and handled together, so the cost is a few
    batched Gram matrices rather than a Python loop over tracks.
    """
    dirs = view_directions(tracks, T_world_cam)
    n = tracks.n_frames
    out = np.zeros(len(tracks))
    for size in np.unique(n[n >= 2]):
        t = np.flatnonzero(n == size)
        idx = tracks.offsets[t][:, None] + np.arange(size)  # [Tn, size]
        D = dirs[idx]  # [Tn, size, 3]
        cos = np.einsum("tai,tbi->tab", D, D).min(axis=(1, 2))
        out[t] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return out


def choose_t_f(
    n_frames: np.ndarray,  # [T] frames per track
    eligible: np.ndarray,  # [T] bool: passes the other criteria (view angle)
    target: float,
) -> int:
    """The ``t_f >= 1`` whose count ``#{eligible & n_frames > t_f}`` is closest to ``target``.

    Ties go to the larger ``t_f`` (fewer, longer tracks).
    """
    n = np.asarray(n_frames)[np.asarray(eligible, bool)]
    top = int(n.max()) if len(n) else 1
    candidates = np.arange(1, max(top, 1) + 1)
    counts = (n[None, :] > candidates[:, None]).sum(1)
    err = np.abs(counts - target)
    best = np.flatnonzero(err == err.min())
    return int(candidates[best[-1]])


def space_out(
    xyz: np.ndarray,  # [C, 3] candidates, in priority order
    min_spacing: float,
) -> np.ndarray:
    """Indices of the greedy subset whose points are pairwise at least ``min_spacing`` apart.

    Candidates are visited in order; one is kept unless a kept one lies within
    ``min_spacing`` (strictly closer).
    """
    if min_spacing <= 0 or len(xyz) == 0:
        return np.arange(len(xyz))
    tree = cKDTree(xyz)
    neighbours = tree.query_ball_point(xyz, r=min_spacing)
    suppressed = np.zeros(len(xyz), bool)
    keep = []
    for c in range(len(xyz)):
        if suppressed[c]:
            continue
        keep.append(c)
        nb = np.asarray(neighbours[c], dtype=np.int64)
        close = nb[np.linalg.norm(xyz[nb] - xyz[c], axis=1) < min_spacing]
        suppressed[close] = True
    return np.asarray(keep, dtype=np.int64)


@dataclass(frozen=True)
class TrackSelectionConfig:
    """Which 3D keypoints become Nerfels (see the module docstring).  Not to be confused
    with ``nerfels.solve.selection.SelectionConfig``, which picks a pair's patches.

    Attributes:
        target_fraction: choose ``t_f`` so that about this fraction of the 3D keypoints
            pass (the paper's 0.2); None to use ``t_f`` as given.
        t_f: fixed threshold: keep tracks seen in more than ``t_f`` frames (only when
            ``target_fraction`` is None).
        min_view_angle_deg: least largest-angle between two viewing rays.
        min_spacing: metres between kept Nerfels (0: no suppression).
        max_nerfels: keep at most this many (None: no cap).
    """

    target_fraction: float | None = 0.2
    t_f: int | None = None
    min_view_angle_deg: float = 10.0
    min_spacing: float = 0.15
    max_nerfels: int | None = 256

    def __post_init__(self) -> None:
        if (self.target_fraction is None) == (self.t_f is None):
            raise ConfigError(f"set exactly one of target_fraction and t_f, got target_fraction="
                              f"{self.target_fraction!r}, t_f={self.t_f!r}")
        if self.target_fraction is not None and not 0 < self.target_fraction <= 1:
            raise ConfigError(f"target_fraction must be in (0, 1], got {self.target_fraction!r}")
        if self.t_f is not None and not (isinstance(self.t_f, (int, np.integer)) and self.t_f >= 1):
            raise ConfigError(f"t_f must be an integer >= 1, got {self.t_f!r}")
        if not 0 <= self.min_view_angle_deg < 180:
            raise ConfigError(f"min_view_angle_deg must be in [0, 180), got {self.min_view_angle_deg!r}")
        if not self.min_spacing >= 0:
            raise ConfigError(f"min_spacing must be >= 0 metres, got {self.min_spacing!r}")
        if self.max_nerfels is not None and not (isinstance(self.max_nerfels, (int, np.integer)) and self.max_nerfels >= 1):
            raise ConfigError(f"max_nerfels must be a positive integer or None, got {self.max_nerfels!r}")


@dataclass(frozen=True, eq=False)
class TrackSelection:
    """Tracks chosen as Nerfels (``select_tracks``).

    Attributes:
        tracks: ``[N]`` indices into the :class:`Tracks`, in priority order.
        t_f: the threshold used (tracks seen in more than ``t_f`` frames).
        n_keypoints_3d: tracks seen in at least two frames (the paper's ``|K|``).
        n_candidates: tracks passing ``t_f`` and the view-angle test (before spacing and cap).
        n_spaced: candidates left after the spacing suppression (before the cap).
        view_angle_deg: ``[T]`` largest viewing angle of every track.
    """

    tracks: np.ndarray
    t_f: int
    n_keypoints_3d: int
    n_candidates: int
    n_spaced: int
    view_angle_deg: np.ndarray


def select_tracks(tracks: Tracks, T_world_cam: np.ndarray,
                  config: TrackSelectionConfig = TrackSelectionConfig()) -> TrackSelection:
    """Choose the tracks that become Nerfels (see the module docstring)."""
    n = tracks.n_frames
    angle = max_view_angle(tracks, T_world_cam)
    n_3d = int((n >= 2).sum())
    eligible = (n >= 2) & (angle >= config.min_view_angle_deg)
    if config.target_fraction is not None:
        t_f = choose_t_f(n, eligible, config.target_fraction * n_3d)
    else:
        t_f = int(config.t_f)
    cand = np.flatnonzero(eligible & (n > t_f))
    mean_score = np.zeros(len(tracks))
    np.add.at(mean_score, tracks.obs_track, tracks.obs_score)
    mean_score /= np.maximum(n, 1)
    cand = cand[np.lexsort((cand, -mean_score[cand], -angle[cand], -n[cand]))]
    spaced = cand[space_out(tracks.xyz[cand], config.min_spacing)]
    chosen = spaced if config.max_nerfels is None else spaced[: config.max_nerfels]
    return TrackSelection(chosen, t_f, n_3d, len(cand), len(spaced), angle)
