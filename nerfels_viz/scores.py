"""Scores per Nerfel and per selection, and the flags a bad one gets (pure numpy).

Per Nerfel (``NerfelScore``, ``score_nerfel``): its inversion loss, its mask coverage
(the share of its refinement patch's samples that enter the loss: a Nerfel whose
rendering is transparent over most of its patch covers little), its rendering's mean
colour over its refinement patch against the query's there (the inversion's crop
before the refinement), the L2 distance of its
code to the nearest training code (codes on the unit sphere: 0 the same code, sqrt(2)
orthogonal), the PSNR of its rendering against the reference crop it was inverted from
(over the crop's loss mask, colours in [0, 1]).  Flags
(``FLAGS``' thresholds):

- ``coverage < 0.25``: "almost empty mask";
- ``mean colour < 0.08`` while the crop's is above 0.2: "renders nearly black";
- ``PSNR < 15 dB``: "renders far from its crop";
- ``code distance > 1.4``: "far from every training code" (about orthogonal to the
  nearest: the demo's well-placed Nerfels lie 0.9 to 1.2 from theirs);
- ``loss > 3x`` the median of the selection's losses (3 or more Nerfels): "inversion
  loss high".

Per selection (``selection_warnings``): all selected keypoints within one 3x3 block of
the selection grid's cells; all but at most one on one plane (``coplanar_count``:
exhaustive over the planes through three of them, within ``max(1 cm, 2% of the median
depth)``); all inside 5% of the image's area (their bounding box).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

FLAGS = {"coverage_min": 0.25, "dark_max": 0.08, "dark_observed_min": 0.2, "psnr_min": 15.0,
         "code_l2_max": 1.4, "loss_ratio_max": 3.0, "area_min": 0.05}
"""The thresholds of the flags and warnings (module docstring)."""


@dataclass(frozen=True)
class NerfelScore:
    """One Nerfel's scores (module docstring); None where unknown; ``flags`` in words."""

    nerfel: int
    loss: float | None = None
    coverage: float | None = None
    code_l2: float | None = None
    psnr_db: float | None = None
    brightness: float | None = None
    flags: tuple[str, ...] = field(default=())

    @property
    def bad(self) -> bool:
        return bool(self.flags)


def psnr(rendered: np.ndarray,  # [h, w, 3] in [0, 1]
         observed: np.ndarray,  # [h, w, 3]
         mask: np.ndarray | None = None,  # [h, w] bool
         ) -> float | None:
    """PSNR (dB, peak 1) of ``rendered`` against ``observed`` over ``mask`` (None: all
    pixels); None for an empty mask, inf for an exact match."""
    r, o = np.asarray(rendered, np.float64), np.asarray(observed, np.float64)
    m = np.ones(r.shape[:-1], bool) if mask is None else np.asarray(mask, bool)
    if not m.any():
        return None
    mse = float(np.mean((r[m] - o[m]) ** 2))
    return float("inf") if mse == 0 else float(-10.0 * np.log10(mse))


def score_nerfel(nerfel: int, loss: float | None = None, coverage: float | None = None,
                 code_l2: float | None = None, psnr_db: float | None = None, brightness: float | None = None,
                 observed_brightness: float | None = None, others_losses=None) -> NerfelScore:
    """A ``NerfelScore`` with its flags (module docstring); ``others_losses``: every
    selected Nerfel's inversion loss (this one's included) for the relative loss flag."""
    flags = []
    if coverage is not None and coverage < FLAGS["coverage_min"]:
        flags.append(f"almost empty mask ({100 * coverage:.0f}% of its patch)")
    if brightness is not None and brightness < FLAGS["dark_max"] and (
            observed_brightness is None or observed_brightness > FLAGS["dark_observed_min"]):
        flags.append(f"renders nearly black (mean colour {brightness:.2f})")
    if psnr_db is not None and psnr_db < FLAGS["psnr_min"]:
        flags.append(f"renders far from its crop ({psnr_db:.1f} dB)")
    if code_l2 is not None and code_l2 > FLAGS["code_l2_max"]:
        flags.append(f"far from every training code (L2 {code_l2:.2f})")
    losses = [x for x in (others_losses or []) if x is not None and np.isfinite(x)]
    if loss is not None and len(losses) >= 3:
        med = float(np.median(losses))
        if med > 0 and loss > FLAGS["loss_ratio_max"] * med:
            flags.append(f"inversion loss high ({loss / med:.1f}x the median)")
    return NerfelScore(nerfel, loss, coverage, code_l2, psnr_db, brightness, tuple(flags))


def coplanar_count(points: np.ndarray,  # [K, 3]
                   tol: float) -> int:
    """The most of ``points`` within ``tol`` of one plane through three of them (all of
    them when ``K <= 3``)."""
    P = np.asarray(points, np.float64).reshape(-1, 3)
    P = P[np.isfinite(P).all(-1)]
    if len(P) <= 3:
        return len(P)
    best = 3
    for i, j, k in itertools.combinations(range(len(P)), 3):
        n = np.cross(P[j] - P[i], P[k] - P[i])
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            continue
        d = np.abs((P - P[i]) @ (n / norm))
        best = max(best, int(np.count_nonzero(d <= tol)))
    return best


