"""The N-cornered hat (nerfels.eval.cornered_hat): a closed-form three-estimator case,
planted Gaussian errors with known covariances (and a planted shared term) recovered
within their sampling error, the robust variant against planted tails, the floor against
a closed form, and the input errors."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from nerfels.eval import cornered_hat as ch


def _random_cov(rng, d, scale):
    A = rng.standard_normal((d, d))
    return scale ** 2 * (A @ A.T / d + 0.3 * np.eye(d))


def _entry_sd(S, n):
    """The sampling sd of each entry of a sample covariance of n Gaussian draws."""
    v = np.diag(S)
    return np.sqrt((np.outer(v, v) + S ** 2) / n)


def test_three_estimators_closed_form():
    # S_A = (C_AB + C_AC - C_BC) / 2, exactly, for any data
    rng = np.random.default_rng(1)
    c = {k: rng.standard_normal((50, 3)) * s for k, s in zip("ABC", (0.5, 1.0, 2.0))}
    fit = ch.fit_hat(c)
    C = {k: np.cov(c[k[0]] - c[k[1]], rowvar=False) for k in ("AB", "AC", "BC")}
    np.testing.assert_allclose(fit.covariances["A"], (C["AB"] + C["AC"] - C["BC"]) / 2, atol=1e-12)
    np.testing.assert_allclose(fit.covariances["B"], (C["AB"] + C["BC"] - C["AC"]) / 2, atol=1e-12)
    np.testing.assert_allclose(fit.covariances["C"], (C["AC"] + C["BC"] - C["AB"]) / 2, atol=1e-12)
    assert fit.dof == 0 and fit.residual_rms() < 1e-6
    # the means are reported separately and do not enter the covariances
    shifted = dict(c, B=c["B"] + np.array([1.0, -2.0, 3.0]))
    fit2 = ch.fit_hat(shifted)
    np.testing.assert_allclose(fit2.covariances["A"], fit.covariances["A"], atol=1e-12)
    np.testing.assert_allclose(fit2.means[("A", "B")], fit.means[("A", "B")] - [1.0, -2.0, 3.0], atol=1e-12)


def _planted(n=400, seed=0):
    rng = np.random.default_rng(seed)
    truth = rng.standard_normal((n, 3)) * 5.0  # the unknown true values: never seen by the fit
    S = {k: _random_cov(rng, 3, s) for k, s in zip("TPEQ", (0.4, 0.3, 0.6, 0.5))}
    S_shared = _random_cov(rng, 3, 0.35)  # a common input of P and Q
    e = {k: rng.multivariate_normal(np.zeros(3), S[k], n) for k in S}
    common = rng.multivariate_normal(np.zeros(3), S_shared, n)
    e["P"] = e["P"] + common
    e["Q"] = e["Q"] + common
    S_tot = dict(S, P=S["P"] + S_shared, Q=S["Q"] + S_shared)
    bias = {"T": np.zeros(3), "P": np.array([0.1, 0, 0]), "E": np.array([0, -0.2, 0.05]), "Q": np.zeros(3)}
    coords = {k: truth + e[k] + bias[k] for k in "TPEQ"}
    return coords, S_tot, S_shared, e


def test_planted_covariances_and_shared_term_recovered():
    coords, S, S_shared, e = _planted()
    n = len(coords["T"])
    fit = ch.fit_hat(coords, shared=[("P", "Q")])
    assert fit.dof == 6 - 5
    for k in "TPEQ":
        err = np.abs(fit.covariances[k] - S[k])
        # within 4 sampling sds of a covariance entry (the differences carry two to three such terms)
        assert np.all(err < 4 * math.sqrt(3) * _entry_sd(S[k], n)), (k, err)
    err = np.abs(fit.cross[("P", "Q")] - S_shared)
    assert np.all(err < 4 * math.sqrt(3) * _entry_sd(S["P"], n)), err
    # the bias is a mean, not a covariance
    np.testing.assert_allclose(fit.means[("P", "E")], [0.1, 0.2, -0.05], atol=0.15)
    # the bootstrap's 95% interval for each sqrt(trace) holds the true value
    boots = ch.bootstrap(coords, shared=[("P", "Q")], draws=300, seed=3)
    for k in "TPEQ":
        lo, hi = ch.interval([b.total(k) for b in boots])
        assert lo < math.sqrt(np.trace(S[k])) < hi, (k, lo, hi)


def test_undeclared_shared_term_is_read_as_the_third_estimators_error():
    # T, P, Q with P and Q sharing an input not declared: the fit's S_T reads S_T + S_PQ
    coords, S, S_shared, _ = _planted(n=3000, seed=5)
    fit = ch.fit_hat({k: coords[k] for k in "TPQ"})
    n = len(coords["T"])
    assert np.all(np.abs(fit.covariances["T"] - (S["T"] + S_shared)) < 4 * 2 * _entry_sd(S["P"], n))
    assert fit.total("T") > 1.2 * math.sqrt(np.trace(S["T"]))
    # declared (with a fourth, independent estimator to identify it), it comes out
    fit4 = ch.fit_hat({k: coords[k] for k in "TPQE"}, shared=[("Q", "P")])
    assert abs(fit4.total("T") - math.sqrt(np.trace(S["T"]))) < 0.1 * math.sqrt(np.trace(S["T"]))


def test_leave_one_out_and_identification():
    coords, S, _, _ = _planted()
    loo = ch.leave_one_out(coords, shared=[("P", "Q")])
    # without P or Q the rest has no shared term: three independent estimators, identified
    assert loo["P"].names == ("T", "E", "Q") and loo["Q"].names == ("T", "P", "E")
    # without E (or T) three estimators remain, one pair of them shared: 3 equations, 4 unknowns
    assert not ch.identified(["T", "P", "Q"], [("P", "Q")])
    assert loo["E"] is None and loo["T"] is None
    # T's covariance moves little when Q (which only adds equations) is dropped
    full = ch.fit_hat(coords, shared=[("P", "Q")])
    assert abs(loo["Q"].total("T") - full.total("T")) < 0.15 * full.total("T")


def test_robust_variant_cuts_planted_tails():
    rng = np.random.default_rng(7)
    n = 2000
    sd = {"T": 0.3, "P": 0.4, "E": 0.5}
    coords = {k: rng.standard_normal((n, 2)) * s for k, s in sd.items()}
    bad = rng.random(n) < 0.05
    coords["E"][bad] += rng.standard_normal((bad.sum(), 2)) * 20.0  # gross failures of E only
    plain = ch.fit_hat(coords)
    robust = ch.fit_hat(coords, robust=True)
    # the tails land on E in the plain fit (and the others stay sound: the hat localises them)
    assert plain.total("E") > 3 * math.sqrt(2) * sd["E"]
    for k, s in sd.items():
        assert abs(robust.total(k) / (math.sqrt(2) * s) - 1) < 0.2, (k, robust.total(k))
    # trimmed: the pairs any difference flags, dropped for every estimator, then a plain fit
    bad = ch.outlier_pairs(coords)
    assert (bad & ~(np.abs(coords["E"]).max(1) > 3.0)).sum() < 0.02 * n  # few clean pairs dropped
    assert (~bad & (np.abs(coords["E"]).max(1) > 5.0)).sum() == 0  # no gross failure kept
    trimmed = ch.fit_hat({k: v[~bad] for k, v in coords.items()})
    for k, s in sd.items():
        assert abs(trimmed.total(k) / (math.sqrt(2) * s) - 1) < 0.1, (k, trimmed.total(k))
    # the robust covariance of a Gaussian is its covariance, off-diagonal entries included
    S = np.array([[1.0, 0.6], [0.6, 2.0]])
    x = rng.multivariate_normal([0, 0], S, 20000)
    _, C = ch.robust_covariance(x)
    np.testing.assert_allclose(C, S, atol=0.08)


def test_median_norm_against_closed_form():
    # |e| for e ~ N(0, s^2 I_3) is s chi_3: its median s sqrt(chi2.ppf(0.5, 3))
    s = 0.37
    m = ch.median_norm(s ** 2 * np.eye(3), samples=400_000)
    assert abs(m / (s * math.sqrt(chi2.ppf(0.5, 3))) - 1) < 0.005
    # negative eigenvalues are clipped, not propagated as NaN
    assert math.isfinite(ch.median_norm(np.diag([1.0, -0.5, 0.2])))
    # a singular covariance (an exact truth: S = 0) reads 0, a rank-1 one the 1-d half-normal median
    assert ch.median_norm(np.zeros((3, 3))) == 0.0
    assert abs(ch.median_norm(np.diag([0.0, 4.0, 0.0]), samples=400_000) / (2 * 0.6745) - 1) < 0.01
    fr = ch.floor_ratio(s ** 2 * np.eye(3), np.tile([0.0, 0.0, 2.0], (9, 1)))
    assert abs(fr["ratio"] - m / 2.0) < 0.01 * m


def test_required_scale_closed_form():
    # isotropic: median|N(0, s^2 I)| is proportional to s, so k solves t^2 + k^2 p^2 = g^2 (t^2 + p^2)
    t, p, g = 0.2, 0.4, 0.75
    k = ch.required_scale(t ** 2 * np.eye(3), p ** 2 * np.eye(3), g)
    assert abs(k - math.sqrt(g ** 2 * (t ** 2 + p ** 2) - t ** 2) / p) < 2e-3
    # an exact truth asks for the goal itself; a truth erring more than the goal allows, for nothing
    assert abs(ch.required_scale(np.zeros((3, 3)), p ** 2 * np.eye(3), g) - g) < 2e-3
    assert ch.required_scale(np.eye(3), 0.01 * np.eye(3), g) == 0.0
    assert math.isnan(ch.required_scale(np.eye(3), np.zeros((3, 3)), g))


def test_combine_inverse_variance_weights():
    rng = np.random.default_rng(2)
    n = 5000
    truth = rng.standard_normal((n, 1))
    sd = {"T": 0.2, "A": 0.5, "B": 1.0}
    coords = {k: truth + rng.standard_normal((n, 1)) * s for k, s in sd.items()}
    fit = ch.fit_hat(coords)
    x, w = ch.combine(coords, fit, ["A", "B"])
    np.testing.assert_allclose(w.sum(0), np.eye(1), atol=1e-12)
    assert abs(w[0, 0, 0] - 1.0 / (1 + 0.25)) < 0.03  # 1/a^2 / (1/a^2 + 1/b^2)
    assert np.std(x - truth) < min(np.std(coords["A"] - truth), np.std(coords["B"] - truth))


def test_charts():
    rng = np.random.default_rng(4)
    R0 = Rotation.random(20, random_state=1).as_matrix()
    w = rng.standard_normal((20, 3)) * 0.01
    R = Rotation.from_rotvec(w).as_matrix() @ R0
    np.testing.assert_allclose(ch.rotation_coordinates(R, R0), np.degrees(w), atol=1e-9)
    t0 = rng.standard_normal((20, 3))
    t = t0 + rng.standard_normal((20, 3)) * 0.1
    c = ch.direction_coordinates(t, t0)
    cosang = np.sum(t * t0, 1) / np.linalg.norm(t, axis=1) / np.linalg.norm(t0, axis=1)
    np.testing.assert_allclose(np.linalg.norm(c, axis=1), np.degrees(np.arccos(np.clip(cosang, -1, 1))), atol=1e-7)
    np.testing.assert_allclose(ch.direction_coordinates(t0 * 3.0, t0), 0.0, atol=1e-9)


def test_input_errors():
    rng = np.random.default_rng(0)
    c = {k: rng.standard_normal((30, 3)) for k in "ABC"}
    with pytest.raises(ValueError, match="at least three estimators"):
        ch.fit_hat({"A": c["A"], "B": c["B"]})
    bad = dict(c, B=c["B"].copy())
    bad["B"][4, 1] = np.nan
    with pytest.raises(ValueError, match=r"non-finite coordinates .*\['B'\]"):
        ch.fit_hat(bad)
    with pytest.raises(ValueError, match="same pairs"):
        ch.fit_hat(dict(c, C=c["C"][:29]))
    with pytest.raises(ValueError, match="not identified"):
        ch.fit_hat(c, shared=[("A", "B")])
    with pytest.raises(ValueError, match="shared pair"):
        ch.fit_hat(c, shared=[("A", "Z")])
    with pytest.raises(ValueError, match="too few"):
        ch.fit_hat({k: v[:3] for k, v in c.items()})


# -- session 18: what its plants found untested (docs/testing.md "Session 18") ------------------------


def test_outlier_pairs_flag_exactly_the_rows_beyond_the_chi2_point_on_d_dof():
    """The flag is ``m2 > chi2.ppf(level, d)`` with ``m2`` the squared Mahalanobis distance under
    the difference's robust median and covariance, ``d`` the coordinates' dimension (2 here, not
    3): rows planted at m2 between the 2- and 3-dof points (13.8 and 16.3) must be flagged; P and
    E identical, so only T's two differences can flag (their own difference is 0)."""
    rng = np.random.default_rng(11)
    n, level = 20000, 0.999
    S = np.array([[1.0, 0.4], [0.4, 0.5]])
    g = rng.multivariate_normal([0.0, 0.0], S, n)
    q2, q3 = chi2.ppf(level, 2), chi2.ppf(level, 3)
    L = np.linalg.cholesky(S)
    for k, m2 in enumerate(np.linspace(q2 + 0.4, q3 - 0.4, 8)):  # planted between the two points
        u = np.array([math.cos(k), math.sin(k)])
        g[k] = L @ (math.sqrt(m2) * u)
    coords = {"T": g, "P": np.zeros((n, 2)), "E": np.zeros((n, 2))}
    bad = ch.outlier_pairs(coords, level)
    med, C = ch.robust_covariance(g)  # the documented statistic, inverted here by np.linalg.inv
    r = g - med
    m2 = np.einsum("pi,ij,pj->p", r, np.linalg.inv(C), r)
    np.testing.assert_array_equal(bad, m2 > q2)
    assert bad[:8].all()  # the planted rows, each beyond 2 dof's point and within 3 dof's
    assert 0.0005 < bad[8:].mean() < 0.002  # the Gaussian rest: about 1 - level of them


