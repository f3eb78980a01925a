"""Where to sample a ray inside a Nerfel's sphere.

A ray is ``p(t) = o + t d`` with ``t`` the *ray parameter* (metres only when ``|d| = 1``).
Every function here is batched over leading dimensions and differentiable with respect
to ray origins and directions (so gradients reach Nerfel poses through the sphere's
entry and exit points), except where stated.
"""

from __future__ import annotations

import torch
from torch import Tensor

# Added to every coarse weight before the pdf is formed (NeRF's sample_pdf): a ray whose
# coarse weights are all zero still gets fine samples, equally many per bin.
PDF_EPS = 1e-5


def intersect_sphere(rays_o: Tensor,  # [..., 3]
                     rays_d: Tensor,  # [..., 3] any non-zero length
                     radius: float) -> tuple[Tensor, Tensor, Tensor]:
    """Entry and exit ray parameters of the origin-centred sphere of ``radius``.

    With ``t_c = -(o . d) / |d|^2`` the parameter of the point closest to the centre and
    ``h^2 = r^2 - |o + t_c d|^2``, the ray meets the sphere at ``t_c -+ sqrt(h^2) / |d|``
    (this form, unlike the textbook quadratic, does not cancel for far-away origins).

    Returns:
        ``near [...]`` clamped to ``>= 0`` (an origin inside the sphere starts at 0),
        ``far [...]`` and ``hit [...]`` (bool: ``h^2 > 0`` and ``far > 0``; tangent rays
        and spheres behind the origin miss).  Missed rays get ``near = far = 0``, so any
        samples placed on them have zero length and contribute nothing.
    """
    d2 = (rays_d * rays_d).sum(-1)
    t_c = -(rays_o * rays_d).sum(-1) / d2
    closest = rays_o + t_c[..., None] * rays_d
    h2 = radius * radius - (closest * closest).sum(-1)
    crosses = h2 > 0
    # sqrt only of positive numbers: a NaN in the unused branch would poison gradients.
    half = torch.sqrt(torch.where(crosses, h2, torch.ones_like(h2)) / d2)
    far = t_c + half
    hit = crosses & (far > 0)
    zero = torch.zeros_like(far)
    near = torch.where(hit, torch.clamp(t_c - half, min=0.0), zero)
    return near, torch.where(hit, far, zero), hit


def stratified_samples(near: Tensor,  # [...]
                       far: Tensor,  # [...]
                       n_samples: int, *, jitter: bool,
                       generator: torch.Generator | None = None) -> Tensor:
    """One sample per each of ``n_samples`` equal bins of ``[near, far]``: ``t [..., n]``.

    ``t_i = near + (far - near) (i + u_i) / n`` with ``u_i ~ U[0, 1)`` when ``jitter``
    (training) and ``u_i = 1/2`` (bin centres) otherwise; sorted by construction.
    """
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples}")
    shape = (*near.shape, n_samples)
    if jitter:
        u = torch.rand(shape, generator=generator, dtype=near.dtype, device=near.device)
    else:
        u = torch.full(shape, 0.5, dtype=near.dtype, device=near.device)
    i = torch.arange(n_samples, dtype=near.dtype, device=near.device)
    return near[..., None] + (far - near)[..., None] * ((i + u) / n_samples)


def bin_edges(near: Tensor,  # [...]
              far: Tensor,  # [...]
              n_bins: int) -> Tensor:
    """Edges ``[..., n_bins + 1]`` of the stratification bins of ``[near, far]``."""
    s = torch.linspace(0.0, 1.0, n_bins + 1, dtype=near.dtype, device=near.device)
    return near[..., None] + (far - near)[..., None] * s


def sample_intervals(t: Tensor,  # [..., S] sorted samples
                     near: Tensor,  # [...]
                     far: Tensor,  # [...]
                     ) -> Tensor:
    """Length ``delta [..., S]`` of ray that each sample stands for.

    Sample ``i`` stands for the interval between the midpoints to its neighbours, the
    first one reaching back to ``near`` and the last one on to ``far``:
    ``delta_i = (t_{i+1} - t_{i-1}) / 2`` with ``t_{-1} = 2 near - t_0`` and
    ``t_S = 2 far - t_{S-1}``.  The lengths sum to ``far - near`` exactly, so a constant
    density integrates exactly over the chord.  (NeRF instead uses ``t_{i+1} - t_i`` and
    ``1e10`` for the last sample, right for an unbounded scene with an opaque background
    but wrong inside a bounded sphere.)
    """
    mid = 0.5 * (t[..., 1:] + t[..., :-1])  # [..., S-1]
    lo = torch.cat([near[..., None], mid], dim=-1)
    hi = torch.cat([mid, far[..., None]], dim=-1)
    return hi - lo


def sample_pdf(bins: Tensor,  # [..., N + 1] increasing bin edges
               weights: Tensor,  # [..., N] non-negative, need not sum to 1
               n_samples: int, *, deterministic: bool,
               generator: torch.Generator | None = None) -> Tensor:
    """Inverse-CDF samples ``t [..., n_samples]`` of the piecewise-constant pdf on ``bins``.

    The pdf is ``(w_j + eps) / sum_k (w_k + eps)`` on bin ``j``, uniform inside it; the
    CDF is piecewise linear and is inverted exactly at ``u ~ U[0, 1)`` (sorted
    afterwards) or, when ``deterministic``, at ``u = linspace(0, 1, n)``.  This is NeRF's
    ``sample_pdf``.  The samples are differentiable with respect to ``bins`` (they move
    with the sphere's entry and exit points) but not ``weights``: as in NeRF, the pdf is
    a sampling choice, not part of the rendered function.
    """
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples}")
    if bins.shape[-1] != weights.shape[-1] + 1:
        raise ValueError(f"bins must have one more entry than weights, got {tuple(bins.shape)} "
                         f"and {tuple(weights.shape)}")
    w = weights.detach() + PDF_EPS
    pdf = w / w.sum(-1, keepdim=True)
    cdf = torch.cat([torch.zeros_like(pdf[..., :1]), torch.cumsum(pdf, -1)], dim=-1)  # [..., N+1]
    shape = (*weights.shape[:-1], n_samples)
    if deterministic:
        u = torch.linspace(0.0, 1.0, n_samples, dtype=bins.dtype, device=bins.device).expand(shape)
    else:
        u = torch.rand(shape, generator=generator, dtype=bins.dtype, device=bins.device)
        u = torch.sort(u, dim=-1).values
    u = u.contiguous()
    # Bin j holds u with cdf[j] <= u < cdf[j+1]; clamping keeps u = 1 in the last bin.
    j = torch.searchsorted(cdf.contiguous(), u, right=True) - 1
    j = j.clamp(0, weights.shape[-1] - 1)
    cdf_lo, cdf_hi = cdf.gather(-1, j), cdf.gather(-1, j + 1)
    bin_lo, bin_hi = bins.gather(-1, j), bins.gather(-1, j + 1)
    frac = ((u - cdf_lo) / (cdf_hi - cdf_lo)).clamp(0.0, 1.0)
    return bin_lo + frac * (bin_hi - bin_lo)