def selection_warnings(xy: np.ndarray,  # [K, 2] the selected reference keypoints
                       points: np.ndarray | None,  # [K, 3] their reference-camera points (or None)
                       width: int, height: int, grid: tuple[int, int] = (8, 6)) -> list[str]:
    """The selection's clustering warnings in words (module docstring); [] when spread."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    K = len(xy)
    out: list[str] = []
    if K < 3:
        return out
    cols, rows = grid
    col = np.clip(np.floor((xy[:, 0] + 0.5) * cols / width), 0, cols - 1)
    row = np.clip(np.floor((xy[:, 1] + 0.5) * rows / height), 0, rows - 1)
    if col.max() - col.min() <= 2 and row.max() - row.min() <= 2 and (cols > 3 or rows > 3):
        out.append(f"all {K} selected keypoints within one 3x3 block of the {cols}x{rows} grid's cells")
    if points is not None and K >= 4:
        P = np.asarray(points, np.float64).reshape(-1, 3)
        z = P[np.isfinite(P).all(-1), 2]
        if len(z) >= 4:
            tol = max(0.01, 0.02 * float(np.median(z)))
            n = coplanar_count(P, tol)
            if n >= max(4, len(z) - 1):
                out.append(f"{n} of {len(z)} selected Nerfels lie on one plane (within {100 * tol:.1f} cm)")
    area = (np.ptp(xy[:, 0]) * np.ptp(xy[:, 1])) / float(width * height)
    if area < FLAGS["area_min"]:
        out.append(f"the selected keypoints span {100 * area:.1f}% of the image")
    return out


def timeline_scores(tl) -> tuple[list[NerfelScore], list[str]]:
    """(a ``NerfelScore`` per inverted Nerfel, the selection's warnings) of a
    ``viser_app.state.Timeline``: losses and code distances from the inversions'
    StageEnds, PSNR and colour from their last images (the best hypothesis), coverage
    from the refinement's last patch masks (the inversion's crop mask before it)."""
    from nerfels_viz.stages import INVERSION, REFINE

    scores: list[NerfelScore] = []
    raw = []
    last = len(tl) - 1
    views = tl.patches_at(last) if last >= 0 else {}
    inv_views = {}
    for s in tl.steps:  # the last inversion images of each Nerfel
        if s.stage == INVERSION and s.event.patches is not None and s.nerfel is not None:
            inv_views[int(s.nerfel)] = s.index
    for i in tl.inverted:
        res = tl.results.get(f"{INVERSION}/{i}", {})
        loss, code_l2 = res.get("loss_final"), res.get("nearest_l2")
        p_db = bright = obs_bright = cov = None
        if i in inv_views:
            e = tl.steps[inv_views[i]].event
            per = e.patch_losses
            h = int(np.nanargmin(per)) if per is not None and np.isfinite(per).any() else 0
            pi = e.patches
            m = pi.mask[h]
            p_db = psnr(pi.rendered[h], pi.observed[h], m)
            if m.any():
                bright = float(pi.rendered[h][m].mean())
                obs_bright = float(pi.observed[h][m].mean())
        v = views.get(i)
        if v is not None and v.stage == REFINE:  # what the refinement sees of it
            cov = float(np.mean(v.mask))
            bright, obs_bright = float(v.rendered.mean()), float(v.observed.mean())
        raw.append((i, loss, cov, code_l2, p_db, bright, obs_bright))
    losses = [r[1] for r in raw]
    for i, loss, cov, code_l2, p_db, bright, obs_bright in raw:
        scores.append(score_nerfel(i, loss, cov, code_l2, p_db, bright, obs_bright, losses))
    warnings: list[str] = []
    m, sel = getattr(tl, "matches", None), getattr(tl, "selection", None)
    if m is not None and sel is not None and len(sel.selected):
        idx = np.asarray(sel.selected, np.int64)
        if tl.inverted:  # the Nerfels kept (a crop without pixels carries none)
            idx = idx[[i for i in tl.inverted if i < len(idx)]]
        W = H = None
        start = tl.stage_starts.get(REFINE)
        size = None if start is None else start.info.get("image_size")
        if size:
            W, H = int(size[0]), int(size[1])
        else:  # the reference image size: 2 cx + 1 of a centred camera is the best guess left
            W, H = int(round(2 * m.K_query[0, 2] + 1)), int(round(2 * m.K_query[1, 2] + 1))
        warnings = selection_warnings(m.xy_ref[idx], m.points_ref[idx], W, H, tuple(sel.grid))
    return scores, warnings


def scores_markdown(scores: list[NerfelScore], warnings: list[str]) -> str:
    """A markdown table of the scores, the flags under it, then the warnings."""
    if not scores and not warnings:
        return "no Nerfels scored yet"
    rows = ["| Nerfel | loss | mask | code L2 | PSNR | flags |", "|---|---|---|---|---|---|"]

    def f(x, fmt):
        return "-" if x is None else fmt.format(x)

    for s in scores:
        rows.append(f"| {s.nerfel} | {f(s.loss, '{:.3g}')} | {f(None if s.coverage is None else 100 * s.coverage, '{:.0f}%')} "
                    f"| {f(s.code_l2, '{:.2f}')} | {f(s.psnr_db, '{:.1f} dB')} | {'; '.join(s.flags) or 'ok'} |")
    out = "\n".join(rows) if scores else ""
    if warnings:
        out += ("\n\n" if out else "") + "\n".join(f"- **selection:** {w}" for w in warnings)
    return out


def flags_line(scores: list[NerfelScore], warnings: list[str]) -> str | None:
    """One line for the verdict: the flagged Nerfels and the selection's warnings."""
    parts = [f"Nerfel {s.nerfel}: {s.flags[0]}" for s in scores if s.bad]
    parts += warnings
    return ("**flagged:** " + "; ".join(parts)) if parts else None


__all__ = ["NerfelScore", "FLAGS", "psnr", "score_nerfel", "coplanar_count", "selection_warnings",
           "timeline_scores", "scores_markdown", "flags_line"]
