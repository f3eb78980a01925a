"""Slow, obvious references of the mining package's fast paths, for the tests.

Each function here computes what its fast twin computes with python loops and shares
no code with it beyond the config type:

* :func:`associate_reference` of :func:`nerfels.mining.tracks.associate` (every pair of
  observations tested, links kept by explicit mutual-nearest rules, union-find,
  the same cleaning pass).

Use them in tests only (a few hundred observations: the loops are quadratic).
"""

from __future__ import annotations

import numpy as np

from nerfels.mining.tracks import AssociationConfig


def associate_reference(
    frame: np.ndarray, xy: np.ndarray, xyz: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
    config: AssociationConfig = AssociationConfig(),
) -> list[set[int]]:
    """Slow, obvious version of :func:`~nerfels.mining.tracks.associate` (O(O^2) loops,
    explicit union-find).

    Returns the tracks as sets of observation indices, for tests.
    """
    O = len(frame)
    K = np.broadcast_to(np.asarray(K, dtype=np.float64), (len(T_world_cam), 3, 3))
    T_cw = [np.linalg.inv(T) for T in T_world_cam]

    def reproj_ok(src: int, dst: int) -> bool:
        p = T_cw[frame[dst]][:3, :3] @ xyz[src] + T_cw[frame[dst]][:3, 3]
        if p[2] <= 0:
            return False
        k = K[frame[dst]]
        uv = np.array([k[0, 0] * p[0] / p[2] + k[0, 2], k[1, 1] * p[1] / p[2] + k[1, 2]])
        return bool(np.linalg.norm(uv - xy[dst]) <= config.max_reproj_px)

    links = {}
    for p in range(O):
        for q in range(O):
            if p != q and frame[p] != frame[q] and np.linalg.norm(xyz[p] - xyz[q]) <= config.merge_radius \
                    and reproj_ok(p, q) and reproj_ok(q, p):
                links[p, q] = float(np.linalg.norm(xyz[p] - xyz[q]))

    def is_best(p: int, q: int) -> bool:
        rivals = [(d, s) for (pp, s), d in links.items() if pp == p and frame[s] == frame[q]]
        return min(rivals) == (links[p, q], q)

    parent = list(range(O))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for (p, q) in links:
        if p < q and is_best(p, q) and is_best(q, p):
            parent[find(p)] = find(q)
    groups: dict[int, list[int]] = {}
    for p in range(O):
        groups.setdefault(find(p), []).append(p)
    tracks = []
    for members in groups.values():
        mean = xyz[members].mean(0)
        d = {p: float(np.linalg.norm(xyz[p] - mean)) for p in members}
        close = [p for p in members if d[p] <= config.merge_radius]
        tracks += [{p} for p in members if d[p] > config.merge_radius]
        by_frame: dict[int, list[int]] = {}
        for p in close:
            by_frame.setdefault(int(frame[p]), []).append(p)
        kept = set()
        for ps in by_frame.values():
            ps.sort(key=lambda p: (d[p], p))
            kept.add(ps[0])
            tracks += [{p} for p in ps[1:]]
        if kept:
            tracks.append(kept)
    return tracks


__all__ = ["associate_reference"]
