"""A rolling-shutter model of the ground truth, tested against the matches (issue 20 item 5,
docs/results.md §3.37).

The model.  Image row ``v`` (pixels, 0 at the top edge; ``axis="cols"``: column ``u``) of
frame ``f`` is exposed at time

    t(v) = t_f + offset + tau * (v - v0) / H          (times in frames: the frame numbers)

with ``H`` the image height (``W``, the width, for columns), ``tau`` the readout time of
the whole image in frames (positive: top row first), ``v0`` the row whose exposure time is
the trajectory's time for the frame (``H / 2``: the centre row; ``0``: the first row) and
``offset`` a time offset common to every row (``offset`` and ``v0`` are the same freedom
where ``tau != 0``: ``offset = -tau * dv0 / H``; ``fit_tau(mode="free")`` fits it).
The camera pose at a time ``t_f + d`` near the sample ``f`` is the trajectory's local
quadratic in the tangent space at ``f`` (``local_motion``: ``T_world_cam(t_f + d) = T_f
exp(A d + B d^2)``, through the sample and its two neighbours, as
``gt_check.shifted_trajectory``; second-order exact).

A match ``(x_r, x_q)`` between a reference frame ``r`` and a query frame ``q`` then sees the
relative pose of the two rows it was exposed at,

    T_query_ref(match) = exp(-xi_q(d_q)) T_qr exp(xi_r(d_r)),   T_qr = inv(T_q) T_r,

``d_r``, ``d_q`` the rows' times from the model (the rows are observed, so no iteration),
``xi(d) = A d + B d^2``; ``T_qr`` is the frames' relative pose "at row v0" (the ground
truth, or a free pose the matches are fitted with).  ``rs_sampson_residuals`` gives each
match's signed Sampson distance (``gt_check.sampson_residuals``' formula with one fundamental
matrix per match): a plain function of ``(pair, tau, v0, offset, T_qr)`` that another model
of the data (a focal length, distortion) can compose with by handing in a changed pair.

``fit_tau`` fits one global ``tau`` (and ``offset``) over many pairs with the truth fixed
(robust ``soft_l1`` at 1 px, as ``gt_check``); ``rs_floor`` fits the matches' own optimum
``T_qr`` under the model at a given ``tau`` (5 dof, ``gt_check``'s chart) and compares the
truth with it (``gt_check.PoseFloor``: median residual, rotation distance, chi2); at
``tau = 0, offset = 0`` it is exactly ``gt_check.epipolar_floor``.

Units: pixels, radians inside (degrees in ``PoseFloor``), metres, frames of the frame
numbers for ``tau``/``offset``.  Pure numpy / scipy.

Tests: tests/eval/test_rolling_shutter.py (a synthetic trajectory imaged by a
rolling-shutter camera with a planted tau is recovered; tau = 0 data reads 0; the
per-match relative poses against a per-match loop over ``gt_check.shifted_trajectory``;
``tau = 0`` reproduces ``gt_check``'s floor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
from scipy.optimize import least_squares

from nerfels.eval.gt_check import (PoseFloor, PoseFit, _fit, pose_floor, robust_scale, sampson_from_fundamental,
                                   se3_log_np)
from nerfels.geometry.numpy_ops import invert_pose


# ---------------------------------------------------------------- batched SE(3) exp
def _hat_batch(w: np.ndarray) -> np.ndarray:  # [N, 3] -> [N, 3, 3]
    z = np.zeros(len(w))
    return np.stack([np.stack([z, -w[:, 2], w[:, 1]], -1), np.stack([w[:, 2], z, -w[:, 0]], -1),
                     np.stack([-w[:, 1], w[:, 0], z], -1)], 1)


def se3_exp_batch(xi: np.ndarray) -> np.ndarray:  # [N, 6] [omega, v] -> [N, 4, 4]
    """``gt_check.se3_exp_np`` over a batch (float64; Taylor series under 1e-4 rad)."""
    xi = np.asarray(xi, np.float64).reshape(-1, 6)
    w, v = xi[:, :3], xi[:, 3:]
    th2 = np.sum(w * w, 1)
    th = np.sqrt(th2)
    small = th < 1e-4
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1 - th2 / 6 + th2 ** 2 / 120, np.sin(ths) / ths)  # sin th / th
    b = np.where(small, 0.5 - th2 / 24 + th2 ** 2 / 720, (1 - np.cos(ths)) / ths ** 2)
    c = np.where(small, 1 / 6 - th2 / 120 + th2 ** 2 / 5040, (ths - np.sin(ths)) / ths ** 3)
    W = _hat_batch(w)
    WW = W @ W
    I = np.eye(3)[None]
    R = I + a[:, None, None] * W + b[:, None, None] * WW
    V = I + b[:, None, None] * W + c[:, None, None] * WW
    T = np.zeros((len(xi), 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = np.einsum("nij,nj->ni", V, v)
    T[:, 3, 3] = 1.0
    return T


# ---------------------------------------------------------------- the trajectory near a frame
@dataclass(frozen=True)
class LocalMotion:
    """``T_world_cam(t_f + d) = T_f exp(A d + B d^2)`` near the sample ``f`` (``d`` in
    frames): ``A`` the body-frame velocity twist ``[omega, v]`` per frame, ``B`` half its
    acceleration.  ``T``: ``[4, 4]`` the sample's pose."""

    T: np.ndarray  # [4, 4]
    A: np.ndarray  # [6]
    B: np.ndarray  # [6]

    def twist(self, d: np.ndarray) -> np.ndarray:  # [N] frames -> [N, 6]
        d = np.asarray(d, np.float64)[:, None]
        return d * self.A[None] + d * d * self.B[None]


