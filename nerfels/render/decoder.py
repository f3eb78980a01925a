"""The code-conditioned Nerfel decoder: a NeRF MLP that also takes a latent code.

Architecture (Mildenhall et al. 2020, fig. 7; Nerfels supplementary, "Network
Architecture"), for ``x`` a point divided by the sphere radius, ``d`` a unit view
direction and ``c`` the Nerfel code:

    in     = [gamma_Lx(x), c]                                      (63 + 64 = 127 for `paper`)
    h_0    = relu(W_0 in)
    h_i    = relu(W_i h_{i-1})          or relu(W_i [h_{i-1}, in]) right after a skip layer
    sigma  = act(w_sigma h_{D-1})                                  (density head, view independent)
    f      = W_feat h_{D-1}                                        (no activation, as NeRF)
    rgb    = sigmoid(W_rgb relu(W_view [f, gamma_Lphi(d)]))        (view branch, width W/2)

Textured Nerfels (``DecoderConfig.texture_res > 0``, preset ``textured``).  An MLP with
a 64-d code and 36k shared weights renders a Nerfel's mean colour and silhouette but
cannot store the texture of 256 Nerfels (docs/results.md §2).  A textured Nerfel keeps
the code and the shared MLP for its *shape* (density) and base colour, and adds a
per-Nerfel explicit colour residual: a small ``R x R x 3`` image ``T`` on the canonical
``xy`` plane (the surface's tangent plane: mining turns ``+z`` along the mean normal),
looked up by orthographic projection along ``z`` (``nerfels.render.texture``):

    rgb    = sigmoid(W_rgb relu(...) + T(x_x, x_y))                (residual in logit space)

The residual lives in logit space so that colours stay in ``[0, 1]`` without a clamp.
What the renderer calls a Nerfel's "code" is then its *latent*, ``[c, vec(T)]`` of
``code_dim + 3 R^2`` numbers: the first ``code_dim`` are the unit-norm code (t-SNE,
nearest training code), the rest the texture, whose side ``R`` is read off the latent's
length -- the MLP never sees ``T``, so a Nerfel inverted at test time may carry a finer
texture than the training ones (``InversionConfig.texture_res``).

The skip re-concatenates the *whole* input (encoding and code) after the layers listed
in ``DecoderConfig.skips`` (0-based); NeRF's ``skips=(4,)`` means the sixth layer sees
``[h_4, in]``.  (The paper's text says "every 3 layers"; the issue fixes NeRF's single
skip after layer 4 for the `paper` preset, and ``skips`` is a config field.)

Coarse and fine networks: NeRF trains two MLPs of the same shape, one per sampling pass.
``DecoderConfig.separate_fine`` keeps that (the `paper` preset); the `cpu` preset queries
one shared MLP for both passes, which halves the parameters and training work.

Linear layers whose input is a concatenation are applied part by part (``W [a, b] =
W_a a + W_b b``), which is the same function but lets a code or view direction that
is shared by many samples be multiplied once and broadcast.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from nerfels._config import Config, check_fields, setting
from nerfels.errors import ConfigError
from nerfels.render.encoding import encoding_dim, positional_encoding
from nerfels.render.texture import TextureLookup, split_latent


@dataclass(frozen=True)
class DecoderConfig(Config):
    """Sizes and activations of the Nerfel decoder (every size is a field).

    Attributes:
        code_dim: length ``d_c`` of a Nerfel code.
        n_freqs_xyz: positional-encoding frequencies ``L_x`` for points.
        n_freqs_dir: positional-encoding frequencies ``L_phi`` for view directions.
        include_input: whether the encodings contain the raw input (NeRF does).
        width: hidden width of the trunk.
        depth: number of trunk layers (the first maps the input to ``width``).
        skips: 0-based trunk layers after whose output the input is re-concatenated.
        view_width: width of the single view-dependent hidden layer (NeRF: ``width // 2``).
        density_activation: ``"relu"`` (NeRF) or ``"softplus"`` (smooth: a density
            gradient everywhere, useful when the renderer is inverted for pose).
        separate_fine: one MLP per sampling pass (NeRF) instead of one shared MLP.
        texture_res: side ``R`` of the training Nerfels' colour-residual textures
            (module docstring; 0: none, the MLP alone renders colour).
    """

    code_dim: int = setting(64, ge=1)
    n_freqs_xyz: int = setting(10, ge=0)
    n_freqs_dir: int = setting(4, ge=0)
    include_input: bool = True
    width: int = setting(64, ge=1)
    depth: int = setting(4, ge=1)
    skips: tuple[int, ...] = (2,)
    view_width: int = setting(32, ge=1)
    density_activation: Literal["relu", "softplus"] = setting("softplus", choices=("relu", "softplus"),
                                                               text="'relu' or 'softplus'")
    separate_fine: bool = False
    texture_res: int = setting(0, ge=0)

    def __post_init__(self) -> None:
        check_fields(self)
        if not isinstance(self.skips, tuple) or any(not 0 <= s < self.depth - 1 for s in self.skips):
            raise ConfigError(f"DecoderConfig.skips must be a tuple of layer indices in [0, depth - 1) = "
                              f"[0, {self.depth - 1}), got {self.skips!r}")
        if self.texture_res == 1:
            raise ConfigError("DecoderConfig.texture_res must be 0 (no texture) or >= 2, got 1")
        if not (self.include_input or self.n_freqs_xyz > 0) or not (self.include_input or self.n_freqs_dir > 0):
            raise ConfigError("DecoderConfig: an encoding without the raw input needs n_freqs > 0")

    @property
    def textured(self) -> bool:
        return self.texture_res > 0

    @property
    def latent_dim(self) -> int:
        """Length of a training Nerfel's latent: the code, then its texture (module docstring)."""
        return self.code_dim + 3 * self.texture_res ** 2

    @property
    def point_encoding_dim(self) -> int:
        return encoding_dim(3, self.n_freqs_xyz, self.include_input)

    @property
    def dir_encoding_dim(self) -> int:
        return encoding_dim(3, self.n_freqs_dir, self.include_input)

    # ``"textured"``: the ``cpu`` MLP with 16 x 16 colour residuals per training Nerfel
    # (module docstring); ``"cpu-mlp"`` is today's ``"cpu"`` under the name the tables use.
    # ``"paper"``: NeRF's MLP (8 x 256, skip after layer 4, 128-wide view layer, two
    # networks, ReLU density) with ``d_c = 64``, ``L_x = 10``, ``L_phi = 4``.
    # ``"cpu"`` (the default): 4 x 64 with a skip after layer 2, 32-wide view layer, one
    # shared network, softplus density (36k parameters).
    #
    # The `cpu` sizes (with ``RenderConfig.preset("cpu")``'s 32 coarse samples, no fine
    # pass, and 512-ray batches) were chosen by measurement: an equal-wall-time sweep on
    # the mined HoloLens set (``scripts/results_train.sh``, step 1; 90 s each, one torch
    # thread, same seed and held-out crops, load average 5-7 on 2 cores).  Masked val
    # PSNR (dB) / steps per second: 4x128 32+32 fine-over-coarse (the old preset) 11.45 /
    # 0.8; 4x128 32+16 11.62 / 2.1; 4x128 32 11.63 / 2.5; 4x64 32 11.54 / 5.8; 4x64 16+16
    # 11.66 / 3.6; 4x64 32 at 512 rays 11.70 / 10.0 (the winner; the spread is small at
    # this length, the training-batch PSNR 13.4 vs 11.2 for the old preset is not).
    PRESETS = {"paper": {"width": 256, "depth": 8, "skips": (4,), "view_width": 128, "density_activation": "relu",
                         "separate_fine": True},
               "cpu": {}, "cpu-mlp": {},
               "textured": {"texture_res": 16}}
    PRESET_KIND = "decoder"


class RadianceField(Protocol):
    """What the renderer needs from a decoder (``NerfelDecoder``, or a test field)."""

    def __call__(self, x: Tensor, d: Tensor, code: Tensor, *, fine: bool = False,
                 density_noise: Tensor | None = None) -> tuple[Tensor, Tensor]: ...


def _split_linear(layer: nn.Linear, parts: list[Tensor]) -> Tensor:
    """``layer(cat(parts, -1))`` without materialising the broadcast concatenation.

    Each part is multiplied by its own block of columns, so a code or direction shared
    by all samples of a ray (leading shape ``[P, 1]``) is multiplied once per ray and
    broadcast in the sum.  The first part carries the bias (fused into its product).
    The sums are out of place: an in-place add into a linear's output made autograd
    copy the whole ``[P, S, W]`` activation back in the backward pass (measured: ~20%
    of a training step).
    """
    out, start = None, 0
    for p in parts:
        term_w = layer.weight[:, start:start + p.shape[-1]]
        term = F.linear(p, term_w, layer.bias if out is None else None)
        out = term if out is None else out + term
        start += p.shape[-1]
    if start != layer.in_features:
        raise ValueError(f"inputs have {start} features in total, layer expects {layer.in_features}")
    return out


class NerfelMLP(nn.Module):
    """One NeRF MLP (see the module docstring); ``NerfelDecoder`` holds one or two."""

    def __init__(self, config: DecoderConfig):
        super().__init__()
        self.config = config
        c = config
        in_dim = c.point_encoding_dim + c.code_dim
        dims_in = [in_dim] + [c.width + (in_dim if i - 1 in c.skips else 0) for i in range(1, c.depth)]
        self.trunk = nn.ModuleList(nn.Linear(n, c.width) for n in dims_in)
        self.density_head = nn.Linear(c.width, 1)
        self.feature = nn.Linear(c.width, c.width)
        self.view = nn.Linear(c.width + c.dir_encoding_dim, c.view_width)
        self.rgb_head = nn.Linear(c.view_width, 3)

    def forward(self, x_enc: Tensor,  # [..., E_x] encoded normalised points
                d_enc: Tensor,  # [..., E_d] encoded unit directions (broadcastable)
                code: Tensor,  # [..., d_c] (broadcastable)
                ) -> tuple[Tensor, Tensor]:
        """Raw (pre-activation) density ``[...]`` and RGB logits ``[..., 3]`` (the decoder applies the sigmoid)."""
        c = self.config
        inputs = [x_enc, code]
        # relu_ in place: each pre-activation is a fresh tensor that nothing else saves.
        h = torch.relu_(_split_linear(self.trunk[0], inputs))
        for i in range(1, len(self.trunk)):
            h = self.trunk[i](h) if i - 1 not in c.skips else _split_linear(self.trunk[i], [h] + inputs)
            h = torch.relu_(h)
        # The feature layer has no activation, so the view layer's feature block composes
        # with it: W_vf (W_feat h + b_feat) = (W_vf W_feat) h + W_vf b_feat.  One [W -> 1 + V]
        # product per sample (density head stacked on top) replaces W -> W and W -> V ones;
        # the parameters (and their gradients, through the products) are NeRF's.
        w_vf = self.view.weight[:, :c.width]  # [V, W]
        head_w = torch.cat([self.density_head.weight, w_vf @ self.feature.weight])  # [1 + V, W]
        head_b = torch.cat([self.density_head.bias, w_vf @ self.feature.bias + self.view.bias])
        out = F.linear(h, head_w, head_b)  # [..., 1 + V]
        v = torch.relu_(out[..., 1:] + F.linear(d_enc, self.view.weight[:, c.width:]))
        return out[..., 0], self.rgb_head(v)


class NerfelDecoder(nn.Module):
    """Code-conditioned radiance field of a Nerfel in its canonical frame.

    ``forward(x, d, code)`` maps normalised points ``x [..., 3]`` (canonical-frame points
    divided by the sphere radius, so the sphere is the unit ball), unit view directions
    ``d [..., 3]`` and codes ``code [..., d_c]`` -- the three broadcast against each other
    over the leading dimensions -- to densities ``sigma [...]`` (per metre: the renderer
    integrates them over metric ray length) and colours ``rgb [..., 3]`` in ``[0, 1]``.
    """

    def __init__(self, config: DecoderConfig | None = None):
        super().__init__()
        self.config = config or DecoderConfig.preset("cpu")
        self.coarse = NerfelMLP(self.config)
        self.fine = NerfelMLP(self.config) if self.config.separate_fine else None

    def forward(self, x: Tensor,  # [..., 3] normalised canonical points
                d: Tensor,  # [..., 3] unit directions in the canonical frame
                code: Tensor,  # [..., d_c], or [..., d_c + 3 R^2] latents of a textured decoder
                *, fine: bool = False,
                density_noise: Tensor | None = None,  # [...] added to the raw density (training)
                texture: TextureLookup | None = None,
                pe_alpha: float | None = None,
                ) -> tuple[Tensor, Tensor]:
        """Density ``sigma [...] >= 0`` (per metre) and colour ``rgb [..., 3]``.

        ``fine`` selects the fine network when the decoder has two (``separate_fine``).
        ``density_noise`` is added before the density activation, NeRF's regulariser
        (std 0.2 in the paper's training).  A textured decoder takes latents as ``code``
        (module docstring), or codes with the textures given as ``texture`` (a table and
        one row per leading index of ``x``: what the renderer passes, so that a texture is
        never copied per ray).  ``pe_alpha``: the points' encoding window
        (``nerfels.render.encoding``; None: none, the trained field).
        """
        c = self.config
        if x.shape[-1] != 3 or d.shape[-1] != 3:
            raise ValueError(f"x and d must be [..., 3], got {tuple(x.shape)} and {tuple(d.shape)}")
        if c.textured and texture is None and code.shape[-1] > c.code_dim:
            code, texture = split_latent(code, c.code_dim, x)
        if code.shape[-1] != c.code_dim:
            what = f"[..., {c.code_dim}] (DecoderConfig.code_dim)"
            if c.textured:
                what += f" or latents [..., {c.code_dim} + 3 R^2]"
            raise ValueError(f"code must be {what}, got {tuple(code.shape)}")
        if texture is not None and not c.textured:
            raise ValueError("this decoder has no texture (DecoderConfig.texture_res = 0)")
        sigma, logit = self.field(x, d, code, fine=fine, density_noise=density_noise, pe_alpha=pe_alpha)
        if texture is not None:
            logit = logit + texture.sample(x)
        return sigma, torch.sigmoid(logit)

    def field(self, x: Tensor, d: Tensor, code: Tensor,  # [..., 3], [..., 3], [..., d_c]
              *, fine: bool = False, density_noise: Tensor | None = None,
              pe_alpha: float | None = None) -> tuple[Tensor, Tensor]:
        """Density ``sigma [...]`` and the MLP's colour *logits* ``[..., 3]`` (before any
        texture and the sigmoid): what ``forward`` composes, for callers that keep the MLP
        fixed while a texture changes (``nerfels.solve.inversion.fit_texture``)."""
        c = self.config
        mlp = self.fine if fine and self.fine is not None else self.coarse
        raw_sigma, logit = mlp(positional_encoding(x, c.n_freqs_xyz, c.include_input, pe_alpha),
                               positional_encoding(d, c.n_freqs_dir, c.include_input), code)
        if density_noise is not None:
            raw_sigma = raw_sigma + density_noise
        sigma = torch.relu(raw_sigma) if c.density_activation == "relu" else F.softplus(raw_sigma)
        return sigma, logit


class WindowedDecoder(nn.Module):
    """``decoder`` with its point encoding windowed at ``alpha`` (BARF's coarse-to-fine
    weights, ``nerfels.render.encoding``): the same parameters (a submodule, not a copy),
    the same ``config``; ``alpha >= n_freqs_xyz`` renders exactly as ``decoder``.  Only
    the point encoding is windowed (the view direction's 4 bands are smooth already).
    What the ``nerfels`` method's ``pe_anneal`` stages render with (docs/results.md §3.45)."""

    def __init__(self, decoder: NerfelDecoder, alpha: float):
        super().__init__()
        if not (isinstance(alpha, (int, float)) and math.isfinite(alpha) and alpha >= 0):
            raise ConfigError(f"WindowedDecoder: alpha must be a finite number >= 0, got {alpha!r}")
        self.base = decoder
        self.alpha = float(alpha)

    @property
    def config(self) -> DecoderConfig:
        return self.base.config

    def forward(self, x: Tensor, d: Tensor, code: Tensor, **kw) -> tuple[Tensor, Tensor]:
        return self.base(x, d, code, pe_alpha=self.alpha, **kw)

    def field(self, x: Tensor, d: Tensor, code: Tensor, **kw) -> tuple[Tensor, Tensor]:
        return self.base.field(x, d, code, pe_alpha=self.alpha, **kw)


def init_codes(n: int, dim: int, generator: torch.Generator | None = None) -> Tensor:
    """``[n, dim]`` codes drawn from ``N(0, 1/dim)`` and normalised onto the unit sphere.

    (A ``N(0, 1/d)`` vector already has norm ~1; normalising makes Eq. 1's constraint hold
    exactly from the first step.)
    """
    c = torch.randn(n, dim, generator=generator, dtype=torch.float32) / math.sqrt(dim)
    return c / torch.linalg.vector_norm(c, dim=-1, keepdim=True).clamp_min(1e-12)
