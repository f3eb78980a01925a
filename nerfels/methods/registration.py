"""Depth-to-colour registration of a reference, measured by the photometric cost at the truth.

A sequence whose depth camera is not registered to its colour camera (7-Scenes: "the RGB
and depth camera have not been calibrated") lifts each colour pixel with the depth of a
slightly different scene point, which biases every term built on the reference depth
(issue 20 item 5).  Model of the misregistration, in colour pixels: the depth map seen
from the colour camera is the raw depth map (on the colour pixel grid) magnified by
``scale`` about the principal point and shifted by ``(dx, dy)``:

    u_c = scale (u_d - cx) + cx + dx,    v_c = scale (v_d - cy) + cy + dy

(a shared centre and orientation: the form :func:`nerfels.data.io.resample_depth` applies
with a depth-camera matrix ``K_depth``; :meth:`DepthRegistration.K_depth` is that matrix,
so a measured registration is used through ``open_sequence(..., K_depth=...)``).

The estimate (:func:`fit_depth_registration`) minimises the dense photometric cost of
``nerfels.methods.direct`` at the ground-truth poses over many pairs: per pair, the
reference's gradient-selected pixels (``direct_pixels``), their depth read from the raw
map by bilinear interpolation at ``u_d(u_c)``, lifted, moved into the query by the true
``T_query_ref`` and compared with the query's grey levels after the least-squares
affine brightness, under the Student-t kernel with each pair's residual scale fixed at the
unregistered start.  The samples are fixed per pair (pixels whose raw depth is valid in
a window wider than the search range), so every candidate is judged on the same pixels.
The search: a grid over ``(dx, dy)`` at ``scale = 1``, then ``scale`` at the best shift,
alternated until neither moves (scale and shift trade off against each other), then a
finer joint grid around the best (coordinate descent on grids, no derivatives: bilinear
depth makes the cost continuous but not smooth at depth edges).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from nerfels.methods.direct import (DirectConfig, Level, bilinear, fit_brightness, gradient_magnitude, grey, kernel,
                                    photometric_terms, residual_scale, select_gradient_pixels)


@dataclass(frozen=True)
class DepthRegistration:
    """The depth map's magnification and shift into the colour camera (module docstring)."""

    scale: float = 1.0
    dx: float = 0.0
    dy: float = 0.0

    def K_depth(self, K: np.ndarray) -> np.ndarray:  # [3, 3]
        """The depth-camera matrix that makes ``resample_depth(depth, K_depth, K)`` apply this
        registration: ``fx_d = fx / scale``, ``cx_d = cx - dx / scale`` (same for y)."""
        K = np.asarray(K, np.float64)
        return np.array([[K[0, 0] / self.scale, 0.0, K[0, 2] - self.dx / self.scale],
                         [0.0, K[1, 1] / self.scale, K[1, 2] - self.dy / self.scale],
                         [0.0, 0.0, 1.0]])

    def depth_pixels(self, uc: np.ndarray, vc: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where colour pixels ``(uc, vc)`` read the raw depth map (the inverse map)."""
        cx, cy = K[0, 2], K[1, 2]
        return (uc - cx - self.dx) / self.scale + cx, (vc - cy - self.dy) / self.scale + cy


@dataclass(frozen=True, eq=False)
class RegistrationPair:
    """One pair for the estimate: the reference colour and raw depth (metres, 0 invalid, on
    the colour pixel grid, unregistered), the query colour, the true ``T_query_ref``."""

    ref_rgb: np.ndarray  # [H, W, 3]
    ref_depth: np.ndarray  # [H, W]
    query_rgb: np.ndarray  # [H, W, 3]
    T_query_ref: np.ndarray  # [4, 4]


@dataclass(frozen=True, eq=False)
class _Prepared:
    xy: np.ndarray  # [M, 2] colour pixels
    ref_values: np.ndarray  # [M]
    depth: np.ndarray  # [H, W] raw
    valid: np.ndarray  # [H, W] float64, 1 where the raw depth is valid
    query: np.ndarray  # [H, W] grey
    T: np.ndarray
    sigma: float


@dataclass(frozen=True, eq=False)
class RegistrationFit:
    """The estimate: ``registration``, its ``cost`` and the unregistered one (``cost_identity``),
    the per-pair costs at both (``pair_costs``, ``pair_costs_identity``) and every candidate
    tried (``trials``: ``(scale, dx, dy, cost)``)."""

    registration: DepthRegistration
    cost: float
    cost_identity: float
    pair_costs: np.ndarray
    pair_costs_identity: np.ndarray
    trials: list = field(default_factory=list)


def _prepare(pair: RegistrationPair, K: np.ndarray, config: DirectConfig, margin: int,
             sigma: float | None = None) -> _Prepared | None:
    image = grey(pair.ref_rgb)
    d = np.asarray(pair.ref_depth, np.float64)
    ok = np.isfinite(d) & (d >= max(config.depth_min, 1e-9)) & (d <= config.depth_max)
    # valid in the whole (2 margin + 1)^2 window: every candidate reads valid depth there
    pad = np.pad(ok, margin, constant_values=False)
    H, W = ok.shape
    win = np.ones_like(ok)
    for dv in range(0, 2 * margin + 1, max(1, margin // 2)):
        for du in range(0, 2 * margin + 1, max(1, margin // 2)):
            win &= pad[dv:dv + H, du:du + W]
    idx = select_gradient_pixels(image, win, config.direct_pixels, config.min_gradient, config.seed)
    if len(idx) < config.min_samples:
        return None
    v, u = np.divmod(idx, W)
    xy = np.stack([u, v], -1).astype(np.float64)
    prep = _Prepared(xy, image[v, u], d, ok.astype(np.float64), grey(pair.query_rgb),
                     np.asarray(pair.T_query_ref, np.float64), 1.0)
    if sigma is None:
        sigma = residual_scale(_residuals(prep, DepthRegistration(), K), config)
    return _Prepared(prep.xy, prep.ref_values, d, prep.valid, prep.query, prep.T, float(sigma))


def _residuals(p: _Prepared, reg: DepthRegistration, K: np.ndarray) -> np.ndarray:  # [M], NaN where unusable
    ud, vd = reg.depth_pixels(p.xy[:, 0], p.xy[:, 1], K)
    z, _, _, inside = bilinear(p.depth, ud, vd)
    # all four neighbours valid: a hole (0) must not be averaged into the depth
    full = bilinear(p.valid, ud, vd)[0] > 1.0 - 1e-9
    z = np.where(inside & full & (z > 0), z, np.nan)
    rays = np.linalg.solve(K, np.stack([p.xy[:, 0], p.xy[:, 1], np.ones(len(p.xy))]))
    pts = (rays * z).T
    good = np.isfinite(z)
    level = Level(0, p.query, K, p.ref_values[good])
    ab = fit_brightness(level, pts[good], p.T)
    r, valid, _, _ = photometric_terms(level, pts[good], p.T, ab, jacobian=False)
    out = np.full(len(p.xy), np.nan)
    out[np.flatnonzero(good)[valid]] = r[valid]
    return out


def _pair_cost(p: _Prepared, reg: DepthRegistration, K: np.ndarray, config: DirectConfig) -> float:
    r = _residuals(p, reg, K)
    s = np.where(np.isfinite(r), np.nan_to_num(r) ** 2 / p.sigma**2, 9.0)  # a lost sample: three sigmas
    return float(kernel(s, config)[0].mean())


def pair_sigmas(pairs: Sequence[RegistrationPair], K: np.ndarray, config: DirectConfig = DirectConfig(),
                margin: int = 8) -> np.ndarray:
    """``[len(pairs)]`` each pair's residual scale at the truth, unregistered (NaN: too few samples)."""
    K = np.asarray(K, np.float64)
    return np.array([np.nan if q is None else q.sigma for q in (_prepare(p, K, config, margin) for p in pairs)])


def registration_costs(pairs: Sequence[RegistrationPair], K: np.ndarray, regs: Sequence[DepthRegistration],
                       config: DirectConfig = DirectConfig(), margin: int = 8,
                       sigmas: np.ndarray | None = None) -> np.ndarray:
    """``[len(regs), len(pairs)]`` the per-pair photometric cost at the truth of each registration
    (NaN for a pair with too few samples); ``sigmas``: each pair's fixed residual scale (default:
    its own at ``K``, unregistered; pass :func:`pair_sigmas` of one ``K`` to compare several)."""
    K = np.asarray(K, np.float64)
    prepared = [_prepare(p, K, config, margin, None if sigmas is None or not np.isfinite(sigmas[i]) else sigmas[i])
                for i, p in enumerate(pairs)]
    return np.array([[np.nan if p is None else _pair_cost(p, reg, K, config) for p in prepared] for reg in regs])


def search_margin(K: np.ndarray, shift_px: float = 4.0, scale_range: float = 0.03) -> int:
    """The sample margin (pixels of valid raw depth around each sample) that keeps every
    candidate of a search within ``+-shift_px`` and ``1 +- scale_range`` on valid depth."""
    return int(np.ceil(shift_px + scale_range * max(K[0, 2], K[1, 2]) + 2))


def fit_depth_registration(pairs: Sequence[RegistrationPair], K: np.ndarray, *,
                           shift_px: float = 4.0, shift_step: float = 0.5, scale_range: float = 0.03,
                           scale_step: float = 0.0025, fine_step: float = 0.125, rounds: int = 4,
                           config: DirectConfig = DirectConfig()) -> RegistrationFit:
    """The registration minimising the summed photometric cost at the truth (module docstring):
    ``(dx, dy)`` on a grid of ``shift_step`` within ``+-shift_px``, ``scale`` within
    ``1 +- scale_range`` by ``scale_step``, alternated (at most ``rounds`` times) until neither
    moves, then ``(dx, dy)`` by ``fine_step`` within one coarse step and ``scale`` by half a step
    around the best, jointly."""
    K = np.asarray(K, np.float64)
    margin = search_margin(K, shift_px, scale_range)
    prepared = [p for p in (_prepare(p, K, config, margin) for p in pairs) if p is not None]
    if not prepared:
        raise ValueError("no pair has enough samples with valid depth for the registration estimate")
    trials: list = []
    cache: dict = {}

    def cost(reg: DepthRegistration) -> float:
        key = (round(reg.scale, 9), round(reg.dx, 9), round(reg.dy, 9))
        if key not in cache:
            cache[key] = float(sum(_pair_cost(p, reg, K, config) for p in prepared))
            trials.append((*key, cache[key]))
        return cache[key]

    def best_shift(scale: float, centre: tuple[float, float], half: float, step: float) -> DepthRegistration:
        offs = np.arange(-half, half + 1e-9, step)
        cands = [DepthRegistration(scale, centre[0] + a, centre[1] + b) for a in offs for b in offs]
        return min(cands, key=cost)

    scales = 1.0 + np.arange(-scale_range, scale_range + 1e-12, scale_step)
    reg = DepthRegistration()
    for _ in range(rounds):  # scale and shift trade off: alternate until neither moves
        new = best_shift(reg.scale, (0.0, 0.0), shift_px, shift_step)
        new = min((DepthRegistration(float(s), new.dx, new.dy) for s in scales), key=cost)
        if new == reg:
            break
        reg = new
    fine = [DepthRegistration(reg.scale + a, reg.dx + b, reg.dy + c)
            for a in (-scale_step / 2, 0.0, scale_step / 2)
            for b in np.arange(-shift_step, shift_step + 1e-9, fine_step)
            for c in np.arange(-shift_step, shift_step + 1e-9, fine_step)]
    reg = min(fine, key=cost)
    ident = DepthRegistration()
    per = np.array([_pair_cost(p, reg, K, config) for p in prepared])
    per0 = np.array([_pair_cost(p, ident, K, config) for p in prepared])
    return RegistrationFit(reg, float(per.sum()), float(per0.sum()), per, per0, trials)


__all__ = ["DepthRegistration", "RegistrationFit", "RegistrationPair", "fit_depth_registration", "pair_sigmas",
           "registration_costs", "search_margin"]