def local_motion(times: np.ndarray, T_world_cam: np.ndarray, k: int) -> LocalMotion:
    """The quadratic through the samples ``k - 1, k, k + 1`` in the tangent space at ``k``
    (``gt_check.shifted_trajectory``'s): ``A (-h0) + B h0^2 = log(T_k^-1 T_{k-1})``, ``A h1 + B
    h1^2 = log(T_k^-1 T_{k+1})``; an end sample: the geodesic of its one segment (``B = 0``)."""
    times = np.asarray(times, np.float64)
    T_world_cam = np.asarray(T_world_cam, np.float64)
    n = len(times)
    if n < 2 or not 0 <= k < n:
        raise ValueError(f"local_motion: sample {k} of a trajectory of {n}")
    inv = invert_pose(T_world_cam[k])
    if k == 0 or k == n - 1:
        j = 1 if k == 0 else n - 2
        A = se3_log_np(inv @ T_world_cam[j]) / (times[j] - times[k])
        return LocalMotion(T_world_cam[k].copy(), A, np.zeros(6))
    h0, h1 = times[k] - times[k - 1], times[k + 1] - times[k]
    xm = se3_log_np(inv @ T_world_cam[k - 1])
    xp = se3_log_np(inv @ T_world_cam[k + 1])
    B = (xp / h1 + xm / h0) / (h0 + h1)
    A = xp / h1 - B * h1
    return LocalMotion(T_world_cam[k].copy(), A, B)


# ---------------------------------------------------------------- one pair
@dataclass(frozen=True, eq=False)
class RSPair:
    """One pair's matches and the motion of its two frames.

    Attributes:
        xy_ref, xy_query: ``[N, 2]`` matched pixels.
        K_ref, K_query: ``[3, 3]``.
        T_gt: ``[4, 4]`` the truth ``T_query_ref`` of the two frames (at row ``v0``).
        motion_ref, motion_query: the trajectory near each frame (``local_motion``).
        size: ``(W, H)`` pixels of the images.
        ref, query: the frames' names.
    """

    xy_ref: np.ndarray
    xy_query: np.ndarray
    K_ref: np.ndarray
    K_query: np.ndarray
    T_gt: np.ndarray
    motion_ref: LocalMotion
    motion_query: LocalMotion
    size: tuple[int, int]
    ref: str = ""
    query: str = ""

    def with_matches(self, keep: np.ndarray) -> "RSPair":
        return replace(self, xy_ref=self.xy_ref[keep], xy_query=self.xy_query[keep])


