"""Slow, obvious reference renderer: python loops over rays, Nerfels and samples.

It follows the same rules as ``volume.py`` in deterministic (evaluation) mode, written
out one number at a time and sharing no code with it except the decoder:

* sphere: textbook quadratic ``|o + t d|^2 = r^2``, near clamped to 0, miss if the
  discriminant is not positive or the sphere lies behind the origin;
* coarse samples at the centres of ``n_coarse`` equal bins of ``[near, far]``;
* each sample stands for the interval between the midpoints to its neighbours
  (``near`` / ``far`` at the ends), of length ``delta_i``;
* ``alpha_i = 1 - exp(-sigma_i delta_i |d|)``, ``T_i = prod_{j<i} (1 - alpha_j)`` over
  all samples of all Nerfels of the ray sorted by ``t``, ``w_i = T_i alpha_i``;
* fine samples: inverse CDF of the pdf ``(w_j + 1e-5) / sum`` on the coarse bins at
  ``u = linspace(0, 1, n_fine)``, merged with the coarse samples.

``render_scene_reference`` does the same for the full-scene NeRF
(``scene_nerf.SceneNerf.render``): the box entry and exit written out per axis, then
the same sampling and compositing as above.

Use it in tests only (tiny decoders, a handful of rays).
"""

from __future__ import annotations

import torch
from torch import Tensor

from nerfels.render.decoder import RadianceField
from nerfels.render.scene_nerf import _DIR_EPS, SceneBounds
from nerfels.render.volume import RenderConfig

_PDF_EPS = 1e-5


def _sphere_near_far(o: Tensor, d: Tensor, radius: float) -> tuple[Tensor, Tensor] | None:
    """Quadratic ``a t^2 + b t + c = 0``; None when the ray misses."""
    a = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    b = 2 * (o[0] * d[0] + o[1] * d[1] + o[2] * d[2])
    c = o[0] * o[0] + o[1] * o[1] + o[2] * o[2] - radius * radius
    disc = b * b - 4 * a * c
    if float(disc.detach()) <= 0:
        return None
    t0 = (-b - torch.sqrt(disc)) / (2 * a)
    t1 = (-b + torch.sqrt(disc)) / (2 * a)
    if float(t1.detach()) <= 0:
        return None
    near = t0 if float(t0.detach()) > 0 else t0 * 0  # "* 0" keeps the graph and dtype
    return near, t1


def ray_intervals(ts: list[Tensor], near: Tensor, far: Tensor) -> list[Tensor]:
    """The length each sorted sample ``ts[i]`` of ``[near, far]`` stands for: from the
    midpoint with its left neighbour (or ``near``) to the one with its right (or ``far``)."""
    out = []
    for i in range(len(ts)):
        lo = near if i == 0 else (ts[i - 1] + ts[i]) / 2
        hi = far if i == len(ts) - 1 else (ts[i] + ts[i + 1]) / 2
        out.append(hi - lo)
    return out


def inverse_cdf(edges: list[Tensor], weights: list[float], n: int) -> list[Tensor]:
    """Deterministic inverse-CDF samples at ``u = i / (n - 1)`` (``u = 0`` when ``n = 1``)."""
    w = [wi + _PDF_EPS for wi in weights]
    total = sum(w)
    cdf = [0.0]
    for wi in w:
        cdf.append(cdf[-1] + wi / total)
    samples = []
    for i in range(n):
        u = i / (n - 1) if n > 1 else 0.0
        j = 0
        while j + 1 < len(w) and cdf[j + 1] <= u:
            j += 1
        frac = min(max((u - cdf[j]) / (cdf[j + 1] - cdf[j]), 0.0), 1.0)
        samples.append(edges[j] + frac * (edges[j + 1] - edges[j]))
    return samples


def composite_ray(samples: list[tuple[Tensor, Tensor, Tensor, Tensor, tuple[int, int]]],
                  ) -> tuple[Tensor, Tensor, Tensor, dict[tuple[int, int], Tensor]]:
    """``samples``: ``(t, delta_metric, sigma, rgb, key)``; returns rgb, alpha, t and w by key."""
    samples = sorted(samples, key=lambda s: float(s[0].detach()))
    transmittance = 1.0
    rgb, alpha, t_acc, weights = 0.0, 0.0, 0.0, {}
    for t, delta, sigma, colour, key in samples:
        a = 1 - torch.exp(-sigma * delta)
        w = transmittance * a
        rgb = rgb + w * colour
        alpha = alpha + w
        t_acc = t_acc + w * t
        weights[key] = w
        transmittance = transmittance * (1 - a)
    return rgb, alpha, t_acc, weights


