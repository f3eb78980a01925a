"""scripts/redk_patches.py (docs/results.md §3.67): the row split of a patch term's shift into the
Nerfel's render error, the oracle's residual and the rows outside the oracle's mask, and the pooled
common share, on linear Gaussian patches whose answers are known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nerfels.geometry.se3 import pose_errors, se3_exp
from tests.helpers import load_script


@pytest.fixture(scope="module")
def rp():
    return load_script("redk_patches")


def _rows(rng, P=5, S=40):
    J = rng.normal(size=(P, S, 3, 6))
    obs = rng.normal(size=(P, S, 3))
    nerfel = obs + 0.1 * rng.normal(size=(P, S, 3))
    oracle = obs + 0.05 * rng.normal(size=(P, S, 3))
    mN = rng.random((P, S)) < 0.8
    mS = rng.random((P, S)) < 0.5
    return J, obs, nerfel, oracle, mN, mS


def test_normal_equations_against_a_loop(rp):
    rng = np.random.default_rng(0)
    J, obs, nerfel, _, mN, _ = _rows(rng)
    g, H = rp.normal_equations(J, nerfel - obs, mN)
    for p in range(J.shape[0]):
        Jp = J[p][mN[p]].reshape(-1, 6)
        rp_ = (nerfel - obs)[p][mN[p]].reshape(-1)
        np.testing.assert_allclose(g[p], Jp.T @ rp_, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(H[p], Jp.T @ Jp, rtol=1e-12, atol=1e-12)


def test_the_three_parts_make_the_shift_exactly(rp):
    """r_N = (N - S) + (S - q) on the rows both masks keep, r_N on the Nerfel's other rows: with the
    Nerfels' own Hessian the parts' shifts add to the term's shift, and each part's projection on it
    sums to 1 (what the report's attribution table reads)."""
    rng = np.random.default_rng(1)
    J, obs, nerfel, oracle, mN, mS = _rows(rng)
    both = mN & mS
    g, H = rp.normal_equations(J, nerfel - obs, mN)
    gA, _ = rp.normal_equations(J, nerfel - oracle, both)
    gB, _ = rp.normal_equations(J, oracle - obs, both)
    gC, _ = rp.normal_equations(J, nerfel - obs, mN & ~mS)
    np.testing.assert_allclose(gA + gB + gC, g, rtol=1e-10, atol=1e-10)
    Hp = rp.pinv(H.sum(0))
    d = rp.term_shift(g, H)
    parts = [-Hp @ x.sum(0) for x in (gA, gB, gC)]
    np.testing.assert_allclose(sum(parts), d, rtol=1e-9, atol=1e-12)
    T = np.eye(4)
    T[:3, 3] = [0.2, -0.1, 1.5]
    rot = [rp.parts_rt(T, x)[0] for x in parts]
    dr = rp.parts_rt(T, d)[0]
    assert sum(float(x @ dr) for x in rot) / float(dr @ dr) == pytest.approx(1.0, rel=1e-9)
    # a residual that is the model's own displacement: the shift undoes it (a closed form)
    xi = np.array([0.01, -0.02, 0.005, 0.01, 0.0, -0.02])
    gx, Hx = rp.normal_equations(J, np.einsum("psci,i->psc", J, xi), mN)
    np.testing.assert_allclose(rp.term_shift(gx, Hx), -xi, atol=1e-10)


def test_shift_size_is_the_first_order_pose_error(rp):
    import torch

    T = np.eye(4)
    T[:3, :3] = se3_exp(torch.tensor([0.1, 0.2, -0.3, 0, 0, 0.0], dtype=torch.float64))[:3, :3].numpy()
    T[:3, 3] = [0.3, -0.2, 1.2]
    xi = np.array([2e-4, -1e-4, 3e-4, 1e-4, 2e-4, -1e-4])
    deg, cm = rp.shift_size(T, xi)
    t_err, r_err = pose_errors(se3_exp(torch.from_numpy(xi)) @ torch.from_numpy(T), torch.from_numpy(T))
    assert deg == pytest.approx(float(r_err), rel=1e-3)
    assert cm == pytest.approx(100 * float(t_err), rel=1e-3)
    assert deg == pytest.approx(math.degrees(np.linalg.norm(xi[:3])), rel=1e-12)
    assert rp.cosine([1, 0, 0], [0, 2, 0]) == pytest.approx(0.0)
    assert rp.cosine([1, 1, 0], [2, 2, 0]) == pytest.approx(1.0)
    assert math.isnan(rp.cosine([0, 0, 0], [1, 0, 0]))


def _linear_pair(rng, c, sigma, P=16):
    g, H = [], []
    for _ in range(P):
        A = rng.normal(size=(6, 3))
        Hp = A @ A.T
        e = A @ np.linalg.solve(A.T @ A, rng.normal(size=3)) * sigma
        g.append(-Hp @ (c + e))
        H.append(Hp)
    return np.array(g), np.array(H)


def test_pooled_split_reads_a_planted_common_offset(rp):
    """Every patch pulled by one offset and nothing else: share 1, the rms common part the offset's
    size; independent pulls only: the pooled split share near 0 (pooled over 120 pairs)."""
    rng = np.random.default_rng(2)
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 1.0]
    c = np.array([0.01, 0.0, 0.0, 0.0, 0.02, 0.0])
    s = rp.pooled_split([(T, *_linear_pair(rng, c, 0.0)) for _ in range(3)], draws=20)
    assert s["pairs"] == 3 and s["split_r"] == pytest.approx(1.0) and s["split_t"] == pytest.approx(1.0)
    assert s["rms_common_r"] == pytest.approx(math.degrees(0.01), rel=1e-6)
    assert s["rms_t"] == pytest.approx(100 * np.linalg.norm(np.cross(c[:3], T[:3, 3]) + c[3:]), rel=1e-6)
    noise = rp.pooled_split([(T, *_linear_pair(rng, np.zeros(6), 0.03)) for _ in range(120)], draws=20)
    assert abs(noise["split_r"]) < 0.15 and abs(noise["split_t"]) < 0.15
    assert noise["sandwich_r"] < 0.3
    # fewer than 4 patches: the pair is left out
    assert rp.pooled_split([(T, *_linear_pair(rng, c, 0.0, P=3))])["pairs"] == 0


