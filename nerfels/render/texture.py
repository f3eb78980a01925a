"""Colour-residual textures of textured Nerfels (``DecoderConfig.texture_res``).

A texture is an ``R x R x 3`` image on the ``xy`` plane of a Nerfel's canonical frame,
over the square ``[-1, 1]^2`` of normalised coordinates (the sphere's bounding square):
texel ``(i, j)`` (row ``i`` along ``y``, column ``j`` along ``x``) sits at
``(-1 + 2 j / (R - 1), -1 + 2 i / (R - 1))`` (``align_corners`` convention), and a point
``x`` of the unit ball reads the bilinear interpolation at ``(x_x, x_y)``: orthographic
projection along the canonical ``z``, the mean surface normal.  Values are logit-space
residuals added to the MLP's colour logits (``nerfels.render.decoder``).

Lookups never copy a texture per ray: :class:`TextureLookup` holds the table of all
textures and, per leading index of the points, the row to read, and gathers only the
four texels of each sample.  :func:`splat_texture` is the inverse direction, used to
initialise textures from back-projected crop pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor


def texture_side(n_values: int) -> int:
    """``R`` of a flattened ``R x R x 3`` texture of ``n_values`` numbers (ValueError otherwise)."""
    r = math.isqrt(max(int(n_values) // 3, 0))
    if r < 2 or 3 * r * r != int(n_values):
        raise ValueError(f"a texture has 3 R^2 values with R >= 2; got {n_values}")
    return r


@dataclass(frozen=True)
class TextureLookup:
    """Textures ``table [K, R, R, 3]`` and the row ``index`` (long, broadcastable to the
    points' leading shape) each point reads."""

    table: Tensor  # [K, R, R, 3]
    index: Tensor  # [...] long

    @property
    def resolution(self) -> int:
        return int(self.table.shape[1])

    def sample(self, x: Tensor,  # [..., 3] normalised canonical points
               ) -> Tensor:
        """Bilinear texture values ``[..., 3]`` at ``(x_x, x_y)`` (clamped to the square);
        differentiable with respect to the table and to ``x``."""
        K, R = self.table.shape[0], self.resolution
        lead = x.shape[:-1]
        idx = self.index.expand(lead)
        scale = 0.5 * (R - 1)
        u = (x[..., 0].clamp(-1.0, 1.0) + 1.0) * scale  # column coordinate
        v = (x[..., 1].clamp(-1.0, 1.0) + 1.0) * scale  # row coordinate
        j0 = u.detach().floor().clamp(0, R - 2)
        i0 = v.detach().floor().clamp(0, R - 2)
        fu, fv = (u - j0)[..., None], (v - i0)[..., None]
        flat = (idx * (R * R) + i0.long() * R + j0.long()).reshape(-1)
        tab = self.table.reshape(K * R * R, 3).to(x.dtype)

        def at(offset: int) -> Tensor:
            return tab.index_select(0, flat + offset).reshape(*lead, 3)

        top = at(0) * (1 - fu) + at(1) * fu
        bottom = at(R) * (1 - fu) + at(R + 1) * fu
        return top * (1 - fv) + bottom * fv


def split_table(latents: Tensor,  # [..., d_c + 3 R^2]
                code_dim: int) -> tuple[Tensor, Tensor]:
    """Codes ``[..., d_c]`` and textures ``[n, R, R, 3]`` (one per leading index, flattened)
    of latents, ``R`` read off their length."""
    R = texture_side(latents.shape[-1] - code_dim)
    return latents[..., :code_dim], latents[..., code_dim:].reshape(-1, R, R, 3)


def join_latents(codes: Tensor,  # [..., d_c]
                 textures: Tensor | None,  # [..., R, R, 3] (one per code) or None
                 ) -> Tensor:
    """The renderer's per-Nerfel input, the inverse of ``split_table``: ``codes``, or
    ``[codes, vec(textures)]`` ``[..., d_c + 3 R^2]``."""
    if textures is None:
        return codes
    return torch.cat([codes, textures.reshape(*codes.shape[:-1], -1).to(codes.dtype)], -1)


def split_latent(latent: Tensor,  # [..., d_c + 3 R^2], leading shape broadcastable to x's
                 code_dim: int, x: Tensor,  # [..., 3]
                 ) -> tuple[Tensor, TextureLookup]:
    """Codes ``[..., d_c]`` and the lookup of the textures carried by ``latent`` (one per
    leading index of ``latent``, broadcast over ``x``'s leading shape)."""
    code, table = split_table(latent, code_dim)
    lead = latent.shape[:-1]
    index = torch.arange(table.shape[0], device=latent.device).reshape(lead) if lead else \
        torch.zeros((), dtype=torch.long, device=latent.device)
    while index.dim() < x.dim() - 1:  # align trailing dims as broadcasting does
        index = index[None]
    return code, TextureLookup(table=table, index=index)


def splat_texture(xy: Tensor,  # [n, 2] normalised canonical (x, y)
                  values: Tensor,  # [n, C]
                  resolution: int,
                  weights: Tensor | None = None,  # [n] per-sample weights (default 1)
                  ) -> tuple[Tensor, Tensor]:
    """Bilinear splat, the adjoint of :meth:`TextureLookup.sample`: weighted sums
    ``[R, R, C]`` and total weights ``[R, R]`` (divide for the average)."""
    R = int(resolution)
    n, C = values.shape
    w = torch.ones(n, dtype=values.dtype, device=values.device) if weights is None else weights.to(values.dtype)
    scale = 0.5 * (R - 1)
    u = (xy[:, 0].clamp(-1.0, 1.0) + 1.0) * scale
    v = (xy[:, 1].clamp(-1.0, 1.0) + 1.0) * scale
    j0, i0 = u.floor().clamp(0, R - 2), v.floor().clamp(0, R - 2)
    fu, fv = u - j0, v - i0
    base = i0.long() * R + j0.long()
    acc = values.new_zeros(R * R, C)
    tot = values.new_zeros(R * R)
    for off, wk in ((0, (1 - fu) * (1 - fv)), (1, fu * (1 - fv)), (R, (1 - fu) * fv), (R + 1, fu * fv)):
        acc.index_add_(0, base + off, values * (w * wk)[:, None])
        tot.index_add_(0, base + off, w * wk)
    return acc.reshape(R, R, C), tot.reshape(R, R)


def resample_texture(texture: Tensor,  # [..., R, R, 3]
                     resolution: int) -> Tensor:  # [..., R', R', 3]
    """``texture`` at side ``R' = resolution``: each new texel holds the bilinear reading
    of the old texture at its position (``TextureLookup.sample``, in float64, returned in
    ``texture``'s dtype).

    When ``R' - 1`` is a multiple of ``R - 1`` (``R' = 31, 46, 61`` from 16) every old
    texel is a new one and every new cell lies inside one old cell, on which the old
    reading is bilinear; so the new texture reads what the old one read *everywhere* (to
    float rounding) and a model retextured so renders exactly as before.  At any other
    side (32 from 16) it reads the old values only at its own texels; between them it
    differs by the interpolation error of the old reading (the shipped HoloLens textures
    at 32: up to 0.97 logit, RMS 0.042, docs/results.md §3.79).
    """
    R_new = int(resolution)
    if R_new < 2:
        raise ValueError(f"a texture has side R >= 2; got {R_new}")
    *lead, R, R2, C = texture.shape
    if R != R2 or R < 2 or C != 3:
        raise ValueError(f"texture of shape {tuple(texture.shape)} is not [..., R, R, 3] with R >= 2")
    table = texture.reshape(-1, R, R, C).double()
    g = torch.linspace(-1.0, 1.0, R_new, dtype=torch.float64)
    gy, gx = torch.meshgrid(g, g, indexing="ij")  # row i along y, column j along x
    x = torch.stack([gx, gy, torch.zeros_like(gx)], -1)  # [R', R', 3]
    K = table.shape[0]
    idx = torch.arange(K).reshape(K, 1, 1)
    out = TextureLookup(table=table, index=idx).sample(x.expand(K, R_new, R_new, 3))
    return out.reshape(*lead, R_new, R_new, 3).to(texture.dtype)


def texture_roughness(textures: Tensor,  # [..., R, R, C]
                      ) -> Tensor:  # [] scalar
    """The textures' mean squared gradient on the canonical square, per texel and channel:

        rough(T) = mean_{i,j,c} (D_x T)^2 + mean_{i,j,c} (D_y T)^2,
        D_x T[i, j] = (T[i, j+1] - T[i, j]) / h,   h = 2 / (R - 1)  (the texel spacing)

    (each mean over its own ``R (R - 1)`` differences and every leading index): a
    Riemann sum of ``(1/4) int |grad T|^2 dx dy`` over ``[-1, 1]^2``, so a texture of one
    function scores (nearly) the same at any side ``R``; a linear ``T = a x + b y`` scores
    exactly ``a^2 + b^2``.  ``TrainConfig.texture_smooth`` weighs it in the loss."""
    R = int(textures.shape[-2])
    if R < 2 or textures.shape[-3] != R:
        raise ValueError(f"textures of shape {tuple(textures.shape)} are not [..., R, R, C] with R >= 2")
    inv_h = 0.5 * (R - 1)
    dx = (textures[..., :, 1:, :] - textures[..., :, :-1, :]) * inv_h
    dy = (textures[..., 1:, :, :] - textures[..., :-1, :, :]) * inv_h
    return dx.square().mean() + dy.square().mean()


def logit(p: Tensor, eps: float = 0.02) -> Tensor:
    """``log(p / (1 - p))`` with ``p`` clamped to ``[eps, 1 - eps]`` (a finite residual)."""
    p = p.clamp(eps, 1 - eps)
    return torch.log(p) - torch.log1p(-p)


def residual_texture(xy: Tensor,  # [n, 2] normalised canonical (x, y) of observed surface points
                     target: Tensor,  # [n, 3] their observed colours in [0, 1]
                     base: Tensor | float,  # [n, 3] (or a scalar) the colour the MLP alone gives there
                     resolution: int, min_weight: float = 1e-3) -> Tensor:
    """The logit residual ``[R, R, 3]`` that turns ``base`` into ``target`` on average at each
    texel (bilinear splat of ``logit(target) - logit(base)``); 0 where no point lands."""
    b = base if isinstance(base, Tensor) else torch.full_like(target, float(base))
    acc, tot = splat_texture(xy, logit(target) - logit(b), resolution)
    return torch.where(tot[..., None] > min_weight, acc / tot.clamp_min(min_weight)[..., None], torch.zeros_like(acc))


__all__ = ["TextureLookup", "texture_side", "split_table", "join_latents", "split_latent", "splat_texture",
           "resample_texture", "texture_roughness", "logit", "residual_texture"]
