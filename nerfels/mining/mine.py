"""Mining Nerfels from an RGB-D sequence with ground-truth poses (paper, section 4).

Stages, each timed:

1. **detect**: keypoints of every frame with a feature preset (default ``sift-v1``, the
   family used at test time, in the setting every trained model and mined set so far
   was made with); each keypoint's depth is read at its nearest pixel;
2. **associate**: keypoints of different frames that back-project to the same place and
   reproject consistently become one 3D keypoint (:mod:`nerfels.mining.tracks`);
3. **select**: 3D keypoints seen in more than ``t_f`` frames from a wide spread of
   directions, ``t_f`` chosen so that about ``target_fraction`` of them pass, spaced
   out and capped (:func:`nerfels.mining.tracks.select_tracks`);
4. **canonical**: a canonical frame per Nerfel from the scene points and normals inside
   its sphere (:mod:`nerfels.render.canonical`);
5. **crops**: for every kept observation, an ``S x S`` crop around the projected sphere
   with its intrinsics and its pose ``T_nerfel_cam`` (:mod:`nerfels.render.crops`);
6. **split**: a held-out set of observations per Nerfel for validation
   (:func:`split_observations`).

:func:`mine` runs them on a :class:`~nerfels.data.frame.Sequence`; :func:`mine_dataset`
adds the cache: the result is one ``.npz`` plus a ``.json`` of metadata beside it, reused
when the JSON's ``config_hash`` (config, feature settings, dataset path and frames, code
version) matches.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from nerfels._config import Config, check_fields, setting
from nerfels.data.frame import Sequence
from nerfels.errors import NUMPY_FILE_ERRORS, ConfigError, DatasetError, NerfelsError
from nerfels.geometry import PinholeCamera
from nerfels.jsonio import dumps, write_json
from nerfels.render.canonical import SpherePoints
from nerfels.render.crops import crop_camera, extract_crops
from nerfels.mining.tracks import (AssociationConfig, TrackSelectionConfig, associate, backproject,
                                   sample_keypoint_depth, select_tracks, view_directions)

# Bump when a change of this package changes what is mined from the same inputs, so
# that cached results made by older code are recomputed.
MINING_VERSION = 2  # 2: held-out split by a cone of viewing directions (val_split="cone")


VAL_SPLITS = ("cone", "widest")


@dataclass(frozen=True)
class MiningConfig(Config):
    """Everything that decides what is mined (all of it goes into the cache key).

    Attributes:
        features: feature preset detecting the keypoints (``nerfels.features.PRESETS``).
            ``sift-v1``: the ``sift`` preset's retuning (issue #11) was measured for
            pair matching (PnP success), not for mining; the committed models and the
            training tests' quality floors were made with this setting.
        feature_options: options of that preset (fields of its config).
        merge_radius: metres between back-projected keypoints of one 3D keypoint.
        max_reproj_px: pixels between a keypoint and another's reprojection.
        max_depth_jump: relative depth change around a keypoint above which its depth
            is not trusted.
        target_fraction: choose ``t_f`` so that this fraction of the 3D keypoints are
            kept (the paper's 0.2); None to use ``t_f``.
        t_f: fixed frame-count threshold (keep 3D keypoints seen in more than ``t_f``
            frames); only with ``target_fraction=None``.
        min_view_angle_deg: least largest-angle between two of a keypoint's viewing rays.
        min_spacing: metres between Nerfels (greedy suppression, longest tracks first).
        max_nerfels: cap on the number of Nerfels (None: no cap).
        radius: sphere radius ``r_s`` in metres (the paper's 0.3).
        crop_size: side ``S`` of the square crops in pixels.
        max_crops_per_nerfel: keep at most this many observations per Nerfel, chosen by
            farthest-point sampling of their viewing directions (None: all).
        antialias: sample the RGB from a box-filter pyramid level matching the crop's
            scale (False: bilinear from the full-resolution image).
        point_grid: scene points per frame and Nerfel for the canonical frame are
            sampled on a ``point_grid x point_grid`` lattice.
        val_split: how each Nerfel's observations are held out (:func:`split_observations`):
            ``"cone"`` (default) holds out the observations within ``val_cone_deg`` of
            the most extreme viewing direction, so that validation sees baselines that
            training does not cover; ``"widest"`` holds out the ``val_widest`` most
            isolated observations plus random ones (validation then mostly sits between
            training views: on HoloLens a median of 4 deg to the nearest one).
        val_fraction: ``"cone"``: the most of each Nerfel's observations held out;
            ``"widest"``: the fraction held out.
        val_cone_deg: half-angle of the held-out cone of viewing directions (``"cone"``).
        val_widest: how many of the held-out observations are the most isolated ones
            (``"widest"``).
        min_train: never hold out so many that fewer than this many remain for training.
        seed: seeds the random part of the ``"widest"`` split.
    """

    features: str = "sift-v1"
    feature_options: Mapping[str, Any] = field(default_factory=dict)
    # The fields of AssociationConfig and TrackSelectionConfig, flat (the cache key and
    # model.json store them so); their defaults and checks are those configs' own.
    merge_radius: float = AssociationConfig.merge_radius
    max_reproj_px: float = AssociationConfig.max_reproj_px
    max_depth_jump: float = AssociationConfig.max_depth_jump
    target_fraction: float | None = TrackSelectionConfig.target_fraction
    t_f: int | None = TrackSelectionConfig.t_f
    min_view_angle_deg: float = TrackSelectionConfig.min_view_angle_deg
    min_spacing: float = TrackSelectionConfig.min_spacing
    max_nerfels: int | None = TrackSelectionConfig.max_nerfels
    radius: float = setting(0.3, gt=0, unit="metres")
    crop_size: int = setting(32, integer=True, ge=2)
    max_crops_per_nerfel: int | None = setting(24, integer=True, ge=2, none=True)
    antialias: bool = True
    point_grid: int = setting(24, integer=True, ge=1)
    val_split: str = setting("cone", choices=VAL_SPLITS, text=f"one of {', '.join(map(repr, VAL_SPLITS))}")
    val_fraction: float = setting(0.3, ge=0, lt=1)
    val_cone_deg: float = setting(20.0, ge=0, le=180, unit="degrees")
    val_widest: int = setting(1, integer=True, ge=0)
    min_train: int = setting(3, integer=True, ge=1)
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "feature_options", dict(self.feature_options))
        _ = (self.association, self.selection)  # the sub-configs validate their fields
        check_fields(self)

    @property
    def association(self) -> AssociationConfig:
        return AssociationConfig(self.merge_radius, self.max_reproj_px, self.max_depth_jump)

    @property
    def selection(self) -> TrackSelectionConfig:
        return TrackSelectionConfig(self.target_fraction, self.t_f, self.min_view_angle_deg, self.min_spacing,
                                    self.max_nerfels)

    # preset(name, **overrides) (Config): ``"cpu"`` (the defaults: 32 px crops, at most
    # 256 Nerfels of at most 24 crops each) or ``"paper"`` (``r_s = 0.3``, ``N_c ~ 0.2
    # |K|``, every observation, no cap).  The paper trains its decoder on 80 x 60
    # images; crops here are square (a sphere projects to a near-circle), so the paper
    # preset uses 80 x 80.
    PRESETS = {"cpu": {}, "paper": {"crop_size": 80, "max_nerfels": None, "max_crops_per_nerfel": None,
                                    "min_spacing": 0.0}}
    PRESET_KIND = "mining"


# ----------------------------------------------------------------------- result type

_CROP_ARRAYS = ("rgb", "depth", "mask", "K_crop", "T_nerfel_cam", "nerfel_index", "frame_index", "keypoint_xy", "is_val")
_NERFEL_ARRAYS = ("T_world_nerfel", "keypoint_xyz", "n_frames", "view_angle_deg", "normal_coherence", "n_points")


@dataclass(frozen=True, eq=False)
class MinedSet:
    """Mined Nerfels of one sequence: ``N`` Nerfels and ``M`` crops of ``S x S`` pixels.

    Per crop (rows sorted by Nerfel, then frame):
        rgb ``[M, S, S, 3]`` uint8; depth ``[M, S, S]`` float32 metres (0 invalid,
        nearest-neighbour); mask ``[M, S, S]`` bool (back-projected depth inside the
        sphere); K_crop ``[M, 4]`` ``(fx, fy, cx, cy)`` of the crop camera;
        T_nerfel_cam ``[M, 4, 4]`` the crop camera in its Nerfel's canonical frame;
        nerfel_index ``[M]``; frame_index ``[M]`` into ``frame_names``; keypoint_xy
        ``[M, 2]`` the detection in the full frame's pixels; is_val ``[M]`` bool.
    Per Nerfel:
        T_world_nerfel ``[N, 4, 4]``; keypoint_xyz ``[N, 3]`` the 3D keypoint (world);
        n_frames ``[N]`` frames observing it (before the per-Nerfel crop cap);
        view_angle_deg ``[N]`` largest angle between two viewing rays;
        normal_coherence ``[N]`` |mean unit normal| inside the sphere (1 = planar);
        n_points ``[N]`` scene points that fixed the origin.
    And: radius ``r_s``, frame_names, meta (config, dataset, counts, ``t_f``, timings).
    """

    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    K_crop: np.ndarray
    T_nerfel_cam: np.ndarray
    nerfel_index: np.ndarray
    frame_index: np.ndarray
    keypoint_xy: np.ndarray
    is_val: np.ndarray
    T_world_nerfel: np.ndarray
    keypoint_xyz: np.ndarray
    n_frames: np.ndarray
    view_angle_deg: np.ndarray
    normal_coherence: np.ndarray
    n_points: np.ndarray
    radius: float
    frame_names: tuple[str, ...]
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        M, N = len(self.rgb), len(self.T_world_nerfel)
        S = self.rgb.shape[1] if self.rgb.ndim == 4 else -1
        expected = {
            "rgb": (M, S, S, 3), "depth": (M, S, S), "mask": (M, S, S), "K_crop": (M, 4), "T_nerfel_cam": (M, 4, 4),
            "nerfel_index": (M,), "frame_index": (M,), "keypoint_xy": (M, 2), "is_val": (M,),
            "T_world_nerfel": (N, 4, 4), "keypoint_xyz": (N, 3), "n_frames": (N,), "view_angle_deg": (N,),
            "normal_coherence": (N,), "n_points": (N,),
        }
        for name, shape in expected.items():
            if tuple(getattr(self, name).shape) != shape:
                raise ValueError(f"MinedSet.{name} must have shape {shape}, got {tuple(getattr(self, name).shape)}")
        if M and (self.nerfel_index.min() < 0 or self.nerfel_index.max() >= N):
            raise ValueError(f"MinedSet.nerfel_index must lie in [0, {N})")
        if M and (self.frame_index.min() < 0 or self.frame_index.max() >= len(self.frame_names)):
            raise ValueError(f"MinedSet.frame_index must lie in [0, {len(self.frame_names)})")

    # ------------------------------------------------------------------ views
    @property
    def n_nerfels(self) -> int:
        return len(self.T_world_nerfel)

    @property
    def n_crops(self) -> int:
        return len(self.rgb)

    @property
    def crop_size(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def T_world_cam(self) -> np.ndarray:  # [M, 4, 4]
        """Each crop's camera pose in the world, ``T_world_nerfel[n] @ T_nerfel_cam``."""
        return self.T_world_nerfel[self.nerfel_index] @ self.T_nerfel_cam

    @property
    def keypoint_nerfel(self) -> np.ndarray:  # [N, 3]
        """Each 3D keypoint in its Nerfel's canonical frame."""
        R, t = self.T_world_nerfel[:, :3, :3], self.T_world_nerfel[:, :3, 3]
        return np.einsum("nji,nj->ni", R, self.keypoint_xyz - t)

    def crops_of(self, nerfel: int, split: str = "all") -> np.ndarray:
        """Crop indices of one Nerfel; ``split`` is ``"all"``, ``"train"`` or ``"val"``."""
        sel = self.nerfel_index == nerfel
        if split == "train":
            sel &= ~self.is_val
        elif split == "val":
            sel &= self.is_val
        elif split != "all":
            raise ValueError(f"split must be 'all', 'train' or 'val', got {split!r}")
        return np.flatnonzero(sel)

    def camera(self, crop: int) -> PinholeCamera:
        """The :class:`PinholeCamera` of crop ``crop``."""
        return crop_camera(self.K_crop[crop], self.crop_size)

    def frame_name(self, crop: int) -> str:
        return self.frame_names[int(self.frame_index[crop])]

    def select_crops(self, keep: np.ndarray) -> "MinedSet":
        """The same Nerfels with only the crops where ``keep [M]`` (bool or indices) holds."""
        idx = np.flatnonzero(keep) if np.asarray(keep).dtype == bool else np.asarray(keep, dtype=np.int64)
        return dataclasses.replace(self, **{k: getattr(self, k)[idx] for k in _CROP_ARRAYS})

    def train(self) -> "MinedSet":
        return self.select_crops(~self.is_val)

    def val(self) -> "MinedSet":
        return self.select_crops(self.is_val)

    def summary(self) -> str:
        t_f = self.meta.get("t_f")
        return (f"{self.n_nerfels} Nerfels, {self.n_crops} crops of {self.crop_size}x{self.crop_size} "
                f"({int(self.is_val.sum())} held out), r_s = {self.radius:g} m" + (f", t_f = {t_f}" if t_f else ""))

    # ------------------------------------------------------------------ I/O
    def save(self, path: str | Path) -> tuple[Path, Path]:
        """Write ``PATH.npz`` and ``PATH.json`` atomically (each via a temporary file + ``os.replace``).

        The JSON is written last: it marks the pair complete.  Returns both paths.
        Replaces an existing pair (a cache's writer; ``mine_dataset(overwrite=False)``, which
        ``nerfels mine`` and ``train`` call, keeps a set of other settings).
        """
        npz, js = mined_paths(path)
        npz.parent.mkdir(parents=True, exist_ok=True)
        arrays = {k: getattr(self, k) for k in _CROP_ARRAYS + _NERFEL_ARRAYS}
        arrays["radius"] = np.float64(self.radius)
        arrays["frame_names"] = np.asarray(self.frame_names, dtype=str)
        tmp = npz.with_name(f".{npz.name}.tmp-{os.getpid()}")
        try:
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, npz)
        except OSError as exc:
            if exc.filename is None and exc.errno is not None:  # a write (a full disk): name the file
                raise OSError(exc.errno, exc.strerror, str(npz)) from exc
            raise
        finally:
            tmp.unlink(missing_ok=True)
        meta = {**self.meta, "npz": npz.name, "n_nerfels": self.n_nerfels, "n_crops": self.n_crops,
                "crop_size": self.crop_size, "radius": self.radius, "frame_names": list(self.frame_names)}
        write_json(js, meta, indent=2, sort_keys=True)
        return npz, js

    @staticmethod
    def load(path: str | Path) -> "MinedSet":
        """Read a set written by :meth:`save` (``path``: the ``.npz``, the ``.json`` or their stem)."""
        npz, js = mined_paths(path)
        if not npz.is_file():
            raise DatasetError(npz, "mined Nerfels file is missing (run `nerfels mine` first)")
        meta: dict = {}
        if js.is_file():
            try:
                meta = json.loads(js.read_text())
            except ValueError as exc:
                raise DatasetError(js, f"is not valid JSON ({exc})") from None
        try:
            with np.load(npz, allow_pickle=False) as data:
                missing = [k for k in _CROP_ARRAYS + _NERFEL_ARRAYS + ("radius", "frame_names") if k not in data]
                if missing:
                    raise DatasetError(npz, f"is not a mined Nerfels file: arrays {', '.join(missing)} are missing")
                arrays = {k: data[k] for k in _CROP_ARRAYS + _NERFEL_ARRAYS}
                radius, names = float(data["radius"]), tuple(str(n) for n in data["frame_names"])
        except DatasetError:
            raise
        except NUMPY_FILE_ERRORS as exc:  # empty, truncated, corrupt
            raise DatasetError(npz, f"could not be read as .npz ({type(exc).__name__}: {exc})") from None
        meta.pop("frame_names", None)
        try:
            return MinedSet(**arrays, radius=radius, frame_names=names, meta=meta)
        except ValueError as exc:
            raise DatasetError(npz, f"inconsistent mined Nerfels file: {exc}") from None


def mined_paths(path: str | Path) -> tuple[Path, Path]:
    """``(PATH.npz, PATH.json)`` for an output path given with or without either suffix."""
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".npz", ".json") else p
    return stem.with_name(stem.name + ".npz"), stem.with_name(stem.name + ".json")