def make_pair(xy_ref, xy_query, K_ref, K_query, times, T_world_cam, names: Sequence[str], ref: str, query: str,
              size: tuple[int, int]) -> RSPair:
    """An ``RSPair`` from the matches and the trajectory (frames found by name in ``names``);
    ``T_gt`` is the trajectory's relative pose of the two frames."""
    index = {str(n): i for i, n in enumerate(names)}
    for n in (ref, query):
        if n not in index:
            raise ValueError(f"make_pair: frame {n!r} is not in the trajectory")
    mr = local_motion(times, T_world_cam, index[ref])
    mq = local_motion(times, T_world_cam, index[query])
    return RSPair(np.asarray(xy_ref, np.float64), np.asarray(xy_query, np.float64), np.asarray(K_ref, np.float64),
                  np.asarray(K_query, np.float64), invert_pose(mq.T) @ mr.T, mr, mq,
                  (int(size[0]), int(size[1])), str(ref), str(query))


def row_times(xy: np.ndarray, tau: float, v0: float, size: tuple[int, int], offset: float = 0.0,
              axis: str = "rows") -> np.ndarray:  # [N, 2] -> [N] frames
    """``offset + tau (v - v0) / H`` (``axis="cols"``: ``(u - v0) / W``), in frames."""
    if axis == "rows":
        return offset + tau * (np.asarray(xy, np.float64)[:, 1] - v0) / size[1]
    if axis == "cols":
        return offset + tau * (np.asarray(xy, np.float64)[:, 0] - v0) / size[0]
    raise ValueError(f"row_times: axis must be 'rows' or 'cols', got {axis!r}")


def rs_relative_poses(pair: RSPair, tau: float, v0: float, offset: float = 0.0, T_qr: np.ndarray | None = None,
                      axis: str = "rows", offset_query: float | None = None) -> np.ndarray:  # -> [N, 4, 4]
    """Each match's ``T_query_ref`` between its two rows' poses (module docstring);
    ``T_qr``: the frames' relative pose at row ``v0`` (default the truth); ``offset_query``:
    the query frame's own time offset where it differs from the reference's ``offset``
    (a per-frame timing error, ``fit_frame_offsets``)."""
    T_qr = pair.T_gt if T_qr is None else np.asarray(T_qr, np.float64)
    dr = row_times(pair.xy_ref, tau, v0, pair.size, offset, axis)
    dq = row_times(pair.xy_query, tau, v0, pair.size, offset if offset_query is None else offset_query, axis)
    E_r = se3_exp_batch(pair.motion_ref.twist(dr))  # T_r0^-1 T_r(row)
    E_q_inv = se3_exp_batch(-pair.motion_query.twist(dq))  # T_q(row)^-1 T_q0
    return E_q_inv @ T_qr[None] @ E_r


def sampson_per_match(xy_ref: np.ndarray, xy_query: np.ndarray, K_ref: np.ndarray, K_query: np.ndarray,
                      T_query_ref: np.ndarray) -> np.ndarray:  # [N, 2], [N, 2], .., [N, 4, 4] -> [N] px
    """``gt_check.sampson_residuals`` with one relative pose (fundamental matrix) per match."""
    T = np.asarray(T_query_ref, np.float64)
    t, R = T[:, :3, 3], T[:, :3, :3]
    E = _hat_batch(t) @ R
    Kr_inv, Kq_inv = np.linalg.inv(K_ref), np.linalg.inv(K_query)
    return sampson_from_fundamental(Kq_inv.T[None] @ E @ Kr_inv[None], xy_ref, xy_query)  # F: [N, 3, 3]


