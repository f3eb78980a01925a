"""Gaussian blur of the images the photometric term compares (coarse-to-fine levels).

The photometric term's basin is about as wide as the image structure its gradient sees:
a bilinear image gradient is zero a pixel away from an edge, so a start a few pixels
off the true pose stalls.  Blurring both images of a pair with a Gaussian of standard
deviation ``sigma`` pixels widens the basin to roughly ``sigma`` (Lucas-Kanade's
pyramids, DSO's and PixLoc's coarse-to-fine); ``JointConfig.blur_sigmas`` runs the
refinement on a schedule of such levels, coarse to fine.

``blur_rgb`` is the one function that blurs both sides: the query image the optimiser
samples and the reference image every image-sampling patch model (``colour``,
``planar``, ``simulated``) takes its colours from, so that the observed and the
predicted colours carry the same blur.  It is ``scipy.ndimage.gaussian_filter`` per
channel (kernel truncated at 4 sigma, ``mode="nearest"``: the border pixel repeats, so
a constant image stays constant up to the border).
"""

from __future__ import annotations

import math

import numpy as np

from nerfels.errors import ConfigError


def blur_rgb(rgb: np.ndarray,  # [H, W, 3] uint8 (0..255) or float in [0, 1]
             sigma: float) -> np.ndarray:
    """``[H, W, 3]`` float64 in ``[0, 1]``: ``rgb`` blurred by a Gaussian of ``sigma`` px.

    ``sigma = 0`` returns the image converted to float (no blur).  The output is what
    ``nerfels.solve.patches.image_tensor`` reads like the uint8 original.
    """
    from scipy.ndimage import gaussian_filter

    if not (isinstance(sigma, (int, float, np.floating, np.integer)) and math.isfinite(sigma) and sigma >= 0):
        raise ConfigError(f"blur sigma must be a finite number >= 0 (pixels), got {sigma!r}")
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"blur_rgb: image must have shape [H, W, 3], got {a.shape}")
    img = a.astype(np.float64) / 255.0 if a.dtype == np.uint8 else a.astype(np.float64, copy=True)
    if sigma == 0:
        return img
    # sigma 0 on the channel axis: the channels are blurred separately.
    return gaussian_filter(img, sigma=(float(sigma), float(sigma), 0.0), mode="nearest", truncate=4.0)


__all__ = ["blur_rgb"]
