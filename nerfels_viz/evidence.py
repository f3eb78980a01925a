"""The evidence a pose rests on, drawn on the pair's images (pure numpy, no viewer).

``evidence_image`` stacks the reference image (top) over the query image (bottom),
both scaled to one width, and draws the layers asked for (``Layers``):

- ``keypoints``: every detected keypoint, a grey dot;
- ``matches``: each tentative match, a thin line from its reference keypoint to its
  query keypoint (``COLOURS["match"]``);
- ``inliers`` / ``outliers``: the matches PnP kept (green) and rejected (red: a lifted
  depth but outside RANSAC's threshold), a dot at both ends; matches without a lifted
  depth (PnP never saw them) are ``no_depth`` (grey-blue), drawn with the outliers;
- ``grid``: the selection grid over the reference image (``nerfels.solve.selection``:
  column ``floor((u + 0.5) cols / W)``, so the borders sit at ``u = c W / cols - 0.5``);
- ``chosen``: the selected keypoints (the Nerfels / patches; the coverage strategy's centres, which are no matches, too), a yellow ring with its index;
- ``residuals``: for every inlier, a line in the inlier colour from its observed query
  keypoint to where its lifted reference point projects at the step's pose
  (``inlier_residuals``), its length multiplied by ``residual_gain``, and the projected
  end marked white.

Pixels follow docs/conventions.md: pixel centres at integers, so scaling by ``s`` maps
``u -> s (u + 0.5) - 0.5``.  The rerun recordings draw the same layers as entities
(``nerfels_viz.rerun_sink``), the viser app through this function (its "Images" tab).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

COLOURS = {"keypoint": (170, 170, 170), "match": (0, 200, 230), "inlier": (40, 220, 60),
           "outlier": (235, 40, 40), "no_depth": (120, 140, 200), "grid": (255, 255, 255),
           "chosen": (255, 210, 0), "projected": (255, 255, 255)}
"""RGB of each layer's marks."""

GAP = 4  # white rows between the two images


@dataclass(frozen=True)
class Layers:
    """Which layers ``evidence_image`` draws (module docstring)."""

    keypoints: bool = False
    matches: bool = False
    inliers: bool = True
    outliers: bool = True
    grid: bool = True
    chosen: bool = True
    residuals: bool = True

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]


