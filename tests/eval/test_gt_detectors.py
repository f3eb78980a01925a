"""scripts/gt_detectors.py (docs/results.md §3.40): two independent noisy match sets of a
planted pose agree within their formal sigmas (chi2 ~5), and a planted offset of the
"ground truth" is found by both, in the same direction, and given to the truth by the hat."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.helpers import load_script

gd = load_script("gt_detectors")  # entered in sys.modules: its dataclasses read their module

K = np.array([[495.0, 0.0, 270.0], [0.0, 495.0, 170.0], [0.0, 0.0, 1.0]])
OFFSET_DEG = np.array([0.25, -0.15, 0.1])  # the truth's planted error (|.| = 0.31 deg)


def _pose(rotvec_deg, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    T[:3, 3] = t
    return T


def _matches(rng, T, n, noise):  # an independent "detector": its own points, its own noise
    uv = rng.uniform([20, 20], [520, 320], (n, 2))
    z = rng.uniform(1.0, 4.0, n)
    p = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * z, (uv[:, 1] - K[1, 2]) / K[1, 1] * z, z], 1)
    q = p @ T[:3, :3].T + T[:3, 3]
    uq = np.stack([K[0, 0] * q[:, 0] / q[:, 2] + K[0, 2], K[1, 1] * q[:, 1] / q[:, 2] + K[1, 2]], 1)
    return uv + rng.normal(0, noise, uv.shape), uq + rng.normal(0, noise, uq.shape)


def _pairs(seed=0, m=16, n=150, noise=0.5, offset=True):
    """m pairs: the true pose, the 'truth' (true pose with the planted offset), two detectors."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(m):
        T = _pose(rng.normal(0, 4, 3), rng.normal(0, 0.1, 3) + [0.15, 0, 0])
        T_gt = T.copy()
        if offset:
            T_gt[:3, :3] = Rotation.from_rotvec(np.radians(OFFSET_DEG)).as_matrix() @ T[:3, :3]
        out.append((T, T_gt, _matches(rng, T, n, noise), _matches(rng, T, n, noise)))
    return out


def test_optimum_is_in_the_truths_chart_and_hat_closed_form():
    (T, T_gt, (xr, xq), _), = _pairs(m=1)
    o = gd.optimum(xr, xq, K, K, T_gt)
    # p is the rotation vector of R_opt R_gt^T, so its norm is the rotation from the truth
    assert math.degrees(np.linalg.norm(o.p[:3])) == pytest.approx(gd.rotation_deg(o.T, T_gt), abs=1e-9)
    v = gd.versus(o, None)
    assert v["chi2"] == pytest.approx(float(o.p @ np.linalg.pinv(o.C) @ o.p))
    vec = {"a": np.array([1.0, 0, 0]), "b": np.array([0, 2.0, 0]), "c": np.array([0, 0, 0.5])}
    h = gd.hat_variances(vec)
    d2 = lambda i, j: float(np.sum((vec[i] - vec[j]) ** 2))  # noqa: E731
    assert h["a"] == pytest.approx((d2("a", "b") + d2("a", "c") - d2("b", "c")) / 2)
    assert h["b"] == pytest.approx(4.0) and h["c"] == pytest.approx(0.25)


def test_independent_detectors_agree_within_formal_sigma_and_find_the_planted_truth_offset():
    recs = []
    for T, T_gt, (ar, aq), (br, bq) in _pairs():
        opt = {"A": gd.optimum(ar, aq, K, K, T_gt), "B": gd.optimum(br, bq, K, K, T_gt)}
        recs.append(gd.compare_pair(opt))
    chi2_ab = [r["couples"]["A-B"]["chi2"] for r in recs]
    # the two optima are the true pose's images under independent noise of their formal size
    assert 3.0 < np.mean(chi2_ab) < 7.5 and 2.5 < np.median(chi2_ab) < 7.0
    for k in "AB":
        chi2_gt = np.median([r["vs_gt"][k]["chi2"] for r in recs])
        assert chi2_gt > 40  # the planted 0.31 deg is many formal sigmas
        r_gt = np.median([r["vs_gt"][k]["r_deg"] for r in recs])
        assert r_gt == pytest.approx(np.linalg.norm(OFFSET_DEG), abs=0.08)
    # both point back along the truth's offset: (optimum - truth) ~ -offset for both
    assert np.median([r["couples"]["A-B"]["cos_rot"] for r in recs]) > 0.8
    assert np.median([r["couples"]["A-B"]["cos_white"] for r in recs]) > 0.8
    # the detectors agree with each other far better than with the truth
    r_ab = np.median([r["couples"]["A-B"]["r_deg"] for r in recs])
    assert r_ab < 0.5 * np.median([r["vs_gt"]["A"]["r_deg"] for r in recs])
    # the hat gives the truth the planted offset and the detectors about their formal sigma
    s_gt = math.sqrt(np.median([r["hat_deg2"]["gt"] for r in recs]))
    assert s_gt == pytest.approx(np.linalg.norm(OFFSET_DEG), abs=0.08)
    # the consensus: the detectors scatter about it as their formal covariances say (Birge ~1)
    # and the truth stays far off it with the covariance inflated by that ratio
    assert 0.5 < np.median([r["consensus"]["birge"] for r in recs]) < 1.6
    assert np.median([r["consensus"]["chi2_gt_birge"] for r in recs]) > 80
    sig = np.median([r["sigma_r_deg"]["A"] for r in recs])
    assert math.sqrt(max(0.0, np.median([r["hat_deg2"]["A"] for r in recs]))) < 2.0 * sig


