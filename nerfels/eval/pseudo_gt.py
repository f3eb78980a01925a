"""A reference pose the matches cannot reject: per-frame corrections of a trajectory from the
depth-free epipolar (Sampson) residuals of other pairs' matches (issue 20, docs/results.md §3.39).

Model.  Frame ``i`` of the trajectory carries the file's pose ``T_world_cam_i`` and an unknown
correction ``xi_i = [omega_i, v_i]`` (rotation vector in radians, translation in metres),
**right-multiplied, in the camera frame**::

    T'_world_cam_i = T_world_cam_i exp(xi_i)      (se3_exp_np: [omega, v])

so ``T'_query_ref = T'_q^-1 T'_r = exp(-xi_q) T_query_ref exp(xi_r)`` (``docs/conventions.md``):
``omega_i`` turns the camera about its own centre and ``v_i`` moves the centre along the
camera's axes (a world-frame left correction would couple a rotation with a translation of
the camera's distance from the world origin, metres here, and the prior with it).  Each edge ``(r, q)`` of a frame
graph holds the matches ``(x_r, x_q)`` of an independent detector; its residuals are the
signed Sampson distances (``gt_check.sampson_residuals``, pixels, depth-free) of its matches
under the corrected relative pose.  ``solve_corrections`` minimises

    sum_edges sum_matches rho(s_e,m / 1 px) + 1/2 sum_i |xi_i / sigma|^2      (rho = soft_l1 at 1 px)

with a weak Gaussian prior on each correction (``sigma_r_deg``, ``sigma_t_m``): epipolar
constraints see rotations and translation directions only, so the prior fixes the gauge
(a common rigid motion of every frame) and the scale.  The solve is
``nerfels.eval.frame_corrections.solve_frame_corrections``, shared with
``gt_calibrate.fit_frame_corrections``: Gauss-Newton / Levenberg-Marquardt with the loss as
iteratively reweighted least squares, an edge's residuals reading only its two frames' 12
parameters (``edge_jacobian``: central differences of the closed-form residual), so the normal
equations are assembled edge by edge (scipy's ``least_squares`` with ``jac_sparsity`` stops
short of it on the near-gauge directions, where the prior's information is about 1e-5 of the
data's: that module's docstring).

Inliers: each edge's matches whose |Sampson| at the *uncorrected* trajectory is under
``inlier_px`` (fixed once; the truth's own error is about 0.5 px so 3 px keeps every
consistent match), capped at ``max_matches`` per edge (evenly spaced, deterministic).

``neighbour_graph`` builds the frame graph for a set of evaluated pairs without the pairs
themselves.  Tests: tests/eval/test_pseudo_gt.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nerfels.eval.frame_corrections import (LOSSES, PairTerm, irls_weight, prior_sigma, rho,  # noqa: F401
                                            solve_frame_corrections, term_jacobian)  # (rho, irls_weight: re-exported)
from nerfels.eval.gt_check import sampson_residuals, se3_exp_np
from nerfels.geometry.numpy_ops import invert_pose


# ---------------------------------------------------------------- the graph
def neighbour_graph(names: list[str], evaluated: list[tuple[str, str]], ring: int = 1,
                    seq_hops: int = 2, cross: bool = True) -> list[tuple[str, str]]:
    """Edges ``(ref, query)`` (ref earlier in ``names``) for per-frame corrections of the
    frames of ``evaluated`` pairs, **without any evaluated pair**:

    - nodes: every frame of an evaluated pair and its ``ring`` neighbours on each side in
      ``names`` (the sampled sequence);
    - sequential edges: every two nodes at most ``seq_hops`` samples apart;
    - cross edges (``cross``): for each evaluated pair ``(r, q)``, ``r`` with each of ``q``'s
      ring neighbours and ``q`` with each of ``r``'s (triangles that tie the pair's two frames
      without its own matches).
    """
    index = {n: i for i, n in enumerate(names)}
    for r, q in evaluated:
        for f in (r, q):
            if f not in index:
                raise ValueError(f"neighbour_graph: frame {f!r} of pair {r}->{q} is not in the sequence")
    nodes: set[int] = set()
    for r, q in evaluated:
        for f in (index[r], index[q]):
            nodes.update(j for j in range(f - ring, f + ring + 1) if 0 <= j < len(names))
    drop = {tuple(sorted((index[r], index[q]))) for r, q in evaluated}
    edges: set[tuple[int, int]] = set()
    ns = sorted(nodes)
    for a in ns:
        for h in range(1, seq_hops + 1):
            if a + h in nodes:
                edges.add((a, a + h))
    if cross:
        for r, q in evaluated:
            ir, iq = index[r], index[q]
            for d in range(-ring, ring + 1):
                if d == 0:
                    continue
                for a, b in ((ir, iq + d), (ir + d, iq)):
                    if 0 <= a < len(names) and 0 <= b < len(names) and a != b:
                        edges.add(tuple(sorted((a, b))))
    edges -= drop
    return [(names[a], names[b]) for a, b in sorted(edges)]


# ---------------------------------------------------------------- the solve
# (the solver, its losses and weights live in nerfels.eval.frame_corrections, shared with
# gt_calibrate.fit_frame_corrections; re-exported here)


@dataclass(frozen=True)
class Edge:
    """One pair's matches: frame indices into the trajectory, pixels, intrinsics."""

    i_ref: int
    i_query: int
    xy_ref: np.ndarray  # [N, 2]
    xy_query: np.ndarray  # [N, 2]
    K_ref: np.ndarray  # [3, 3]
    K_query: np.ndarray  # [3, 3]