def inlier_residuals(xy_query: np.ndarray,  # [M, 2]
                     points_ref: np.ndarray,  # [M, 3] (NaN where no depth)
                     inliers: np.ndarray,  # [M] bool
                     K_query: np.ndarray,  # [3, 3]
                     T_query_ref: np.ndarray,  # [4, 4]
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(``[N]`` match indices, ``[N, 2]`` projected query pixels, ``[N]`` pixel distance)
    of the inliers whose lifted point lies in front of the query camera at ``T_query_ref``."""
    idx = np.flatnonzero(np.asarray(inliers, bool))
    T = np.asarray(T_query_ref, np.float64)
    if not np.isfinite(T).all() or len(idx) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0)
    X = np.asarray(points_ref, np.float64)[idx]
    Xq = X @ T[:3, :3].T + T[:3, 3]
    front = np.isfinite(Xq).all(-1) & (Xq[:, 2] > 1e-9)
    idx, Xq = idx[front], Xq[front]
    p = Xq @ np.asarray(K_query, np.float64).T
    proj = p[:, :2] / p[:, 2:]
    return idx, proj, np.linalg.norm(proj - np.asarray(xy_query, np.float64)[idx], axis=-1)


_RESIZED: dict = {}  # (id, width) -> (the source array, its resampled copy, scale): the last few


def _resize(img: np.ndarray, width: int) -> tuple[np.ndarray, float]:
    """``img`` resampled (nearest pixel centre) to ``width`` columns, and the scale; a
    copy of the last few results (a pair's frames are redrawn at every step)."""
    hit = _RESIZED.get((id(img), width))
    if hit is not None and hit[0] is img:
        return hit[1].copy(), hit[2]
    out, s = _resize_now(img, width)
    if len(_RESIZED) >= 4:
        _RESIZED.pop(next(iter(_RESIZED)))
    _RESIZED[(id(img), width)] = (img, out, s)
    return out.copy(), s


def _resize_now(img: np.ndarray, width: int) -> tuple[np.ndarray, float]:
    H, W = img.shape[:2]
    s = width / W
    h = max(1, int(round(H * s)))
    rows = np.clip(np.floor((np.arange(h) + 0.5) / s).astype(np.int64), 0, H - 1)
    cols = np.clip(np.floor((np.arange(width) + 0.5) / s).astype(np.int64), 0, W - 1)
    out = np.asarray(img)[rows][:, cols]
    if out.dtype != np.uint8:
        out = (np.clip(out, 0.0, 1.0) * 255 + 0.5).astype(np.uint8)
    if out.ndim == 2:
        out = np.repeat(out[..., None], 3, -1)
    return np.ascontiguousarray(out[..., :3]), s


class _Canvas:
    """An RGB image with a region per source image (its scale and row offset)."""

    def __init__(self, img: np.ndarray):
        self.img = img

    def _put(self, x: np.ndarray, y: np.ndarray, colour, box) -> None:
        x, y = np.round(x).astype(np.int64), np.round(y).astype(np.int64)
        r0, r1, c0, c1 = box
        ok = (x >= c0) & (x < c1) & (y >= r0) & (y < r1)
        self.img[y[ok], x[ok]] = colour

    def lines(self, p0, p1, colour, box) -> None:
        """Segments ``p0[i] -> p1[i]`` (``[n, 2]`` each), all in one colour, one write."""
        p0, p1 = np.asarray(p0, np.float64).reshape(-1, 2), np.asarray(p1, np.float64).reshape(-1, 2)
        ok = np.isfinite(p0).all(-1) & np.isfinite(p1).all(-1)
        p0, p1 = p0[ok], p1[ok]
        if not len(p0):
            return
        n = int(np.ceil(np.abs(p1 - p0).max())) + 2  # samples per segment: at least one per pixel of the longest
        t = np.linspace(0.0, 1.0, n)[None, :, None]
        pts = (p0[:, None] + t * (p1 - p0)[:, None]).reshape(-1, 2)
        self._put(pts[:, 0], pts[:, 1], colour, box)

    def line(self, p0, p1, colour, box) -> None:
        self.lines([p0], [p1], colour, box)

    def dots(self, p, radius: int, colour, box) -> None:
        """Filled discs of ``radius`` px at ``p`` (``[n, 2]``), one write."""
        p = np.asarray(p, np.float64).reshape(-1, 2)
        p = p[np.isfinite(p).all(-1)]
        if not len(p):
            return
        d = np.arange(-radius, radius + 1)
        dx, dy = np.meshgrid(d, d)
        keep = dx ** 2 + dy ** 2 <= radius ** 2 + radius
        off = np.stack([dx[keep], dy[keep]], -1)  # [k, 2]
        pts = (p[:, None] + off[None]).reshape(-1, 2)
        self._put(pts[:, 0], pts[:, 1], colour, box)

    def dot(self, p, radius: int, colour, box) -> None:
        self.dots([p], radius, colour, box)

    def ring(self, p, radius: float, colour, box) -> None:
        if not np.isfinite(p).all():
            return
        a = np.linspace(0, 2 * np.pi, int(8 * radius) + 8)
        for r in (radius, radius + 1):
            self._put(p[0] + r * np.cos(a), p[1] + r * np.sin(a), colour, box)


def evidence_image(ref_rgb: np.ndarray,  # [H_r, W_r, 3] uint8 (or float in [0, 1])
                   query_rgb: np.ndarray,  # [H_q, W_q, 3]
                   xy_ref: np.ndarray,  # [M, 2] the matches' reference pixels
                   xy_query: np.ndarray,  # [M, 2] their query pixels
                   inliers: np.ndarray,  # [M] bool
                   valid: np.ndarray | None = None,  # [M] bool lifted depth (None: all)
                   kp_ref: np.ndarray | None = None,  # [N_r, 2] every detected keypoint
                   kp_query: np.ndarray | None = None,  # [N_q, 2]
                   selected: np.ndarray | None = None,  # [K] indices into the matches
                   centres: np.ndarray | None = None,  # [C, 2] chosen reference pixels that are no match (coverage)
                   grid: tuple[int, int] | None = None,  # (columns, rows)
                   residuals: tuple[np.ndarray, np.ndarray] | None = None,  # ([N] match indices, [N, 2] projected)
                   layers: Layers = Layers(),
                   width: int = 360,
                   residual_gain: float = 1.0) -> np.ndarray:
    """``[H, width, 3]`` uint8: the reference over the query with the layers drawn
    (module docstring).  ``residuals`` comes from ``inlier_residuals`` at the step's pose."""
    xy_ref, xy_query = np.asarray(xy_ref, np.float64).reshape(-1, 2), np.asarray(xy_query, np.float64).reshape(-1, 2)
    M = len(xy_ref)
    inliers = np.asarray(inliers, bool)
    valid = np.ones(M, bool) if valid is None else np.asarray(valid, bool)
    if xy_query.shape != (M, 2) or inliers.shape != (M,) or valid.shape != (M,):
        raise ValueError(f"evidence_image: need xy_ref [M, 2], xy_query [M, 2], inliers [M], valid [M]; got "
                         f"{xy_ref.shape}, {xy_query.shape}, {inliers.shape}, {valid.shape}")
    top, s_r = _resize(ref_rgb, width)
    bottom, s_q = _resize(query_rgb, width)
    h_r, h_q = top.shape[0], bottom.shape[0]
    img = np.full((h_r + GAP + h_q, width, 3), 255, np.uint8)
    img[:h_r], img[h_r + GAP:] = top, bottom
    cv = _Canvas(img)
    box_r, box_q, box_all = (0, h_r, 0, width), (h_r + GAP, h_r + GAP + h_q, 0, width), (0, img.shape[0], 0, width)

    def to_r(xy):  # source pixels -> canvas (x, y)
        return s_r * (np.asarray(xy, np.float64) + 0.5) - 0.5

    def to_q(xy):
        out = s_q * (np.asarray(xy, np.float64) + 0.5) - 0.5
        return out + np.array([0.0, h_r + GAP])

    if layers.grid and grid is not None:
        cols, rows = grid
        W_r, H_r = ref_rgb.shape[1], ref_rgb.shape[0]
        for c in range(1, cols):
            x = to_r([c * W_r / cols - 0.5, 0])[0]
            cv.line((x, 0), (x, h_r - 1), COLOURS["grid"], box_r)
        for r in range(1, rows):
            y = to_r([0, r * H_r / rows - 0.5])[1]
            cv.line((0, y), (width - 1, y), COLOURS["grid"], box_r)
    if layers.keypoints:
        for xy, to, box in ((kp_ref, to_r, box_r), (kp_query, to_q, box_q)):
            if xy is not None and len(xy):
                p = to(np.asarray(xy, np.float64).reshape(-1, 2))
                cv._put(p[:, 0], p[:, 1], COLOURS["keypoint"], box)
    pr, pq = to_r(xy_ref), to_q(xy_query)
    if layers.matches:
        cv.lines(pr, pq, COLOURS["match"], box_all)
    if layers.outliers:
        for which, c in ((~inliers & valid, COLOURS["outlier"]), (~inliers & ~valid, COLOURS["no_depth"])):
            cv.dots(pr[which], 1, c, box_r)
            cv.dots(pq[which], 1, c, box_q)
    if layers.inliers:
        cv.dots(pr[inliers], 1, COLOURS["inlier"], box_r)
        cv.dots(pq[inliers], 1, COLOURS["inlier"], box_q)
    if layers.residuals and residuals is not None:
        idx = np.asarray(residuals[0], np.int64)
        proj = np.asarray(residuals[1], np.float64).reshape(-1, 2)
        if len(idx):
            end = xy_query[idx] + residual_gain * (proj - xy_query[idx])
            cv.lines(to_q(xy_query[idx]), to_q(end), COLOURS["inlier"], box_q)
            e = to_q(end)
            cv._put(e[:, 0], e[:, 1], COLOURS["projected"], box_q)
    if layers.chosen and selected is not None:
        for i in np.asarray(selected, np.int64):
            if 0 <= i < M:
                cv.ring(pr[i], 5.0, COLOURS["chosen"], box_r)
    if layers.chosen and centres is not None:
        for c in to_r(np.asarray(centres, np.float64).reshape(-1, 2)):
            cv.ring(c, 5.0, COLOURS["chosen"], box_r)
    return img


LEGEND = ("reference (top) over query (bottom): inliers green, outliers red (no depth: grey-blue), "
          "matches cyan, keypoints grey, selection grid white, chosen Nerfels yellow rings, "
          "residuals green lines from the observed to the projected keypoint (white end)")


__all__ = ["evidence_image", "inlier_residuals", "Layers", "COLOURS", "LEGEND", "GAP"]