def test_a_negative_fitted_variance_is_reported_signed():
    """B = A + u and C = A - u: C_AB = C_AC = Cov(u), C_BC = 4 Cov(u), so the closed form gives
    S_A = -Cov(u), S_B = S_C = 2 Cov(u).  ``sd`` and ``total`` keep the sign (a negative variance
    says an independence does not hold; a positive figure would hide it)."""
    rng = np.random.default_rng(3)
    x = rng.standard_normal((200, 3))
    u = rng.standard_normal((200, 3)) * [0.5, 1.0, 2.0]
    fit = ch.fit_hat({"A": x, "B": x + u, "C": x - u})
    Cu = np.cov(u, rowvar=False)
    np.testing.assert_allclose(fit.covariances["A"], -Cu, atol=1e-12)
    np.testing.assert_allclose(fit.sd("A"), -np.sqrt(np.diag(Cu)), rtol=1e-12)
    np.testing.assert_allclose(fit.sd("B"), np.sqrt(2 * np.diag(Cu)), rtol=1e-12)
    assert fit.total("A") == pytest.approx(-math.sqrt(np.trace(Cu)), rel=1e-12)
    assert fit.total("C") == pytest.approx(math.sqrt(2 * np.trace(Cu)), rel=1e-12)
    assert fit.to_dict()["total"]["A"] < 0