def _render_ray(decoder: RadianceField, hits: list[tuple[int, Tensor, Tensor, Tensor]], config: RenderConfig,
                like: Tensor) -> tuple[tuple[Tensor, Tensor, Tensor], tuple[Tensor, Tensor, Tensor] | None]:
    """One ray; ``hits`` holds ``(k, o_k, d_k, code_k)`` for each Nerfel frame it is given in."""
    zero = like.new_zeros(())
    spans = {}
    for k, o, d, code in hits:
        nf = _sphere_near_far(o, d, config.radius)
        if nf is not None:
            spans[k] = (o, d, code, *nf)

    def shade(ts_by_k: dict[int, list[Tensor]], fine: bool):
        samples = []
        for k, ts in ts_by_k.items():
            o, d, code, near, far = spans[k]
            norm = torch.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            for i, (t, delta) in enumerate(zip(ts, ray_intervals(ts, near, far))):
                sigma, colour = decoder((o + t * d) / config.radius, d / norm, code, fine=fine)
                samples.append((t, delta * norm, sigma, colour, (k, i)))
        if not samples:
            return (like.new_zeros(3), zero, zero), {}
        rgb, alpha, t_acc, w = composite_ray(samples)
        return (rgb, alpha, t_acc), w

    n = config.n_coarse
    coarse_t = {}
    for k, (o, d, code, near, far) in spans.items():
        coarse_t[k] = [near + (far - near) * (i + 0.5) / n for i in range(n)]
    coarse, w_coarse = shade(coarse_t, fine=False)
    if config.n_fine == 0:
        return coarse, None
    fine_t = {}
    for k, (o, d, code, near, far) in spans.items():
        edges = [near + (far - near) * i / n for i in range(n + 1)]
        ts = inverse_cdf(edges, [float(w_coarse[(k, i)].detach()) for i in range(n)], config.n_fine)
        if config.fine_includes_coarse:
            ts = ts + coarse_t[k]
        fine_t[k] = sorted(ts, key=lambda t: float(t.detach()))
    fine, _ = shade(fine_t, fine=True)
    return coarse, fine


def _stack(per_ray: list, batch_shape: torch.Size) -> tuple[Tensor, Tensor, Tensor]:
    rgb = torch.stack([r[0] for r in per_ray]).reshape(*batch_shape, 3)
    alpha = torch.stack([r[1] for r in per_ray]).reshape(batch_shape)
    t = torch.stack([r[2] for r in per_ray]).reshape(batch_shape)
    return rgb, alpha, t


def render_nerfels_reference(decoder: RadianceField,
                             codes: Tensor,  # [K, d_c]
                             T_nerfel_cam: Tensor,  # [K, 4, 4]
                             rays_o: Tensor,  # [..., 3]
                             rays_d: Tensor,  # [..., 3]
                             config: RenderConfig,
                             ) -> dict[str, tuple[Tensor, Tensor, Tensor] | None]:
    """Reference of ``volume.render_nerfels`` (evaluation mode).

    Returns ``{"coarse": (rgb [..., 3], alpha [...], t [...]), "fine": ... or None}``.
    """
    batch_shape = rays_o.shape[:-1]
    o_all, d_all = rays_o.reshape(-1, 3), rays_d.reshape(-1, 3)
    coarse, fine = [], []
    for r in range(o_all.shape[0]):
        hits = []
        for k in range(codes.shape[0]):
            R, t = T_nerfel_cam[k, :3, :3], T_nerfel_cam[k, :3, 3]
            o_k = torch.stack([sum(R[i, j] * o_all[r, j] for j in range(3)) + t[i] for i in range(3)])
            d_k = torch.stack([sum(R[i, j] * d_all[r, j] for j in range(3)) for i in range(3)])
            hits.append((k, o_k, d_k, codes[k]))
        c, f = _render_ray(decoder, hits, config, rays_o)
        coarse.append(c)
        fine.append(f)
    return {"coarse": _stack(coarse, batch_shape),
            "fine": None if config.n_fine == 0 else _stack(fine, batch_shape)}


