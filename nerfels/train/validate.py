"""Validation of a trained model on held-out crops, against a planar-patch baseline.

Nerfel PSNR.  Each held-out crop is rendered from its own camera (deterministic, eval
mode) and composited over the training background ``b``.  Two regions:

* **masked** (the headline): the crop's in-sphere mask (scene surface inside the
  sphere), target the crop's colour -- what a Nerfel must reproduce in a query image;
* **full crop**: every pixel, target the crop's colour inside the mask and ``b``
  elsewhere (the training target), so a Nerfel that is opaque where the scene is not
  inside its sphere loses here.

PSNR of a set of crops is ``-10 log10`` of the MSE pooled over all their pixels
(colours in ``[0, 1]``), not a mean of per-crop PSNRs.

Planar baseline (paper, "Nerfels vs. planar patches").  For a held-out crop ``v`` the
nearest training crop ``t`` of the same Nerfel -- nearest in viewing direction, the
unit vector from the camera centre to the Nerfel origin in the Nerfel frame -- is
warped into ``v`` by the homography of the fronto-parallel plane through the Nerfel
origin: in ``t``'s camera frame the plane ``n^T X = d`` with ``n = (0, 0, 1)`` and ``d``
the origin's depth.  With ``X_v = R X_t + t`` (``T_v_t = inv(T_nerfel_v) T_nerfel_t``),
a point of the plane has ``n^T X_t / d = 1``, so

    X_v = (R + t n^T / d) X_t,     H_v_t = K_v (R + t n^T / d) K_t^-1.

(Hartley & Zisserman write ``R - t n^T / d`` for the plane ``n^T X + d = 0``, the same
plane with the sign of ``d`` flipped.)  The warp is the one planar prediction,
``nerfels.render.crops.planar_warp`` (the inverse map: each pixel centre of ``v``'s ray
meets the plane and samples ``t`` bilinearly there, pixel centres at integers as in
docs/conventions.md; ``plane_homography`` is that map's closed form, kept for the
tests); pixels mapping outside ``t`` get ``b``, blended with it within a pixel of ``t``'s
border (``fill=b``: OpenCV's constant border, which this baseline used before).  Masked
PSNR warps ``t``'s raw colours (the most favourable planar prediction), full-crop PSNR
warps ``t``'s training target (colour in its mask, ``b`` elsewhere).

Every report gives both methods overall and for *wide* baselines, where the angle
between the held-out and the nearest training viewing direction exceeds ``wide_deg``
(20 degrees), the distribution of those baseline angles (percentiles) and both
methods' PSNR per baseline bin (``BASELINE_BINS_DEG``).  The mining's ``"cone"`` split
(``MiningConfig.val_split``) is what gives held-out views wide baselines at all.

Density (:func:`density_report`): where along each ray the weight sits.  The training
loss's depth term (``nerfels.train.autodecoder``) supervises a ray's expected depth only;
this measure reads the whole weight distribution on held-out crops, with the deterministic
render (bin-centre samples, no density noise).  For an **inside** ray (the crop's measured
surface ``z*`` lies in the sphere) with weights ``w_i`` at samples ``t_i``, ``alpha = sum_i
w_i`` and the termination distribution ``p_i = w_i / alpha``:

    depth error    |E_p t - z*|                                  (the depth term's quantity)
    spread (sd)    sqrt(E_p t^2 - (E_p t)^2)                     (width of the weights)
    W1 to z*       E_p |t - z*|  >=  the depth error (Jensen)    (0 only for a surface at z*)
    spread term    sum_i w_i |t_i - z*| = alpha E_p|t - z*|      (the training term, premultiplied)

and for a **free** ray (the surface lies beyond the sphere) its ``alpha``, which should be 0.
The normalised figures are taken over the inside rays that render opaque
(``alpha > RenderConfig.mask_alpha_threshold``: the pixels a pose solve's mask keeps), the
premultiplied ones over every inside ray.  Pooled over rays (medians and means), not per crop.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch

from nerfels.render import NerfelDecoder, RenderConfig
from nerfels.render.crops import planar_warp


# Edges (degrees) of the baseline bins of ValidationReport.by_baseline.
BASELINE_BINS_DEG = (0.0, 5.0, 10.0, 20.0, 40.0, 180.0)
BASELINE_PERCENTILES = (10, 25, 50, 75, 90, 100)


def psnr_from_mse(mse: float) -> float:
    """``-10 log10(mse)`` for colours in ``[0, 1]`` (inf for a perfect match)."""
    return float("inf") if mse <= 0 else -10.0 * math.log10(mse)


def view_directions(T_nerfel_cam: np.ndarray) -> np.ndarray:  # [M, 4, 4] -> [M, 3]
    """Unit viewing directions in the Nerfel frame: from each camera centre toward the origin."""
    c = np.asarray(T_nerfel_cam, np.float64)[:, :3, 3]
    return -c / np.linalg.norm(c, axis=-1, keepdims=True).clip(1e-12)


def nearest_train_crops(T_nerfel_cam: np.ndarray,  # [M, 4, 4]
                        nerfel_index: np.ndarray,  # [M]
                        val_rows: np.ndarray,  # [V]
                        train_rows: np.ndarray,  # [T]
                        ) -> tuple[np.ndarray, np.ndarray]:
    """For each val crop, the training crop of the same Nerfel nearest in viewing direction.

    Returns its row ``[V]`` (-1 where the Nerfel has no training crop) and the angle in
    degrees between the two directions ``[V]`` (NaN where none).
    """
    dirs = view_directions(T_nerfel_cam)
    nerfel_index = np.asarray(nerfel_index)
    best = np.full(len(val_rows), -1, np.int64)
    angle = np.full(len(val_rows), np.nan)
    train_rows = np.asarray(train_rows, np.int64)
    for i, v in enumerate(np.asarray(val_rows, np.int64)):
        cand = train_rows[nerfel_index[train_rows] == nerfel_index[v]]
        if len(cand) == 0:
            continue
        cos = np.clip(dirs[cand] @ dirs[v], -1.0, 1.0)
        j = int(np.argmax(cos))
        best[i] = cand[j]
        angle[i] = math.degrees(math.acos(cos[j]))
    return best, angle


def K_matrix(k: np.ndarray) -> np.ndarray:  # [4] (fx, fy, cx, cy) -> [3, 3]
    fx, fy, cx, cy = (float(x) for x in k)
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def plane_homography(K_src: np.ndarray,  # [3, 3]
                     K_dst: np.ndarray,  # [3, 3]
                     T_dst_src: np.ndarray,  # [4, 4] maps source-camera points to the destination camera
                     normal: np.ndarray,  # [3] plane normal in the source camera frame
                     distance: float) -> np.ndarray:
    """``H [3, 3]`` mapping source pixels to destination pixels for the plane ``n^T X = d``
    (source camera frame): ``K_dst (R + t n^T / d) K_src^-1`` (module docstring)."""
    R, t = T_dst_src[:3, :3], T_dst_src[:3, 3]
    return K_dst @ (R + np.outer(t, normal) / distance) @ np.linalg.inv(K_src)


def planar_prediction(mined, val_row: int, train_row: int, background: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Planar-patch predictions of crop ``val_row`` from crop ``train_row`` (same Nerfel).

    Returns the warped raw colours ``[S, S, 3]``, the warped training target
    ``[S, S, 3]`` (colour in its mask, ``background`` elsewhere) and the coverage ``[S, S]``.
    """
    S = mined.crop_size
    T_v, T_t = np.asarray(mined.T_nerfel_cam[val_row], np.float64), np.asarray(mined.T_nerfel_cam[train_row], np.float64)
    T_v_t = np.linalg.inv(T_v) @ T_t
    T_t_n = np.linalg.inv(T_t)
    d = float(T_t_n[2, 3])  # depth of the Nerfel origin in the training camera
    K_t, K_v = K_matrix(mined.K_crop[train_row]), K_matrix(mined.K_crop[val_row])
    v, u = np.meshgrid(np.arange(S, dtype=np.float64), np.arange(S, dtype=np.float64), indexing="ij")
    uv = np.stack([u, v], -1)  # [S, S, 2] the held-out crop's pixel centres
    rgb_t = mined.rgb[train_row].astype(np.float32) / 255.0
    target_t = np.where(mined.mask[train_row][..., None], rgb_t, np.float32(background))
    raw, covered = planar_warp(rgb_t, K_t, K_v, T_v_t, d, uv, fill=background)
    tgt, _ = planar_warp(target_t, K_t, K_v, T_v_t, d, uv, fill=background)
    return raw.astype(np.float32), tgt.astype(np.float32), covered