def test_interval_is_the_central_percentile_interval():
    # 0..1000: the 2.5th and 97.5th percentiles are 25 and 975 exactly; NaN draws left out
    # (numpy's percentile interpolates: 2.5% of 1000 is 25 up to rounding, 1e-12)
    assert ch.interval(range(1001)) == pytest.approx((25.0, 975.0), abs=1e-12)
    assert ch.interval([math.nan, *range(1001), math.nan]) == pytest.approx((25.0, 975.0), abs=1e-12)
    assert ch.interval(range(1001), level=0.5) == pytest.approx((250.0, 750.0), abs=1e-12)


def test_median_norm_clips_a_negative_eigenvalue_to_zero():
    """diag(4, -9, 0) is psd'd to diag(4, 0, 0): |e| is 2 |z|, median 2 * 0.67449 (a -9 taken as
    +9 reads 3x more on its axis)."""
    m = ch.median_norm(np.diag([4.0, -9.0, 0.0]), samples=400_000)
    assert m == pytest.approx(ch.median_norm(np.diag([4.0, 0.0, 0.0]), samples=400_000), rel=1e-12)
    assert abs(m / (2 * 0.6744897501960817) - 1) < 0.01


def test_floor_ratio_divides_by_the_median_of_pnps_errors():
    # errors of norms 1, 2, 3, 4, 100: median 3 (a mean reads 22)
    d = np.array([[1.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0], [4.0, 0, 0], [0, 100.0, 0]])
    S = 0.3 ** 2 * np.eye(3)
    fr = ch.floor_ratio(S, d)
    assert fr["median_pnp_vs_truth"] == 3.0
    assert fr["ratio"] == pytest.approx(ch.median_norm(S) / 3.0, rel=1e-12)


