"""scripts/cornered_hat.py (docs/results.md §3.73): the depth-free estimator recovers a
planted relative pose from noisy matches with outliers, and its charts give the truth
zero."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.helpers import load_script


@pytest.fixture(scope="module")
def hat():
    pytest.importorskip("poselib")
    return load_script("cornered_hat")


def _pair(seed=0, noise_px=0.3, outliers=0.1, n=400):
    rng = np.random.default_rng(seed)
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians([2.0, -6.0, 1.0])).as_matrix()
    T[:3, 3] = [0.3, -0.05, 0.08]
    X = np.c_[rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), rng.uniform(2.5, 6, n)]  # ref camera

    def project(P):
        p = P @ K.T
        return p[:, :2] / p[:, 2:]

    xr = project(X) + rng.normal(0, noise_px, (n, 2))
    xq = project(X @ T[:3, :3].T + T[:3, 3]) + rng.normal(0, noise_px, (n, 2))
    bad = rng.random(n) < outliers
    xq[bad] = rng.uniform([0, 0], [640, 480], (bad.sum(), 2))
    return {"all_xy_ref": xr, "all_xy_query": xq, "K_ref": K, "K_query": K}, T


def test_depth_free_recovers_the_planted_rotation_and_direction(hat):
    d, T = _pair()
    est, info = hat.depth_free(d)
    r_err = np.degrees(np.linalg.norm(Rotation.from_matrix(est[:3, :3] @ T[:3, :3].T).as_rotvec()))
    u, u0 = est[:3, 3] / np.linalg.norm(est[:3, 3]), T[:3, 3] / np.linalg.norm(T[:3, 3])
    t_err = np.degrees(np.arccos(np.clip(u @ u0, -1, 1)))
    # 0.3 px on 360 inliers: the formal sigma is a few hundredths of a degree
    assert r_err < 4 * info["sigma_r_deg"] + 0.01 and r_err < 0.1, (r_err, info)
    assert t_err < 1.0, t_err
    assert 0.8 * 360 < info["n_inliers"] <= 400


def test_too_few_matches_is_a_reason_not_a_pose(hat):
    d, _ = _pair(n=6, outliers=0.0)
    est, info = hat.depth_free(d)
    assert est is None and "matches" in info["reason"]


def _rigid(seed):
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = np.random.default_rng(seed).normal(size=3)
    return T


def test_a_runs_estimates_are_its_solved_pairs_only(hat, tmp_path):
    """A failed pair's recorded pose (PnP's fallback, a start) is no estimate of the pair: only
    ``status == ok`` records enter the hat (session 18)."""
    import json

    pairs = [{"ref": "a", "query": "b", "status": "ok", "T_query_ref": _rigid(1).tolist()},
             {"ref": "a", "query": "c", "status": "failed", "T_query_ref": _rigid(2).tolist()},
             {"ref": "b", "query": "c", "status": "ok", "T_query_ref": None}]
    (tmp_path / "results.json").write_text(json.dumps({"pairs": pairs}))
    got = hat._run(str(tmp_path / "results.json"))
    assert list(got) == [("a", "b")]
    np.testing.assert_array_equal(got["a", "b"], _rigid(1))


def test_the_truth_is_t_query_ref(hat, monkeypatch):
    """``T``'s pose of a pair (ref, query) maps the reference camera into the query's:
    ``inv(T_world_query) @ T_world_ref`` (a point of the reference camera lands where the query
    camera sees it), computed here with ``np.linalg.inv``."""
    import nerfels.data.readers as readers

    class Frame:
        def __init__(self, T):
            self.T_world_cam = T

    seq = {"r": Frame(_rigid(3)), "q": Frame(_rigid(4))}
    monkeypatch.setattr(readers, "open_sequence", lambda dataset: seq)
    T = hat._truth("any", [("r", "q")])["r", "q"]
    np.testing.assert_allclose(T, np.linalg.inv(_rigid(4)) @ _rigid(3), atol=1e-12)
    X_ref = np.array([0.3, -0.2, 2.0, 1.0])
    np.testing.assert_allclose(T @ X_ref, np.linalg.inv(_rigid(4)) @ (_rigid(3) @ X_ref), atol=1e-12)


def test_the_combination_at_each_pair_is_weighted_without_that_pair(hat):
    """``_combined``'s leave-one-pair-out: pair i is combined with the weights of the trimmed fit
    on the other pairs (its own error never sets its weights).  Against the loop written out
    here with the library's pieces, to rounding (session 18)."""
    from nerfels.eval import cornered_hat as ch

    rng = np.random.default_rng(5)
    n = 40
    truth = rng.standard_normal((n, 3))
    coords = {k: truth + rng.standard_normal((n, 3)) * s for k, s in zip("TPEQ", (0.2, 0.4, 0.6, 0.5))}
    coords["Q"][3] += 30.0  # one gross failure, trimmed from every fit
    good = ~ch.outlier_pairs(coords)
    assert not good[3] and good.sum() > n // 2  # (a robust scale from 40 pairs flags a few clean ones too)
    x = np.empty((n, 3))
    for i in range(n):
        keep = good & (np.arange(n) != i)
        fit = ch.fit_hat({k: v[keep] for k, v in coords.items()})
        x[i] = ch.combine({k: v[i:i + 1] for k, v in coords.items()}, fit, ["P", "E"])[0][0]
    dist = np.linalg.norm(x - coords["T"], axis=1)
    got = hat._combined(coords, [], ["P", "E"], "P", seed=0, draws=20)
    assert got["median_vs_truth"] == pytest.approx(float(np.median(dist)), rel=1e-12)
    den = np.linalg.norm(coords["P"] - coords["T"], axis=1)
    assert got["ratio"] == pytest.approx(float(np.median(dist) / np.median(den)), rel=1e-12)
    assert got["nearer_than_pnp"] == int(np.sum(dist < den)) and got["n"] == n