@dataclass(frozen=True)
class MethodScores:
    """PSNRs (dB) of one method on a set of crops."""

    psnr_masked: float
    psnr_full: float
    n_crops: int


@dataclass(frozen=True)
class ValidationReport:
    """Nerfel vs planar-patch PSNR on held-out crops (module docstring).

    ``wins_masked`` is the fraction of crops where the Nerfel's masked PSNR beats the
    planar one; ``*_wide`` restricts to baselines wider than ``wide_deg``.
    """

    nerfel: MethodScores
    planar: MethodScores
    nerfel_wide: MethodScores
    planar_wide: MethodScores
    wins_masked: float
    wide_deg: float
    median_baseline_deg: float
    planar_coverage: float  # fraction of masked pixels the warped training crop covers
    per_crop: dict  # lists: row, angle_deg, nerfel_masked_mse, planar_masked_mse, n_masked
    baseline_percentiles_deg: dict  # {"p10": ..., ..., "p100": ...} of the held-out crops' baselines
    by_baseline: list  # per BASELINE_BINS_DEG bin: lo_deg, hi_deg, n_crops, nerfel_psnr_masked, planar_psnr_masked

    @property
    def val_psnr(self) -> float:
        """The headline: Nerfel PSNR over the masked region of all held-out crops."""
        return self.nerfel.psnr_masked

    def to_dict(self) -> dict:
        d = asdict(self)
        d["val_psnr"] = self.val_psnr
        return d

    def summary(self) -> str:
        p = self.baseline_percentiles_deg
        return (f"val PSNR (masked) {self.nerfel.psnr_masked:.2f} dB vs planar {self.planar.psnr_masked:.2f} dB; "
                f"full crop {self.nerfel.psnr_full:.2f} vs {self.planar.psnr_full:.2f}; "
                f"> {self.wide_deg:g} deg ({self.nerfel_wide.n_crops} crops): {self.nerfel_wide.psnr_masked:.2f} vs "
                f"{self.planar_wide.psnr_masked:.2f}; Nerfel better on {100 * self.wins_masked:.0f}% of crops; "
                f"baselines p25/p50/p75 {p.get('p25', float('nan')):.1f}/{p.get('p50', float('nan')):.1f}/"
                f"{p.get('p75', float('nan')):.1f} deg")

    def baseline_table(self) -> str:
        """A markdown table of both methods' masked PSNR per baseline bin."""
        lines = ["| baseline (deg) | crops | Nerfel PSNR | planar PSNR |", "|---|---|---|---|"]
        for b in self.by_baseline:
            lines.append(f"| {b['lo_deg']:g}-{b['hi_deg']:g} | {b['n_crops']} | {b['nerfel_psnr_masked']:.2f} | "
                         f"{b['planar_psnr_masked']:.2f} |")
        return "\n".join(lines)


