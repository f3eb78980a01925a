"""How faithfully a patch model renders the query: per-patch PSNR, NCC and gradient correlation.

A patch model (``nerfels.solve.patches.PatchModel``) predicts the colours of ``S = h * w``
query pixels per patch, a grid spread over each patch's footprint in the query
(``NerfelPatches``, ``SplatPatches``: a ``patch_size x patch_size`` grid over the
bounding box of the sphere's image, so that adjacent samples may lie many query pixels
apart).  ``patch_fidelity`` compares such a prediction with the query's own samples at
the same grid, per patch, over the pixels the prediction's mask keeps:

- **PSNR** (dB, peak 1): ``-10 log10(mean over the masked pixels and 3 channels of
  (pred - obs)^2)``; ``inf`` for an exact prediction.
- **NCC**: the zero-mean normalised cross-correlation of prediction and observation over
  the masked pixels, each channel centred on its own mean and the three pooled; 1 for a
  prediction equal to the observation up to a positive gain and a per-channel offset.
  NaN where either side is constant.
- **gradient correlation**: the same cosine, uncentred, between the forward differences
  of prediction and observation along the grid's rows and columns (only the differences
  whose two ends are both masked): 1 when every local change of the query is reproduced
  up to a positive gain, whatever the brightness offset; NaN with no differences.

``grid_spacing`` gives each patch's sample spacing in query pixels, and
``prefiltered_samples`` samples the query through a Gaussian prefilter of sigma
``factor`` times that spacing (each patch its own; ``JointConfig.query_prefilter`` uses the
same rule in the refinement): the anti-aliasing question of a grid coarser than the
query's pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from nerfels.solve.patches import sample_bilinear

#: prefilter sigmas are rounded to this step (pixels), so that patches share blurred images
PREFILTER_STEP_PX = 0.25


@dataclass(frozen=True)
class PatchFidelity:
    """Per-patch figures of ``patch_fidelity`` (each ``[P]`` float64; module docstring)."""

    psnr: np.ndarray
    ncc: np.ndarray
    grad_corr: np.ndarray
    n: np.ndarray  # [P] int: masked pixels per patch
    rmse: np.ndarray

    def to_dict(self) -> dict:
        return {k: [None if not math.isfinite(float(x)) and not math.isinf(float(x)) else float(x) for x in v]
                for k, v in (("psnr", self.psnr), ("ncc", self.ncc), ("grad_corr", self.grad_corr),
                             ("rmse", self.rmse))} | {"n": [int(x) for x in self.n]}


def _cosine(a: np.ndarray, b: np.ndarray) -> float:
    den = math.sqrt(float((a * a).sum()) * float((b * b).sum()))
    return float((a * b).sum()) / den if den > 0 else math.nan


def patch_fidelity(pred, observed, mask, patch_shape: tuple[int, int]) -> PatchFidelity:
    """Per-patch PSNR / NCC / gradient correlation of ``pred [P, S, 3]`` against
    ``observed [P, S, 3]`` over ``mask [P, S]`` (module docstring); ``S = h * w`` with
    ``patch_shape = (h, w)``, rows outer (the patch models' layout)."""
    pr = np.asarray(pred.detach() if isinstance(pred, Tensor) else pred, np.float64)
    ob = np.asarray(observed.detach() if isinstance(observed, Tensor) else observed, np.float64)
    m = np.asarray(mask, bool)
    h, w = (int(x) for x in patch_shape)
    if pr.shape != ob.shape or pr.ndim != 3 or pr.shape[2] != 3 or m.shape != pr.shape[:2] or h * w != pr.shape[1]:
        raise ValueError(f"patch_fidelity: pred and observed must be [P, S, 3] and mask [P, S] with S = h*w = {h * w}, "
                         f"got {pr.shape}, {ob.shape}, {m.shape}")
    P = pr.shape[0]
    psnr, ncc, gc, rmse = (np.full(P, np.nan) for _ in range(4))
    n = m.sum(1)
    for p in range(P):
        k = m[p]
        if not k.any():
            continue
        a, b = pr[p][k], ob[p][k]  # [n, 3]
        mse = float(((a - b) ** 2).mean())
        rmse[p] = math.sqrt(mse)
        psnr[p] = math.inf if mse == 0 else -10 * math.log10(mse)
        ncc[p] = _cosine(a - a.mean(0), b - b.mean(0))
        A, B, M = pr[p].reshape(h, w, 3), ob[p].reshape(h, w, 3), k.reshape(h, w)
        du = M[:, 1:] & M[:, :-1]
        dv = M[1:, :] & M[:-1, :]
        ga = np.concatenate([(A[:, 1:] - A[:, :-1])[du], (A[1:] - A[:-1])[dv]])
        gb = np.concatenate([(B[:, 1:] - B[:, :-1])[du], (B[1:] - B[:-1])[dv]])
        gc[p] = _cosine(ga, gb) if len(ga) else math.nan
    return PatchFidelity(psnr=psnr, ncc=ncc, grad_corr=gc, n=n.astype(np.int64), rmse=rmse)


def grid_spacing(uv: Tensor,  # [P, S, 2]
                 patch_shape: tuple[int, int]) -> np.ndarray:
    """``[P]`` float64: each patch's mean sample spacing in query pixels (the mean of the
    median column and row steps of its ``h x w`` grid; 1 where the grid covers every pixel)."""
    h, w = (int(x) for x in patch_shape)
    g = np.asarray(uv.detach() if isinstance(uv, Tensor) else uv, np.float64).reshape(-1, h, w, 2)
    su = np.median(np.abs(np.diff(g[..., 0], axis=2)).reshape(len(g), -1), 1) if w > 1 else np.ones(len(g))
    sv = np.median(np.abs(np.diff(g[..., 1], axis=1)).reshape(len(g), -1), 1) if h > 1 else np.ones(len(g))
    return 0.5 * (su + sv)


def prefilter_sigmas(uv: Tensor, patch_shape: tuple[int, int], factor: float) -> np.ndarray:
    """``[P]`` Gaussian sigmas (px) ``factor * grid_spacing``, rounded to ``PREFILTER_STEP_PX``."""
    if not (math.isfinite(factor) and factor >= 0):
        raise ValueError(f"prefilter factor must be a finite number >= 0, got {factor!r}")
    s = factor * grid_spacing(uv, patch_shape)
    return np.round(s / PREFILTER_STEP_PX) * PREFILTER_STEP_PX


def blurred_stack(image: Tensor,  # [3, H, W] float64 in [0, 1]
                  sigmas) -> dict[float, Tensor]:
    """``{sigma: image blurred by a Gaussian of sigma px}`` for each distinct sigma (0: as given)."""
    from nerfels.solve.blur import blur_rgb

    out: dict[float, Tensor] = {}
    for s in sorted({float(x) for x in np.asarray(sigmas).reshape(-1)}):
        if s <= 0:
            out[s] = image
        else:
            b = blur_rgb(image.permute(1, 2, 0).numpy(), s)
            out[s] = torch.from_numpy(np.ascontiguousarray(b.transpose(2, 0, 1))).to(image.dtype)
    return out


def prefiltered_samples(image: Tensor,  # [3, H, W]
                        uv: Tensor,  # [P, S, 2]
                        sigmas) -> tuple[Tensor, Tensor]:
    """``(observed [P, S, 3], inside [P, S])``: patch ``p``'s query samples from the image
    blurred by ``sigmas[p]`` px (``prefilter_sigmas``)."""
    sig = np.asarray(sigmas, np.float64).reshape(-1)
    if len(sig) != uv.shape[0]:
        raise ValueError(f"prefiltered_samples: {len(sig)} sigmas for {uv.shape[0]} patches")
    stack = blurred_stack(image, sig)
    obs, ins = sample_bilinear(image, uv)
    obs = obs.clone()
    for s, img in stack.items():
        sel = torch.from_numpy(sig == s)
        if bool(sel.any()):
            obs[sel] = sample_bilinear(img, uv[sel])[0]
    return obs, ins


__all__ = ["PatchFidelity", "patch_fidelity", "grid_spacing", "prefilter_sigmas", "prefiltered_samples",
           "blurred_stack", "PREFILTER_STEP_PX"]
