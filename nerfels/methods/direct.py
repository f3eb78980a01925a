"""The ``direct`` method: PnP, then direct photometric alignment of the reference's RGB-D
to the query's colour (classical dense visual odometry) from the PnP pose.

The ceiling of the Nerfel setting (issue 22): the reference has colour and depth, the
query has colour only, and the pose is what makes the reference's pixels, moved into
the query, look like the query.  This is the formulation of Kerl, Sturm and Cremers
("Robust odometry estimation for RGB-D cameras", ICRA 2013) with the pixel selection and
affine brightness of DSO (Engel, Koltun and Cremers, TPAMI 2018).  The query's depth is
never read (``tests/methods/test_direct_method.py`` hands the method a query whose depth
is a tripwire).  Per pair:

1. ``features``, ``pnp``: exactly the ``pnp`` method's stage (same matches, seed and
   RANSAC); its pose is ``T_query_ref_init`` (``init_perturb_*`` move it as for the
   other refinements).
2. ``select``: the photometric samples, reference pixels with valid depth (finite, in
   ``[depth_min, depth_max]``, no neighbour's depth more than ``depth_edge`` (relative)
   away: no occlusion boundary), lifted to reference-camera points ``X_i``:

   - ``direct_pixels = N`` (default 2000; the gradient selection of DSO): the pixels
     whose grey-level gradient magnitude exceeds their 32 x 32 block's median by
     ``min_gradient`` (DSO's 7 / 255), at most one per ``d x d`` cell, the strongest,
     with ``d`` shrunk until there are ``N`` (then ``N`` of them drawn by a fixed seed);
     short of ``N``, the strongest remaining valid pixels fill up; ``0``: every valid
     pixel;
   - ``direct_patches = P`` (> 0; the coverage curve's sparse end): the valid pixels of
     ``patch_size x patch_size`` windows around the keypoints ``nerfels.solve.select_keypoints``
     picks from the PnP inliers (``grid``, as the patch methods choose theirs);
     ``direct_pixels`` is then unused.

3. ``direct``: Levenberg-Marquardt (``solve.problem.LMSolver`` under the project's one
   loop, ``Minimisation``, as the joint refinement runs it: ``methods.direct_problem``) on ``x = (xi, alpha, beta)``, the left twist of ``T = exp(xi) T_k``
   (docs/conventions.md) and the per-frame affine brightness (``alpha, beta``; absent
   with ``affine_brightness=false``), over an image pyramid coarse to fine (``levels``;
   level ``l`` halves the images ``l`` times by 2 x 2 box filtering, the cameras scaled by
   ``s = 2^-l`` with ``u -> s (u + 0.5) - 0.5``; the same samples at every level, their
   reference grey value read from the reference's level-``l`` image).  The residual of
   sample ``i`` at level ``l``, grey levels in [0, 1],

       r_i = I_q^l(pi_l(T X_i)) - (exp(alpha) I_r^l(x_i) + beta)

   and the cost, a mean over the ``M`` samples of a robust kernel of the whitened residual,

       C = (1 / M) sum_i rho(r_i^2 / sigma^2)    [+ lambda_reprojection C_reprojection]

   with ``rho`` Student-t (default, ``nu = student_nu``: ``rho(s) = nu log(1 + s / nu)``,
   Kerl et al.'s weights ``w = 1 / (1 + s / nu)``), Huber (``huber_k``) or none, and
   ``sigma`` estimated from the residuals at every linearisation point (Student-t: the
   fixed point of ``sigma^2 = mean(r^2 (nu + 1) / (nu + r^2 / sigma^2))`` from 1.4826 MAD;
   Huber: 1.4826 MAD; at least ``sigma_min``) and held fixed while that step is tried, so
   an accepted step lowers the cost it was judged by.  A sample whose point falls behind
   the query camera or outside its image costs ``rho(9)`` (three sigmas) and sends no
   gradient, so leaving the image is never cheaper than a poor fit.  Jacobians are
   analytic: ``d r / d xi = grad I_q . d pi / d p . [-[p]_x, I]`` (``p = T X`` in the
   query camera; the exact derivative of the bilinear interpolation, so central
   differences agree in float64), ``d r / d alpha = -exp(alpha) I_r``, ``d r / d beta = -1``.
   ``(alpha, beta)`` start from the least-squares fit of the query's to the reference's
   grey values at the start pose.  Each level runs until the LM layer converges or for
   ``iters`` iterations.

   ``reprojection=true`` adds the PnP inliers' reprojection term beside it, the
   ``weighting=noise`` form of the joint refinement (``nerfels.solve.joint``): ``C_reprojection
   = (1 / N) sum_j rho_c(|pi(T X_j) - x_j|^2 / sigma_px^2)`` with ``sigma_px`` the
   reprojection noise at PnP's own pose (``reprojection_sigma``, at least ``sigma_px_min``)
   and ``rho_c`` a Cauchy kernel of scale ``reprojection_scale_px``.

   Never a NaN pose, never worse than the start by its own measure: a non-finite value,
   fewer than ``min_samples`` samples in the query image, or a final pose whose finest-level
   cost (with ``sigma`` at the final pose) is above the start's (its brightness fitted
   there) returns the start with ``status = "fallback"`` and the reason.

Observers (``nerfels.solve.events``) see the ``direct`` stage as the joint refinement's:
``StageStart`` (config, problem sizes), a ``StepState`` before every LM update and at the
final pose (``losses``: ``photometric`` the mean squared grey residual over the samples in
the image, ``reprojection`` the summed px^2 of the PnP inliers (a diagnostic unless the
term is on), ``total`` the cost; ``costs`` its two terms; ``damping``, ``accepted``,
``level`` (the pass, 0 = the coarsest pyramid level; the final pose's step has the finest); ``brightness`` ``[[exp(alpha), beta]]``; ``reprojection_px``; ``patch_losses``
/ ``patch_counts`` per patch, or one group for a pixel set; the heavy ``patches`` field
as ``PatchImages``: each patch's window, or, for a pixel set, one map of the reference
image at a stride with each sample in its cell) and ``StageEnd``.

Options (``context.options``; strings from a command line are converted): every
``DirectConfig`` field by name (``grid`` as ``"16x12"``), ``init_perturb_m`` /
``init_perturb_deg``, and everything else for the ``pnp`` method (``ransac_px``,
``lift_*``, ``features_*``, ...).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from nerfels._config import Config, check_fields
from nerfels.data.frame import Frame
from nerfels.methods import register
from nerfels.methods.base import MethodContext
from nerfels.methods.pnp import PnPMethod, config_and_stage, split_config_options
from nerfels.methods.stages import PnPBasedMethod

STAGE = "direct"
ROBUST = ("student-t", "huber", "none")
SIGMA_UPDATES = ("linearisation", "start")  # DirectConfig.sigma_update
PATCH_GRIDS = ("integer", "centred")  # DirectConfig.patch_grid
CHANNELS = ("grey", "rgb")  # DirectConfig.channels
OUTSIDE_S = 9.0  # whitened squared residual a sample outside the query image costs (three sigmas)
_BLOCK = 32  # DSO's block for the gradient threshold's median


@dataclass(frozen=True)
class DirectConfig(Config):
    """Settings of the direct alignment (module docstring).

    Attributes:
        direct_pixels: gradient-selected samples (0: every valid-depth pixel).
        direct_patches: > 0: the pixels of this many keypoint patches instead.
        patch_size: side of a keypoint patch (pixels).
        grid: ``(columns, rows)`` of the keypoint selection grid (patches only).
        levels: pyramid levels (1: the images as given).
        iters: LM iterations per level at most.
        robust: ``student-t``, ``huber`` or ``none``.
        student_nu: the Student-t degrees of freedom (Kerl et al.: 5).
        huber_k: the Huber threshold in sigmas.
        sigma_min: floor of the estimated grey-level noise (grey levels in [0, 1]).
        affine_brightness: solve the per-frame gain and bias.
        min_gradient: DSO's gradient threshold over the block median (grey levels).
        depth_min, depth_max: reference depths outside are invalid (metres).
        depth_edge: a pixel whose 4-neighbour's depth differs by more than this fraction
            of its own is invalid (an occlusion boundary).
        min_samples: fewer samples in the query image stop the run (fallback).
        reprojection: add the PnP inliers' reprojection term.
        lambda_reprojection: its weight against the photometric mean.
        reprojection_scale_px: its Cauchy scale (pixels).
        sigma_px_min: floor of the reprojection noise scale (pixels).
        lm_damping, lm_step_tol, lm_cost_tol: the LM layer's settings.
        seed: the seed of the draw that thins the gradient selection to ``direct_pixels``.
        patch_selection: where the ``direct_patches`` patches sit: ``keypoints`` (the patch
            methods' paper placement) or ``coverage`` (``nerfels.solve.selection.coverage_centres``
            with ``patch_size`` windows inside the query's view at the start pose, as the
            patch methods' ``strategy=coverage``).
        sigma_update: when ``sigma`` is re-estimated: ``linearisation`` (default, at every
            linearisation point) or ``start`` (once at each pyramid level's start and held
            for the level, as the joint refinement's noise model does).
        patch_grid: the ``direct_patches`` windows' pixels: ``integer`` (default, the
            integer pixels around the rounded keypoint) or ``centred`` (the patch methods'
            grid, offsets ``i - (patch_size - 1) / 2`` around the keypoint itself: their
            grey value interpolated bilinearly, their depth and validity the nearest pixel's).
        channels: ``grey`` (default, one luma residual a sample) or ``rgb`` (three colour
            residuals a sample, as the joint refinement compares colours; one gain and bias
            shared by the channels).
    """

    direct_pixels: int = 2000
    direct_patches: int = 0
    patch_size: int = 16
    grid: tuple[int, int] = (8, 6)
    levels: int = 4
    iters: int = 30
    robust: str = "student-t"
    student_nu: float = 5.0
    huber_k: float = 1.345
    sigma_min: float = 1e-3
    affine_brightness: bool = True
    min_gradient: float = 7.0 / 255.0
    depth_min: float = 0.1
    depth_max: float = 10.0
    depth_edge: float = 0.05
    min_samples: int = 20
    reprojection: bool = False
    lambda_reprojection: float = 1.0
    reprojection_scale_px: float = 2.0
    sigma_px_min: float = 0.25
    lm_damping: float = 1e-3
    lm_step_tol: float = 1e-8
    lm_cost_tol: float = 1e-6
    seed: int = 0
    patch_selection: str = "keypoints"
    sigma_update: str = "linearisation"
    patch_grid: str = "integer"
    channels: str = "grey"

    def __post_init__(self) -> None:
        for name, allowed in (("sigma_update", SIGMA_UPDATES), ("patch_grid", PATCH_GRIDS), ("channels", CHANNELS)):
            if getattr(self, name) not in allowed:
                from nerfels.errors import ConfigError, did_you_mean

                raise ConfigError(f"direct option {name!r}: expected one of {', '.join(allowed)}, "
                                  f"got {getattr(self, name)!r}{did_you_mean(getattr(self, name), allowed)}")
        if self.patch_selection not in ("keypoints", "coverage"):
            from nerfels.errors import ConfigError

            raise ConfigError(f"direct option 'patch_selection': expected keypoints or coverage, "
                              f"got {self.patch_selection!r}")

        def is_int(x, lo):
            return isinstance(x, (int, np.integer)) and not isinstance(x, bool) and x >= lo

        g = self.grid
        check_fields(self, [
            ("direct_pixels", is_int(self.direct_pixels, 0), "an integer >= 0 (0: every valid-depth pixel)"),
            ("direct_patches", is_int(self.direct_patches, 0), "an integer >= 0 (0: the gradient selection)"),
            ("patch_size", is_int(self.patch_size, 1), "an integer >= 1"),
            ("grid", isinstance(g, tuple) and len(g) == 2 and all(is_int(x, 1) for x in g),
             "(columns, rows), integers >= 1"),
            ("levels", is_int(self.levels, 1) and self.levels <= 8, "an integer in [1, 8]"),
            ("iters", is_int(self.iters, 1), "an integer >= 1"),
            ("robust", self.robust in ROBUST, f"one of {', '.join(ROBUST)}"),
            ("student_nu", self.student_nu > 0, "a number > 0"),
            ("huber_k", self.huber_k > 0, "a number > 0"),
            ("sigma_min", self.sigma_min > 0, "a number > 0"),
            ("affine_brightness", isinstance(self.affine_brightness, (bool, np.bool_)), "true or false"),
            ("min_gradient", self.min_gradient >= 0, "a number >= 0"),
            ("depth_min", self.depth_min >= 0, "a number >= 0"),
            ("depth_max", self.depth_max > self.depth_min, "a number > depth_min"),
            ("depth_edge", self.depth_edge > 0, "a number > 0"),
            ("min_samples", is_int(self.min_samples, 1), "an integer >= 1"),
            ("reprojection", isinstance(self.reprojection, (bool, np.bool_)), "true or false"),
            ("lambda_reprojection", self.lambda_reprojection >= 0, "a number >= 0"),
            ("reprojection_scale_px", self.reprojection_scale_px > 0, "a number > 0"),
            ("sigma_px_min", self.sigma_px_min > 0, "a number > 0"),
            ("lm_damping", self.lm_damping > 0, "a number > 0"),
            ("lm_step_tol", self.lm_step_tol >= 0, "a number >= 0"),
            ("lm_cost_tol", self.lm_cost_tol >= 0, "a number >= 0"),
            ("seed", is_int(self.seed, 0), "an integer >= 0"),
        ])


# ------------------------------------------------------------------------ images


def grey(rgb: np.ndarray) -> np.ndarray:  # [H, W] float64 in [0, 1]
    """Luma ``0.299 R + 0.587 G + 0.114 B`` of uint8 (or float [0, 1]) colours ``[H, W, 3]``."""
    a = np.asarray(rgb)
    f = a.astype(np.float64) / 255.0 if a.dtype == np.uint8 else a.astype(np.float64)
    return f[..., 0] * 0.299 + f[..., 1] * 0.587 + f[..., 2] * 0.114


def _unit_rgb(rgb: np.ndarray) -> np.ndarray:  # [H, W, 3] float64 in [0, 1]
    """uint8 (or float [0, 1]) colours as float64 in [0, 1] (``channels=rgb``)."""
    a = np.asarray(rgb)
    return a.astype(np.float64) / 255.0 if a.dtype == np.uint8 else a.astype(np.float64)


def half(image: np.ndarray) -> np.ndarray:  # [H // 2, W // 2]
    """2 x 2 box downsampling (an odd last row / column dropped)."""
    H2, W2 = image.shape[0] // 2, image.shape[1] // 2
    a = image[: 2 * H2, : 2 * W2]
    return 0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2])


def level_K(K: np.ndarray, level: int) -> np.ndarray:  # [3, 3]
    """``K`` of pyramid level ``level``: ``u -> s (u + 0.5) - 0.5`` with ``s = 2^-level``
    (docs/conventions.md), for every row of ``K`` (skew included)."""
    s = 0.5**level
    S = np.array([[s, 0.0, s / 2 - 0.5], [0.0, s, s / 2 - 0.5], [0.0, 0.0, 1.0]])
    return S @ np.asarray(K, np.float64)


def bilinear(image: np.ndarray,  # [H, W] (or [H, W, C] with ``channel``)
             u: np.ndarray, v: np.ndarray,  # [M]
             channel: np.ndarray | None = None,  # [M] int: each sample's channel of a [H, W, C] image
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(value, d/du, d/dv, inside)`` ``[M]`` of the bilinear interpolation of ``image``
    (``lm.bilinear_derivative``'s cell convention); ``inside``: ``0 <= u <= W - 1`` and
    ``0 <= v <= H - 1`` (values outside are clamped and must not be used)."""
    H, W = image.shape[:2]
    finite = np.isfinite(u) & np.isfinite(v)
    u = np.where(finite, u, -1.0)
    v = np.where(finite, v, -1.0)
    u0 = np.clip(np.floor(u), 0, W - 2)
    v0 = np.clip(np.floor(v), 0, H - 2)
    fu, fv = np.clip(u - u0, 0, 1), np.clip(v - v0, 0, 1)
    iu, iv = u0.astype(np.int64), v0.astype(np.int64)
    at = (lambda r, c: image[r, c]) if channel is None else (lambda r, c: image[r, c, channel])
    I00, I01 = at(iv, iu), at(iv, iu + 1)
    I10, I11 = at(iv + 1, iu), at(iv + 1, iu + 1)
    top, bottom = I00 + fu * (I01 - I00), I10 + fu * (I11 - I10)
    value = top + fv * (bottom - top)
    du = (1 - fv) * (I01 - I00) + fv * (I11 - I10)
    dv = bottom - top
    inside = finite & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    return value, du, dv, inside


# ------------------------------------------------------------------------ samples


@dataclass(frozen=True, eq=False)
class Samples:
    """The photometric samples of one reference frame.

    Attributes:
        xy: ``[M, 2]`` reference pixels (integers, as float64).
        points: ``[M, 3]`` their points in the reference camera (metres).
        group: ``[M]`` int64: the patch of each sample (0 for a pixel set).
        n_groups: patches (1 for a pixel set).
        kind: ``"gradient"``, ``"all"`` or ``"patches"``.
        cells: ``[M, 2]`` int64 ``(row, col)`` of each sample in its group's event layout.
        layout: ``(h, w)`` of that layout (a patch window, or the image at a stride).
        origin: ``[n_groups, 2]`` the reference pixel of each group's layout cell (0, 0)
            and ``stride``: pixels per cell.
        channel: ``[M]`` int64, each sample's colour channel (``channels=rgb``: every pixel
            three times, ``with_channels``), or None for grey samples.
    """

    xy: np.ndarray  # [M, 2]
    points: np.ndarray  # [M, 3]
    group: np.ndarray  # [M]
    n_groups: int
    kind: str
    cells: np.ndarray  # [M, 2]
    layout: tuple[int, int]
    origin: np.ndarray  # [G, 2]
    stride: int
    channel: np.ndarray | None = None  # [M]

    def __len__(self) -> int:
        return len(self.xy)

    def with_channels(self, C: int = 3) -> "Samples":
        """Each sample ``C`` times, one per colour channel (``channel``), pixel-major."""
        rep = lambda a: np.repeat(a, C, axis=0)
        return dataclasses.replace(self, xy=rep(self.xy), points=rep(self.points), group=rep(self.group),
                                   cells=rep(self.cells), channel=np.tile(np.arange(C, dtype=np.int64), len(self.xy)))


def valid_depth(depth: np.ndarray, config: DirectConfig) -> np.ndarray:  # [H, W] bool
    """Pixels with depth in range and no occlusion boundary (module docstring, step 2)."""
    d = np.asarray(depth, np.float64)
    ok = np.isfinite(d) & (d >= max(config.depth_min, 1e-9)) & (d <= config.depth_max)
    dz = np.where(ok, d, np.nan)
    pad = np.pad(dz, 1, constant_values=np.nan)
    with np.errstate(invalid="ignore"):
        for nb in (pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]):
            ok &= np.abs(nb - dz) <= config.depth_edge * dz  # NaN neighbour: False
    return ok


def gradient_magnitude(image: np.ndarray) -> np.ndarray:  # [H, W]
    """Central-difference gradient magnitude (one-sided at the border)."""
    gy, gx = np.gradient(image)
    return np.hypot(gx, gy)


def _block_median(mag: np.ndarray, block: int = _BLOCK) -> np.ndarray:  # [H, W]
    """Each pixel's ``block x block`` block median of ``mag`` (DSO's threshold map); the
    last row and column of blocks are filled out with the image's edge values."""
    H, W = mag.shape
    hb, wb = -(-H // block), -(-W // block)
    pad = np.pad(mag, ((0, hb * block - H), (0, wb * block - W)), mode="edge")
    med = np.median(pad.reshape(hb, block, wb, block).transpose(0, 2, 1, 3).reshape(hb, wb, -1), -1)
    return np.repeat(np.repeat(med, block, 0), block, 1)[:H, :W]


def select_gradient_pixels(image: np.ndarray,  # [H, W] grey
                           valid: np.ndarray,  # [H, W] bool
                           n: int, min_gradient: float, seed: int = 0) -> np.ndarray:
    """Flat pixel indices ``[<= n]`` of the gradient selection (module docstring, step 2);
    ``n = 0``: every valid pixel."""
    H, W = image.shape
    cand = np.flatnonzero(valid)
    if n == 0 or len(cand) <= n:
        return cand
    mag2 = gradient_magnitude(image)
    mag = mag2.reshape(-1)
    strong = cand[mag[cand] > _block_median(mag2).reshape(-1)[cand] + min_gradient]
    v, u = np.divmod(strong, W)
    chosen = strong
    d = max(1.0, math.sqrt(H * W / n))
    while True:
        di = max(1, int(round(d)))
        cell = (v // di) * (W // di + 1) + u // di
        order = np.lexsort((strong, -mag[strong], cell))  # per cell: the strongest first
        first = np.ones(len(order), bool)
        first[1:] = cell[order][1:] != cell[order][:-1]
        chosen = strong[order[first]]
        if len(chosen) >= n or di == 1:
            break
        d *= 0.75
    if len(chosen) > n:
        chosen = np.sort(np.random.default_rng(seed).choice(chosen, size=n, replace=False))
    elif len(chosen) < n:  # fill up with the strongest remaining valid pixels
        rest = np.setdiff1d(cand, chosen, assume_unique=True)
        extra = rest[np.argsort(-mag[rest], kind="stable")[: n - len(chosen)]]
        chosen = np.sort(np.concatenate([chosen, extra]))
    return chosen


def lift(xy: np.ndarray, depth: np.ndarray, K: np.ndarray) -> np.ndarray:  # [M, 3]
    """Reference-camera points of pixels ``xy [M, 2]`` with the depth of the nearest pixel
    (integer pixels: their own)."""
    u, v = np.rint(xy[:, 0]).astype(np.int64), np.rint(xy[:, 1]).astype(np.int64)
    z = np.asarray(depth, np.float64)[v, u]
    rays = np.linalg.solve(np.asarray(K, np.float64), np.stack([xy[:, 0], xy[:, 1], np.ones(len(xy))]))
    return (rays * z).T


def pixel_samples(ref: Frame, config: DirectConfig, image: np.ndarray | None = None) -> Samples:
    """The gradient (or every valid pixel) selection of ``ref``; ``image``: its grey image."""
    image = grey(ref.rgb) if image is None else image
    valid = valid_depth(ref.depth, config)
    idx = select_gradient_pixels(image, valid, config.direct_pixels, config.min_gradient, config.seed)
    v, u = np.divmod(idx, ref.width)
    xy = np.stack([u, v], -1).astype(np.float64)
    stride = max(1, int(math.ceil(max(ref.width, ref.height) / 160)))  # event map at most ~160 cells wide
    cells = np.stack([v // stride, u // stride], -1).astype(np.int64)
    layout = (-(-ref.height // stride), -(-ref.width // stride))
    return Samples(xy, lift(xy, ref.depth, ref.K), np.zeros(len(xy), np.int64), 1,
                   "all" if config.direct_pixels == 0 else "gradient", cells, layout, np.zeros((1, 2)), stride)


def patch_samples(ref: Frame, centres: np.ndarray,  # [P, 2] reference keypoints
                  config: DirectConfig) -> Samples:
    """The valid-depth pixels of ``patch_size`` windows around ``centres``."""
    valid = valid_depth(ref.depth, config)
    s = config.patch_size
    centred = config.patch_grid == "centred"
    off = np.arange(s) - ((s - 1) / 2 if centred else s // 2)
    du, dv = np.meshgrid(off, off)  # [s, s]
    xy, group, cells, origin = [], [], [], []
    c = np.asarray(centres, np.float64).reshape(-1, 2)
    for p, (cu, cv) in enumerate(c if centred else np.round(c).astype(np.int64)):
        u, v = (cu + du).ravel(), (cv + dv).ravel()
        rows, cols = np.divmod(np.arange(s * s), s)
        iu, iv = np.rint(u).astype(np.int64), np.rint(v).astype(np.int64)  # the nearest pixel (itself: integer)
        # inside: the nearest pixel exists and (centred) the bilinear read of the grey value too
        inside = (iu >= 0) & (iu < ref.width) & (iv >= 0) & (iv < ref.height)
        inside &= (u >= 0) & (u <= ref.width - 1) & (v >= 0) & (v <= ref.height - 1)
        keep = np.zeros(s * s, bool)
        keep[inside] = valid[iv[inside], iu[inside]]
        xy.append(np.stack([u[keep], v[keep]], -1))
        group.append(np.full(int(keep.sum()), p))
        cells.append(np.stack([rows[keep], cols[keep]], -1))
        origin.append([cu + off[0], cv + off[0]])
    P = len(origin)
    xy_a = np.concatenate(xy).astype(np.float64) if P else np.zeros((0, 2))
    return Samples(xy_a, lift(xy_a, ref.depth, ref.K) if P else np.zeros((0, 3)),
                   np.concatenate(group).astype(np.int64) if P else np.zeros(0, np.int64), max(P, 1), "patches",
                   np.concatenate(cells).astype(np.int64) if P else np.zeros((0, 2), np.int64), (s, s),
                   np.asarray(origin, np.float64).reshape(-1, 2) if P else np.zeros((1, 2)), 1)


# ------------------------------------------------------------------------ the cost


def kernel(s: np.ndarray, config: DirectConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(rho(s), rho'(s))`` of the whitened squared residuals ``s`` (``rho(s) ~ s`` near 0)."""
    if config.robust == "student-t":
        nu = config.student_nu
        return nu * np.log1p(s / nu), 1.0 / (1.0 + s / nu)
    if config.robust == "huber":
        k2 = config.huber_k**2
        root = np.sqrt(np.maximum(s, k2))
        return np.where(s <= k2, s, 2 * config.huber_k * root - k2), np.where(s <= k2, 1.0, config.huber_k / root)
    return s, np.ones_like(s)


def residual_scale(r: np.ndarray, config: DirectConfig) -> float:
    """``sigma`` of residuals ``r`` (module docstring): Student-t's fixed point from 1.4826 MAD,
    else 1.4826 MAD (RMS for ``none``), at least ``sigma_min``."""
    r = r[np.isfinite(r)]
    floor = config.sigma_min
    if len(r) == 0:
        return floor
    if config.robust == "none":
        return max(float(np.sqrt(np.mean(r * r))), floor)
    s2 = max(1.4826 * float(np.median(np.abs(r))), floor) ** 2
    if config.robust == "student-t":
        from nerfels.solve.lm import student_fixed_point  # the joint term's scale too (torch loads lazily)

        return student_fixed_point(r * r, 1, config.student_nu, s2, floor)
    return max(math.sqrt(s2), floor)


@dataclass(frozen=True, eq=False)
class Level:
    """One pyramid level: the query's grey image and camera, the samples' reference grey
    values (``ref_values [M]``)."""

    index: int
    query: np.ndarray  # [H_l, W_l] (or [H_l, W_l, C] with ``channel``)
    K_query: np.ndarray  # [3, 3]
    ref_values: np.ndarray  # [M]
    channel: np.ndarray | None = None  # [M] each sample's channel (``Samples.channel``)


MAX_LOG_GAIN = 50.0  # exp(50) ~ 5e21: far past any exposure, still finite in float64 squares


def _gain(log_gain: float) -> float:
    """``exp(alpha)``, the brightness gain; an LM trial's huge ``alpha`` gives a huge but
    finite gain (its cost then rejects the trial) instead of an OverflowError."""
    return math.exp(min(float(log_gain), MAX_LOG_GAIN))


def photometric_terms(level: Level, points: np.ndarray,  # [M, 3]
                      T: np.ndarray,  # [4, 4]
                      ab: np.ndarray,  # [2] alpha, beta (zeros without affine brightness)
                      jacobian: bool = True, affine: bool = True):
    """``(r [M], valid [M], J [M, 6 or 8] or None, uv [M, 2])`` at ``T`` (module docstring):
    residuals, samples in front of the query camera and inside its level image, the
    analytic Jacobian in ``(xi, alpha, beta)`` (zero rows where invalid) and the query
    pixels at this level."""
    p = points @ T[:3, :3].T + T[:3, 3]  # [M, 3] query camera
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    K = level.K_query
    u = (K[0, 0] * x + K[0, 1] * y) / zs + K[0, 2]
    v = K[1, 1] * y / zs + K[1, 2]
    value, gu, gv, inside = bilinear(level.query, u, v, level.channel)
    valid = front & inside
    gain = _gain(ab[0]) if affine else 1.0
    r = value - (gain * level.ref_values + (ab[1] if affine else 0.0))
    r = np.where(valid, r, 0.0)
    J = None
    if jacobian:
        # d r / d p = gu d u / d p + gv d v / d p
        gp = np.stack([gu * K[0, 0] / zs, (gu * K[0, 1] + gv * K[1, 1]) / zs,
                       -(gu * (K[0, 0] * x + K[0, 1] * y) + gv * K[1, 1] * y) / zs**2], -1)  # [M, 3]
        cols = [np.cross(p, gp), gp]  # d p / d omega = -[p]_x: (d r/d p) (-[p]_x) = p x (d r/d p)
        if affine:
            cols += [(-gain * level.ref_values)[:, None], -np.ones((len(p), 1))]
        J = np.concatenate(cols, -1) * valid[:, None]
    return r, valid, J, np.stack([u, v], -1)


def reprojection_terms(points: np.ndarray,  # [N, 3] reference-camera points (PnP inliers)
                       xy: np.ndarray,  # [N, 2] their query keypoints
                       K: np.ndarray,  # [3, 3] the query's
                       T: np.ndarray, jacobian: bool = True):
    """``(e [N, 2] pixels, J [N, 2, 6] or None)``: reprojection residuals ``pi(T X) - x``
    and their Jacobian in the left twist."""
    p = points @ T[:3, :3].T + T[:3, 3]
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    zs = np.where(np.abs(z) > 1e-9, z, 1e-9)
    u = (K[0, 0] * x + K[0, 1] * y) / zs + K[0, 2]
    v = K[1, 1] * y / zs + K[1, 2]
    e = np.stack([u, v], -1) - xy
    if not jacobian:
        return e, None
    zero = np.zeros_like(z)
    dudp = np.stack([K[0, 0] / zs, K[0, 1] / zs, -(K[0, 0] * x + K[0, 1] * y) / zs**2], -1)
    dvdp = np.stack([zero, K[1, 1] / zs, -K[1, 1] * y / zs**2], -1)
    J = np.stack([np.concatenate([np.cross(p, d), d], -1) for d in (dudp, dvdp)], 1)  # [N, 2, 6]
    return e, J


@dataclass(frozen=True, eq=False)
class Reprojection:
    """The reprojection term's data: PnP inliers ``points [N, 3]``, ``xy [N, 2]``, the
    query ``K``, the noise scale ``sigma_px`` and whether the term is in the cost."""

    points: np.ndarray
    xy: np.ndarray
    K: np.ndarray
    sigma_px: float
    active: bool


@dataclass(frozen=True, eq=False)
class Evaluation:
    """The cost and its pieces at one state (``Problem.evaluate``): ``H``, ``g`` the whole
    cost's normal equations, ``photo_H`` / ``photo_g`` and ``reproj_H`` / ``reproj_g``
    ``[6, 6]`` / ``[6]`` each term's (the reprojection's only while it is in the cost), ``J``
    the photometric Jacobian ``[M, n]`` and ``Je`` the reprojection one ``[N, 2, 6]`` when
    asked for; ``sigma`` the grey-level scale it was evaluated with."""

    cost: float
    photo_cost: float
    reproj_cost: float
    r: np.ndarray  # [M]
    valid: np.ndarray  # [M]
    uv: np.ndarray  # [M, 2] level pixels
    e: np.ndarray | None  # [N, 2]
    H: np.ndarray | None  # [n, n]
    g: np.ndarray | None  # [n]
    photo_H: np.ndarray | None = None  # [n, n]
    photo_g: np.ndarray | None = None  # [n]
    reproj_H: np.ndarray | None = None  # [6, 6]
    reproj_g: np.ndarray | None = None  # [6]
    J: np.ndarray | None = None  # [M, n]
    Je: np.ndarray | None = None  # [N, 2, 6]
    sigma: float = math.nan


class Problem:
    """The direct cost of one pair at one level (module docstring) with a fixed ``sigma``."""

    def __init__(self, level: Level, samples: Samples, config: DirectConfig, reproj: Reprojection | None):
        self.level, self.samples, self.config, self.reproj = level, samples, config, reproj
        self.n = 8 if config.affine_brightness else 6

    def residuals(self, T: np.ndarray, ab: np.ndarray, jacobian: bool):
        return photometric_terms(self.level, self.samples.points, T, ab, jacobian, self.config.affine_brightness)

    def evaluate(self, T: np.ndarray, ab: np.ndarray, sigma: float, jacobian: bool,
                 terms=None) -> Evaluation:
        cfg = self.config
        r, valid, J, uv = terms if terms is not None else self.residuals(T, ab, jacobian)
        M = max(len(r), 1)
        s = np.where(valid, r * r / sigma**2, OUTSIDE_S)
        rho, w = kernel(s, cfg)
        photo = float(rho.sum() / M)
        H = g = Hp = gp = He = ge = None
        if jacobian:
            wv = np.where(valid, w, 0.0) / (M * sigma**2)
            H = (J * wv[:, None]).T @ J
            g = J.T @ (wv * r)
            Hp, gp = H.copy(), g.copy()
        e, Je, reproj = None, None, 0.0
        rp = self.reproj
        if rp is not None and len(rp.points):
            e, Je = reprojection_terms(rp.points, rp.xy, rp.K, T, jacobian and rp.active)
            if rp.active:
                N, c2 = len(e), (cfg.reprojection_scale_px / rp.sigma_px) ** 2
                se = (e * e).sum(-1) / rp.sigma_px**2
                reproj = float(cfg.lambda_reprojection * (c2 * np.log1p(se / c2)).sum() / N)
                if jacobian:
                    we = cfg.lambda_reprojection / (N * rp.sigma_px**2) / (1.0 + se / c2)  # [N]
                    He = np.einsum("n,ndi,ndj->ij", we, Je, Je)
                    ge = np.einsum("n,ndi,nd->i", we, Je, e)
                    H[:6, :6] += He
                    g[:6] += ge
        return Evaluation(photo + reproj, photo, reproj, r, valid, uv, e, H, g, Hp, gp, He, ge,
                          J if jacobian else None, Je, float(sigma))


def fit_brightness(level: Level, points: np.ndarray, T: np.ndarray) -> np.ndarray:  # [2]
    """``(alpha, beta)`` of the least-squares fit ``I_q ~ exp(alpha) I_r + beta`` at ``T``
    over the samples in the query image; ``(0, mean difference)`` where it is degenerate
    or the gain would not be positive."""
    r, valid, _, _ = photometric_terms(level, points, T, np.zeros(2), jacobian=False, affine=True)
    if valid.sum() < 2:
        return np.zeros(2)
    c = level.ref_values[valid]
    o = r[valid] + c  # the query's values
    var = float(np.var(c))
    gain = float(np.mean((c - c.mean()) * (o - o.mean())) / var) if var > 1e-12 else 0.0
    if not gain > 0.05:
        return np.array([0.0, float(np.mean(o - c))])
    return np.array([math.log(gain), float(o.mean() - gain * c.mean())])


# ------------------------------------------------------------------------ the solver


def se3_exp_np(xi: np.ndarray) -> np.ndarray:  # [4, 4]
    """``nerfels.geometry.se3.se3_exp`` of one twist ``[6]`` in numpy (the same closed form
    and Taylor branch, tested against it): an LM trial costs no torch call."""
    w, v = np.asarray(xi[:3], np.float64), np.asarray(xi[3:], np.float64)
    t2 = float(w @ w)
    if t2 < 1e-6:
        A, B, C = 1 - t2 / 6 + t2**2 / 120, 0.5 - t2 / 24 + t2**2 / 720, 1 / 6 - t2 / 120 + t2**2 / 5040
    else:
        t = math.sqrt(t2)
        A, B, C = math.sin(t) / t, (1 - math.cos(t)) / t2, (t - math.sin(t)) / (t2 * t)
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    W2 = W @ W
    out = np.eye(4)
    out[:3, :3] = np.eye(3) + A * W + B * W2
    out[:3, 3] = (np.eye(3) + B * W + C * W2) @ v
    return out


@dataclass(frozen=True, eq=False)
class DirectResult:
    """Outcome of ``align``.

    Attributes:
        T_query_ref: ``[4, 4]`` the returned pose (the start on fallback).
        status, message: ``"ok"`` or ``"fallback"`` and why.
        brightness: ``[2]`` ``(gain, bias)`` at the returned pose.
        iterations: LM iterations over all levels.
        loss_initial, loss_final: ``{"photometric", "reprojection", "total"}`` at the start
            and the returned pose on the finest level (with the final ``sigma``).
        sigma: the grey-level noise scale at the returned pose.
        levels: per pass, coarse to fine, ``{"level", "iterations", "rejected", "converged", "sigma"}``
            (``level``: the pyramid level, 0 = the images as given).
        n_samples: the samples; seconds: wall time.
    """

    T_query_ref: np.ndarray
    status: str
    message: str
    brightness: np.ndarray
    iterations: int
    loss_initial: dict
    loss_final: dict
    sigma: float
    levels: list
    n_samples: int
    seconds: float

    def summary(self) -> dict:
        return {"status": self.status, "message": self.message, "brightness": [float(x) for x in self.brightness],
                "iterations": self.iterations, "loss_initial": self.loss_initial, "loss_final": self.loss_final,
                "sigma": self.sigma, "levels": self.levels, "n_samples": self.n_samples, "seconds": self.seconds}


def _pyramid(image: np.ndarray, n: int) -> list[np.ndarray]:
    out = [image]
    for _ in range(n - 1):
        out.append(half(out[-1]))
    return out


def n_levels(config: DirectConfig, *shapes: tuple[int, int]) -> int:
    """The levels used: ``config.levels``, fewer where an image's short side would drop below 16."""
    short = min(min(s) for s in shapes)
    return max(1, min(config.levels, 1 + int(math.floor(math.log2(max(short, 16) / 16)))))


def build_levels(ref_grey: np.ndarray, query_grey: np.ndarray, K_ref: np.ndarray, K_query: np.ndarray,
                 samples: Samples, count: int) -> list[Level]:
    """The pyramid levels, finest first."""
    refs, queries = _pyramid(ref_grey, count), _pyramid(query_grey, count)
    out = []
    for l in range(count):
        s = 0.5**l
        xy = s * (samples.xy + 0.5) - 0.5
        ref_values = bilinear(refs[l], xy[:, 0], xy[:, 1], samples.channel)[0] if len(xy) else np.zeros(0)
        out.append(Level(l, queries[l], level_K(K_query, l), ref_values, samples.channel))
    return out


def _losses(ev: Evaluation) -> dict:
    photo = float(np.mean(ev.r[ev.valid] ** 2)) if ev.valid.any() else float("nan")
    reproj = float((ev.e**2).sum()) if ev.e is not None else float("nan")
    return {"photometric": photo, "reprojection": reproj, "total": float(ev.cost)}


def align(ref: Frame, query_rgb: np.ndarray,  # [H, W, 3] the query's colours (nothing else of it)
          K_query: np.ndarray,  # [3, 3]
          T_init: np.ndarray,  # [4, 4]
          samples: Samples, config: DirectConfig = DirectConfig(), reproj: Reprojection | None = None,
          observers: Sequence[Any] = ()) -> DirectResult:
    """The direct alignment from ``T_init`` (module docstring, step 3; the LM run:
    ``methods.direct_problem``)."""
    from nerfels.solve.events import Emitter, PatchImages, StageEnd, StageStart, StepState

    t0 = time.perf_counter()
    cfg = config
    T0 = np.asarray(T_init, np.float64)
    if cfg.channels == "rgb":  # three residuals a pixel: the colours in [0, 1], each pixel once per channel
        ref_grey, query_grey = _unit_rgb(ref.rgb), _unit_rgb(query_rgb)
        if samples.channel is None:
            samples = samples.with_channels(3)
    else:
        ref_grey, query_grey = grey(ref.rgb), grey(query_rgb)
    count = n_levels(cfg, ref_grey.shape[:2], query_grey.shape[:2])
    levels = build_levels(ref_grey, query_grey, ref.K, np.asarray(K_query, np.float64), samples, count)
    emitter = Emitter(observers)
    M = len(samples)
    info = {"image_size": [int(query_grey.shape[1]), int(query_grey.shape[0])], "n_samples": M,
            "channels": cfg.channels,
            "samples": samples.kind, "n_patches": samples.n_groups, "patch_shape": list(samples.layout),
            "n_levels": count, "jacobian": "analytic",
            "n_points": 0 if reproj is None else int(len(reproj.points))}
    if emitter.active:
        emitter.emit(StageStart(stage=STAGE, config=cfg.to_dict(), T_query_ref=T0.copy(), info=info))

    def event(k: int, T: np.ndarray, ab: np.ndarray, ev: Evaluation, lv: Level, damping, accepted) -> StepState:
        grp = samples.group
        counts = np.bincount(grp[ev.valid], minlength=samples.n_groups).astype(np.int64)
        sums = np.bincount(grp[ev.valid], weights=ev.r[ev.valid] ** 2, minlength=samples.n_groups)
        with np.errstate(invalid="ignore", divide="ignore"):
            patch_losses = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
        patches = None
        if emitter.wants("patches"):
            G, (h, w) = samples.n_groups, samples.layout
            gain = _gain(ab[0]) if cfg.affine_brightness else 1.0
            pred = gain * lv.ref_values + (ab[1] if cfg.affine_brightness else 0.0)
            uv_full = (ev.uv + 0.5) * 2**lv.index - 0.5
            rows, cols = samples.cells[:, 0], samples.cells[:, 1]
            uvm, rend, obs = np.zeros((G, h, w, 2)), np.zeros((G, h, w, 3)), np.zeros((G, h, w, 3))
            mask = np.zeros((G, h, w), bool)
            uvm[grp, rows, cols] = uv_full
            if samples.channel is None:
                rend[grp, rows, cols] = pred[:, None]
                obs[grp, rows, cols] = (ev.r + pred)[:, None]
            else:
                rend[grp, rows, cols, samples.channel] = pred
                obs[grp, rows, cols, samples.channel] = ev.r + pred
            mask[grp, rows, cols] = ev.valid
            res = np.where(mask[..., None], rend - obs, 0.0)
            patches = PatchImages(uv=uvm, rendered=rend, observed=obs, residual=res, mask=mask)
        return StepState(
            stage=STAGE, step=k, T_query_ref=T.copy(), losses=_losses(ev), lr=0.0,
            reprojection_px=None if ev.e is None else np.linalg.norm(ev.e, axis=-1),
            patch_losses=patch_losses, patch_counts=counts, patches=patches, damping=damping, accepted=accepted,
            level=count - 1 - lv.index,
            costs={"photometric": ev.photo_cost, "reprojection": ev.reproj_cost},
            brightness=np.array([[_gain(ab[0]) if cfg.affine_brightness else 1.0,
                                  ab[1] if cfg.affine_brightness else 0.0]]))

    finest = Problem(levels[0], samples, cfg, reproj)
    T, ab = T0.copy(), np.zeros(2)
    status, message, k, log = "ok", "", 0, []
    if M == 0:
        status, message = "fallback", "no reference pixel with valid depth to align; returned the initial pose"
    else:
        from nerfels.methods.direct_problem import solve

        if cfg.affine_brightness:
            ab = fit_brightness(levels[-1], samples.points, T)
        run = solve([Problem(lv, samples, cfg, reproj) for lv in levels], T, ab, emitter, event,
                    lambda r: residual_scale(r, cfg), se3_exp_np, OUTSIDE_S)
        T, ab, k, log = run.T, run.ab, run.updates, run.log
        if run.run.stopped:
            status, message = "fallback", run.run.stopped
    # The finest level's cost at the start and at the end, with sigma at the end.
    if M:
        terms = finest.residuals(T, ab, jacobian=False)
        sigma = residual_scale(terms[0][terms[1]], cfg)
        end = finest.evaluate(T, ab, sigma, False, terms)
        ab0 = fit_brightness(levels[0], samples.points, T0) if cfg.affine_brightness else np.zeros(2)
        start = finest.evaluate(T0, ab0, sigma, False)
        if status == "ok" and not (math.isfinite(end.cost) and end.cost <= start.cost):
            status, message = "fallback", (f"the final cost {end.cost:.6g} is not below the start's {start.cost:.6g} "
                                           f"on the finest level; returned the initial pose")
        if status != "ok" or not np.isfinite(T).all():
            T, ab, end = T0.copy(), ab0, start
    else:
        sigma, start = cfg.sigma_min, None
        end = None
    res = DirectResult(
        T_query_ref=T, status=status, message=message,
        brightness=np.array([_gain(ab[0]), ab[1]]) if cfg.affine_brightness else np.array([1.0, 0.0]),
        iterations=k, loss_initial=_losses(start) if start is not None else {},
        loss_final=_losses(end) if end is not None else {}, sigma=float(sigma), levels=log, n_samples=M,
        seconds=time.perf_counter() - t0)
    if emitter.active:
        if end is not None:
            emitter.emit(event(k, T, ab, end, levels[0], None, None))
        emitter.emit(StageEnd(stage=STAGE, result=res.summary(), T_query_ref=T.copy(), seconds=res.seconds))
    return res


# ------------------------------------------------------------------------ the method



class DirectMethod(PnPBasedMethod):
    """PnP -> direct photometric alignment (module docstring).

    Args:
        pnp: the PnP stage (``PnPMethod`` or a wrapper) giving the initial pose.
        config: ``DirectConfig``.
    """

    name = STAGE

    def __init__(self, pnp: PnPMethod, config: DirectConfig = DirectConfig()):
        self.pnp, self.config = pnp, config

    def samples(self, st, ref: Frame, query: Frame | None = None) -> Samples:
        """The pair's photometric samples (module docstring, step 2)."""
        cfg = self.config
        if cfg.direct_patches > 0 and cfg.patch_selection == "coverage":
            from nerfels.methods.refine import choose_centres
            from nerfels.solve.selection import SelectionConfig

            sel = SelectionConfig(n_select=cfg.direct_patches, strategy="coverage", window=cfg.patch_size)
            _, centres, _, _ = choose_centres(sel, st, ref, st.inliers, query=query)
            return patch_samples(ref, centres, cfg)
        if cfg.direct_patches > 0:
            from nerfels.solve.selection import SelectionConfig, select_keypoints

            m = st.matches
            sel = select_keypoints(m.xy_ref, m.kp_ref.scores[m.idx_ref], st.inliers, ref.width, ref.height,
                                   SelectionConfig(n_select=cfg.direct_patches, grid=cfg.grid))
            return patch_samples(ref, m.xy_ref[sel], cfg)
        return pixel_samples(ref, cfg)

    def refine_pnp(self, st, ref: Frame, query: Frame, observers: Sequence[Any], seconds: dict,
                   extras: dict) -> np.ndarray:  # [4, 4]
        """``T_query_ref`` from the PnP stage's output ``st``; reads the query's colour and
        intrinsics only."""
        from nerfels.geometry.camera import PinholeCamera
        from nerfels.solve.joint import reprojection_sigma

        cfg = self.config
        t0 = time.perf_counter()
        samples = self.samples(st, ref, query)
        K_query = np.asarray(query.K, np.float64)
        X, xy = st.lifted.points[st.inliers], st.matches.xy_query[st.inliers]  # [N, 3], [N, 2]
        sigma_px = float("nan")
        if cfg.reprojection and len(X):
            cam = PinholeCamera.from_K(K_query, query.width, query.height)
            sigma_px = reprojection_sigma(st.pnp_pose, X, xy, cam, cfg.sigma_px_min)
        reproj = Reprojection(np.asarray(X, np.float64), np.asarray(xy, np.float64), K_query, sigma_px,
                              bool(cfg.reprojection and len(X)))
        t1 = time.perf_counter()
        res = align(ref, query.rgb, K_query, st.pnp.T_query_ref, samples, cfg, reproj, observers)
        seconds.update(select=t1 - t0, direct=res.seconds)
        extras.update(n_samples=len(samples), samples=samples.kind, n_patches=samples.n_groups,
                      loss_initial=res.loss_initial, loss_final=res.loss_final, iterations=res.iterations,
                      direct=res.summary(), direct_config=cfg.to_dict(), sigma_px=sigma_px)
        return res.T_query_ref


def split_options(options: dict[str, Any]) -> tuple[DirectConfig, dict[str, float], dict[str, Any]]:
    """``(DirectConfig, initial-pose perturbation, the rest for the pnp parser)``."""
    return split_config_options(options, DirectConfig, STAGE)


@register("direct")
def make_direct(context: MethodContext) -> DirectMethod:
    """Factory for ``get_method("direct", context)`` (module docstring for the options)."""
    config, pnp = config_and_stage(STAGE, context, DirectConfig)
    return DirectMethod(pnp, config)


__all__ = ["DirectConfig", "DirectMethod", "DirectResult", "Level", "Problem", "Reprojection", "STAGE", "Samples",
           "align", "bilinear", "build_levels", "fit_brightness", "grey", "half", "kernel", "level_K",
           "make_direct", "patch_samples", "photometric_terms", "pixel_samples", "reprojection_terms",
           "residual_scale", "se3_exp_np", "select_gradient_pixels", "split_options", "valid_depth"]
