"""How large is each estimator's own error, the truth's included?  The N-cornered hat
(issue 20, docs/results.md §3.73).

Several estimators ``X`` of the same quantity on the same ``P`` pairs (a relative rotation,
a translation direction), each written per pair in one chart as a coordinate vector
``c_X`` (``[P, d]``; e.g. ``log(R_X R_c^T)`` in degrees around a per-pair centre ``R_c``),
each with an unknown error ``e_X`` (``c_X = c_true + e_X``).  The truth's error is not
observable alone, but every difference is: ``d_XY = c_X - c_Y = e_X - e_Y``.  With ``S_X``
the covariance of ``e_X`` over the pairs and ``S_XY = Cov(e_X, e_Y)``,

    Cov(d_XY) = S_X + S_Y - S_XY - S_YX.

For estimators whose errors are independent the cross terms vanish, and three of them
identify each covariance (the three-cornered hat of clock stability, Gray & Allan 1974):
``S_A = (C_AB + C_AC - C_BC) / 2``.  With more estimators the system is over-determined;
``fit_hat`` solves it by least squares for every matrix entry at once (the same design
matrix for each entry), with a symmetric cross term ``S_XY`` (``C_XY`` then carries
``-2 S_XY``) for each pair of estimators *declared* to share an input (the same matches,
the same depth, the same start).  Undeclared dependence is absorbed silently: for
``T, P, E`` with ``Cov(e_P, e_E) = S_PE`` unmodelled, the fit's ``S_T`` reads
``S_T + S_PE``.  The residual of the fit (observed minus fitted difference covariances)
is the over-determined system's check of the declared independences.

Each difference's mean is subtracted first (``HatFit.means``: a bias common to all pairs;
only the differences of the estimators' biases are observable, never a bias itself).
``robust=True`` replaces each difference covariance by a robust one: the per-axis
variance ``(1.4826 MAD)^2`` around the median, the off-diagonal entries from the
polarisation identity ``Cov(a, b) = (Var(a + b) - Var(a - b)) / 4`` with the same robust
variance (so a Gaussian's covariance is recovered and tails are cut).

A fitted variance may come out negative (the hat's sampling noise, or an independence
that does not hold); the standard deviations are reported signed (``sign(v) sqrt|v|``)
so such a result stays visible instead of being clipped.

``outlier_pairs`` flags the pairs any difference calls a gross outlier (its robust
Mahalanobis distance beyond the chi2 0.999 point); a plain fit on the rest is the
*trimmed* variant, a Gaussian core with one common set of pairs.

``bootstrap`` resamples the pairs (with replacement) and refits; ``leave_one_out`` refits
without each estimator in turn (skipping fits the remaining equations no longer identify).

The floor (``median_norm``, ``floor_ratio``): a perfect estimator's error against the
truth is ``-e_T``, so the smallest median error against the truth any estimator can have
is ``median |e_T|`` (a zero-mean Gaussian with ``S_T``, by Monte Carlo), and the smallest
ratio to PnP's error against the truth ``median |e_T| / median |d_PT|``.

``required_scale``: the factor on PnP's own error an estimator needs for its error against
the truth to be a goal's fraction of PnP's (a goal of 0.75 against an exact truth asks for
0.75; against an erring truth for less, and for 0 where the truth's error alone exceeds it).

``combine`` is the empirical route: the minimum-variance linear combination of estimators
(generalised least squares with the fitted covariances and cross terms), whose distance to
the truth is ``|e_X* - e_T|``, stochastically at least ``|e_T|`` when ``X*`` is independent
of the truth: an attained upper bound on the floor that needs no deconvolution.

Tests: tests/eval/test_cornered_hat.py (a closed-form three-estimator case, planted
Gaussian errors with known covariances and a planted shared term recovered within their
sampling error, the floor against a closed form, the input errors).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

Pair = tuple[str, str]


# ---------------------------------------------------------------- charts
def rotation_coordinates(R: np.ndarray, R_centre: np.ndarray) -> np.ndarray:  # [P,3,3], [P,3,3] -> [P,3] deg
    """``log(R R_centre^T)`` as a rotation vector in degrees (the left, query-frame twist of
    ``T_query_ref``, as ``gt_check.error_vectors``)."""
    R, R_centre = np.asarray(R, np.float64), np.asarray(R_centre, np.float64)
    if R.shape[-2:] != (3, 3) or R.shape != R_centre.shape:
        raise ValueError(f"rotation_coordinates: expected two [P, 3, 3] arrays of one shape, got {R.shape} and {R_centre.shape}")
    return np.degrees(Rotation.from_matrix(R @ np.swapaxes(R_centre, -1, -2)).as_rotvec())


def tangent_basis(u: np.ndarray) -> np.ndarray:  # [P, 3] unit -> [P, 3, 2]
    """Per row an orthonormal basis of the plane orthogonal to ``u`` (built from the axis
    least aligned with ``u``, so its orientation may differ between rows: only rotation
    invariant summaries, ``sqrt(trace)``, are comparable across pairs)."""
    u = np.asarray(u, np.float64)
    a = np.eye(3)[np.argmin(np.abs(u), axis=-1)]
    b1 = np.cross(u, a)
    b1 /= np.linalg.norm(b1, axis=-1, keepdims=True)
    return np.stack([b1, np.cross(u, b1)], -1)


def direction_coordinates(t: np.ndarray, t_centre: np.ndarray) -> np.ndarray:  # [P,3], [P,3] -> [P,2] deg
    """The unit direction of ``t`` in the sphere's log map at ``t_centre``'s direction
    (degrees): its length is the angle between the two directions, exactly."""
    t, t_centre = np.asarray(t, np.float64), np.asarray(t_centre, np.float64)
    if t.shape != t_centre.shape or t.shape[-1] != 3:
        raise ValueError(f"direction_coordinates: expected two [P, 3] arrays of one shape, got {t.shape} and {t_centre.shape}")
    u = t / np.linalg.norm(t, axis=-1, keepdims=True)
    u0 = t_centre / np.linalg.norm(t_centre, axis=-1, keepdims=True)
    B = tangent_basis(u0)
    p = np.einsum("pij,pi->pj", B, u)  # [P, 2]
    ang = np.arctan2(np.linalg.norm(p, axis=-1), np.einsum("pi,pi->p", u, u0))
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(ang > 0, ang / np.linalg.norm(p, axis=-1), 1.0)
    return np.degrees(p * s[:, None])


# ---------------------------------------------------------------- covariances of the differences
def robust_covariance(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # [P, d] -> [d], [d, d]
    """The median and a robust covariance of ``x``'s rows: ``(1.4826 MAD)^2`` on the
    diagonal, the off-diagonal entries by polarisation (module docstring)."""
    x = np.asarray(x, np.float64)
    med = np.median(x, axis=0)
    xc = x - med

    def var(v):
        return (1.4826 * np.median(np.abs(v - np.median(v)))) ** 2

    d = x.shape[1]
    C = np.empty((d, d))
    for i in range(d):
        C[i, i] = var(xc[:, i])
        for j in range(i):
            C[i, j] = C[j, i] = (var(xc[:, i] + xc[:, j]) - var(xc[:, i] - xc[:, j])) / 4
    return med, C


def difference_covariances(coords: Mapping[str, np.ndarray], robust: bool = False,
                           index: np.ndarray | None = None) -> tuple[dict[Pair, np.ndarray], dict[Pair, np.ndarray]]:
    """For every unordered pair of estimators (in ``coords``' order) the mean (median when
    ``robust``) and covariance of ``c_X - c_Y`` over the pairs (rows ``index`` only, with
    repeats, for a bootstrap draw)."""
    names = list(coords)
    means, covs = {}, {}
    for x, y in itertools.combinations(names, 2):
        d = coords[x] - coords[y]
        if index is not None:
            d = d[index]
        if robust:
            means[(x, y)], covs[(x, y)] = robust_covariance(d)
        else:
            means[(x, y)] = d.mean(0)
            covs[(x, y)] = np.atleast_2d(np.cov(d, rowvar=False))
    return means, covs


def outlier_pairs(coords: Mapping[str, np.ndarray], level: float = 0.999) -> np.ndarray:  # -> [P] bool
    """The pairs any difference flags as a gross outlier: ``c_X - c_Y``'s squared Mahalanobis
    distance under its robust median and covariance above the chi2 ``level`` point (``d``
    dof).  A pair is dropped for every estimator at once, so a trimmed fit is a plain fit on
    one common set of pairs (the ``trimmed`` variant: tails cut, the Gaussian core kept; at
    0.999 and ten differences about 1% of Gaussian pairs are dropped)."""
    from scipy.stats import chi2

    names = list(coords)
    n, d = np.shape(coords[names[0]])
    bad = np.zeros(n, bool)
    for x, y in itertools.combinations(names, 2):
        diff = np.asarray(coords[x], np.float64) - np.asarray(coords[y], np.float64)
        med, C = robust_covariance(diff)
        r = diff - med
        m2 = np.einsum("pi,ij,pj->p", r, np.linalg.pinv(psd(C)), r)
        bad |= m2 > chi2.ppf(level, d)
    return bad


# ---------------------------------------------------------------- the fit
def _check_coords(coords: Mapping[str, np.ndarray]) -> tuple[int, int]:
    if len(coords) < 3:
        raise ValueError(f"the cornered hat needs at least three estimators, got {len(coords)}: {sorted(coords)}")
    shapes = {k: np.shape(v) for k, v in coords.items()}
    first = next(iter(shapes.values()))
    if len(first) != 2 or any(s != first for s in shapes.values()):
        raise ValueError(f"every estimator needs the same [pairs, dim] coordinates (the same pairs), got {shapes}")
    bad = [k for k, v in coords.items() if not np.all(np.isfinite(v))]
    if bad:
        raise ValueError(f"non-finite coordinates (a NaN pose?) for estimator(s) {bad}: drop those pairs first")
    if first[0] < first[1] + 2:
        raise ValueError(f"{first[0]} pairs are too few for a {first[1]}-d covariance")
    return first


def _design(names: Sequence[str], shared: Sequence[Pair]) -> tuple[np.ndarray, list[Pair], list]:
    """The design matrix: one row per unordered pair of estimators, one column per
    estimator's covariance, then one per declared shared pair (coefficient -2)."""
    rows = list(itertools.combinations(names, 2))
    shared_n = [tuple(sorted(s, key=list(names).index)) for s in shared]
    cols = list(names) + shared_n
    A = np.zeros((len(rows), len(cols)))
    for r, (x, y) in enumerate(rows):
        A[r, cols.index(x)] = A[r, cols.index(y)] = 1.0
        if (x, y) in shared_n:
            A[r, cols.index((x, y))] = -2.0
    return A, rows, cols


