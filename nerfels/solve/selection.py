"""Choose the few keypoints that carry a photometric patch (paper, "Hyperparameters").

The paper limits the Nerfels per reference image to 6 and picks them as ORB-SLAM
spreads its keypoints: an ``8 x 6`` grid (columns x rows) over the reference image,
the highest-scoring usable keypoint in each cell, then the best ``n_select`` of those
cell winners by score.  Usable means a PnP inlier with valid depth.

Cells: keypoint ``(u, v)`` (pixel centres at integers, the image spanning
``[-0.5, W - 0.5]``) falls in column ``floor((u + 0.5) * cols / W)`` and row
``floor((v + 0.5) * rows / H)``, clipped into the grid.  Ties (equal scores) go to the
lower keypoint index, in the cells and in the final ranking, so the selection is a
pure function of its inputs.

``strategy="coverage"`` (issue 20; :func:`coverage_centres`) places the patch centres
without the keypoints: at strong, well-spread image-gradient locations of the reference
whose window has valid reference depth.  Per candidate centre ``(u, v)`` (an integer
pixel whose ``window x window`` window, offsets ``-window // 2 .. window - 1 - window // 2``,
lies inside the image), the score is the sum of ``|grad I|^2`` (central differences of
the grey image, ``np.gradient``) over the window's *depth-valid* pixels: depth finite and
at least ``depth_min``, and no 4-neighbour whose depth differs by more than
``depth_edge`` of it (no occlusion boundary, the ``direct`` method's rule).  A candidate
counts only when its own pixel is depth-valid (and deeper than the caller's
``min_depth``), at least ``min_valid`` of its window is, the window's mean squared
gradient over those pixels is at least ``min_gradient^2`` (no patch on a flat wall),
and every valid depth of the window lies within ``depth_range`` (relative) of the
centre's (the window does not straddle a depth step: one surface).  The strongest candidate of
each ``c x c`` cell (``c = max(1, floor(spacing / 2))``) is kept, and those go greedily,
strongest first, into the selection while each stays at least ``spacing`` pixels
(Euclidean) from every centre already chosen, until ``n_select`` (``spacing``:
``min_spacing``, or ``0.5 sqrt(A / n_select)`` when that is 0, ``A`` the pixels where a
centre may go: the whole ``W H`` image, or the caller's ``allowed`` mask, e.g. the part
of the reference that the start pose puts inside the query image).  Ties go to the lower
flat pixel index, so the selection is a pure function of the image and the depth.
That the reprojection term's keypoints already constrain is not considered: the patches
carry the photometric information where it is, spread over the image (docs/results.md
§3.13, §3.17).

:func:`nerfels.solve.reference.select_keypoints_reference` is the loop that
:func:`select_keypoints` must equal, :func:`~nerfels.solve.reference.coverage_centres_reference`
the one :func:`coverage_centres` must.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nerfels._config import check_fields, setting
from nerfels.errors import ConfigError

STRATEGIES = ("keypoints", "coverage")
_FINITE = "a finite number"


@dataclass(frozen=True)
class SelectionConfig:
    """Which matches of a pair become patches (``select_keypoints``, ``coverage_centres``); the mining's choice of
    Nerfels is another, ``nerfels.mining.tracks.TrackSelectionConfig``.

    Attributes:
        n_select: patches kept per reference image (paper: 6).
        grid: ``(columns, rows)`` of the grid over the reference image (paper: 8 x 6).
        drop_matches: indices of matches never selected (the viewer's "drop this Nerfel
            and re-run": the next best keypoint of its cell, if any, takes its place);
            default none.
        strategy: ``"keypoints"`` (the paper: PnP inliers on the grid) or ``"coverage"``
            (module docstring: gradient over the image, spread, depth-valid; ``grid``
            and ``drop_matches`` unused).
        min_spacing: coverage: the least distance between two centres in pixels (0: the
            automatic ``0.5 sqrt(W H / n_select)``).
        window: coverage: side of the scored window in pixels (the patch's footprint).
        min_valid: coverage: least fraction of the window with valid depth.
        depth_min: coverage: depths below this (metres) are invalid.
        depth_edge: coverage: relative depth step to a 4-neighbour that marks an occlusion boundary.
        min_gradient: coverage: least root-mean-square grey gradient over the window's
            valid pixels (grey levels in [0, 1] per pixel).
        depth_range: coverage: the window's valid depths lie within this fraction of the centre's.
    """

    n_select: int = setting(6, integer=True, ge=1)
    grid: tuple[int, int] = (8, 6)
    drop_matches: tuple[int, ...] = ()
    strategy: str = setting("keypoints", choices=STRATEGIES)
    min_spacing: float = setting(0.0, ge=0.0, le=np.inf, noun=_FINITE)
    window: int = setting(16, integer=True, ge=1, unit="(pixels)")
    min_valid: float = setting(0.8, ge=0.0, le=1.0, noun=_FINITE)
    depth_min: float = setting(0.1, ge=0.0, le=np.inf, noun=_FINITE)
    depth_edge: float = setting(0.05, gt=0.0, le=np.inf, text=f"{_FINITE} in [0.0, inf] and > 0")
    min_gradient: float = setting(0.02, ge=0.0, le=np.inf, noun=_FINITE)
    depth_range: float = setting(0.1, ge=0.0, le=np.inf, noun=_FINITE)

    def __post_init__(self) -> None:
        check_fields(self)  # NaN and infinity first, then the fields' bounds
        g = tuple(self.grid)
        if len(g) != 2 or not all(isinstance(x, (int, np.integer)) and x >= 1 for x in g):
            raise ConfigError(f"SelectionConfig.grid must be (columns, rows) of integers >= 1, got {self.grid!r}")
        object.__setattr__(self, "grid", (int(g[0]), int(g[1])))
        d = tuple(self.drop_matches)
        if not all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) and x >= 0 for x in d):
            raise ConfigError(f"SelectionConfig.drop_matches must be match indices >= 0, got {self.drop_matches!r}")
        object.__setattr__(self, "drop_matches", tuple(sorted({int(x) for x in d})))
        for name in ("min_spacing", "min_valid", "depth_min", "depth_edge", "min_gradient", "depth_range"):
            object.__setattr__(self, name, float(getattr(self, name)))

    def spacing(self, area: float) -> float:
        """The coverage strategy's least distance between centres (pixels), for an image
        part of ``area`` pixels where centres may go."""
        return self.min_spacing if self.min_spacing > 0 else 0.5 * float(np.sqrt(area / self.n_select))

    def usable_of(self, usable: np.ndarray) -> np.ndarray:  # [M] bool -> [M] bool
        """``usable`` without the dropped matches (``drop_matches``; indices past ``M`` drop nothing)."""
        out = np.asarray(usable, bool).copy()
        idx = [i for i in self.drop_matches if i < len(out)]
        out[idx] = False
        return out


def grid_cells(xy: np.ndarray,  # [M, 2]
               width: int, height: int, grid: tuple[int, int]) -> np.ndarray:
    """Flat cell index ``row * cols + col`` ``[M]`` int64 of each keypoint."""
    cols, rows = grid
    col = np.clip(np.floor((xy[:, 0] + 0.5) * cols / width), 0, cols - 1).astype(np.int64)
    row = np.clip(np.floor((xy[:, 1] + 0.5) * rows / height), 0, rows - 1).astype(np.int64)
    return row * cols + col


def select_keypoints(
    xy: np.ndarray,  # [M, 2] reference keypoints (u, v)
    scores: np.ndarray,  # [M] higher is better
    usable: np.ndarray,  # [M] bool: PnP inlier with valid depth
    width: int,
    height: int,
    config: SelectionConfig = SelectionConfig(),
) -> np.ndarray:
    """Indices ``[K]`` (``K <= n_select``) into the keypoints, best score first.

    At most one keypoint per grid cell; fewer than ``n_select`` when fewer cells hold
    a usable keypoint.  Non-finite scores or positions make a keypoint unusable.
    """
    xy = np.asarray(xy, dtype=np.float64)
    scores = np.asarray(scores, dtype=np.float64)
    usable = np.asarray(usable, dtype=bool)
    M = len(xy)
    if xy.shape != (M, 2) or scores.shape != (M,) or usable.shape != (M,):
        raise ValueError(
            f"select_keypoints: need xy [M, 2], scores [M], usable [M]; got {xy.shape}, {scores.shape}, {usable.shape}"
        )
    ok = usable & np.isfinite(scores) & np.isfinite(xy).all(-1)
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return np.zeros(0, np.int64)
    cells = grid_cells(xy[idx], width, height, config.grid)
    # One stable sort by (cell, -score, index): the first row of each cell is its winner.
    order = np.lexsort((idx, -scores[idx], cells))
    first = np.ones(len(order), bool)
    first[1:] = cells[order][1:] != cells[order][:-1]
    winners = idx[order[first]]
    ranked = winners[np.lexsort((winners, -scores[winners]))]
    return ranked[: config.n_select].astype(np.int64)


def grey_image(rgb: np.ndarray) -> np.ndarray:  # [H, W, 3] uint8 or float in [0, 1] -> [H, W] float64 in [0, 1]
    """ITU-R 601 luma (the ``direct`` method's grey image)."""
    rgb = np.asarray(rgb)
    x = rgb.astype(np.float64) / (255.0 if rgb.dtype == np.uint8 else 1.0)
    return x @ np.array([0.299, 0.587, 0.114])


def depth_valid(depth: np.ndarray, depth_min: float, depth_edge: float) -> np.ndarray:  # [H, W] bool
    """Depth finite, at least ``depth_min`` (and > 0), and no 4-neighbour whose depth differs
    by more than ``depth_edge`` of it (a missing neighbour inside the image is an edge; the
    image border is not)."""
    d = np.asarray(depth, np.float64)
    ok = np.isfinite(d) & (d >= max(depth_min, 1e-9))
    dz = np.where(ok, d, np.nan)
    pad = np.pad(dz, 1, mode="edge")
    with np.errstate(invalid="ignore"):
        for nb in (pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]):
            ok &= np.abs(nb - dz) <= depth_edge * dz  # NaN neighbour: False
    return ok


def _box_sum(x: np.ndarray, window: int) -> np.ndarray:  # [H, W] -> [H, W]: the window around each pixel
    """Sum of ``x`` over the ``window x window`` window at each pixel (offsets
    ``-window // 2 .. window - 1 - window // 2``); windows reaching past the border get NaN."""
    H, W = x.shape
    a = window // 2
    ii = np.zeros((H + 1, W + 1))
    ii[1:, 1:] = np.cumsum(np.cumsum(x, 0), 1)
    out = np.full((H, W), np.nan)
    if window > H or window > W:
        return out
    s = ii[window:, window:] - ii[:-window, window:] - ii[window:, :-window] + ii[:-window, :-window]
    out[a:a + H - window + 1, a:a + W - window + 1] = s
    return out


def coverage_scores(grey: np.ndarray,  # [H, W] float
                    depth: np.ndarray,  # [H, W] metres
                    config: SelectionConfig = SelectionConfig(),
                    min_depth: float = 0.0,
                    allowed: np.ndarray | None = None) -> np.ndarray:  # [H, W]: -inf where no centre may go
    """Each candidate centre's score (module docstring): the window's summed squared
    gradient over depth-valid pixels; ``-inf`` where the centre is not a candidate (or
    ``allowed [H, W]`` is False)."""
    grey = np.asarray(grey, np.float64)
    depth = np.asarray(depth, np.float64)
    if grey.ndim != 2 or depth.shape != grey.shape:
        raise ValueError(f"coverage_scores: need grey [H, W] and depth [H, W], got {grey.shape} and {depth.shape}")
    valid = depth_valid(depth, config.depth_min, config.depth_edge)
    gy, gx = np.gradient(grey)
    energy = np.where(valid, gx * gx + gy * gy, 0.0)
    w = config.window
    score = _box_sum(energy, w)
    count = _box_sum(valid.astype(np.float64), w)
    from scipy.ndimage import maximum_filter, minimum_filter

    hi = maximum_filter(np.where(valid, depth, -np.inf), size=w, mode="constant", cval=-np.inf)
    lo = minimum_filter(np.where(valid, depth, np.inf), size=w, mode="constant", cval=np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = valid & np.isfinite(score) & (count >= config.min_valid * w * w - 1e-9) & np.isfinite(grey)
        ok &= np.where(np.isfinite(depth), depth, -np.inf) > min_depth
        ok &= score >= config.min_gradient ** 2 * count * (1 - 1e-12)
        ok &= (hi <= depth * (1 + config.depth_range)) & (lo >= depth * (1 - config.depth_range))
    if allowed is not None:
        ok &= np.asarray(allowed, bool)
    return np.where(ok, score, -np.inf)


def coverage_centres(grey: np.ndarray,  # [H, W] float (``grey_image`` of the reference)
                     depth: np.ndarray,  # [H, W] metres, 0 invalid
                     config: SelectionConfig = SelectionConfig(strategy="coverage"),
                     min_depth: float = 0.0,
                     allowed: np.ndarray | None = None) -> np.ndarray:  # [K, 2] int64 (u, v), K <= n_select
    """Patch centres of the coverage strategy (module docstring), strongest first;
    ``allowed [H, W]`` bool: where centres may go (default everywhere)."""
    score = coverage_scores(grey, depth, config, min_depth, allowed)
    H, W = score.shape
    spacing = config.spacing(H * W if allowed is None else max(int(np.count_nonzero(allowed)), 1))
    flat = score.reshape(-1)
    cand = np.flatnonzero(np.isfinite(flat))
    if len(cand) == 0:
        return np.zeros((0, 2), np.int64)
    v, u = np.divmod(cand, W)
    c = max(1, int(np.floor(spacing / 2)))
    cell = (v // c) * (W // c + 1) + u // c
    order = np.lexsort((cand, -flat[cand], cell))  # per cell: the strongest, then the lowest index
    first = np.ones(len(order), bool)
    first[1:] = cell[order][1:] != cell[order][:-1]
    winners = cand[order[first]]
    winners = winners[np.lexsort((winners, -flat[winners]))]
    wv, wu = np.divmod(winners, W)
    xy = np.stack([wu, wv], -1).astype(np.float64)
    chosen: list[int] = []
    for i in range(len(winners)):
        if chosen:
            d2 = ((xy[chosen] - xy[i]) ** 2).sum(-1)
            if d2.min() < spacing * spacing:
                continue
        chosen.append(i)
        if len(chosen) == config.n_select:
            break
    return np.stack([wu[chosen], wv[chosen]], -1).astype(np.int64).reshape(-1, 2)
