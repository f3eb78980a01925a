"""What the photometric term really knows: its patches' consistency, per pair, without the truth.

The noise model (``nerfels.solve.joint``, ``weighting=noise``) whitens the colour residuals
by one scale ``sigma_photo`` and treats every sample as independent, so the term's formal
information is ``F = sum_p F_p``, ``F_p = sum_{s in p} J_s^T J_s / sigma_photo^2`` (the
patch's fisher, ``nerfels.solve.information``).  On real data that overstates what the
term knows (docs/results.md §3.23: its first-order shift at the truth is 4-12 of its own
formal sigmas): neighbouring samples are correlated (bilinear resampling, blur) and each
patch errs by more than its samples' noise (the render against the image).  The patches
themselves say by how much.  Each patch ``p`` on its own would move the pose by its shift
``d_p = -F_p^+ s_p`` (``s_p``: its whitened score ``sum J^T e / sigma^2``) with the
formal covariance ``F_p^+``; all together they move it by ``d = F^+ sum_p F_p d_p``.

- **chi-square consistency** (the Birge ratio): ``chi2 = sum_p (d_p - d)^T F_p (d_p - d)``.
  If the formal model held (independent residuals of scale ``sigma_photo``, linear in the
  pose), ``chi2`` would follow a chi-square law on ``dof = sum_p rank(F_p) - rank(F)``
  degrees of freedom, so ``chi2 / dof`` is the factor by which the patches scatter more
  than their formal covariances allow: the variance inflation ``k_chi2``.
- **sandwich** (Huber-White, clustered by patch): ``Cov = F^+ M F^+`` with the meat
  ``M = sum_p u_p u_p^T`` of the patches' scores at ``d``, ``u_p = F_p (d - d_p)``
  (``sum_p u_p = 0``).  Under the formal model ``E[M] = F - sum_p F_p F^+ F_p``, so its
  scalar inflation ``k_sandwich = tr(F^+ M) / (rank(F) - sum_p tr(F^+ F_p F^+ F_p))`` has
  expectation 1 there.

Both are unchanged when every patch's shift moves by the same twist: a start pose off by
``delta`` adds ``F_p delta`` to every score (to first order), ``d_p`` and ``d`` move by
``-delta`` alike, and ``d_p - d`` does not change.  So an estimate at the PnP start is not
biased by the start's error to first order; what remains is the nonlinearity (a start a
pixel or more off), which ``JointConfig.photo_weight_passes = 2`` removes by estimating
again at the pose the first solve ends at.  What neither can see: an error *common* to all
patches (a shared misregistration) does not scatter them, so it is not in the inflation.

- **against the keypoints** (rule ``chi2+terms``): what the patches share is measured
  against the other term instead.  The photometric shift ``d`` and the reprojection
  term's ``d_r`` (both from the same pose, so a start's error cancels in ``d - d_r`` to
  first order) should differ by no more than their covariances allow, ``k F^+ + F_r^+``:
  where ``chi2_terms(k) = (d - d_r)^T (k F^+ + F_r^+)^+ (d - d_r)`` exceeds its 6 degrees
  of freedom, the photometric inflation is raised until it does not (``k_terms``, at most
  ``K_MAX``).  The discrepancy is charged to the photometric term: the keypoints' noise
  scale is measured on their own residuals (``sigma_px``), the patches' common error is
  not (docs/results.md §3.23: the photometric shift at the truth shrinks slower with
  the number of patches than independent errors would).

``inflation(rule)`` is floored at 1: the term is never trusted beyond its formal
information.  With fewer than two patches or no degrees of freedom there is nothing to
test and the inflation is 1 (``tested`` False).

Tests: tests/solve/test_calibration.py (linear Gaussian patches with a known noise scale
larger than the formal one: both estimators recover the ratio; consistent patches: 1;
invariance to a common offset; the real photometric term of exact planar patches on an
analytic plane with independent and with correlated noise).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nerfels.solve.information import pseudo_inverse

RULES = ("chi2", "sandwich", "chi2+terms")  # JointConfig.photo_weight's calibrated rules
K_MAX = 1e12  # the largest inflation (numerical: the term is then as good as off)


@dataclass(frozen=True, eq=False)
class PhotoCalibration:
    """The patches' consistency at one pose (module docstring).

    Attributes:
        n_patches: patches that see the pose (rank > 0); dof: ``sum rank_p - rank(F)``.
        chi2: the consistency statistic; k_chi2: ``chi2 / dof``; k_sandwich: the
            sandwich's scalar inflation (both unfloored; NaN where not tested).
        shift: ``[6]`` the combined shift ``d``; formal_cov / sandwich_cov: ``[6, 6]``.
        tested: whether there was anything to test (>= 2 patches, dof > 0).
        n_samples, n_keypoints: the photometric samples and the keypoints counted at the
            pose (``photo_calibration``; 0 from ``patch_consistency``).
    """

    n_patches: int
    dof: int
    chi2: float
    k_chi2: float
    k_sandwich: float
    shift: np.ndarray
    formal_cov: np.ndarray
    sandwich_cov: np.ndarray
    tested: bool
    n_samples: int = 0
    n_keypoints: int = 0
    chi2_terms: float = np.nan
    k_terms: float = np.nan

    def inflation(self, rule: str = "chi2") -> float:
        """The variance inflation ``rule`` (``RULES``) measures, at least 1."""
        if rule not in RULES:
            raise ValueError(f"inflation: rule must be one of {', '.join(RULES)}, got {rule!r}")
        k = self.k_sandwich if rule == "sandwich" else self.k_chi2
        k = max(1.0, float(k)) if self.tested and np.isfinite(k) else 1.0
        if rule == "chi2+terms" and np.isfinite(self.k_terms):
            k = max(k, float(self.k_terms))
        return k

    def to_dict(self) -> dict:
        return {"n_patches": self.n_patches, "dof": self.dof, "chi2": self.chi2, "k_chi2": self.k_chi2,
                "k_sandwich": self.k_sandwich, "tested": self.tested, "n_samples": self.n_samples,
                "n_keypoints": self.n_keypoints, "chi2_terms": self.chi2_terms, "k_terms": self.k_terms}


def patch_consistency(shifts: np.ndarray,  # [P, 6] each patch's own shift -F_p^+ s_p
                      fishers: np.ndarray,  # [P, 6, 6] each patch's formal information
                      ) -> PhotoCalibration:
    """The chi-square and sandwich figures (module docstring) of ``P`` patches' shifts and
    fishers, in any consistent units (twist ``[omega, v]``: radians, metres)."""
    d = np.asarray(shifts, np.float64)
    F = np.asarray(fishers, np.float64)
    if d.ndim != 2 or d.shape[1] != 6 or F.shape != (len(d), 6, 6):
        raise ValueError(f"patch_consistency: need shifts [P, 6] and fishers [P, 6, 6], got {d.shape} and {F.shape}")
    ranks = np.array([pseudo_inverse(f)[2] if np.isfinite(f).all() and np.abs(f).max(initial=0) > 0 else 0
                      for f in F])
    use = (ranks > 0) & np.isfinite(d).all(1)
    d, F, ranks = d[use], F[use], ranks[use]
    nan6, nan66 = np.full(6, np.nan), np.full((6, 6), np.nan)
    if len(d) == 0:
        return PhotoCalibration(0, 0, np.nan, np.nan, np.nan, nan6, nan66, nan66, False)
    F_sum = F.sum(0)
    F_plus, _, rank = pseudo_inverse(F_sum)
    s = np.einsum("pij,pj->pi", F, d)  # F_p d_p = -s_p (the scores lie in F_p's range)
    shift = F_plus @ s.sum(0)
    u = np.einsum("pij,pj->pi", F, shift[None] - d)  # [P, 6] the scores at the combined shift
    diff = shift[None] - d
    chi2 = float(np.einsum("pi,pi->", diff, u))
    dof = int(ranks.sum() - rank)
    meat = u.T @ u
    sandwich = F_plus @ meat @ F_plus
    A = np.einsum("ij,pjk->pik", F_plus, F)  # F^+ F_p
    expect = rank - float(np.einsum("pij,pji->", A, A))  # E tr(F^+ M) under the formal model
    tested = len(d) >= 2 and dof > 0 and expect > 0
    k_chi2 = chi2 / dof if dof > 0 else np.nan
    k_sw = float(np.trace(F_plus @ meat)) / expect if expect > 0 else np.nan
    return PhotoCalibration(int(len(d)), dof, chi2, float(k_chi2), float(k_sw), shift, F_plus, sandwich, bool(tested))


def terms_inflation(shift: np.ndarray, fisher: np.ndarray,  # [6], [6, 6] the photometric term's
                    shift_r: np.ndarray, fisher_r: np.ndarray,  # [6], [6, 6] the reprojection term's
                    k0: float) -> tuple[float, float]:
    """``(chi2_terms(k0), k_terms)`` (module docstring, rule ``chi2+terms``): the smallest
    inflation ``>= k0`` at which ``(d - d_r)^T (k F^+ + F_r^+)^+ (d - d_r) <= 6``, at most
    ``K_MAX``; ``(nan, nan)`` where a term sees nothing."""
    if not (np.isfinite(shift).all() and np.isfinite(shift_r).all()) or not np.abs(fisher_r).max(initial=0) > 0 \
            or not np.abs(fisher).max(initial=0) > 0:
        return np.nan, np.nan
    delta = np.asarray(shift, np.float64) - np.asarray(shift_r, np.float64)
    C, C_r = pseudo_inverse(fisher)[0], pseudo_inverse(fisher_r)[0]

    def chi2(k: float) -> float:
        return float(delta @ pseudo_inverse(k * C + C_r)[0] @ delta)

    c0, m = chi2(k0), 6.0
    if c0 <= m:
        return c0, float(k0)
    lo, hi = np.log(k0), np.log(k0)
    while chi2(float(np.exp(hi))) > m:
        lo, hi = hi, hi + np.log(10.0)
        if hi >= np.log(K_MAX):
            return c0, K_MAX
    for _ in range(40):  # chi2 falls as k grows: bisect on log k
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if chi2(float(np.exp(mid))) > m else (lo, mid)
    return c0, float(np.exp(hi))


def photo_calibration(problem, T) -> PhotoCalibration:  # a JointOptimizer; [4, 4] T_query_ref
    """``patch_consistency`` of ``problem``'s photometric patches at ``T``, from
    ``nerfels.solve.information.pose_information``'s per-patch shifts and fishers (the
    problem's own residuals, Jacobians, noise scales and kernels)."""
    from dataclasses import replace

    from nerfels.solve.information import pose_information

    info = pose_information(problem, T, patches=True)
    if not info.patches:
        c = patch_consistency(np.zeros((0, 6)), np.zeros((0, 6, 6)))
    else:
        c = patch_consistency(np.stack([p.shift for p in info.patches]), np.stack([p.fisher for p in info.patches]))
    count = lambda name: int(info.terms[name].n) if name in info.terms else 0  # noqa: E731
    c = replace(c, n_samples=count("photometric"), n_keypoints=count("reprojection"))
    if "photometric" in info.terms and "reprojection" in info.terms:
        ph, rp = info.terms["photometric"], info.terms["reprojection"]
        c2, kt = terms_inflation(ph.shift, ph.fisher, rp.shift, rp.fisher, c.inflation("chi2"))
        c = replace(c, chi2_terms=c2, k_terms=kt)
    return c


__all__ = ["K_MAX", "PhotoCalibration", "RULES", "patch_consistency", "photo_calibration", "terms_inflation"]