def identified(names: Sequence[str], shared: Sequence[Pair] = ()) -> bool:
    """Whether the difference covariances determine every covariance and cross term."""
    A, _, cols = _design(names, shared)
    return np.linalg.matrix_rank(A) == len(cols)


@dataclass(frozen=True, eq=False)
class HatFit:
    """One fit of the hat.

    Attributes:
        names: the estimators, in order.
        shared: the declared shared pairs (each in ``names``' order).
        covariances: per estimator ``S_X``, ``[d, d]`` (coordinate units squared).
        cross: per declared pair ``S_XY``, ``[d, d]``.
        observed: per unordered estimator pair the difference covariance ``C_XY``.
        fitted: the same as the fit reproduces it.
        means: per unordered estimator pair the mean (median when robust) of ``c_X - c_Y``.
        robust: whether the difference covariances were robust.
        n_pairs: pairs used; dof: equations minus unknowns (per matrix entry).
    """

    names: tuple[str, ...]
    shared: tuple[Pair, ...]
    covariances: dict[str, np.ndarray]
    cross: dict[Pair, np.ndarray]
    observed: dict[Pair, np.ndarray]
    fitted: dict[Pair, np.ndarray]
    means: dict[Pair, np.ndarray]
    robust: bool
    n_pairs: int
    dof: int

    def sd(self, name: str) -> np.ndarray:  # [d]
        """Per-axis signed standard deviation ``sign(v) sqrt|v|`` of ``S_name``'s diagonal."""
        v = np.diag(self.covariances[name])
        return np.sign(v) * np.sqrt(np.abs(v))

    def total(self, name: str) -> float:
        """Signed ``sqrt(trace S_name)``: the rms size of the estimator's error vector."""
        v = float(np.trace(self.covariances[name]))
        return math.copysign(math.sqrt(abs(v)), v)

    def cross_total(self, pair: Pair) -> float:
        """Signed ``sqrt(trace S_XY)`` of a declared shared term."""
        v = float(np.trace(self.cross[pair]))
        return math.copysign(math.sqrt(abs(v)), v)

    def residual_rms(self) -> float:
        """rms over the estimator pairs of ``sqrt|trace(C_obs - C_fit)|`` (0 for an exactly
        determined system): the over-determined system's misfit, in coordinate units."""
        r = [abs(float(np.trace(self.observed[k] - self.fitted[k]))) for k in self.observed]
        return math.sqrt(float(np.mean(r))) if r else 0.0

    def to_dict(self) -> dict:
        return {"names": list(self.names), "shared": [list(s) for s in self.shared], "robust": self.robust,
                "n_pairs": self.n_pairs, "dof": self.dof, "residual_rms": self.residual_rms(),
                "sd": {k: self.sd(k).tolist() for k in self.names},
                "total": {k: self.total(k) for k in self.names},
                "covariances": {k: v.tolist() for k, v in self.covariances.items()},
                "cross_total": {"~".join(k): self.cross_total(k) for k in self.cross},
                "means": {"-".join(k): v.tolist() for k, v in self.means.items()},
                "misfit_trace": {"-".join(k): float(np.trace(self.observed[k] - self.fitted[k])) for k in self.observed}}


