"""The common part of the patches' shift (nerfels.solve.shared_shift) on linear Gaussian
patches with a planted common offset."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.solve.shared_shift import pose_error_parts, shared_shift


def _patches(rng, c, sigma, P=24, rank=4):
    """Patch ``p`` sees ``rank`` directions: ``H_p = A A^T``; its pull is that of the shift
    ``c + e_p`` with ``e_p ~ N(0, sigma^2 H_p^+)`` (independent between patches)."""
    g, H = [], []
    for _ in range(P):
        A = rng.normal(size=(6, rank))
        Hp = A @ A.T
        e = A @ np.linalg.solve(A.T @ A, rng.normal(size=rank)) * sigma  # cov sigma^2 H_p^+
        g.append(-Hp @ (c + e))
        H.append(Hp)
    return np.array(g), np.array(H)


def test_planted_common_offset_is_recovered():
    rng = np.random.default_rng(0)
    c = np.array([0.02, -0.01, 0.03, 0.01, 0.02, -0.015])
    sigma = 0.03
    est, split, sand, expl = [], [], [], []
    for _ in range(80):
        g, H = _patches(rng, c, sigma)
        s = shared_shift(g, H, draws=30, seed=int(rng.integers(1 << 30)))
        assert np.allclose(s.common, s.shift, atol=1e-10)  # gradients in the Hessians' ranges
        est.append(s.shift)
        split.append(s.parts["all"]["common_norm2_split"])
        sand.append(s.parts["all"]["specific_var"])
        expl.append(s.explained)
        Hs = H.sum(0)
        var_true = sigma ** 2 * np.trace(np.linalg.inv(Hs))
        assert s.parts["all"]["specific_var"] == pytest.approx(var_true, rel=0.8)  # one draw: loose
    est = np.array(est)
    assert np.allclose(est.mean(0), c, atol=3 * est.std(0).max() / np.sqrt(len(est)) + 1e-4)
    # the split-half product estimates |c|^2 without bias; the sandwich the specific variance
    assert np.mean(split) == pytest.approx(c @ c, rel=0.12)
    spec = np.mean(np.sum((est - c) ** 2, 1))
    assert np.mean(sand) == pytest.approx(spec, rel=0.2)
    assert 0.0 < np.mean(expl) < 1.0


def test_no_common_offset_reads_no_common_share_and_no_noise_reads_all():
    rng = np.random.default_rng(1)
    split, norm2 = [], []
    for _ in range(80):
        g, H = _patches(rng, np.zeros(6), 0.03)
        a = shared_shift(g, H, draws=30, seed=1).parts["all"]
        split.append(a["common_norm2_split"])
        norm2.append(a["norm2"])
    # pooled over draws (a single ratio is heavy-tailed: |d|^2 is small when d_A . d_B < 0)
    assert abs(np.mean(split)) < 0.1 * np.mean(norm2)
    g, H = _patches(rng, np.array([0.01, 0.0, 0.0, 0.0, 0.02, 0.0]), 0.0, rank=6)
    s = shared_shift(g, H)
    assert s.explained == pytest.approx(1.0) and s.parts["all"]["share_split"] == pytest.approx(1.0)
    assert s.parts["all"]["share_sandwich"] == pytest.approx(1.0) and s.n_patches == 24


def test_parts_bad_patches_and_errors():
    rng = np.random.default_rng(2)
    g, H = _patches(rng, np.array([0.01, 0, 0, 0, 0, 0.0]), 0.0, P=6, rank=6)
    g[0] = np.nan  # a non-finite patch is left out
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.0, 0.0]
    s = shared_shift(g, H, parts=pose_error_parts(T))
    assert s.n_patches == 5
    # 0.01 rad about x: 0.573 deg; translation change -[t]_x omega = 0 for t along x
    assert s.parts["r"]["norm2"] == pytest.approx(np.degrees(0.01) ** 2)
    assert s.parts["t"]["norm2"] == pytest.approx(0.0, abs=1e-20)
    with pytest.raises(ValueError, match="at least 2 patches"):
        shared_shift(g[:1], H[:1])