def rs_sampson_residuals(pair: RSPair, tau: float, v0: float, offset: float = 0.0, T_qr: np.ndarray | None = None,
                         axis: str = "rows", offset_query: float | None = None) -> np.ndarray:  # -> [N] px (signed)
    """The matches' Sampson distances under the rolling-shutter model (module docstring)."""
    return sampson_per_match(pair.xy_ref, pair.xy_query, pair.K_ref, pair.K_query,
                             rs_relative_poses(pair, tau, v0, offset, T_qr, axis, offset_query))


# ---------------------------------------------------------------- one tau for many pairs
@dataclass(frozen=True)
class TauFit:
    """``fit_tau``'s result.

    Attributes:
        tau: the readout time, frames (image top to bottom; negative: bottom first).
        offset: the common time offset, frames (0 unless ``mode="free"``).
        v0: the row the trajectory's time refers to (given, or for ``free``: ``v0_given -
            offset H / tau``, the row at which ``offset`` vanishes).
        sigma_tau, sigma_offset: formal sigmas (``1.4826 MAD`` scale, Gauss-Newton information
            with Huber-like weights; the matches taken as independent).
        scale_px: the residuals' robust scale at the fit.
        n_pairs, n_matches: the data.
        mode: ``centre`` / ``first`` / ``free``.
    """

    tau: float
    offset: float
    v0: float
    sigma_tau: float
    sigma_offset: float
    scale_px: float
    n_pairs: int
    n_matches: int
    mode: str

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def _v0_for(mode: str, size: tuple[int, int], axis: str) -> float:
    n = size[1] if axis == "rows" else size[0]
    if mode in ("centre", "free"):
        return n / 2.0
    if mode == "first":
        return 0.0
    raise ValueError(f"fit_tau: mode must be 'centre', 'first' or 'free', got {mode!r}")


def stacked_residuals(pairs: Sequence[RSPair], tau: float, mode: str = "centre", offset: float = 0.0,
                      axis: str = "rows") -> np.ndarray:  # -> [sum N] px
    """Every pair's ``rs_sampson_residuals`` at the truth, concatenated (non-finite rows: 0)."""
    r = np.concatenate([rs_sampson_residuals(p, tau, _v0_for(mode, p.size, axis), offset, None, axis)
                        for p in pairs])
    return np.where(np.isfinite(r), r, 0.0)


def fit_tau(pairs: Sequence[RSPair], mode: str = "centre", scale_px: float = 1.0, axis: str = "rows",
            tau0: float = 0.0) -> TauFit:
    """One global ``tau`` (``mode="free"``: and ``offset``) minimising the robust (``soft_l1``
    at ``scale_px``) Sampson cost of all pairs' matches with the truth fixed."""
    if not pairs:
        raise ValueError("fit_tau: no pairs")
    free = mode == "free"
    _v0_for(mode, pairs[0].size, axis)

    def fun(p):
        return stacked_residuals(pairs, p[0], mode, p[1] if free else 0.0, axis)

    p0 = np.array([tau0, 0.0]) if free else np.array([tau0])
    res = least_squares(fun, p0, loss="soft_l1", f_scale=scale_px, x_scale=0.05, xtol=1e-10, ftol=1e-12,
                        gtol=1e-12, max_nfev=200)
    p = res.x
    r = fun(p)
    s = robust_scale(r)
    eps = 1e-5
    J = np.stack([(fun(p + eps * e) - fun(p - eps * e)) / (2 * eps) for e in np.eye(len(p))], 1)
    k = 1.345 * s
    w = np.where(np.abs(r) <= k, 1.0, k / np.abs(r).clip(min=1e-300))
    cov = s ** 2 * np.linalg.pinv((J * w[:, None]).T @ J)
    tau = float(p[0])
    off = float(p[1]) if free else 0.0
    v0_given = _v0_for(mode, pairs[0].size, axis)
    n_axis = pairs[0].size[1] if axis == "rows" else pairs[0].size[0]
    v0 = v0_given - off * n_axis / tau if free and tau != 0 else v0_given
    return TauFit(tau=tau, offset=off, v0=float(v0), sigma_tau=math.sqrt(max(cov[0, 0], 0.0)),
                  sigma_offset=math.sqrt(max(cov[1, 1], 0.0)) if free else 0.0, scale_px=s,
                  n_pairs=len(pairs), n_matches=int(len(r)), mode=mode)