def _solve(names: Sequence[str], shared: Sequence[Pair], covs: Mapping[Pair, np.ndarray]):
    A, rows, cols = _design(names, shared)
    if np.linalg.matrix_rank(A) < len(cols):
        raise ValueError(f"the hat over {list(names)} with shared pairs {list(shared)} is not identified: "
                         f"{len(rows)} difference covariances for {len(cols)} unknowns (rank {np.linalg.matrix_rank(A)})")
    d = covs[rows[0]].shape[0]
    C = np.stack([covs[r].reshape(-1) for r in rows])  # [rows, d*d]
    X, *_ = np.linalg.lstsq(A, C, rcond=None)
    F = A @ X
    sol = {c: X[k].reshape(d, d) for k, c in enumerate(cols)}
    fitted = {r: F[k].reshape(d, d) for k, r in enumerate(rows)}
    return sol, fitted, len(rows) - len(cols)


def fit_hat(coords: Mapping[str, np.ndarray], shared: Sequence[Pair] = (), robust: bool = False,
            index: np.ndarray | None = None) -> HatFit:
    """Fit the hat over the estimators' coordinates ``coords[name]`` (``[P, d]``, the same
    pairs in the same order for every estimator), with a cross term for each ``shared``
    pair (module docstring).  Raises ``ValueError`` for fewer than three estimators,
    mismatched or non-finite coordinates, an unknown shared name, or a system the
    differences do not identify."""
    n, _ = _check_coords(coords)
    names = tuple(coords)
    for s in shared:
        if len(s) != 2 or s[0] == s[1] or any(x not in names for x in s):
            raise ValueError(f"shared pair {tuple(s)!r}: expected two distinct estimators of {list(names)}")
    coords = {k: np.asarray(v, np.float64) for k, v in coords.items()}
    means, covs = difference_covariances(coords, robust, index)
    sol, fitted, dof = _solve(names, shared, covs)
    order = list(names)
    shared_n = tuple(tuple(sorted(s, key=order.index)) for s in shared)
    return HatFit(names=names, shared=shared_n, covariances={k: sol[k] for k in names},
                  cross={s: sol[s] for s in shared_n}, observed=covs, fitted=fitted, means=means,
                  robust=robust, n_pairs=n if index is None else len(index), dof=dof)


