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
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def encoding_dim(in_dim: int, n_freqs: int, include_input: bool = True) -> int:
    """Length of ``positional_encoding`` of an ``in_dim``-vector with ``n_freqs`` frequencies."""
    return in_dim * (int(include_input) + 2 * n_freqs)


def positional_encoding(p: Tensor,  # [..., D]
                        n_freqs: int, include_input: bool = True) -> Tensor:
    """Encode ``p [..., D]`` as ``[..., encoding_dim(D, n_freqs, include_input)]`` (layout above)."""
    if n_freqs < 0:
        raise ValueError(f"n_freqs must be >= 0, got {n_freqs}")
    freqs = math.pi * 2.0 ** torch.arange(n_freqs, dtype=p.dtype, device=p.device)  # [L]
    # [..., L, D] -> [..., L*D]: frequency-major, so slice k*D:(k+1)*D is frequency k.
    phase = (p[..., None, :] * freqs[:, None]).flatten(-2)
    parts = [p] if include_input else []
    parts += [torch.sin(phase), torch.cos(phase)]
    return torch.cat(parts, dim=-1)
