"""The part of the photometric shift the patches share (issue 20; docs/results.md §3.32).

At a pose (the truth) every patch ``p`` of the photometric term has a gradient ``g_p``
and a Gauss-Newton Hessian ``H_p`` (``nerfels.solve.information``); its own shift is
``d_p = -H_p^+ g_p`` and the term's ``d = -(sum H_p)^+ sum g_p``.  Write each patch's pull
as one shift ``c`` common to all patches plus a patch-specific part:
``d_p = c + e_p``.

- ``c``: the single 6-dof shift that best explains all per-patch pulls, ``argmin sum_p
  (d_p - c)^T H_p (d_p - c) = (sum H_p)^+ sum H_p d_p`` (equal to ``d`` whenever each
  ``g_p`` lies in the range of its ``H_p``, as Gauss-Newton gradients do);
  ``explained``: ``1 - sum_p (d_p - c)^T H_p (d_p - c) / sum_p d_p^T H_p d_p``, the share
  of the patches' pull energy it explains.
- Whether ``d`` *is* common or just noise that happens not to average out needs the
  patch-specific parts' spread.  Two estimates of the specific part's contribution to
  ``d``: the clustered sandwich ``S = H^+ (P / (P-1)) sum_p u_p u_p^T H^+``, ``u_p = H_p (c
  - d_p)``, ``H = sum H_p`` (so ``E|d|^2 = |c|^2 + tr S`` and the common share is ``1 - tr
  S / |d|^2``); and split halves: over random halves ``A``, ``B`` of the patches, ``d_A .
  d_B`` is an unbiased estimate of ``|c|^2`` when the halves' specific parts are
  independent (no model of their size is needed), so ``mean(d_A . d_B) / |d|^2`` is the
  common share (it can fall below 0 or above 1 by chance, and one pair's ratio is
heavy-tailed: pool ``d_A . d_B`` and ``|d|^2`` over pairs before dividing).

Shares are in a metric given as linear maps ``parts`` of the twist (e.g. the rotation in
degrees and the translation ``dt = -[t]_x omega + v`` in cm, reported separately).

Tests: tests/solve/test_shared_shift.py (linear Gaussian patches with a planted common
offset: ``c`` and the shares recovered; no offset: share about 0; no noise: share 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _pinv(A: np.ndarray) -> np.ndarray:
    A = 0.5 * (A + A.T)
    w, V = np.linalg.eigh(A)
    keep = w > max(w.max(), 0.0) * 1e-10
    return (V[:, keep] / w[keep]) @ V[:, keep].T


@dataclass(frozen=True)
class SharedShift:
    """One pair's decomposition (module docstring).

    Attributes:
        shift: ``[6]`` the term's shift ``d``; common: ``[6]`` ``c``.
        explained: share of the per-patch pull energy explained by ``c``.
        n_patches: patches used (finite, non-zero Hessian).
        parts: per part: ``norm2`` (``|d|^2`` in the part's metric), ``specific_var`` (``tr S``),
            ``share_sandwich`` (``1 - tr S / |d|^2``), ``share_split`` (``mean d_A . d_B /
            |d|^2``) and ``common_norm2_split`` (``mean d_A . d_B``).
    """

    shift: np.ndarray
    common: np.ndarray
    explained: float
    n_patches: int
    parts: dict

    def to_dict(self) -> dict:
        return {"shift": self.shift.tolist(), "common": self.common.tolist(), "explained": self.explained,
                "n_patches": self.n_patches, "parts": self.parts}


def shared_shift(gradients: np.ndarray, hessians: np.ndarray,  # [P, 6], [P, 6, 6]
                 parts: dict[str, np.ndarray] | None = None,  # name -> [k, 6] linear map of the twist
                 draws: int = 200, seed: int = 0) -> SharedShift:
    """The common and patch-specific parts of the photometric shift (module docstring)."""
    g = np.asarray(gradients, np.float64)
    H = np.asarray(hessians, np.float64)
    ok = np.isfinite(g).all(1) & np.isfinite(H).all((1, 2)) & (np.abs(H).sum((1, 2)) > 0)
    g, H = g[ok], H[ok]
    P = len(g)
    if P < 2:
        raise ValueError(f"shared_shift: needs at least 2 patches with finite, non-zero Hessians, got {P}")
    parts = {"all": np.eye(6)} if parts is None else parts
    Hs = H.sum(0)
    Hs_plus = _pinv(Hs)
    d = -Hs_plus @ g.sum(0)
    d_p = np.stack([-_pinv(h) @ gp for h, gp in zip(H, g)])
    c = Hs_plus @ np.einsum("pij,pj->i", H, d_p)
    res = np.einsum("pi,pij,pj->", d_p - c, H, d_p - c)
    tot = np.einsum("pi,pij,pj->", d_p, H, d_p)
    u = np.einsum("pij,pj->pi", H, c - d_p)
    S = Hs_plus @ (u.T @ u) @ Hs_plus * (P / (P - 1))
    rng = np.random.default_rng(seed)
    dots = {k: [] for k in parts}
    if P >= 4:
        for _ in range(draws):
            perm = rng.permutation(P)
            A, B = perm[: P // 2], perm[P // 2: 2 * (P // 2)]
            dA = -_pinv(H[A].sum(0)) @ g[A].sum(0)
            dB = -_pinv(H[B].sum(0)) @ g[B].sum(0)
            for k, M in parts.items():
                dots[k].append(float((M @ dA) @ (M @ dB)))
    out = {}
    for k, M in parts.items():
        n2 = float((M @ d) @ (M @ d))
        var = float(np.trace(M @ S @ M.T))
        cs = float(np.mean(dots[k])) if dots[k] else float("nan")
        out[k] = {"norm2": n2, "specific_var": var, "share_sandwich": 1.0 - var / n2 if n2 > 0 else float("nan"),
                  "common_norm2_split": cs, "share_split": cs / n2 if n2 > 0 else float("nan")}
    return SharedShift(shift=d, common=c, explained=float(1.0 - res / tot) if tot > 0 else float("nan"),
                       n_patches=P, parts=out)


def pose_error_parts(T: np.ndarray) -> dict[str, np.ndarray]:  # [4, 4] T_query_ref
    """The maps of a left twist at ``T`` to its rotation (degrees) and to the translation
    change of ``T`` (cm, ``dt = -[t]_x omega + v``): ``{"r": [3, 6], "t": [3, 6]}``."""
    t = np.asarray(T, np.float64)[:3, 3]
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    return {"r": np.concatenate([np.degrees(np.eye(3)), np.zeros((3, 3))], 1),
            "t": 100.0 * np.concatenate([-tx, np.eye(3)], 1)}