def test_required_scale_above_one_for_a_goal_above_one():
    # the closed form of test_required_scale_closed_form with goal 1.5: k = 1.60 (> 1, the bracket widens)
    t, p, g = 0.2, 0.4, 1.5
    k = ch.required_scale(t ** 2 * np.eye(3), p ** 2 * np.eye(3), g)
    assert abs(k - math.sqrt(g ** 2 * (t ** 2 + p ** 2) - t ** 2) / p) < 2e-3 and k > 1.5


def test_combine_weights_with_a_declared_cross_term_closed_form():
    """Two 1-d estimators with variances a^2, b^2 and a declared covariance c: the GLS weight of
    A is (b^2 - c) / (a^2 + b^2 - 2c) (0.7 / 0.65 here, above 1: B's error is mostly A's), not
    the independent 1/a^2 / (1/a^2 + 1/b^2) = 0.8."""
    a2, b2, c = 0.25, 1.0, 0.3
    fit = ch.HatFit(names=("T", "A", "B"), shared=(("A", "B"),),
                    covariances={"T": np.array([[0.01]]), "A": np.array([[a2]]), "B": np.array([[b2]])},
                    cross={("A", "B"): np.array([[c]])}, observed={}, fitted={}, means={}, robust=False,
                    n_pairs=0, dof=0)
    coords = {"T": np.zeros((2, 1)), "A": np.array([[1.0], [2.0]]), "B": np.array([[3.0], [-1.0]])}
    x, w = ch.combine(coords, fit, ["A", "B"])
    wa = (b2 - c) / (a2 + b2 - 2 * c)
    np.testing.assert_allclose(w[:, 0, 0], [wa, 1 - wa], atol=1e-12)
    np.testing.assert_allclose(x[:, 0], wa * coords["A"][:, 0] + (1 - wa) * coords["B"][:, 0], atol=1e-12)


def test_direction_coordinates_at_a_centre_along_an_axis():
    """The tangent basis is built from the axis least aligned with the centre: a centre along x,
    y or z (a camera moving straight ahead) gives a finite chart whose length is the angle."""
    rng = np.random.default_rng(8)
    for axis in range(3):
        t0 = np.tile(np.eye(3)[axis] * 0.3, (10, 1))
        B = ch.tangent_basis(t0 / 0.3)
        np.testing.assert_allclose(np.einsum("pij,pik->pjk", B, B), np.tile(np.eye(2), (10, 1, 1)), atol=1e-12)
        np.testing.assert_allclose(np.einsum("pij,pi->pj", B, t0), 0.0, atol=1e-12)
        t = t0 + rng.standard_normal((10, 3)) * 0.02
        c = ch.direction_coordinates(t, t0)
        cosang = (t @ np.eye(3)[axis]) / np.linalg.norm(t, axis=1)
        np.testing.assert_allclose(np.linalg.norm(c, axis=1), np.degrees(np.arccos(cosang)), atol=1e-7)