def corrected_poses(T_world_cam: np.ndarray, xi: np.ndarray) -> np.ndarray:  # [F,4,4], [F,6] -> [F,4,4]
    """``T_world_cam_i exp(xi_i)`` (the right, camera-frame correction of the module docstring)."""
    return np.stack([T @ se3_exp_np(x) for x, T in zip(np.asarray(xi, np.float64), T_world_cam)])


def relative(T_world_cam: np.ndarray, i_ref: int, i_query: int) -> np.ndarray:
    """``T_query_ref = T_q^-1 T_r``."""
    return invert_pose(T_world_cam[i_query]) @ T_world_cam[i_ref]


def edge_residuals(edge: Edge, T_ref: np.ndarray, T_query: np.ndarray) -> np.ndarray:
    """Signed Sampson distances (px) of ``edge``'s matches under world poses ``T_ref``, ``T_query``."""
    T = invert_pose(T_query) @ T_ref
    r = sampson_residuals(edge.xy_ref, edge.xy_query, edge.K_ref, edge.K_query, T)
    return np.where(np.isfinite(r), r, 0.0)


def select_inliers(edge: Edge, T_world_cam: np.ndarray, inlier_px: float, max_matches: int | None) -> Edge:
    """``edge`` with the matches under ``inlier_px`` |Sampson| at ``T_world_cam``, at most
    ``max_matches`` of them (evenly spaced over the kept ones)."""
    s = edge_residuals(edge, T_world_cam[edge.i_ref], T_world_cam[edge.i_query])
    keep = np.flatnonzero(np.abs(s) < inlier_px)
    if max_matches is not None and len(keep) > max_matches:
        keep = keep[np.linspace(0, len(keep) - 1, max_matches).round().astype(int)]
    return Edge(edge.i_ref, edge.i_query, edge.xy_ref[keep], edge.xy_query[keep], edge.K_ref, edge.K_query)


@dataclass(frozen=True)
class Solution:
    """Per-frame corrections and the solve's figures.

    Attributes:
        xi: ``[F, 6]`` the corrections (rotation vector in radians, translation in metres;
            right, camera frame); zero rows for frames no edge reads.
        T_world_cam: ``[F, 4, 4]`` the corrected trajectory.
        constrained: ``[F]`` bool, frames read by at least one edge.
        cost_start / cost_end: the robust cost (data + prior) at zero and at the solution.
        median_px_start / median_px_end: median |Sampson| over every edge's kept matches.
        n_matches, n_edges: residuals and edges used.
        status: how the iteration ended.
        focal: ``[F, 2]`` each frame's focal scales ``[a_x, a_y]`` (fx, fy times ``1 + a``;
            ``frame_corrections.FOCAL_MODELS``), or None without a focal term.
    """

    xi: np.ndarray
    T_world_cam: np.ndarray
    constrained: np.ndarray
    cost_start: float
    cost_end: float
    median_px_start: float
    median_px_end: float
    n_matches: int
    n_edges: int
    status: str
    focal: np.ndarray | None = None


def _term(edge: Edge, T_world_cam: np.ndarray) -> PairTerm:
    """``edge`` as the shared solver's pair term, its uncorrected pose read off the trajectory."""
    return PairTerm(edge.i_ref, edge.i_query, edge.xy_ref, edge.xy_query, edge.K_ref, edge.K_query,
                    relative(T_world_cam, edge.i_ref, edge.i_query))