def test_end_geometry_reads_a_run_twice_as_far_and_one_aside(rp):
    """Run a ends at twice run b's offset (plus, in a second case, a rotation perpendicular to it):
    cos 1, along 2, perpendicular 0; then the perpendicular part's size in degrees."""
    import torch

    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 1.0]
    xi = torch.tensor([0.01, 0.0, 0.0, 0.0, 0.01, 0.0], dtype=torch.float64)
    Tt = torch.from_numpy(T)
    e = rp.end_geometry(T, (se3_exp(2 * xi) @ Tt).numpy(), (se3_exp(xi) @ Tt).numpy())
    assert e["cos_r"] == pytest.approx(1.0) and e["cos_t"] == pytest.approx(1.0)
    assert e["along_r"] == pytest.approx(2.0, rel=1e-9) and e["along_t"] == pytest.approx(2.0, rel=1e-9)
    assert e["perp_r_deg"] == pytest.approx(0.0, abs=1e-9)
    side = torch.tensor([0.0, 0.02, 0.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    e = rp.end_geometry(T, (se3_exp(xi + side) @ Tt).numpy(), (se3_exp(xi) @ Tt).numpy())
    assert e["along_r"] == pytest.approx(1.0, rel=1e-9)
    assert e["perp_r_deg"] == pytest.approx(math.degrees(0.02), rel=1e-9)
    assert e["cos_r"] == pytest.approx(1 / math.sqrt(5), rel=1e-9)
