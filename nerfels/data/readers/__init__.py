"""Readers for the RGB-D sequence formats nerfels understands, and format detection.

Each reader module defines ``NAME``, ``EXPECTS`` (what a folder of that format holds,
for error messages), ``detect(root) -> bool`` and an ``open_*(root, request)`` function
that reads the folder as :func:`open_sequence` asks (``request``: an
:class:`~nerfels.data.io.OpenRequest` of intrinsics and a frame limit).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Callable

import numpy as np

from nerfels.data.frame import Sequence
from nerfels.data.io import OpenRequest, resolve_K
from nerfels.data.readers import hololens, scannet, sevenscenes, tum
from nerfels.errors import ConfigError, DatasetError, did_you_mean


@dataclass(frozen=True)
class Reader:
    """One supported format: its name, what its folders hold, how to detect and open one."""

    name: str
    expects: str
    detect: Callable[[Path], bool]
    open: Callable[..., Sequence]


FORMATS: "MappingProxyType[str, Reader]" = MappingProxyType(
    {
        sevenscenes.NAME: Reader(sevenscenes.NAME, sevenscenes.EXPECTS, sevenscenes.detect, sevenscenes.open_sevenscenes),
        hololens.NAME: Reader(hololens.NAME, hololens.EXPECTS, hololens.detect, hololens.open_hololens),
        scannet.NAME: Reader(scannet.NAME, scannet.EXPECTS, scannet.detect, scannet.open_scannet),
        tum.NAME: Reader(tum.NAME, tum.EXPECTS, tum.detect, tum.open_tum),
    }
)
"""Supported formats by name, in detection order."""


def detect_format(path: str | Path) -> str:
    """The name of the one format whose layout the folder matches.

    Raises DatasetError when the folder is missing, matches no format (the message
    lists what each format expects) or matches several (pass ``format``).
    """
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(root, "is a file, expected a dataset folder" if root.exists() else "dataset folder is missing")
    found = [name for name, reader in FORMATS.items() if reader.detect(root)]
    if not found:
        expected = "; ".join(f"{name}: {reader.expects}" for name, reader in FORMATS.items())
        raise DatasetError(root, f"matches no known dataset format. Expected one of -- {expected}")
    if len(found) > 1:
        raise DatasetError(root, f"matches several formats ({', '.join(found)}); choose one with format=...")
    return found[0]


def open_sequence(
    path: str | Path,
    format: str | None = None,
    *,
    K: np.ndarray | None = None,
    K_depth: np.ndarray | None = None,
    max_frames: int | None = None,
) -> Sequence:
    """Open an RGB-D sequence folder as a lazy :class:`~nerfels.data.frame.Sequence`.

    Args:
        path: the sequence folder.
        format: one of :data:`FORMATS` (``"7scenes"``, which also reads 3DMatch and
            SUN3D frame folders, ``"hololens"``, ``"scannet"``, ``"tum"``); detected
            from the folder's contents when None.
        K: colour intrinsics ``[3, 3]`` replacing the format's own.
        K_depth: depth-camera intrinsics ``[3, 3]`` replacing the format's own; when
            they differ from the colour ones, depth is resampled into the colour
            camera (nearest-neighbour forward warp, nearest depth wins; see
            :func:`nerfels.data.io.resample_depth`).
        max_frames: keep only the first ``max_frames`` frames (in the reader's order).

    Everything cheap to check is checked here (files present, counts agreeing, poses
    rigid and finite, numbers parseable, the first frame's image sizes and depth
    type), raising DatasetError that names the file; images load on first access.
    """
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(root, "is a file, expected a dataset folder" if root.exists() else "dataset folder is missing")
    if format is None:
        format = detect_format(root)
    if format not in FORMATS:
        raise ConfigError(f"unknown dataset format {format!r}{did_you_mean(format, FORMATS)}; "
                          f"expected one of {', '.join(FORMATS)}")
    return FORMATS[format].open(
        root, OpenRequest(resolve_K(K, "K argument"), resolve_K(K_depth, "K_depth argument"), max_frames)
    )


__all__ = ["FORMATS", "Reader", "detect_format", "open_sequence"]