def render_rays_reference(decoder: RadianceField,
                          code: Tensor,  # [d_c] or [..., d_c]
                          rays_o: Tensor,  # [..., 3] in the Nerfel frame
                          rays_d: Tensor,  # [..., 3]
                          config: RenderConfig,
                          ) -> dict[str, tuple[Tensor, Tensor, Tensor] | None]:
    """Reference of ``volume.render_rays`` (evaluation mode); same return as above."""
    batch_shape = rays_o.shape[:-1]
    o_all, d_all = rays_o.reshape(-1, 3), rays_d.reshape(-1, 3)
    codes = code.reshape(-1, code.shape[-1])
    coarse, fine = [], []
    for r in range(o_all.shape[0]):
        c, f = _render_ray(decoder, [(0, o_all[r], d_all[r], codes[r if codes.shape[0] > 1 else 0])], config, rays_o)
        coarse.append(c)
        fine.append(f)
    return {"coarse": _stack(coarse, batch_shape),
            "fine": None if config.n_fine == 0 else _stack(fine, batch_shape)}


def render_scene_reference(decoder: RadianceField,
                           code: Tensor,  # [1]
                           bounds: SceneBounds,
                           rays_o: Tensor,  # [..., 3] world
                           rays_d: Tensor,  # [..., 3] world
                           config: RenderConfig,
                           ) -> dict[str, tuple[Tensor, Tensor, Tensor] | None]:
    """Reference of ``scene_nerf.SceneNerf.render`` (evaluation mode), one ray and one sample
    at a time: ``{"coarse": (rgb [..., 3], alpha [...], t [...]), "fine": ... or None}``.

    Box entry and exit are written out per axis with python comparisons; ``config``'s
    ``radius`` is ignored (points are divided by ``bounds.scale``).
    """
    T = torch.as_tensor(bounds.matrix, dtype=rays_o.dtype)
    R, tr = T[:3, :3], T[:3, 3]
    scale = bounds.scale
    batch_shape = rays_o.shape[:-1]
    o_all, d_all = rays_o.reshape(-1, 3), rays_d.reshape(-1, 3)
    coarse, fine = [], []
    for r in range(o_all.shape[0]):
        o = torch.stack([sum(R[i, j] * o_all[r, j] for j in range(3)) + tr[i] for i in range(3)])
        d = torch.stack([sum(R[i, j] * d_all[r, j] for j in range(3)) for i in range(3)])
        norm = torch.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        t_in, t_out = None, None
        empty = False
        for i in range(3):
            h = bounds.half_extent[i]
            if abs(float(d[i].detach())) < _DIR_EPS:
                empty |= abs(float(o[i].detach())) > h
                continue
            a, b = (-h - o[i]) / d[i], (h - o[i]) / d[i]
            lo, hi = (a, b) if float(a.detach()) < float(b.detach()) else (b, a)
            t_in = lo if t_in is None or float(lo.detach()) > float(t_in.detach()) else t_in
            t_out = hi if t_out is None or float(hi.detach()) < float(t_out.detach()) else t_out
        t0 = bounds.near / norm
        if t_in is not None and float(t_in.detach()) > float(t0.detach()):
            t0 = t_in
        if float(t0.detach()) < 0:
            t0 = t0 * 0
        t1 = bounds.far / norm
        if t_out is not None and float(t_out.detach()) < float(t1.detach()):
            t1 = t_out
        zero = rays_o.new_zeros(())
        if empty or float(t1.detach()) <= float(t0.detach()):
            coarse.append((rays_o.new_zeros(3), zero, zero))
            fine.append((rays_o.new_zeros(3), zero, zero))
            continue

        def shade(ts: list[Tensor], is_fine: bool):
            samples = []
            for i, (t, delta) in enumerate(zip(ts, ray_intervals(ts, t0, t1))):
                sigma, colour = decoder((o + t * d) / scale, d / norm, code, fine=is_fine)
                samples.append((t, delta * norm, sigma, colour, (0, i)))
            return composite_ray(samples)

        n = config.n_coarse
        ts_c = [t0 + (t1 - t0) * (i + 0.5) / n for i in range(n)]
        rgb, alpha, t_acc, w = shade(ts_c, False)
        coarse.append((rgb, alpha, t_acc))
        if config.n_fine > 0:
            edges = [t0 + (t1 - t0) * i / n for i in range(n + 1)]
            ts_f = inverse_cdf(edges, [float(w[(0, i)].detach()) for i in range(n)], config.n_fine)
            if config.fine_includes_coarse:
                ts_f = ts_f + ts_c
            ts_f = sorted(ts_f, key=lambda t: float(t.detach()))
            rgb, alpha, t_acc, _ = shade(ts_f, True)
            fine.append((rgb, alpha, t_acc))

    return {"coarse": _stack(coarse, batch_shape),
            "fine": None if config.n_fine == 0 else _stack(fine, batch_shape)}