# ------------------------------------------------------------------- pipeline pieces


def farthest_directions(
    dirs: np.ndarray,  # [n, 3] unit viewing directions
    k: int,
) -> np.ndarray:
    """``k`` indices by farthest-point sampling on the sphere of directions (sorted).

    Starts from the direction closest to the mean, then repeatedly adds the direction
    whose smallest angle to the chosen ones is largest (ties: lowest index).
    """
    n = len(dirs)
    if k >= n:
        return np.arange(n)
    mean = dirs.mean(0)
    chosen = [int(np.argmax(dirs @ mean))]
    best_cos = dirs @ dirs[chosen[0]]
    for _ in range(k - 1):
        best_cos[chosen] = np.inf
        c = int(np.argmin(best_cos))
        chosen.append(c)
        best_cos = np.maximum(best_cos, dirs @ dirs[c])
    return np.sort(np.asarray(chosen, dtype=np.int64))


def split_observations(
    dirs: np.ndarray,  # [n, 3] unit directions from the Nerfel toward each observing camera
    val_fraction: float,
    val_widest: int,
    min_train: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """Held-out mask ``[n]`` for one Nerfel's observations, the ``"widest"`` rule.

    ``n_val = min(round(val_fraction * n), n - min_train)`` (none when that is < 1).
    The first ``min(val_widest, n_val)`` are chosen one at a time as the observation
    whose smallest angle to the remaining (training) observations is largest -- the
    widest baseline to what training sees; the rest are drawn uniformly at random from
    the remaining observations.
    """
    n = len(dirs)
    n_val = min(int(round(val_fraction * n)), n - min_train)
    is_val = np.zeros(n, bool)
    if n_val < 1:
        return is_val
    cos = np.clip(dirs @ dirs.T, -1.0, 1.0)
    for _ in range(min(val_widest, n_val)):
        train = ~is_val
        # for every candidate, its largest cosine (smallest angle) to the other training views
        c = np.where(train[None, :] & ~np.eye(n, dtype=bool), cos, -np.inf).max(1)
        c[is_val] = np.inf
        is_val[int(np.argmin(c))] = True
    rest = np.flatnonzero(~is_val)
    n_random = n_val - int(is_val.sum())
    if n_random > 0:
        is_val[rng.choice(rest, size=n_random, replace=False)] = True
    return is_val


def split_cone(
    dirs: np.ndarray,  # [n, 3] unit directions from the Nerfel toward each observing camera
    val_fraction: float,
    cone_deg: float,
    min_train: int,
) -> np.ndarray:
    """Held-out mask ``[n]`` for one Nerfel's observations, the ``"cone"`` rule.

    The cone's axis is the observation farthest in angle from the mean viewing
    direction (an extreme of the direction distribution; ties: lowest index).  Every
    observation within ``cone_deg`` of the axis is held out, nearest to the axis first,
    but at most ``n_max = min(round(val_fraction * n), n - min_train)`` of them (none when
    ``n_max < 1``).  So the held-out set is a cap of the sphere of directions: every
    training direction is farther from the axis than every held-out one, and the axis
    observation itself (the widest baseline) is always held out; its angle to the
    nearest training view is at least ``cone_deg`` when the cap on the count does not bind.
    """
    n = len(dirs)
    n_max = min(int(round(val_fraction * n)), n - min_train)
    is_val = np.zeros(n, bool)
    if n_max < 1:
        return is_val
    mean = dirs.mean(0)
    norm = np.linalg.norm(mean)
    # Opposed views average to ~0: any axis is then as extreme as any other; take the first.
    axis = int(np.argmin(dirs @ (mean / norm))) if norm > 1e-9 else 0
    angle = np.degrees(np.arccos(np.clip(dirs @ dirs[axis], -1.0, 1.0)))
    angle[axis] = 0.0  # exactly, whatever the rounding of dirs[axis] . dirs[axis]
    order = np.argsort(angle, kind="stable")
    k = min(n_max, int((angle <= cone_deg).sum()))
    is_val[order[:k]] = True
    return is_val


@dataclass(frozen=True, eq=False)
class Detections:
    """Keypoints of all frames with valid depth, concatenated (``O`` observations)."""

    frame: np.ndarray  # [O]
    keypoint: np.ndarray  # [O] index within the frame's detections
    xy: np.ndarray  # [O, 2]
    xyz: np.ndarray  # [O, 3] world
    score: np.ndarray  # [O]
    n_detected: int  # keypoints before the depth check


def detect(sequence: Sequence, frames: np.ndarray, extractor, max_depth_jump: float, progress: bool = True) -> Detections:
    """Run ``extractor`` on ``frames`` and lift the keypoints with their depth."""
    from nerfels.progress import progress as progress_bar

    parts: list[tuple] = []
    n_detected = 0
    for f in progress_bar(frames, desc="mine: detect", unit="frame", disable=not progress):
        frame = sequence[int(f)]
        kp = extractor.extract(frame)
        n_detected += len(kp)
        z = sample_keypoint_depth(frame.depth, kp.xy, max_depth_jump)
        ok = np.flatnonzero(z > 0)
        xyz = backproject(kp.xy[ok], z[ok], frame.K, frame.T_world_cam)
        parts.append((np.full(len(ok), f, np.int64), ok, kp.xy[ok], xyz, kp.scores[ok]))
    cat = [np.concatenate([p[i] for p in parts]) if parts else None for i in range(5)]
    return Detections(cat[0], cat[1].astype(np.int64), cat[2].reshape(-1, 2), cat[3].reshape(-1, 3),
                      cat[4].astype(np.float32), n_detected)


def frame_normals(
    depth: np.ndarray,  # [H, W] metres
    camera: PinholeCamera,
    max_rel_curvature: float = 0.002,
) -> np.ndarray:  # [H, W, 3]
    """Camera-frame unit normals of a depth map via ``depth_to_normals``, 0 where unreliable.

    ``depth_to_normals`` drops pixels next to depth jumps above 5%; a small step (a
    picture 2 cm proud of a wall at 4 m is a 0.5% jump) passes that test and tilts the
    normals along its edge.  Such pixels are also dropped here: on a plane the second
    difference of depth along a row or column is only ``~2 (dd)^2 / d`` (perspective),
    so a pixel is kept when ``|d[u-1] - 2 d[u] + d[u+1]| <= max_rel_curvature * d`` in
    both directions.
    """
    import torch

    from nerfels.geometry import depth_to_normals

    d = np.asarray(depth, np.float64)
    n, ok = depth_to_normals(torch.from_numpy(d), camera)
    n, ok = n.numpy(), ok.numpy()
    curv_u = np.zeros_like(d)
    curv_v = np.zeros_like(d)
    curv_u[:, 1:-1] = np.abs(d[:, :-2] - 2 * d[:, 1:-1] + d[:, 2:])
    curv_v[1:-1, :] = np.abs(d[:-2, :] - 2 * d[1:-1, :] + d[2:, :])
    ok &= (curv_u <= max_rel_curvature * d) & (curv_v <= max_rel_curvature * d)
    return np.where(ok[..., None], n, 0.0)


def mine(
    sequence: Sequence,
    config: MiningConfig = MiningConfig(),
    *,
    frames: np.ndarray | None = None,
    extractor=None,
    progress: bool = True,
) -> MinedSet:
    """Mine Nerfels from ``sequence`` (module docstring); nothing is read or written but frames.

    Args:
        frames: frame indices to use (default: all).
        extractor: a feature pipeline with ``extract(frame) -> Keypoints`` (default:
            ``get_features(config.features, **config.feature_options)``).
    Raises NerfelsError when no 3D keypoint passes the selection.
    """
    from nerfels.progress import progress as progress_bar

    timings: dict[str, float] = {}
    start = clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        timings[name] = round(now - clock, 3)
        clock = now

    if extractor is None:
        from nerfels.features import get_features

        extractor = get_features(config.features, **config.feature_options)
    frames = np.arange(len(sequence)) if frames is None else np.asarray(frames, dtype=np.int64)
    if len(frames) < 2:
        raise DatasetError(sequence.root, f"mining needs at least 2 frames, got {len(frames)}")
    poses = np.asarray(sequence.poses, dtype=np.float64)
    camera = PinholeCamera.from_K(sequence.K, sequence.width, sequence.height)

    det = detect(sequence, frames, extractor, config.max_depth_jump, progress)
    lap("detect")
    tracks = associate(det.frame, det.xy, det.xyz, sequence.K, poses, config.association, det.keypoint, det.score)
    lap("associate")
    sel = select_tracks(tracks, poses, config.selection)
    lap("select")
    if len(sel.tracks) == 0:
        raise NerfelsError(no_selection_message(sequence.root, tracks.n_frames, sel, config.min_view_angle_deg,
                                                len(frames)))

    # Observations of the chosen tracks, capped per Nerfel by spread of viewing directions.
    dirs_all = view_directions(tracks, poses)
    obs_n, obs_i = [], []
    mean_dirs = np.zeros((len(sel.tracks), 3))
    for n, t in enumerate(sel.tracks):
        s = tracks.observations(int(t))
        d = dirs_all[s]
        mean_dirs[n] = d.mean(0)
        k = len(d) if config.max_crops_per_nerfel is None else config.max_crops_per_nerfel
        pick = farthest_directions(d, k)
        obs_i.append(np.arange(s.start, s.stop)[pick])
        obs_n.append(np.full(len(pick), n, np.int64))
    obs_n, obs_i = np.concatenate(obs_n), np.concatenate(obs_i)
    obs_frame = tracks.obs_frame[obs_i]
    keypoints = tracks.xyz[sel.tracks]

    # Canonical frames: scene points of every observing frame (not only the capped ones).
    all_obs = np.concatenate([np.arange(tracks.offsets[t], tracks.offsets[t + 1]) for t in sel.tracks])
    all_n = np.repeat(np.arange(len(sel.tracks)), tracks.n_frames[sel.tracks])
    points = SpherePoints(keypoints, mean_dirs, config.radius, config.point_grid)
    for f in progress_bar(np.unique(tracks.obs_frame[all_obs]), desc="mine: canonical", unit="frame", disable=not progress):
        frame = sequence[int(f)]
        points.add_frame(all_n[tracks.obs_frame[all_obs] == f], frame.depth, frame_normals(frame.depth, camera),
                         camera, frame.T_world_cam)
    canon = points.finish()
    lap("canonical")

    # Crops, frame by frame (each image is decoded once).
    parts = []
    bar = progress_bar(total=len(obs_i), desc="mine: crops", unit="crop", disable=not progress)
    for f in np.unique(obs_frame):
        rows = np.flatnonzero(obs_frame == f)
        frame = sequence[int(f)]
        c = extract_crops(frame.rgb, frame.depth, camera, frame.T_world_cam, canon.T_world_nerfel[obs_n[rows]],
                          config.radius, config.crop_size, config.antialias)
        ok = np.flatnonzero(c.ok)
        parts.append((rows[ok], c.rgb[ok], c.depth[ok], c.mask[ok], c.K_crop[ok], c.T_nerfel_cam[ok]))
        bar.update(len(rows))
    bar.close()
    rows = np.concatenate([p[0] for p in parts])  # positions in the (Nerfel, frame)-ordered observations
    n_behind = len(obs_i) - len(rows)
    order = np.argsort(rows, kind="stable")  # back to (Nerfel, frame) order
    rows = rows[order]
    rgb, depth, mask, K_crop, T_nc = (np.concatenate([p[k] for p in parts])[order] for k in range(1, 6))
    lap("crops")

    # Nerfels left with fewer than two crops (spheres reaching behind their cameras) go.
    nerfel = obs_n[rows]
    counts = np.bincount(nerfel, minlength=len(sel.tracks))
    kept = np.flatnonzero(counts >= 2)
    if len(kept) == 0:
        raise NerfelsError(f"{sequence.root}: none of the {len(sel.tracks)} selected 3D keypoints has two observations "
                           f"whose sphere (r_s = {config.radius:g} m) lies in front of the camera; lower radius")
    remap = np.full(len(sel.tracks), -1, np.int64)
    remap[kept] = np.arange(len(kept))
    keep_rows = remap[nerfel] >= 0
    nerfel = remap[nerfel[keep_rows]]
    rows, rgb, depth, mask, K_crop, T_nc = (a[keep_rows] for a in (rows, rgb, depth, mask, K_crop, T_nc))

    rng = np.random.default_rng(config.seed)
    is_val = np.zeros(len(rows), bool)
    for n in range(len(kept)):
        r = np.flatnonzero(nerfel == n)
        d = T_nc[r, :3, 3] / np.linalg.norm(T_nc[r, :3, 3], axis=1, keepdims=True)
        if config.val_split == "cone":
            is_val[r] = split_cone(d, config.val_fraction, config.val_cone_deg, config.min_train)
        else:
            is_val[r] = split_observations(d, config.val_fraction, config.val_widest, config.min_train, rng)
    lap("split")
    timings["total"] = round(time.perf_counter() - start, 3)

    tr = sel.tracks[kept]
    meta = {
        "dataset": str(sequence.root), "format": sequence.format, "config": config.to_dict(),
        "mining_version": MINING_VERSION, "t_f": sel.t_f, "timings_s": timings,
        "counts": {
            "frames": int(len(frames)), "keypoints_detected": det.n_detected, "keypoints_with_depth": int(len(det.frame)),
            "tracks": int(len(tracks)), "keypoints_3d": sel.n_keypoints_3d, "candidates": sel.n_candidates,
            "after_spacing": sel.n_spaced, "selected": int(len(sel.tracks)), "nerfels": int(len(kept)),
            "crops": int(len(rows)), "val_crops": int(is_val.sum()),
            "crops_dropped_behind_camera": int(n_behind),
        },
    }
    return MinedSet(
        rgb=rgb, depth=depth, mask=mask, K_crop=K_crop, T_nerfel_cam=T_nc, nerfel_index=nerfel,
        frame_index=tracks.obs_frame[obs_i[rows]], keypoint_xy=tracks.obs_xy[obs_i[rows]], is_val=is_val,
        T_world_nerfel=canon.T_world_nerfel[kept], keypoint_xyz=tracks.xyz[tr], n_frames=tracks.n_frames[tr],
        view_angle_deg=sel.view_angle_deg[tr], normal_coherence=canon.normal_coherence[kept],
        n_points=canon.n_points[kept], radius=float(config.radius), frame_names=tuple(sequence.names), meta=meta,
    )


def replace_crops(mined: MinedSet, sequence: Sequence, *, progress: bool = True) -> MinedSet:
    """``mined``'s crops cut again at ``sequence``'s frame poses: the same Nerfels
    (``T_world_nerfel``), the same (Nerfel, frame) rows and held-out split, each crop's
    pixels, depth, mask, intrinsics and ``T_nerfel_cam`` those :func:`mine`'s crop stage
    gives with the frame's pose in ``sequence`` (a corrected truth: ``nerfels.data.io``).

    With the poses ``mined`` was mined with it returns the same crops bit for bit.
    NerfelsError naming the frame and the Nerfel when a sphere no longer lies in front
    of its camera; DatasetError when a frame of ``mined`` is not in ``sequence``.
    """
    from nerfels.progress import progress as progress_bar

    cfg = mined.meta.get("config", {})
    antialias = bool(cfg.get("antialias", True))
    camera = PinholeCamera.from_K(sequence.K, sequence.width, sequence.height)
    rgb, depth, mask = mined.rgb.copy(), mined.depth.copy(), mined.mask.copy()
    K_crop, T_nc = mined.K_crop.copy(), mined.T_nerfel_cam.copy()
    frames = np.unique(mined.frame_index)
    for f in progress_bar(frames, desc="replace crops", unit="frame", disable=not progress):
        name = mined.frame_names[int(f)]
        if name not in sequence.names:
            raise DatasetError(sequence.root, f"frame {name} of the mined set is not in the sequence")
        rows = np.flatnonzero(mined.frame_index == f)
        frame = sequence[name]
        c = extract_crops(frame.rgb, frame.depth, camera, frame.T_world_cam,
                          mined.T_world_nerfel[mined.nerfel_index[rows]], mined.radius, mined.crop_size, antialias)
        if not c.ok.all():
            bad = int(mined.nerfel_index[rows[np.flatnonzero(~c.ok)[0]]])
            raise NerfelsError(f"{sequence.root}: frame {name}: Nerfel {bad}'s sphere is not in front of the camera "
                               "at the given pose (a pose far from the one the set was mined with?)")
        rgb[rows], depth[rows], mask[rows] = c.rgb, c.depth, c.mask
        K_crop[rows], T_nc[rows] = c.K_crop, c.T_nerfel_cam.astype(T_nc.dtype)
    return dataclasses.replace(mined, rgb=rgb, depth=depth, mask=mask, K_crop=K_crop, T_nerfel_cam=T_nc)


# ----------------------------------------------------------------------------- cache


def config_hash(config: MiningConfig, sequence: Sequence, frames: np.ndarray) -> str:
    """SHA-256 of everything that decides the result: config, feature settings, data, code version."""
    from nerfels.features import get_config

    key = {
        "mining_version": MINING_VERSION,
        "config": config.to_dict(),
        "features": dataclasses.asdict(get_config(config.features, **config.feature_options)),
        "dataset": str(Path(sequence.root).resolve()),
        "format": sequence.format,
        "K": np.asarray(sequence.K).round(9).tolist(),
        "frames": [sequence.names[int(f)] for f in frames],
    }
    blob = dumps(key, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()


def mine_dataset(
    dataset: str | Path | Sequence,
    out: str | Path,
    config: MiningConfig = MiningConfig(),
    *,
    format: str | None = None,
    max_frames: int | None = None,
    force: bool = False,
    progress: bool = True,
    overwrite: bool = True,
    flag: str = "out",
    poses_file: str | Path | None = None,
    replace: str | Path | None = None,
) -> tuple[MinedSet, bool]:
    """Mine ``dataset`` into ``out`` (``.npz`` + ``.json``), reusing a matching earlier result.

    Args:
        dataset: a sequence folder (opened with ``nerfels.data.open_sequence``) or an
            open :class:`Sequence`.
        out: output path, with or without the ``.npz`` suffix.
        max_frames: use only the first ``max_frames`` frames.
        force: recompute even when a result with the same ``config_hash`` exists.
        overwrite: replace an existing set mined with other settings (or any, with
            ``force``); False keeps it: ``nerfels.errors.OutputExistsError`` naming ``flag``
            and ``out``, before any mining (``nerfels mine`` and ``nerfels train`` without
            ``--overwrite``, STYLE principle 20).
        poses_file: a pose file (``nerfels.data.io``) whose ``T_world_cam`` replace
            the sequence's for every frame used (each must have one); its digest joins
            the cache key.
        replace: with ``poses_file``, a mined set whose Nerfels and crop rows are kept and
            whose crops are cut again at the file's poses (:func:`replace_crops`)
            instead of mining afresh (its mining settings and frames, not ``config``'s).
    Returns:
        the set and whether it was reused from disk.
    """
    if isinstance(dataset, Sequence):
        sequence = dataset
    else:
        from nerfels.data.readers import open_sequence

        sequence = open_sequence(dataset, format=format)
    if max_frames is not None and max_frames < 2:
        raise ConfigError(f"max_frames must be at least 2, got {max_frames}")
    frames = np.arange(len(sequence) if max_frames is None else min(max_frames, len(sequence)))
    if replace is not None and poses_file is None:
        raise ConfigError("replacing a mined set's crops needs a pose file (--poses)")
    base = None
    if replace is not None:
        base = MinedSet.load(replace)
        names = base.meta.get("frames_used") or list(base.frame_names)
        frames = np.asarray([sequence.index(n) for n in names], np.int64)
        config = MiningConfig.from_dict(base.meta["config"]) if "config" in base.meta else config
    key = config_hash(config, sequence, frames)
    if poses_file is not None:
        from nerfels.data.io import poses_digest, read_pose_file, with_poses

        overrides = read_pose_file(poses_file)
        sequence = with_poses(sequence, overrides, poses_file, frames)
        extra = {"poses": poses_digest(overrides)}
        if base is not None:
            extra["replaced"] = base.meta.get("config_hash")
        key = hashlib.sha256((key + dumps(extra, sort_keys=True)).encode()).hexdigest()
    npz, js = mined_paths(out)
    if not force and npz.is_file() and js.is_file():
        try:
            old = json.loads(js.read_text()).get("config_hash")
        except ValueError:
            old = None
        if old == key:
            return MinedSet.load(npz), True
    if npz.exists() or js.exists():
        from nerfels.errors import keep_existing

        keep_existing(flag, npz if npz.exists() else js, overwrite=overwrite,
                      how="pass --overwrite to recompute and replace it" if force
                      else "it was mined with other settings; pass --overwrite to replace it")
    if base is not None:
        mined = replace_crops(base, sequence, progress=progress)
    else:
        mined = mine(sequence, config, frames=frames, progress=progress)
    meta = {**mined.meta, "config_hash": key, "frames_used": [sequence.names[int(f)] for f in frames]}
    if poses_file is not None:
        meta["poses_file"] = {"path": str(poses_file), "digest": extra["poses"],
                              **({"replaced": str(replace)} if base is not None else {})}
    mined = dataclasses.replace(mined, meta=meta)
    mined.save(npz)
    return mined, False


def no_selection_message(root, n_frames: np.ndarray,  # [T] frames seeing each track
                         sel, min_view_angle_deg: float, n_used_frames: int) -> str:
    """The one-line error of a selection that kept no 3D keypoint, with what it would
    take: the widest view angle the sequence offers (over the tracks seen in more than
    ``t_f`` frames, and over all tracks) and the flags that set the thresholds."""
    n = np.asarray(n_frames)
    angle = np.asarray(sel.view_angle_deg)
    seen = (n >= 2) & (n > sel.t_f)
    widest_tf = float(angle[seen].max()) if seen.any() else float("nan")
    widest = float(angle[n >= 2].max()) if (n >= 2).any() else float("nan")
    best_n = int(n.max()) if len(n) else 0
    offer = (f"the widest view angle of a 3D keypoint seen in more than t_f = {sel.t_f} frames is {widest_tf:.1f} "
             f"degrees" if seen.any() else f"no 3D keypoint is seen in more than {sel.t_f} frames")
    return (f"{root}: no 3D keypoint is seen in more than t_f = {sel.t_f} frames from at least "
            f"{min_view_angle_deg:g} degrees apart ({sel.n_keypoints_3d} 3D keypoints from {n_used_frames} frames; "
            f"{offer}, over all 3D keypoints {widest:.1f} degrees; the longest track has {best_n} frames); use more "
            f"frames, a lower --min-view-angle or a lower --t-f")
