"""Image preparation shared by the extractors: input checks and optional downscaling.

Extractors may run on a smaller copy of the image (``resize_max``: its longest side).
Keypoints found there are mapped back with the pixel-centre convention of
``docs/conventions.md``: a pixel covers ``[u - 0.5, u + 0.5]``, so resizing by ``s``
maps ``u_small = s (u + 0.5) - 0.5`` and back ``u = (u_small + 0.5) / s - 0.5``.
"""

from __future__ import annotations

import cv2
import numpy as np

from nerfels.data.frame import Frame
from nerfels.errors import ConfigError


def check_rgb(frame: Frame) -> np.ndarray:
    """The frame's colour image ``[H, W, 3]`` uint8, or a ValueError naming the frame."""
    rgb = frame.rgb
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        found = f"{rgb.dtype} {rgb.shape}" if isinstance(rgb, np.ndarray) else type(rgb).__name__
        raise ValueError(f"frame {frame.name!r}: rgb must be a uint8 [H, W, 3] array, got {found}")
    if rgb.shape[0] < 16 or rgb.shape[1] < 16:
        raise ValueError(f"frame {frame.name!r}: image {rgb.shape[1]}x{rgb.shape[0]} is too small (< 16 px)")
    return rgb


def check_resize_max(resize_max: int | None) -> None:
    if resize_max is not None and (not isinstance(resize_max, (int, np.integer)) or resize_max < 16):
        raise ConfigError(f"resize_max must be None or an integer >= 16 (longest side in pixels), got {resize_max!r}")


def resize_longest(image: np.ndarray, resize_max: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Downscale ``image`` ``[H, W, ...]`` so that its longest side is ``resize_max``.

    Images already that small are returned unchanged (never upsampled).  Returns the
    image and the per-axis scale ``[sx, sy]`` = new size / old size (each axis is
    rounded to whole pixels, so the two can differ slightly).
    """
    h, w = image.shape[:2]
    if resize_max is None or max(h, w) <= resize_max:
        return image, np.ones(2)
    s = resize_max / max(h, w)
    w_new, h_new = max(1, round(w * s)), max(1, round(h * s))
    # INTER_AREA averages the pixels each new pixel covers: no aliasing when shrinking.
    small = cv2.resize(image, (w_new, h_new), interpolation=cv2.INTER_AREA)
    return small, np.array([w_new / w, h_new / h])


def to_original_pixels(xy: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Map keypoints ``[N, 2]`` of a resized image back: ``u = (u_small + 0.5) / s - 0.5``."""
    return (np.asarray(xy, dtype=np.float64) + 0.5) / scale - 0.5
