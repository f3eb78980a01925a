"""Typed RGB-D frame records and the lazy, cached sequence type all readers return.

Conventions (``docs/conventions.md``): OpenCV camera axes, ``T_world_cam`` maps camera
coordinates to world coordinates, depth in metres with 0 meaning invalid, and depth is
always resampled to the colour frame so ``rgb`` and ``depth`` share pixel coordinates.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Sequence as TypingSequence

import numpy as np

from nerfels.errors import ConfigError, DatasetError


@dataclass(frozen=True, eq=False)
class Frame:
    """One RGB-D frame with its ground-truth pose.

    Attributes:
        name: the frame's name as its reader reports it (e.g. ``frame-000010``).
        rgb: colour image, uint8, ``[H, W, 3]`` (RGB order).
        depth: depth in metres, float32, ``[H, W]``, registered to ``rgb``; 0 = invalid.
        K: colour intrinsics, float64 ``[3, 3]``; valid for both ``rgb`` and ``depth``.
        T_world_cam: camera-to-world pose, float64 ``[4, 4]``.
        K_depth: the depth sensor's own intrinsics where the format has separate ones
            (informational: ``depth`` has already been resampled to ``K``), else None.
    """

    name: str
    rgb: np.ndarray  # [H, W, 3] uint8
    depth: np.ndarray  # [H, W] float32 metres
    K: np.ndarray  # [3, 3]
    T_world_cam: np.ndarray  # [4, 4]
    K_depth: np.ndarray | None = None

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def T_cam_world(self) -> np.ndarray:
        """World-to-camera pose ``[4, 4]`` (the rigid inverse of ``T_world_cam``)."""
        R, t = self.T_world_cam[:3, :3], self.T_world_cam[:3, 3]
        T = np.eye(4)
        T[:3, :3] = R.T
        T[:3, 3] = -R.T @ t
        return T


@dataclass(frozen=True, eq=False)
class Sequence:
    """An RGB-D sequence: frame names, intrinsics and poses known up front, images lazy.

    Readers build one of these after validating everything that is cheap to validate
    (files present, counts agree, poses rigid); images are decoded on first access by
    ``load_frame`` and kept in a small LRU cache.

    Index it by position or by name: ``seq[3]``, ``seq["frame-000006"]``.
    """

    root: Path
    format: str
    names: tuple[str, ...]
    K: np.ndarray  # [3, 3] colour intrinsics shared by all frames
    poses: np.ndarray  # [N, 4, 4] T_world_cam per frame
    width: int
    height: int
    load_frame: Callable[[int], Frame] = field(repr=False)
    K_depth: np.ndarray | None = None
    cache_size: int = 64

    def __post_init__(self) -> None:
        if len(self.names) != len(self.poses):
            raise DatasetError(self.root, f"{len(self.names)} frames but {len(self.poses)} poses")
        if len(set(self.names)) != len(self.names):
            raise DatasetError(self.root, "frame names are not unique")
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(self.names)})
        object.__setattr__(self, "_cached", functools.lru_cache(maxsize=self.cache_size)(self.load_frame))

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def index(self, name: str) -> int:
        """Position of the frame called ``name``; a clear KeyError if there is none."""
        try:
            return self._index[name]  # type: ignore[attr-defined]
        except KeyError:
            sample = ", ".join(self.names[:3])
            raise KeyError(f"{self.root}: no frame named {name!r} (names look like {sample}, ...)") from None

    def __getitem__(self, key: int | str) -> Frame:
        i = self.index(key) if isinstance(key, str) else int(key)
        if not -len(self) <= i < len(self):
            raise IndexError(f"{self.root}: frame index {key} out of range for {len(self)} frames")
        return self._cached(i % len(self))  # type: ignore[attr-defined]

    def find_frame(self, name: str) -> Frame:
        """The frame a user named: ``self[name]``, or ``self[int(name)]`` for an index
        (``"3"``, ``"-1"``), as ``--ref`` / ``--query`` take them; ConfigError naming the
        frame, the folder and a few of its names."""
        if name in self._index:  # type: ignore[attr-defined]
            return self[name]
        if name.lstrip("-").isdigit() and -len(self) <= int(name) < len(self):
            return self[int(name)]
        raise ConfigError(f"frame {name!r} is not in {self.root} ({len(self)} frames, "
                          f"e.g. {', '.join(self.names[:3])})")

    def frames(self, indices: TypingSequence[int]) -> list[Frame]:
        return [self[i] for i in indices]

    def trajectory_length(self) -> float:
        """Sum of the distances between consecutive camera centres, in metres."""
        c = self.poses[:, :3, 3]
        return float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) if len(c) > 1 else 0.0