def test_without_an_offset_the_truth_reads_chi2_about_5_and_cosines_scatter():
    recs = []
    for T, T_gt, (ar, aq), (br, bq) in _pairs(seed=3, offset=False):
        recs.append(gd.compare_pair({"A": gd.optimum(ar, aq, K, K, T_gt), "B": gd.optimum(br, bq, K, K, T_gt)}))
    assert 3.0 < np.mean([r["vs_gt"]["A"]["chi2"] for r in recs]) < 7.5
    # the whitened cosine is about 0 (spread 1/sqrt(5) a pair); the plain one need not be,
    # the rotation errors lying along the covariance's weak axis
    assert abs(np.mean([r["couples"]["A-B"]["cos_white"] for r in recs])) < 0.25
    assert 3.0 < np.mean([r["consensus"]["chi2_gt"] for r in recs]) < 7.5


def test_consensus_birge_ratio_reads_understated_sigmas():
    """Match sets whose real noise is twice what their covariance says (covariances divided
    by 4): the Birge ratio reads about 4, and inflating by it brings the truth's chi2 back to ~5."""
    recs = []
    for T, T_gt, (ar, aq), (br, bq) in _pairs(seed=5, offset=False):
        oa, ob = gd.optimum(ar, aq, K, K, T_gt), gd.optimum(br, bq, K, K, T_gt)
        small = {k: gd.Optimum(p=o.p, C=o.C / 4, T=o.T, scale_px=o.scale_px, n=o.n) for k, o in (("A", oa), ("B", ob))}
        recs.append(gd.consensus(list(small.values())))
    assert 2.5 < np.median([c["birge"] for c in recs]) < 6.5
    assert 2.5 < np.median([c["chi2_gt_birge"] for c in recs]) < 8.0


def _collect_file(path, pairs, which):
    rows = {}
    for k, (T, T_gt, *sets) in enumerate(pairs):
        xr, xq = sets[which]
        pre = f"p{k}_"
        rows.update({pre + "xy_ref": xr, pre + "xy_query": xq, pre + "K_ref": K, pre + "K_query": K,
                     pre + "T_pnp": T, pre + "T_gt": T_gt, pre + "names": np.array([f"{2 * k:05d}", f"{2 * k + 1:05d}"])})
    np.savez(path, n=len(pairs), **rows)


def test_compare_and_control_commands_on_collect_files(tmp_path, capsys):
    pairs = _pairs(m=6)
    _collect_file(tmp_path / "A.npz", pairs, 0)
    _collect_file(tmp_path / "B.npz", pairs, 1)
    assert gd.main(["compare", "--data", f"A={tmp_path / 'A.npz'}", "--data", f"B={tmp_path / 'B.npz'}",
                    "--json", str(tmp_path / "c.json")]) == 0
    recs = json.loads((tmp_path / "c.json").read_text())
    assert len(recs) == 6 and recs[0]["pnp_r_deg"]["A-B"] == pytest.approx(0.0, abs=1e-9)
    assert "| A-B |" in capsys.readouterr().out
    # the control: noise draws on exact matches (the demo room's gt matches at --keypoint-noise 0)
    exact = [(T, T, _matches(np.random.default_rng(k), T, 150, 0.0), None) for k, (T, *_) in enumerate(pairs)]
    _collect_file(tmp_path / "E.npz", [(T, Tg, a) for T, Tg, a, _ in exact], 0)
    assert gd.main(["control", str(tmp_path / "E.npz"), "--noise", "0.5", "--seeds", "1", "2",
                    "--json", str(tmp_path / "k.json")]) == 0
    recs = json.loads((tmp_path / "k.json").read_text())
    assert len(recs) == 6
    assert all(r["couples"]["seed1-seed2"]["chi2"] < 25 for r in recs)
    assert 0.1 < np.median([r["scale_px"]["seed1"] for r in recs]) < 0.6
    with pytest.raises(SystemExit, match="two or more"):
        gd.main(["compare", "--data", f"A={tmp_path / 'A.npz'}"])
