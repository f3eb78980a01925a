"""Batched volume rendering of Nerfels (the fast path; ``reference.py`` is the slow one).

A Nerfel is a radiance field inside the sphere of radius ``r_s`` (0.3 m) centred at the
origin of its canonical frame.  Rendering a ray (Mildenhall et al. 2020, eq. 3) with
samples ``t_i`` inside the sphere, each standing for a length ``delta_i``
(``sampling.sample_intervals``):

    tau_i   = sigma_i delta_i |d|                   optical depth (sigma per metre)
    alpha_i = 1 - exp(-tau_i)
    T_i     = prod_{j<i} (1 - alpha_j) = exp(-sum_{j<i} tau_j)
    w_i     = T_i alpha_i
    rgb = sum_i w_i c_i,   alpha = sum_i w_i = 1 - T_S,   t = sum_i w_i t_i

Outputs are *premultiplied*: no background is added, so a caller composites over any
background ``b`` with ``rgb + (1 - alpha) b``; ``t`` is premultiplied the same way
(``RenderOutput.expected_t`` divides by ``alpha``, ``RenderOutput.depth_z`` converts to
the z coordinate of the rays' frame, ``depth = o_z + d_z t``, 0 where nothing was hit,
as docs/conventions.md wants depths).  ``t`` is the ray parameter of ``o + t d``: rigid
transforms keep it, so it is the same in the camera and the Nerfel frame.

Many Nerfels along one ray: every (ray, Nerfel) pair whose ray meets the sphere gets its
own samples; all samples of all Nerfels a ray meets are merged, sorted by ``t`` and
composited together (joint compositing by depth).  Overlapping spheres are thus resolved
by visibility, not by an arbitrary order as in the paper.  Each sample keeps the
interval ``delta_i`` it was given inside its own sphere.

Misses cost nothing: pairs whose ray misses the sphere are dropped before the decoder
runs, so the number of evaluated samples is ``(#pairs) x S`` (a dynamic shape; on the
CPU this is far cheaper than evaluating static ``R x K x S`` samples).  Rays that meet no
sphere get ``rgb = 0``, ``alpha = 0``, ``t = 0``.

Hierarchical sampling (NeRF): ``n_coarse`` stratified samples per pair (jittered in
training, bin centres otherwise), then ``n_fine`` inverse-CDF samples of the coarse
weights (``sampling.sample_pdf``; their positions follow the sphere's entry and exit
points but not the weights), shaded together with the coarse ones by the fine network.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from nerfels._config import Config, setting
from nerfels.geometry.se3 import rotate_vectors, transform_points
from nerfels.render.decoder import RadianceField
from nerfels.render.texture import TextureLookup, split_table
from nerfels.render.sampling import bin_edges, intersect_sphere, sample_intervals, sample_pdf, stratified_samples


@dataclass(frozen=True)
class RenderConfig(Config):
    """How Nerfels are sampled and composited.

    Attributes:
        radius: Nerfel sphere radius ``r_s`` in metres (paper: 0.3).
        n_coarse: stratified samples per ray and Nerfel.
        n_fine: importance samples per ray and Nerfel (0: coarse pass only).
        density_noise_std: std of the noise added to the raw density in training (NeRF).
        mask_alpha_threshold: the mask ``M_R`` is ``alpha > threshold`` (the paper writes
            ``alpha > 0``, which with a softplus density holds for every ray that meets
            the sphere; 0.5 keeps pixels that are mostly covered).
        fine_includes_coarse: the fine pass shades the coarse samples too (NeRF), so it
            sees ``n_coarse + n_fine`` samples.
    """

    radius: float = setting(0.3, gt=0, unit="(metres)")
    n_coarse: int = setting(32, ge=1)
    n_fine: int = setting(0, ge=0)
    density_noise_std: float = setting(0.2, ge=0)
    mask_alpha_threshold: float = setting(0.5, ge=0, lt=1)
    fine_includes_coarse: bool = True

    @property
    def n_fine_pass_samples(self) -> int:
        """Samples per pair shaded by the fine pass."""
        return self.n_fine + (self.n_coarse if self.fine_includes_coarse else 0)

    # ``"paper"``: 64 coarse + 128 fine samples, noise std 0.2, r_s = 0.3 m.
    # ``"cpu"`` (the default): 32 stratified samples, no fine pass -- measured best at
    # equal wall time on the CPU with the `cpu` decoder (``DecoderConfig.preset``
    # gives the numbers): a fine pass doubles or triples the shaded samples per ray for
    # no measurable gain in validation PSNR at the same training time.
    PRESETS = {"paper": {"n_coarse": 64, "n_fine": 128}, "cpu": {}}
    PRESET_KIND = "render"


@dataclass(frozen=True)
class RenderOutput:
    """One rendering pass over rays of batch shape ``[...]``.

    ``P`` is the number of (ray, Nerfel) pairs whose ray meets the sphere and ``S`` the
    samples per pair; ``ray_index`` indexes the flattened rays and ``nerfel_index`` the
    rows of the codes (and poses) that were rendered.
    """

    rgb: Tensor  # [..., 3] premultiplied colour sum_i w_i c_i
    alpha: Tensor  # [...] accumulated opacity sum_i w_i
    t: Tensor  # [...] premultiplied expected ray parameter sum_i w_i t_i
    mask: Tensor  # [...] bool, alpha > RenderConfig.mask_alpha_threshold (M_R)
    weights: Tensor  # [P, S] compositing weights w_i (joint over all Nerfels of the ray)
    t_samples: Tensor  # [P, S] sample ray parameters, sorted within each pair
    ray_index: Tensor  # [P] long
    nerfel_index: Tensor  # [P] long

    def expected_t(self, eps: float = 1e-6) -> Tensor:
        """Expected ray parameter of the visible surface ``t / alpha`` ``[...]``, 0 where ``alpha <= eps``."""
        ok = self.alpha > eps
        return torch.where(ok, self.t / torch.where(ok, self.alpha, torch.ones_like(self.alpha)),
                           torch.zeros_like(self.t))

    def depth_z(self, rays_o: Tensor,  # [..., 3] the rays given to the render call
                rays_d: Tensor,  # [..., 3]
                eps: float = 1e-6) -> Tensor:
        """Depth (z coordinate in the rays' frame) ``o_z + d_z t / alpha`` ``[...]``, 0 where ``alpha <= eps``."""
        ok = self.alpha > eps
        z = rays_o[..., 2] + rays_d[..., 2] * self.expected_t(eps)
        return torch.where(ok, z, torch.zeros_like(z))


@dataclass(frozen=True)
class RenderResult:
    """The coarse pass and, when ``n_fine > 0``, the fine pass."""

    coarse: RenderOutput
    fine: RenderOutput | None

    @property
    def final(self) -> RenderOutput:
        return self.fine if self.fine is not None else self.coarse


def weight_spread(out: RenderOutput,  # a render of a batch of rays of shape ``[...]``
                  depth: Tensor,  # [...] measured z-depth z* (the rays' t: z = 1 directions)
                  ) -> Tensor:  # [...]
    """``sum_i w_i |t_i - z*|`` per ray: the weights' first absolute moment about the
    measured depth, premultiplied (``alpha E_p|t - z*|`` with ``p = w / alpha``); 0 for a
    ray that meets no sphere.  Summed over every (ray, Nerfel) pair of the ray, with the
    joint compositing's weights.  By the triangle inequality it bounds the expected-depth
    error ``|sum_i w_i t_i - alpha z*|`` from above, with equality when no weight lies on
    both sides of ``z*`` (docs/results.md §3.78).  The training loss's spread term
    (``nerfels.train.autodecoder``) and the inversion's (``nerfels.solve.inversion``)."""
    z = depth.reshape(-1)[out.ray_index]  # [P]
    per_pair = (out.weights * (out.t_samples - z[:, None]).abs()).sum(-1)  # [P]
    return per_pair.new_zeros(depth.numel()).index_add(0, out.ray_index, per_pair).reshape(depth.shape)


@dataclass(frozen=True)
class RayPairs:
    """(ray, field) pairs whose ray meets the field's bounds, ordered by ray, in the
    field's frame: what :func:`render_pairs` renders (Nerfels: the sphere and the Nerfel
    frame; ``nerfels.render.scene_nerf``: the scene box and the scene frame)."""

    ray_index: Tensor  # [P] long, non-decreasing
    nerfel_index: Tensor  # [P] long
    o: Tensor  # [P, 3]
    d: Tensor  # [P, 3]
    near: Tensor  # [P]
    far: Tensor  # [P]
    code: Tensor  # [P, d_c]
    texture: TextureLookup | None = None  # textured decoders: row ``nerfel_index`` of the latents' textures


def pair_codes(decoder: RadianceField, codes: Tensor,  # [K, d_c] codes, or [K, d_c + 3 R^2] latents
               nerfel_index: Tensor,  # [P] long
               ) -> tuple[Tensor, TextureLookup | None]:
    """Per-pair codes ``[P, d_c]`` and, for a textured decoder given latents, the lookup of
    their textures by ``nerfel_index`` (no texture is copied per pair)."""
    cfg = getattr(decoder, "config", None)
    code_dim = getattr(cfg, "code_dim", None)
    if getattr(cfg, "texture_res", 0) and codes.shape[-1] > code_dim:
        code_table, table = split_table(codes, code_dim)
        return code_table[nerfel_index], TextureLookup(table=table, index=nerfel_index[:, None])
    return codes[nerfel_index], None


def check_rays(rays_o: Tensor, rays_d: Tensor) -> None:
    """ValueError unless ``rays_o`` and ``rays_d`` are both ``[..., 3]`` of one shape and
    every direction has non-zero length."""
    if rays_o.shape[-1:] != (3,) or rays_o.shape != rays_d.shape:
        raise ValueError(f"rays_o and rays_d must both be [..., 3] of the same shape, got "
                         f"{tuple(rays_o.shape)} and {tuple(rays_d.shape)}")
    if rays_d.numel() and not bool(((rays_d * rays_d).sum(-1) > 0).all()):
        raise ValueError("rays_d has zero-length directions")


def composite(tau: Tensor,  # [P, S] optical depths sigma_i delta_i |d|
              rgb: Tensor,  # [P, S, 3]
              t: Tensor,  # [P, S] sorted within each pair
              ray_index: Tensor,  # [P] long, non-decreasing
              n_rays: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Composite the samples of all pairs of each ray jointly, sorted by ``t``.

    Returns ``rgb [n_rays, 3]``, ``alpha [n_rays]``, ``t [n_rays]`` (premultiplied) and
    the weights ``[P, S]`` of every sample in the joint compositing.
    """
    P, S = tau.shape
    dev = tau.device
    counts = torch.bincount(ray_index, minlength=n_rays)  # [R] pairs per ray
    rows = torch.nonzero(counts, as_tuple=True)[0]  # [Rh] rays with at least one pair
    row_of_ray = torch.zeros(n_rays, dtype=torch.long, device=dev)
    row_of_ray[rows] = torch.arange(rows.numel(), device=dev)
    H = int(counts.max()) if P else 1  # most Nerfels met by one ray
    order = flat = None
    if H == 1:
        # At most one pair per ray (no overlaps): pair p is row p already.
        tau_r, rgb_r, t_r = tau, rgb, t
    else:
        # Lay the pairs of each ray side by side, [Rh, H * S] (padding: tau = 0), and sort
        # by t with the padding last; a stable sort keeps equal t in pair order.
        slot = torch.arange(P, device=dev) - (torch.cumsum(counts, 0) - counts)[ray_index]
        flat = (((row_of_ray[ray_index] * H + slot) * S)[:, None] + torch.arange(S, device=dev)).reshape(-1)

        def dense(v: Tensor, fill: float = 0.0) -> Tensor:  # [P, S, ...] -> [Rh, H * S, ...]
            tail = v.shape[2:]
            out = v.new_full((rows.numel() * H * S, *tail), fill).index_put((flat,), v.reshape(P * S, *tail))
            return out.reshape(rows.numel(), H * S, *tail)

        order = torch.sort(dense(t.detach(), float("inf")), dim=-1, stable=True).indices
        tau_r, t_r = dense(tau).gather(-1, order), dense(t).gather(-1, order)
        rgb_r = dense(rgb).gather(-2, order[..., None].expand(-1, -1, 3))
    # Exclusive cumulative optical depth: T_i = exp(-sum_{j<i} tau_j).
    acc = torch.cat([torch.zeros_like(tau_r[:, :1]), torch.cumsum(tau_r, -1)[:, :-1]], -1)
    w = torch.exp(-acc) * -torch.expm1(-tau_r)  # [Rh, H * S]
    out_rgb = tau.new_zeros(n_rays, 3).index_copy(0, rows, (w[..., None] * rgb_r).sum(-2))
    out_alpha = tau.new_zeros(n_rays).index_copy(0, rows, w.sum(-1))
    out_t = tau.new_zeros(n_rays).index_copy(0, rows, (w * t_r).sum(-1))
    if order is None:
        return out_rgb, out_alpha, out_t, w
    w = torch.zeros_like(w).scatter(-1, order, w)  # back to pair-major layout
    weights = w.reshape(-1)[flat].reshape(P, S)
    return out_rgb, out_alpha, out_t, weights


def _shade(decoder: RadianceField, pairs: RayPairs, t: Tensor,  # [P, S]
           n_rays: int, batch_shape: torch.Size, config: RenderConfig, *, fine: bool, train: bool,
           generator: torch.Generator | None) -> RenderOutput:
    """Evaluate the decoder at samples ``t`` of every pair and composite per ray."""
    P, S = t.shape
    delta = sample_intervals(t, pairs.near, pairs.far)  # [P, S] ray-parameter lengths
    d_norm = torch.linalg.vector_norm(pairs.d, dim=-1, keepdim=True)  # [P, 1]
    x = (pairs.o[:, None, :] + t[..., None] * pairs.d[:, None, :]) / config.radius  # [P, S, 3] in the unit ball
    noise = None
    if train and config.density_noise_std > 0:
        noise = config.density_noise_std * torch.randn((P, S), generator=generator, dtype=t.dtype, device=t.device)
    # Direction and code are per pair: the decoder broadcasts them over the samples.
    extra = {} if pairs.texture is None else {"texture": pairs.texture}
    sigma, rgb = decoder(x, (pairs.d / d_norm)[:, None, :], pairs.code[:, None, :], fine=fine, density_noise=noise,
                         **extra)
    tau = sigma * delta * d_norm  # metric length: delta is in units of |d|
    rgb_r, alpha_r, t_r, weights = composite(tau, rgb, t, pairs.ray_index, n_rays)
    alpha_r = alpha_r.reshape(batch_shape)
    return RenderOutput(rgb=rgb_r.reshape(*batch_shape, 3), alpha=alpha_r, t=t_r.reshape(batch_shape),
                        mask=alpha_r > config.mask_alpha_threshold, weights=weights, t_samples=t,
                        ray_index=pairs.ray_index, nerfel_index=pairs.nerfel_index)


def render_pairs(decoder: RadianceField, pairs: RayPairs, n_rays: int, batch_shape: torch.Size,
                 config: RenderConfig, train: bool, generator: torch.Generator | None) -> RenderResult:
    """Coarse pass, then (``n_fine > 0``) importance sampling and the fine pass."""
    t_coarse = stratified_samples(pairs.near, pairs.far, config.n_coarse, jitter=train, generator=generator)
    coarse = _shade(decoder, pairs, t_coarse, n_rays, batch_shape, config, fine=False, train=train,
                    generator=generator)
    if config.n_fine == 0:
        return RenderResult(coarse=coarse, fine=None)
    bins = bin_edges(pairs.near, pairs.far, config.n_coarse)  # the coarse strata, one weight each
    t_fine = sample_pdf(bins, coarse.weights, config.n_fine, deterministic=not train, generator=generator)
    if config.fine_includes_coarse:
        t_fine = torch.cat([t_coarse, t_fine], dim=-1)
    t_fine = torch.sort(t_fine, dim=-1).values
    fine = _shade(decoder, pairs, t_fine, n_rays, batch_shape, config, fine=True, train=train, generator=generator)
    return RenderResult(coarse=coarse, fine=fine)


def render_rays(decoder: RadianceField,
                code: Tensor,  # [d_c] one Nerfel, or [..., d_c] one code per ray
                rays_o: Tensor,  # [..., 3] in the Nerfel's canonical frame
                rays_d: Tensor,  # [..., 3] in the Nerfel's canonical frame, any non-zero length
                config: RenderConfig, *, train: bool = False,
                generator: torch.Generator | None = None,
                code_index: Tensor | None = None,  # [...] long: ``code`` is a table [K, d_c], row per ray
                ) -> RenderResult:
    """Render rays given in the canonical frame of their Nerfel (the training call).

    ``code`` is one Nerfel's code, or one code per ray (a training batch drawn from many
    Nerfels).  ``train`` jitters the coarse samples, draws the fine ones at random and
    adds density noise, all from ``generator``; otherwise rendering is deterministic.
    Outputs have the rays' batch shape ``[...]``; ``nerfel_index`` is 0 for a single code
    and the flattened ray index for per-ray codes.  With ``code_index``, ``code`` is a
    table ``[K, d_c]`` and ray ``i`` renders row ``code_index[i]`` (``nerfel_index``): many
    rays share a code (or a textured latent) without a per-ray copy.
    """
    check_rays(rays_o, rays_d)
    batch_shape = rays_o.shape[:-1]
    o, d = rays_o.reshape(-1, 3), rays_d.reshape(-1, 3)
    near, far, hit = intersect_sphere(o, d, config.radius)
    ray_index = torch.nonzero(hit, as_tuple=True)[0]
    if code_index is not None:  # a table, one row per ray
        if code.dim() != 2 or code_index.shape != batch_shape:
            raise ValueError(f"with code_index, code must be a table [K, d_c] and code_index the rays' batch shape "
                             f"{tuple(batch_shape)}, got {tuple(code.shape)} and {tuple(code_index.shape)}")
        nerfel_index = code_index.reshape(-1)[ray_index]
    elif code.dim() == 1:  # one code for every ray
        nerfel_index = torch.zeros_like(ray_index)
    elif code.shape[:-1] == batch_shape:  # a code per ray
        nerfel_index = ray_index
    else:
        raise ValueError(f"code must be [d_c] or [..., d_c] matching the rays' batch shape {tuple(batch_shape)}, "
                         f"got {tuple(code.shape)}")
    codes = code.reshape(-1, code.shape[-1])
    pair_code, texture = pair_codes(decoder, codes, nerfel_index)
    pairs = RayPairs(ray_index=ray_index, nerfel_index=nerfel_index, o=o[ray_index], d=d[ray_index],
                     near=near[ray_index], far=far[ray_index], code=pair_code, texture=texture)
    return render_pairs(decoder, pairs, o.shape[0], batch_shape, config, train, generator)


def _candidate_pairs(T_nerfel_cam: Tensor, o: Tensor, d: Tensor, radius: float) -> tuple[Tensor, Tensor]:
    """``(ray_index, nerfel_index)`` of the pairs whose ray may meet the sphere, ray-major.

    Tested in the rays' frame against the sphere centres ``c_k`` with matrix products, so
    that memory is ``[R, K]`` scalars, not ``[R, K, 3]``.  A small margin keeps grazing
    rays; ``intersect_sphere`` then decides exactly (a false candidate gets zero length).
    """
    with torch.no_grad():
        R, t = T_nerfel_cam[:, :3, :3], T_nerfel_cam[:, :3, 3]
        c = -(R.transpose(-1, -2) @ t[..., None])[..., 0]  # [K, 3] centres in the rays' frame
        u = d / torch.linalg.vector_norm(d, dim=-1, keepdim=True)  # [R, 3]
        oc_u = u @ c.T - (o * u).sum(-1, keepdim=True)  # [R, K] (c - o) . u
        oc2 = (c * c).sum(-1) - 2 * o @ c.T + (o * o).sum(-1, keepdim=True)  # [R, K] |c - o|^2
        h2 = radius * radius - (oc2 - oc_u * oc_u)
        candidate = (h2 > -1e-3 * radius * radius) & (oc_u + radius > 0)
        ray_index, nerfel_index = torch.nonzero(candidate, as_tuple=True)
    return ray_index, nerfel_index


def render_nerfels(decoder: RadianceField,
                   codes: Tensor,  # [K, d_c]
                   T_nerfel_cam: Tensor,  # [K, 4, 4] maps ray-frame (camera) points into each Nerfel's frame
                   rays_o: Tensor,  # [..., 3] in the camera (or any common) frame
                   rays_d: Tensor,  # [..., 3] same frame, any non-zero length
                   config: RenderConfig, *, train: bool = False,
                   generator: torch.Generator | None = None) -> RenderResult:
    """Render ``K`` Nerfels, each with its own code and pose, into the same rays.

    Every ray is tested against every sphere; the samples of all Nerfels a ray meets are
    composited jointly in order of ``t`` (module docstring).  Differentiable with respect
    to the codes, the decoder, the poses and the rays.  ``t`` and ``depth_z`` refer to
    the rays' frame.
    """
    check_rays(rays_o, rays_d)
    if codes.dim() != 2 or T_nerfel_cam.shape != (codes.shape[0], 4, 4):
        raise ValueError(f"codes must be [K, d_c] and T_nerfel_cam [K, 4, 4], got {tuple(codes.shape)} and "
                         f"{tuple(T_nerfel_cam.shape)}")
    batch_shape = rays_o.shape[:-1]
    o, d = rays_o.reshape(-1, 3), rays_d.reshape(-1, 3)
    ray_index, nerfel_index = _candidate_pairs(T_nerfel_cam, o, d, config.radius)
    T = T_nerfel_cam[nerfel_index]  # [P, 4, 4]
    o_n = transform_points(T, o[ray_index][:, None, :])[:, 0]  # [P, 3]
    d_n = rotate_vectors(T, d[ray_index][:, None, :])[:, 0]
    near, far, _ = intersect_sphere(o_n, d_n, config.radius)
    pair_code, texture = pair_codes(decoder, codes, nerfel_index)
    pairs = RayPairs(ray_index=ray_index, nerfel_index=nerfel_index, o=o_n, d=d_n, near=near, far=far,
                     code=pair_code, texture=texture)
    return render_pairs(decoder, pairs, o.shape[0], batch_shape, config, train, generator)