def _scores(sq_masked: np.ndarray, n_masked: np.ndarray, sq_full: np.ndarray, n_full: int, sel: np.ndarray) -> MethodScores:
    """Pooled PSNRs over the crops where ``sel``: ``sq_*`` are per-crop sums of squared errors."""
    m = float(sq_masked[sel].sum() / max(n_masked[sel].sum(), 1))
    f = float(sq_full[sel].sum() / max(n_full * int(sel.sum()), 1))
    return MethodScores(psnr_masked=psnr_from_mse(m) if sel.any() else float("nan"),
                        psnr_full=psnr_from_mse(f) if sel.any() else float("nan"), n_crops=int(sel.sum()))


def validation_rows(mined, max_crops: int | None = None, seed: int = 0) -> np.ndarray:
    """Held-out crop rows; at most ``max_crops`` of them, a fixed random subset (sorted)."""
    rows = np.flatnonzero(np.asarray(mined.is_val))
    if max_crops is not None and len(rows) > max_crops:
        rows = np.sort(np.random.default_rng(seed).choice(rows, size=max_crops, replace=False))
    return rows


def first_rows(rows: np.ndarray,  # [V] crop rows (those a full report scores)
               n: int, seed: int = 0) -> np.ndarray:  # -> [min(n, V)], sorted
    """The first ``n`` of ``rows`` in a fixed order (a seeded permutation), sorted: what a
    report cut to ``n`` units scores.  The orders are nested (``first_rows(rows, m)`` holds
    ``first_rows(rows, n)`` for ``m >= n``) and ``n >= len(rows)`` gives ``rows`` itself, so
    a cut scores a subset of the full report and every budget that fits it scores the same
    (a fresh draw of ``n`` from the held-out crops, as before session 19, shares no
    guaranteed crop with the draw of ``m``)."""
    rows = np.asarray(rows, np.int64)
    if n >= len(rows):
        return rows
    order = np.random.default_rng(seed).permutation(len(rows))
    return np.sort(rows[order[:max(int(n), 0)]])


