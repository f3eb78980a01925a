"""NeRF positional (frequency) encoding.

For an input ``p [..., D]`` and ``L`` frequencies the encoding is

    gamma(p) = [p, sin(2^0 pi p), ..., sin(2^(L-1) pi p), cos(2^0 pi p), ..., cos(2^(L-1) pi p)]

laid out as ``[p (D), sin (L*D, frequency-major), cos (L*D, frequency-major)]``
(Mildenhall et al., "NeRF", ECCV 2020, eq. 4; Tancik et al., NeurIPS 2020).

Choices, documented because the paper does not fix them:

* The raw input ``p`` is included (``include_input=True``), as in the NeRF reference
  code, so that the network sees the coordinate itself and not only its phases.  With
  ``L_x = 10`` a point encodes to ``3 + 3*2*10 = 63`` numbers, a direction with
  ``L_phi = 4`` to ``3 + 3*2*4 = 27``.
* The ``pi`` factor is kept (NeRF's paper writes it; its code drops it).  It is meant for
  inputs in ``[-1, 1]``: the lowest frequency then spans one period over the domain and
  no two points of the domain share an encoding.  Nerfel points are therefore divided
  by the sphere radius before encoding (``x / r_s``, see ``nerfels.render.volume``), and
  view directions are unit vectors.

Coarse-to-fine window (test time, ``alpha``): BARF (Lin et al., "BARF: Bundle-Adjusting
Neural Radiance Fields", ICCV 2021, section 3.2; its code's ``positional_encoding``
with ``barf_c2f``) weighs frequency band ``k`` (``sin`` and ``cos`` of
``2^k pi p``) by

    w_k(alpha) = (1 - cos(pi clamp(alpha - k, 0, 1))) / 2,     alpha in [0, L]

so band ``k`` is off (exactly 0) for ``alpha <= k``, fully on (exactly 1) for
``alpha >= k + 1``, and raised smoothly in between; the raw input is never weighted.
``alpha = None`` or ``alpha >= L`` is the plain encoding, bit for bit (the window is not
applied at all), so a trained model renders unchanged.  Used by the ``nerfels`` method's
``pe_anneal`` option (docs/results.md §3.45) to smooth the MLP's cost, whose finest
band has a period of ``2 / 2^9 = 0.0039`` sphere radii (1.2 mm for ``r_s = 0.3`` m).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def encoding_dim(in_dim: int, n_freqs: int, include_input: bool = True) -> int:
    """Length of ``positional_encoding`` of an ``in_dim``-vector with ``n_freqs`` frequencies."""
    return in_dim * (int(include_input) + 2 * n_freqs)


def frequency_window(alpha: float, n_freqs: int, dtype=torch.float64, device=None) -> Tensor:
    """BARF's band weights ``w_k(alpha) [L]`` (module docstring), ``k = 0 .. L - 1``."""
    if not (isinstance(alpha, (int, float)) and math.isfinite(alpha) and alpha >= 0):
        raise ValueError(f"the encoding window's alpha must be a finite number >= 0, got {alpha!r}")
    k = torch.arange(n_freqs, dtype=dtype, device=device)
    return (1 - torch.cos(math.pi * (float(alpha) - k).clamp(0, 1))) / 2


def positional_encoding(p: Tensor,  # [..., D]
                        n_freqs: int, include_input: bool = True, alpha: float | None = None) -> Tensor:
    """Encode ``p [..., D]`` as ``[..., encoding_dim(D, n_freqs, include_input)]`` (layout above);
    ``alpha``: the coarse-to-fine window (module docstring; None or ``>= n_freqs``: none)."""
    if n_freqs < 0:
        raise ValueError(f"n_freqs must be >= 0, got {n_freqs}")
    freqs = math.pi * 2.0 ** torch.arange(n_freqs, dtype=p.dtype, device=p.device)  # [L]
    # [..., L, D] -> [..., L*D]: frequency-major, so slice k*D:(k+1)*D is frequency k.
    phase = (p[..., None, :] * freqs[:, None]).flatten(-2)
    sin, cos = torch.sin(phase), torch.cos(phase)
    if alpha is not None:
        w = frequency_window(alpha, n_freqs, p.dtype, p.device)  # checks alpha
        if float(alpha) < n_freqs:  # at alpha >= L every weight is 1: the plain encoding, untouched
            w = w.repeat_interleave(p.shape[-1])  # [L*D], frequency-major as the phases
            sin, cos = sin * w, cos * w
    parts = [p] if include_input else []
    parts += [sin, cos]
    return torch.cat(parts, dim=-1)
