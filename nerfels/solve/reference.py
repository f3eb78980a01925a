"""Slow, obvious references of the solve package's fast paths, for the tests.

Each function here computes what its fast twin computes with python loops and shares
no code with it beyond the config type:

* :func:`select_keypoints_reference` of :func:`nerfels.solve.selection.select_keypoints`
  (the grid cell of each keypoint, the best per cell, the best ``n_select`` of those);
* :func:`coverage_centres_reference` of :func:`nerfels.solve.selection.coverage_centres`
  (each window summed pixel by pixel, the cell winners in a dict, the greedy spacing loop).

(``nerfels.solve.splat.splat_reference`` stays beside ``splat``: it is the dense path
that ``splat`` itself takes when a patch has no more points than neighbours, not a
test-only twin.)

Use them in tests only.
"""

from __future__ import annotations

import numpy as np

from nerfels.solve.selection import SelectionConfig


def select_keypoints_reference(xy, scores, usable, width, height, config=SelectionConfig()) -> np.ndarray:
    """Slow loop version of :func:`~nerfels.solve.selection.select_keypoints`: one keypoint
    at a time into a dict of cell winners, then a sort."""
    cols, rows = config.grid
    best: dict[tuple[int, int], int] = {}
    for i, ((u, v), s, ok) in enumerate(zip(np.asarray(xy, float), np.asarray(scores, float), usable)):
        if not (ok and np.isfinite(s) and np.isfinite(u) and np.isfinite(v)):
            continue
        c = (min(max(int(np.floor((u + 0.5) * cols / width)), 0), cols - 1),
             min(max(int(np.floor((v + 0.5) * rows / height)), 0), rows - 1))
        if c not in best or s > scores[best[c]]:  # strict: the earlier index keeps a tie
            best[c] = i
    ranked = sorted(best.values(), key=lambda i: (-float(scores[i]), i))
    return np.array(ranked[: config.n_select], np.int64)


def coverage_centres_reference(grey, depth, config, min_depth=0.0, allowed=None) -> np.ndarray:
    """Slow loop version of :func:`~nerfels.solve.selection.coverage_centres`."""
    grey = np.asarray(grey, float)
    depth = np.asarray(depth, float)
    H, W = grey.shape

    def valid(v, u):
        d = depth[v, u]
        if not (np.isfinite(d) and d >= max(config.depth_min, 1e-9)):
            return False
        for dv, du in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            vv, uu = v + dv, u + du
            if 0 <= vv < H and 0 <= uu < W:
                n = depth[vv, uu]
                if not (np.isfinite(n) and n >= max(config.depth_min, 1e-9) and abs(n - d) <= config.depth_edge * d):
                    return False
        return True

    ok = np.array([[valid(v, u) for u in range(W)] for v in range(H)])
    gy, gx = np.gradient(grey)
    w, a = config.window, config.window // 2
    best: dict[tuple[int, int], tuple[float, int]] = {}
    spacing = config.spacing(H * W if allowed is None else max(int(np.sum(allowed)), 1))
    c = max(1, int(np.floor(spacing / 2)))
    for v in range(H):
        for u in range(W):
            if allowed is not None and not allowed[v, u]:
                continue
            if not ok[v, u] or not depth[v, u] > min_depth or v - a < 0 or u - a < 0 or v - a + w > H or u - a + w > W:
                continue
            s, n, flat = 0.0, 0, True
            for vv in range(v - a, v - a + w):
                for uu in range(u - a, u - a + w):
                    if ok[vv, uu]:
                        s += gx[vv, uu] ** 2 + gy[vv, uu] ** 2
                        n += 1
                        flat &= abs(depth[vv, uu] - depth[v, u]) <= config.depth_range * depth[v, u]
            if n < config.min_valid * w * w - 1e-9 or s < config.min_gradient ** 2 * n * (1 - 1e-12) or not flat:
                continue
            key, idx = (v // c, u // c), v * W + u
            if key not in best or s > best[key][0]:  # strict: the lower index keeps a tie
                best[key] = (s, idx)
    ranked = sorted(best.values(), key=lambda t: (-t[0], t[1]))
    out: list[tuple[int, int]] = []
    for _, idx in ranked:
        v, u = divmod(idx, W)
        if all((u - pu) ** 2 + (v - pv) ** 2 >= spacing ** 2 for pu, pv in out):
            out.append((u, v))
        if len(out) == config.n_select:
            break
    return np.array(out, np.int64).reshape(-1, 2)


__all__ = ["select_keypoints_reference", "coverage_centres_reference"]