def validate(decoder: NerfelDecoder, codes: torch.Tensor,  # [N, d_c]
             mined, render_config: RenderConfig, *, background: float = 0.0, rows: np.ndarray | None = None,
             wide_deg: float = 20.0, chunk: int = 8192) -> ValidationReport:
    """Nerfel and planar-patch PSNR on the held-out crops ``rows`` of ``mined`` (default: all)."""
    from nerfels.train.autodecoder import render_crops

    rows = validation_rows(mined) if rows is None else np.asarray(rows, np.int64)
    rows = rows[np.isin(mined.nerfel_index[rows], np.unique(mined.nerfel_index[~mined.is_val]))]
    train_rows = np.flatnonzero(~np.asarray(mined.is_val))
    nearest, angle = nearest_train_crops(mined.T_nerfel_cam, mined.nerfel_index, rows, train_rows)
    S = mined.crop_size
    b = float(background)
    rgb, alpha, _ = render_crops(decoder, codes, mined.K_crop[rows], mined.T_nerfel_cam[rows],
                                 mined.nerfel_index[rows], S, render_config, chunk=chunk)
    pred = (rgb + (1 - alpha[..., None]) * b).numpy().astype(np.float64)  # [V, S, S, 3]
    V = len(rows)
    sq = {k: np.zeros(V) for k in ("n_m", "n_f", "p_m", "p_f")}
    n_masked = np.zeros(V)
    coverage = np.zeros(V)
    for i, (r, t) in enumerate(zip(rows, nearest)):
        target = mined.rgb[r].astype(np.float64) / 255.0
        mask = np.asarray(mined.mask[r], bool)
        full_target = np.where(mask[..., None], target, b)
        raw, tgt, covered = planar_prediction(mined, int(r), int(t), b)
        n_masked[i] = mask.sum()
        coverage[i] = covered[mask].sum()
        sq["n_m"][i] = ((pred[i] - target) ** 2)[mask].sum() / 3
        sq["n_f"][i] = ((pred[i] - full_target) ** 2).sum() / 3
        sq["p_m"][i] = ((raw - target) ** 2)[mask].sum() / 3
        sq["p_f"][i] = ((tgt - full_target) ** 2).sum() / 3
    all_ = np.ones(V, bool)
    wide = angle > wide_deg
    per_n = sq["n_m"] / np.maximum(n_masked, 1)
    per_p = sq["p_m"] / np.maximum(n_masked, 1)
    has = n_masked > 0
    return ValidationReport(
        nerfel=_scores(sq["n_m"], n_masked, sq["n_f"], S * S, all_),
        planar=_scores(sq["p_m"], n_masked, sq["p_f"], S * S, all_),
        nerfel_wide=_scores(sq["n_m"], n_masked, sq["n_f"], S * S, wide),
        planar_wide=_scores(sq["p_m"], n_masked, sq["p_f"], S * S, wide),
        wins_masked=float((per_n[has] < per_p[has]).mean()) if has.any() else float("nan"),
        wide_deg=float(wide_deg),
        median_baseline_deg=float(np.median(angle)) if V else float("nan"),
        planar_coverage=float(coverage.sum() / max(n_masked.sum(), 1)),
        baseline_percentiles_deg={f"p{q}": float(np.percentile(angle, q)) if V else float("nan")
                                  for q in BASELINE_PERCENTILES},
        by_baseline=[{"lo_deg": lo, "hi_deg": hi, "n_crops": int(sel.sum()),
                      "nerfel_psnr_masked": _scores(sq["n_m"], n_masked, sq["n_f"], S * S, sel).psnr_masked,
                      "planar_psnr_masked": _scores(sq["p_m"], n_masked, sq["p_f"], S * S, sel).psnr_masked}
                     for lo, hi in zip(BASELINE_BINS_DEG[:-1], BASELINE_BINS_DEG[1:])
                     for sel in [(angle > lo) & (angle <= hi) | ((lo == 0.0) & (angle == 0.0))]],
        per_crop={"row": rows.tolist(), "angle_deg": angle.tolist(), "nerfel_masked_mse": per_n.tolist(),
                  "planar_masked_mse": per_p.tolist(), "n_masked": n_masked.astype(int).tolist()},
    )