def median_abs_at_truth(pairs: Sequence[RSPair], tau: float, mode: str = "centre", offset: float = 0.0,
                        axis: str = "rows") -> float:
    """The median over the pairs of each pair's median |Sampson| at the truth."""
    return float(np.median([np.nanmedian(np.abs(rs_sampson_residuals(p, tau, _v0_for(mode, p.size, axis), offset,
                                                                      None, axis))) for p in pairs]))


# ---------------------------------------------------------------- the matches' optimum under the model
def rs_floor(pair: RSPair, tau: float, v0: float, offset: float = 0.0, axis: str = "rows",
             scale_px: float = 1.0, offset_query: float | None = None) -> tuple[PoseFit, PoseFloor]:
    """The relative pose at row ``v0`` the matches prefer under the model (``gt_check``'s
    5-dof epipolar chart and robust fit, from the truth) and the truth against it
    (``gt_check.pose_floor``).  At ``tau = offset = 0``: ``gt_check.epipolar_floor``."""

    def res(T):
        return rs_sampson_residuals(pair, tau, v0, offset, T, axis, offset_query)

    T0 = pair.T_gt
    if not np.linalg.norm(T0[:3, 3]) > 0:
        raise ValueError("rs_floor: the truth's translation is zero; the epipolar geometry is undefined")
    fit = _fit(res, T0, "epipolar", scale_px, 5, "soft_l1")
    return fit, pose_floor(fit, T0, res)


# ---------------------------------------------------------------- a timing error per frame
def fit_frame_offsets(pairs: Sequence[RSPair], prior_frames: float = 0.1, scale_px: float = 1.0,
                      tau: float = 0.0) -> dict[str, float]:
    """A time offset per frame (frames; the truth of frame ``f`` re-read at ``t_f + delta_f``,
    a timing error of each frame's pose that a global lag cannot show) fitted over the pairs
    with the truth fixed (robust ``soft_l1`` at ``scale_px``), each ``delta_f`` held towards 0
    by a prior of ``prior_frames`` (a Gaussian of that sigma, one residual row of ``scale_px
    delta_f / prior_frames`` per frame) so a frame seen by one pair is not free; readout
    ``tau`` at the centre row.  Returns ``{frame name: delta}``."""
    if not pairs:
        raise ValueError("fit_frame_offsets: no pairs")
    from scipy.sparse import lil_matrix

    frames = sorted({p.ref for p in pairs} | {p.query for p in pairs})
    col = {f: i for i, f in enumerate(frames)}
    sizes = [len(p.xy_ref) for p in pairs]
    n_res = sum(sizes) + len(frames)
    S = lil_matrix((n_res, len(frames)), dtype=int)
    row = 0
    for p, n in zip(pairs, sizes):
        S[row:row + n, col[p.ref]] = 1
        S[row:row + n, col[p.query]] = 1
        row += n
    for i in range(len(frames)):
        S[row + i, i] = 1

    def fun(x):
        r = np.concatenate([rs_sampson_residuals(p, tau, p.size[1] / 2.0, x[col[p.ref]], None, "rows", x[col[p.query]])
                            for p in pairs])
        r = np.where(np.isfinite(r), r, 0.0)
        return np.concatenate([r, scale_px * x / prior_frames])

    res = least_squares(fun, np.zeros(len(frames)), jac_sparsity=S, loss="soft_l1", f_scale=scale_px,
                        x_scale=0.01, xtol=1e-10, ftol=1e-10, max_nfev=100)
    return {f: float(res.x[col[f]]) for f in frames}