def bootstrap(coords: Mapping[str, np.ndarray], shared: Sequence[Pair] = (), robust: bool = False,
              draws: int = 1000, seed: int = 0) -> list[HatFit]:
    """``draws`` refits on pairs resampled with replacement (seeded)."""
    n, _ = _check_coords(coords)
    if draws < 1:
        raise ValueError(f"draws must be >= 1, got {draws}")
    rng = np.random.default_rng(seed)
    return [fit_hat(coords, shared, robust, rng.integers(0, n, n)) for _ in range(draws)]


def interval(values: Sequence[float], level: float = 0.95) -> tuple[float, float]:
    """The central percentile interval of bootstrap values (NaN draws, e.g. a degenerate
    covariance's ``required_scale``, left out)."""
    lo, hi = np.nanpercentile(np.asarray(values, np.float64), [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi)


def leave_one_out(coords: Mapping[str, np.ndarray], shared: Sequence[Pair] = (), robust: bool = False) -> dict[str, HatFit | None]:
    """Per estimator the fit without it (``None`` where the rest is not identified or
    fewer than three remain)."""
    out: dict[str, HatFit | None] = {}
    for drop in coords:
        rest = {k: v for k, v in coords.items() if k != drop}
        sh = [s for s in shared if drop not in s]
        out[drop] = fit_hat(rest, sh, robust) if len(rest) >= 3 and identified(list(rest), sh) else None
    return out


# ---------------------------------------------------------------- the floor
def psd(S: np.ndarray) -> np.ndarray:
    """``S`` with its negative eigenvalues set to zero (a fitted covariance may have them)."""
    w, V = np.linalg.eigh((S + S.T) / 2)
    return (V * w.clip(min=0.0)) @ V.T


def median_norm(S: np.ndarray, mean: np.ndarray | None = None, samples: int = 200_000, seed: int = 0) -> float:
    """Monte Carlo median of ``|e|`` for ``e ~ N(mean, psd(S))``."""
    S = np.atleast_2d(np.asarray(S, np.float64))
    rng = np.random.default_rng(seed)
    w, V = np.linalg.eigh((S + S.T) / 2)
    L = V * np.sqrt(w.clip(min=0.0))  # a square root of psd(S), singular ones included
    e = rng.standard_normal((samples, len(S))) @ L.T
    if mean is not None:
        e = e + np.asarray(mean, np.float64)
    return float(np.median(np.linalg.norm(e, axis=1)))


def floor_ratio(S_truth: np.ndarray, d_pnp_truth: np.ndarray, samples: int = 200_000, seed: int = 0) -> dict:
    """The smallest ratio to PnP's median error against the truth any estimator can reach:
    ``median |e_T|`` (Gaussian, zero mean, ``S_truth``) over the observed median
    ``|d_PT|`` (``[P, d]``, PnP's coordinates minus the truth's)."""
    num = median_norm(S_truth, samples=samples, seed=seed)
    den = float(np.median(np.linalg.norm(np.asarray(d_pnp_truth, np.float64), axis=1)))
    return {"median_truth_error": num, "median_pnp_vs_truth": den, "ratio": num / den if den > 0 else math.nan}


def required_scale(S_truth: np.ndarray, S_pnp: np.ndarray, goal: float, samples: int = 200_000, seed: int = 0) -> float:
    """The factor ``k`` on PnP's own error (the same shape, ``k^2 S_pnp``) that an estimator
    independent of the truth needs for its median error *against the truth* to be ``goal``
    times PnP's: ``median|N(0, S_T + k^2 S_P)| = goal median|N(0, S_T + S_P)|`` (bisection,
    common random numbers).  ``0`` where even ``k = 0`` misses (the truth's own error is the
    floor), ``nan`` for a degenerate PnP covariance."""
    S_T, S_P = psd(np.atleast_2d(S_truth)), psd(np.atleast_2d(S_pnp))
    if not np.trace(S_P) > 0:
        return math.nan
    z = np.random.default_rng(seed).standard_normal((samples, len(S_T)))

    def med(S):
        w, V = np.linalg.eigh(S)
        return float(np.median(np.linalg.norm(z @ (V * np.sqrt(w.clip(min=0.0))).T, axis=1)))

    target = goal * med(S_T + S_P)
    if med(S_T) >= target:
        return 0.0
    lo, hi = 0.0, 1.0
    while med(S_T + hi ** 2 * S_P) < target:  # goal > 1: the factor may exceed 1
        hi *= 2
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if med(S_T + mid ** 2 * S_P) < target else (lo, mid)
    return (lo + hi) / 2


def combine(coords: Mapping[str, np.ndarray], fit: HatFit, use: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """The minimum-variance linear combination of the estimators ``use`` under ``fit``'s
    covariances and cross terms (GLS: ``x* = (1^T W 1)^-1 1^T W x``, ``W`` the inverse of
    the stacked error covariance), and its ``[d, d]`` weight matrices' stack ``[k, d, d]``
    (they sum to the identity).  Returns (``[P, d]`` combined coordinates, weights)."""
    use = list(use)
    if len(use) < 1 or any(u not in fit.names for u in use):
        raise ValueError(f"combine: estimators {use} must be among the fit's {list(fit.names)}")
    d = fit.covariances[use[0]].shape[0]
    k = len(use)
    Sig = np.zeros((k * d, k * d))
    for i, x in enumerate(use):
        Sig[i * d:(i + 1) * d, i * d:(i + 1) * d] = psd(fit.covariances[x])
    for (x, y), S in fit.cross.items():
        if x in use and y in use:
            i, j = use.index(x), use.index(y)
            Sig[i * d:(i + 1) * d, j * d:(j + 1) * d] = S
            Sig[j * d:(j + 1) * d, i * d:(i + 1) * d] = S.T
    W = np.linalg.pinv(Sig)
    J = np.tile(np.eye(d), (k, 1))  # [k d, d]
    G = np.linalg.solve(J.T @ W @ J, J.T @ W)  # [d, k d]
    weights = np.stack([G[:, i * d:(i + 1) * d] for i in range(k)])
    x = sum(np.asarray(coords[u], np.float64) @ weights[i].T for i, u in enumerate(use))
    return x, weights