def mean_colour_psnr(mined, rows: np.ndarray | None = None) -> float:
    """Masked PSNR of predicting every held-out pixel by the mean training colour (a floor)."""
    rows = validation_rows(mined) if rows is None else np.asarray(rows, np.int64)
    train = ~np.asarray(mined.is_val)
    mean = (mined.rgb[train][mined.mask[train]].astype(np.float64) / 255.0).mean(0)
    val = mined.rgb[rows][mined.mask[rows]].astype(np.float64) / 255.0
    return psnr_from_mse(float(((val - mean) ** 2).mean()))


def comparison_strip(decoder: NerfelDecoder, codes: torch.Tensor,  # [N, d_c]
                     mined, render_config: RenderConfig, rows: np.ndarray,  # [V] held-out crop rows
                     *, background: float = 0.0, scale: int = 3) -> np.ndarray:
    """A picture of held-out crops: one row per crop, ``observed | Nerfel | planar``.

    Each panel is the crop upscaled ``scale`` times (nearest neighbour), pixels outside
    the crop's in-sphere mask darkened to a quarter, so the compared region stands out.
    Returns ``uint8 [V * (S * scale + 2), 3 * (S * scale + 2), 3]`` RGB (2-pixel white gaps).
    """
    from nerfels.train.autodecoder import render_crops

    rows = np.asarray(rows, np.int64)
    train_rows = np.flatnonzero(~np.asarray(mined.is_val))
    nearest, _ = nearest_train_crops(mined.T_nerfel_cam, mined.nerfel_index, rows, train_rows)
    S = mined.crop_size
    rgb, alpha, _ = render_crops(decoder, codes, mined.K_crop[rows], mined.T_nerfel_cam[rows],
                                 mined.nerfel_index[rows], S, render_config)
    pred = (rgb + (1 - alpha[..., None]) * background).numpy()
    cell = S * scale + 2
    out = np.full((len(rows) * cell, 3 * cell, 3), 255, np.uint8)
    for i, (r, t) in enumerate(zip(rows, nearest)):
        observed = mined.rgb[r].astype(np.float32) / 255.0
        planar = planar_prediction(mined, int(r), int(t), background)[0] if t >= 0 else np.full_like(observed, background)
        dim = np.where(np.asarray(mined.mask[r], bool)[..., None], 1.0, 0.25)
        for j, img in enumerate((observed, pred[i], planar)):
            big = np.repeat(np.repeat(np.clip(img * dim, 0, 1), scale, 0), scale, 1)
            out[i * cell + 1:i * cell + 1 + S * scale, j * cell + 1:j * cell + 1 + S * scale] = (255 * big + 0.5).astype(np.uint8)
    return out


# ------------------------------------------------------------------------ density


@dataclass(frozen=True)
class RayMoments:
    """Per-ray sums of one render (``R`` rays): ``alpha = sum w``, ``t1 = sum w t``,
    ``t2 = sum w t^2``, ``abs_dev = sum w |t - z*|`` (float64)."""

    alpha: torch.Tensor  # [R]
    t1: torch.Tensor  # [R]
    t2: torch.Tensor  # [R]
    abs_dev: torch.Tensor  # [R]


def ray_moments(out, depth: torch.Tensor,  # [R] measured z-depth (the rays' t)
                ) -> RayMoments:
    """The weights' moments of a ``RenderOutput`` of ``R`` rays (all pairs of a ray summed)."""
    from nerfels.render import weight_spread

    w, t = out.weights.double(), out.t_samples.double()  # [P, S]
    R = depth.numel()

    def per_ray(v: torch.Tensor) -> torch.Tensor:  # [P] -> [R]
        return v.new_zeros(R).index_add(0, out.ray_index, v)

    return RayMoments(alpha=per_ray(w.sum(-1)), t1=per_ray((w * t).sum(-1)), t2=per_ray((w * t * t).sum(-1)),
                      abs_dev=weight_spread(out, depth.double()).double())