def edge_jacobian(edge: Edge, T_ref: np.ndarray, T_query: np.ndarray, xi_ref: np.ndarray,
                  xi_query: np.ndarray, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """``(r [N], J [N, 12])``: the edge's Sampson residuals at the corrections ``xi_ref``,
    ``xi_query`` of the file's poses ``T_ref``, ``T_query`` and their derivatives with
    respect to ``[xi_ref, xi_query]`` (``frame_corrections.term_jacobian``: central
    differences, step ``h``)."""
    term = PairTerm(edge.i_ref, edge.i_query, edge.xy_ref, edge.xy_query, edge.K_ref, edge.K_query,
                    invert_pose(T_query) @ T_ref)
    return term_jacobian(term, xi_ref, xi_query, h=h)


def solve_corrections(T_world_cam: np.ndarray, edges: list[Edge], sigma_r_deg: float = 1.0,
                      sigma_t_m: float = 0.05, scale_px: float = 1.0, loss: str = "soft_l1",
                      max_iter: int = 100, tol: float = 1e-10, focal: str = "none",
                      sigma_focal: float = 0.01) -> Solution:
    """The per-frame corrections minimising the robust Sampson cost of ``edges`` plus the
    prior (module docstring), solved by ``frame_corrections.solve_frame_corrections``
    (Gauss-Newton / Levenberg-Marquardt, the loss as iteratively reweighted least squares,
    the per-edge Jacobians assembled into the normal equations of the frames the edges read).
    ``T_world_cam`` is ``[F, 4, 4]``; the edges' matches are used as given (see
    ``select_inliers``).  ``focal`` (``"scale"``, ``"xy"``) frees each frame's focal length
    beside its pose (prior ``sigma_focal``; docs/results.md §3.66); ``"none"`` is the rigid solve."""
    T0 = np.asarray(T_world_cam, np.float64)
    if not edges:
        raise ValueError("solve_corrections: no edges")
    if loss not in LOSSES:
        raise ValueError(f"solve_corrections: loss must be one of {', '.join(LOSSES)}, got {loss!r}")
    if focal == "none":
        fs = solve_frame_corrections(len(T0), [_term(e, T0) for e in edges], prior_sigma(sigma_r_deg, sigma_t_m),
                                     scale_px=scale_px, loss=loss, max_iter=max_iter, tol=tol)
    else:
        fs = solve_frame_corrections(len(T0), [_term(e, T0) for e in edges], prior_sigma(sigma_r_deg, sigma_t_m),
                                     scale_px=scale_px, loss=loss, max_iter=max_iter, tol=tol, focal=focal,
                                     sigma_focal=sigma_focal)
    constrained = np.zeros(len(T0), bool)
    constrained[fs.used] = True
    return Solution(xi=fs.xi, T_world_cam=corrected_poses(T0, fs.xi), constrained=constrained,
                    cost_start=fs.cost_start, cost_end=fs.cost_end,
                    median_px_start=float(np.median(np.abs(fs.residuals_start))),
                    median_px_end=float(np.median(np.abs(fs.residuals_end))),
                    n_matches=int(len(fs.residuals_start)), n_edges=len(edges), status=fs.status, focal=fs.focal)


def solve_reselecting(T_world_cam: np.ndarray, edges: list[Edge], inlier_px: float = 3.0,
                      max_matches: int | None = 300, rounds: int = 2, min_matches: int = 8,
                      **kwargs) -> tuple[Solution, list[Edge]]:
    """``solve_corrections`` over ``rounds`` rounds, each on the matches of ``edges`` (all of
    an edge's matches) under ``inlier_px`` |Sampson| at the previous round's trajectory
    (the first round: ``T_world_cam``), so the inlier set is not the one the uncorrected
    trajectory chose; edges left with fewer than ``min_matches`` are dropped.  Returns the
    last solution and the edges (inliers) it used."""
    T = np.asarray(T_world_cam, np.float64)
    sol, kept = None, []
    for _ in range(max(1, rounds)):
        T_sel = T if sol is None else sol.T_world_cam
        kept = [k for k in (select_inliers(e, T_sel, inlier_px, max_matches) for e in edges)
                if len(k.xy_ref) >= min_matches]
        sol = solve_corrections(T, kept, **kwargs)
    return sol, kept