@dataclass(frozen=True)
class DensityReport:
    """The density's concentration on a set of crops (module docstring); lengths in metres.

    ``*_median`` / ``*_mean`` pool the opaque inside rays (``n_opaque``) for the normalised
    figures; ``spread_term_mean`` and ``alpha_inside_mean`` every inside ray, ``alpha_free_mean``
    every free ray; ``weight_within`` is the mean fraction of an opaque ray's weight within
    ``within_m`` of ``z*``.
    """

    n_crops: int
    n_inside: int
    n_free: int
    n_opaque: int
    alpha_inside_mean: float
    alpha_free_mean: float
    depth_error_median: float
    depth_error_mean: float
    sd_median: float
    sd_mean: float
    w1_median: float
    w1_mean: float
    spread_term_mean: float
    within_m: float
    weight_within: float

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        return (f"density on {self.n_crops} held-out crops ({self.n_opaque} of {self.n_inside} inside rays opaque): "
                f"sd of t {100 * self.sd_median:.2f} cm (median), |E t - z*| {100 * self.depth_error_median:.2f} cm, "
                f"E|t - z*| {100 * self.w1_median:.2f} cm, {100 * self.weight_within:.0f}% of the weight within "
                f"{100 * self.within_m:g} cm; alpha inside {self.alpha_inside_mean:.3f}, free {self.alpha_free_mean:.3f}")


@torch.no_grad()
def density_report(decoder, latents: torch.Tensor,  # [N, d] codes, or textured latents
                   mined, render_config: RenderConfig, rows: np.ndarray, *, within_m: float = 0.01,
                   chunk: int = 8192) -> DensityReport:
    """:class:`DensityReport` of the crops ``rows`` of ``mined`` (their inside and free pixels,
    ``RaySet``), rendered deterministically in chunks of ``chunk`` rays.  Each opaque ray's
    weight within ``within_m`` of ``z*`` is counted sample by sample."""
    from nerfels.train.autodecoder import RaySet

    rays = RaySet.from_mined(mined, np.asarray(rows, np.int64))
    return ray_set_density(decoder, latents, rays, render_config, n_crops=len(rows), within_m=within_m, chunk=chunk)


@torch.no_grad()
def ray_set_density(decoder, latents: torch.Tensor,  # [N, d] rows indexed by ``rays.nerfel``
                    rays, render_config: RenderConfig, *, n_crops: int, within_m: float = 0.01,
                    chunk: int = 8192) -> DensityReport:
    """:func:`density_report` of any ``RaySet`` (e.g. crops with the Nerfels an inversion
    fitted, their codes in ``latents`` and poses in the ray set)."""
    from nerfels.render import render_rays

    device = latents.device
    was_training = decoder.training
    decoder.eval()
    parts: dict[str, list] = {k: [] for k in ("alpha", "t1", "t2", "abs_dev", "near")}
    try:
        for s in range(0, rays.n_rays, chunk):
            sl = slice(s, s + chunk)
            o, d, z = rays.o[rays.crop[sl]], rays.d[sl], rays.depth[sl]
            out = render_rays(decoder, latents, o.to(device), d.to(device), render_config, train=False,
                              code_index=rays.nerfel[sl].to(device)).final
            m = ray_moments(out, z.to(device))
            near = (out.weights.double() * ((out.t_samples.double() - z.to(device).double()[out.ray_index][:, None]).abs()
                                            <= within_m)).sum(-1)
            parts["near"].append(near.new_zeros(z.numel()).index_add(0, out.ray_index, near).cpu())
            for k in ("alpha", "t1", "t2", "abs_dev"):
                parts[k].append(getattr(m, k).cpu())
    finally:
        decoder.train(was_training)
    cat = {k: torch.cat(v) if v else torch.zeros(0, dtype=torch.float64) for k, v in parts.items()}
    inside = rays.inside
    a = cat["alpha"]
    opaque = inside & (a > render_config.mask_alpha_threshold)
    ao = a[opaque]
    mean_t = cat["t1"][opaque] / ao
    var = (cat["t2"][opaque] / ao - mean_t ** 2).clamp_min(0.0)
    err = (mean_t - rays.depth[opaque].double()).abs()
    w1 = cat["abs_dev"][opaque] / ao
    within = cat["near"][opaque] / ao

    def stat(v: torch.Tensor, f) -> float:
        return float(f(v)) if v.numel() else math.nan

    n_in = int(inside.sum())
    return DensityReport(
        n_crops=int(n_crops), n_inside=n_in, n_free=int((~inside).sum()), n_opaque=int(opaque.sum()),
        alpha_inside_mean=stat(a[inside], torch.mean), alpha_free_mean=stat(a[~inside], torch.mean),
        depth_error_median=stat(err, torch.median), depth_error_mean=stat(err, torch.mean),
        sd_median=stat(var.sqrt(), torch.median), sd_mean=stat(var.sqrt(), torch.mean),
        w1_median=stat(w1, torch.median), w1_mean=stat(w1, torch.mean),
        spread_term_mean=stat(cat["abs_dev"][inside], torch.mean), within_m=float(within_m),
        weight_within=stat(within, torch.mean))


