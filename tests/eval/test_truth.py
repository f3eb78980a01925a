"""``nerfels.eval.truth``: the truth of an exact synthetic room reads ``consistent`` (its
Sampson residual the optimum's), a 0.5 deg rotation planted in one frame's pose file
reads ``disputed`` on the pairs using that frame with 0.5 deg measured, too few matches
read ``unknown``, the summary counts and the viewer's words; on HoloLens (skipped without
the shared data) holo-22's first three pairs read ``disputed`` as docs/results.md §3.32
measured."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nerfels.data.readers import open_sequence
from nerfels.eval.truth import TruthConfig, check_matches, check_pairs, chi2_point, summarise, verdict_text
from nerfels.geometry.numpy_ops import relative_pose
from nerfels.methods import MethodContext, get_method

# A 48-frame room (7.5 deg of orbit a frame) and pairs 3 frames apart.  Not frame 6 -> 9: at 0.5 px
# of noise its exact truth reads chi2 231 (likelihood ratio 28), the linearised covariance in the
# curved rotation-translation valley of a narrow view (docs/results.md §3.75, "Limits seen"); at
# this test's 0.1 px it reads 13, still a 5% tail.  A limit of the chi2 test, stated, not hidden.
PAIRS = [("frame-000000", "frame-000003"), ("frame-000003", "frame-000006"), ("frame-000009", "frame-000012"),
         ("frame-000012", "frame-000015"), ("frame-000015", "frame-000018")]
PLANTED = "frame-000012"  # its pose file carries the planted rotation
PLANT_DEG = 0.5
NOISE_PX = 0.1  # the gt matches' query noise (independent, Gaussian: the chi2 test's model); small, so
# that the optimum's formal rotation sigma (~0.05 deg) makes a tolerance on the 0.5 deg meaningful


@pytest.fixture(scope="module")
def rooms(tmp_path_factory):
    """(the exact room, a copy whose PLANTED pose file is rotated by PLANT_DEG about an
    oblique axis of its camera)."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    base = tmp_path_factory.mktemp("truth")
    exact = base / "exact"
    write_synthetic_sequence(exact, SynthConfig(frames=48, width=160, height=120), progress=False)
    planted = base / "planted"
    shutil.copytree(exact, planted)
    f = planted / f"{PLANTED}.pose.txt"
    T = np.loadtxt(f)
    dR = Rotation.from_rotvec(np.radians(PLANT_DEG) * np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5]))
    T[:3, :3] = T[:3, :3] @ dR.as_matrix()  # the camera turned in its own frame
    np.savetxt(f, T, fmt="%.9f")
    return exact, planted


def _gt_matches(seq, ref: str, query: str):
    """The exact room's ``gt`` matches (NOISE_PX query noise) and the PnP stage's outputs."""
    stage = get_method("pnp", MethodContext(features="gt", keypoint_noise_px=NOISE_PX))
    return stage.solve(seq[ref], seq[query])


def _check(st, seq_truth, ref, query, config=TruthConfig()):
    a, b = seq_truth[ref], seq_truth[query]
    T = relative_pose(a.T_world_cam, b.T_world_cam)
    m = st.matches
    points = np.where(st.lifted.valid[:, None], st.lifted.points, np.nan)
    return check_matches(m.xy_ref, m.xy_query, a.K, b.K, T, points_ref=points,
                         inliers=st.inliers if st.pnp.ok else None, config=config, ref=ref, query=query)


def test_the_exact_room_reads_consistent_with_the_optimum_s_residual(rooms):
    exact, _ = rooms
    seq = open_sequence(exact)
    recs = [_check(_gt_matches(seq, r, q), seq, r, q) for r, q in PAIRS]
    for rec in recs:
        e = rec.epipolar
        assert rec.n_inliers >= 80, rec
        assert e.verdict == "consistent", (rec.ref, rec.query, e)
        assert e.dof == 5 and e.chi2 < chi2_point(5, 0.95)
        # the truth's residual is the optimum's within noise: the cost the fit lowers by moving off
        # the truth, in units of the noise variance, is chi2-distributed on 5 dof (the likelihood
        # ratio, under its 99% point); the medians, which the fit does not minimise, agree within
        # 1.5x (its redescending kernel tightens the core of the residuals more than their sum of
        # squares: up to 1.1x on these pairs; the planted 0.5 deg reads over 4x, HoloLens' truth 2.3x)
        assert e.lr < chi2_point(5, 0.99)
        assert 0.8 < e.median_px_truth / e.median_px_optimum < 1.5
        # the residuals' robust scale reads the planted noise (0.1 px per axis; the Sampson
        # distance sees the component across the epipolar line, plus the reference's snap to pixel
        # centres projected)
        assert 0.05 < e.scale_px < 0.3
        assert rec.reprojection is not None and rec.reprojection.dof == 6
    # an exact truth: the mean chi2 near its dof (5), not the hundreds of a wrong one; the
    # likelihood ratio alike
    assert np.mean([r.epipolar.chi2 for r in recs]) < 12
    assert np.mean([r.epipolar.lr for r in recs]) < 12


def test_a_planted_half_degree_is_disputed_and_measured(rooms):
    exact, planted = rooms
    seq, seq_p = open_sequence(exact), open_sequence(planted)
    for r, q in PAIRS:
        st = _gt_matches(seq, r, q)  # the matches see the exact room
        rec = _check(st, seq_p, r, q)
        e = rec.epipolar
        if PLANTED not in (r, q):
            assert e.verdict == "consistent", (r, q, e)
            continue
        assert e.verdict == "disputed", (r, q, e)
        assert e.chi2 > 5 * chi2_point(5, 0.95)
        assert e.p < 1e-6
        assert e.median_px_truth > 4 * e.median_px_optimum
        # the optimum lies within its own estimation error of the exact pose (the exact room's
        # chi2 ~ dof says its formal sigma is right), so its rotation from the planted truth is
        # 0.5 deg up to that error: 3 formal sigmas (sqrt(trace) of the rotation block)
        assert abs(e.r_deg - PLANT_DEG) < 3 * e.sigma_r_deg + 0.01, e
        assert e.sigma_r_deg < 0.1  # so the tolerance is under 0.31 deg
        assert e.lr > 5 * chi2_point(5, 0.95)
        # a detector's over-dispersion divides the chi2 before the test: at a scale of the pair's own
        # chi2 / 5 the same figures read consistent, p and the words follow
        scale = e.chi2 / 5.0
        rec_s = _check(st, seq_p, r, q, TruthConfig(chi2_scale=scale))
        es = rec_s.epipolar
        assert es.verdict == "consistent" and es.chi2 == pytest.approx(e.chi2) and es.chi2_scale == scale
        assert es.p == pytest.approx(0.4159, abs=1e-3)  # P(chi2_5 > 5)
        assert verdict_text(rec_s.to_dict()) == f"truth consistent with the matches (chi2 5.0 after /{scale:g} on 5 dof)"
        assert rec.reprojection.verdict == "disputed"


def test_too_few_matches_read_unknown_and_a_truth_without_translation_too(rooms):
    exact, _ = rooms
    seq = open_sequence(exact)
    st = _gt_matches(seq, *PAIRS[0])
    a, b = seq[PAIRS[0][0]], seq[PAIRS[0][1]]
    T = relative_pose(a.T_world_cam, b.T_world_cam)
    m = st.matches
    rec = check_matches(m.xy_ref[:10], m.xy_query[:10], a.K, b.K, T)
    assert rec.verdict == "unknown" and "15 needed" in rec.epipolar.reason
    assert rec.reprojection is None  # no depth given
    assert verdict_text(rec.to_dict()) == ("truth unknown: 10 of 10 matches within 3 px of the truth's epipolar "
                                           "lines (15 needed)")
    T0 = T.copy()
    T0[:3, 3] = 0
    rec = check_matches(m.xy_ref, m.xy_query, a.K, b.K, T0)
    assert rec.verdict == "unknown" and "no translation" in rec.epipolar.reason


def test_the_depth_free_selection_judges_without_pnp(rooms):
    exact, planted = rooms
    seq, seq_p = open_sequence(exact), open_sequence(planted)
    cfg = TruthConfig(inliers="truth")
    r, q = PAIRS[2]
    assert PLANTED in (r, q)
    rec = _check(_gt_matches(seq, r, q), seq, r, q, cfg)
    assert rec.verdict == "consistent"
    rec_p = _check(_gt_matches(seq, r, q), seq_p, r, q, cfg)
    # the set the planted truth chooses (3 px) still holds most matches, and they reject it
    assert rec_p.verdict == "disputed" and rec_p.n_inliers > 0.8 * rec.n_inliers
    assert abs(rec_p.epipolar.r_deg - PLANT_DEG) < 3 * rec_p.epipolar.sigma_r_deg + 0.01


def test_summary_counts_medians_and_words():
    def rec(verdict, chi2, r):
        e = {"verdict": verdict, "reason": None if verdict != "unknown" else "3 inliers of 4 matches (15 needed)",
             "n": 40, "median_px_truth": 0.5, "median_px_optimum": 0.25, "scale_px": 0.3,
             "chi2": None if verdict == "unknown" else chi2, "dof": 5, "p": 0.01, "r_deg": r, "sigma_r_deg": 0.1,
             "t_dir_deg": 1.0, "t_cm": None, "lr": None if verdict == "unknown" else chi2, "chi2_scale": 1.0}
        return {"ref": "a", "query": "b", "verdict": verdict, "epipolar": e, "reprojection": None}

    recs = [rec("consistent", 3.14, 0.1), rec("disputed", 184.0, 0.432), rec("disputed", 50.0, 0.3),
            rec("unknown", None, None)]
    s = summarise(recs)
    assert s["pairs"] == 4
    assert s["counts"] == {"consistent": 1, "disputed": 2, "unknown": 1}
    assert s["epipolar"]["median_chi2"] == pytest.approx(50.0)  # over the 3 decided pairs
    assert s["epipolar"]["median_r_deg"] == pytest.approx(0.3)
    assert s["epipolar"]["chi2_scale_to_median"] == pytest.approx(50.0 / 4.3515, rel=1e-4)  # chi2_5's median
    assert s["reprojection"] is None
    assert verdict_text(recs[0]) == "truth consistent with the matches (chi2 3.1 on 5 dof)"
    assert verdict_text(recs[1]) == "truth disputed by the matches (chi2 184, 0.43° from their optimum)"
    assert verdict_text(recs[3]) == "truth unknown: 3 inliers of 4 matches (15 needed)"


def test_config_ranges():
    from nerfels.errors import ConfigError

    for bad in (dict(inliers="ransac"), dict(inlier_px=0.0), dict(inlier_px=float("nan")), dict(min_matches=7),
                dict(level=1.0), dict(level=0.4), dict(chi2_scale=0.5), dict(chi2_scale=float("inf"))):
        with pytest.raises(ConfigError):
            TruthConfig(**bad)


def test_holo22_first_three_pairs_are_disputed(shared_data):
    """§3.32: the SIFT matches reject the HoloLens truth depth-free on every holo-22 pair."""
    cache = Path("/work/cache/hololens-000-sift")
    seq = open_sequence(shared_data / "hololens-000")
    pairs = [("00003", "00011"), ("00007", "00011"), ("00007", "00015")]  # holo-22's first three
    recs = list(check_pairs(seq, pairs, match_cache=cache if cache.is_dir() else None))
    for rec in recs:
        assert rec.verdict == "disputed", rec
        assert rec.epipolar.chi2 > 50  # the exact room with SIFT reads ~11
        assert 0.02 < rec.epipolar.r_deg < 1.0


# -- session 18: what its plants found untested (docs/testing.md "Session 18") ------------------------


def test_each_check_is_tested_at_the_chi2_point_of_its_own_dof(rooms):
    """The depth-free check has 5 dof (its point 11.07 at 95%), the depth check 6 (12.59).  With
    ``chi2_scale`` set so the planted pair's divided chi2 lands between the two points, the
    epipolar verdict must be ``disputed`` (a 6-dof point would call it consistent) and the
    reprojection one ``consistent`` (a 5-dof point would dispute it); the p-values are the
    chi2 survival function at the divided value on each dof."""
    from scipy.stats import chi2

    exact, planted = rooms
    seq, seq_p = open_sequence(exact), open_sequence(planted)
    r, q = PAIRS[2]
    st = _gt_matches(seq, r, q)
    rec = _check(st, seq_p, r, q)
    c_epi, c_rep = rec.epipolar.chi2, rec.reprojection.chi2
    assert chi2_point(5, 0.95) < 11.6 < 12.0 < chi2_point(6, 0.95)
    assert c_epi > 11.6 and c_rep > 12.0  # the scales below are at least 1
    e = _check(st, seq_p, r, q, TruthConfig(chi2_scale=c_epi / 11.6)).epipolar
    assert e.verdict == "disputed" and e.dof == 5 and e.p == pytest.approx(chi2.sf(11.6, 5), rel=1e-9)
    e = _check(st, seq_p, r, q, TruthConfig(chi2_scale=c_epi / 10.5)).epipolar
    assert e.verdict == "consistent"
    d = _check(st, seq_p, r, q, TruthConfig(chi2_scale=c_rep / 12.0)).reprojection
    assert d.verdict == "consistent" and d.dof == 6 and d.p == pytest.approx(chi2.sf(12.0, 6), rel=1e-9)
    d = _check(st, seq_p, r, q, TruthConfig(chi2_scale=c_rep / 13.0)).reprojection
    assert d.verdict == "disputed"


def test_the_depth_check_counts_matches_and_measures_centimetres(rooms):
    """``reprojection.n`` is the inliers with depth (a match gives two residuals, counted once);
    ``t_cm`` is the distance between the truth's and the optimum's translations in cm."""
    exact, planted = rooms
    seq, seq_p = open_sequence(exact), open_sequence(planted)
    r, q = PAIRS[3]
    st = _gt_matches(seq, r, q)
    rec = _check(st, seq_p, r, q)
    P = np.where(st.lifted.valid[:, None], st.lifted.points, np.nan)[st.inliers]
    with_depth = int((np.isfinite(P).all(1) & (P[:, 2] > 0)).sum())
    assert rec.reprojection.n == with_depth and with_depth >= 80
    assert rec.epipolar.n == rec.n_inliers == int(st.inliers.sum())
    t_cm = 100.0 * np.linalg.norm(rec.T_reprojection[:3, 3] - rec.T_truth[:3, 3])
    assert rec.reprojection.t_cm == pytest.approx(t_cm, rel=1e-9) and t_cm > 0.01


def test_auto_without_depth_selects_by_the_truth_and_min_matches_is_enough(rooms):
    """``auto`` takes PnP's inliers only where the reference has depth: given inliers but no
    depth, the depth-free selection (matches within 3 px of the truth's lines) is used; ``pnp``
    takes them as given.  ``min_matches`` inliers (15) decide, one fewer reads unknown."""
    exact, _ = rooms
    seq = open_sequence(exact)
    r, q = PAIRS[0]
    st = _gt_matches(seq, r, q)
    a, b = seq[r], seq[q]
    T = relative_pose(a.T_world_cam, b.T_world_cam)
    m = st.matches
    given = np.zeros(len(m.xy_ref), bool)
    given[:20] = True
    free = check_matches(m.xy_ref, m.xy_query, a.K, b.K, T)
    auto = check_matches(m.xy_ref, m.xy_query, a.K, b.K, T, inliers=given)
    assert auto.n_inliers == free.n_inliers > 80 and auto.reprojection is None
    assert check_matches(m.xy_ref, m.xy_query, a.K, b.K, T, inliers=given,
                         config=TruthConfig(inliers="pnp")).n_inliers == 20
    n_min = TruthConfig().min_matches
    at = check_matches(m.xy_ref[:n_min], m.xy_query[:n_min], a.K, b.K, T)
    assert at.n_inliers == n_min and at.verdict != "unknown"
    below = check_matches(m.xy_ref[:n_min - 1], m.xy_query[:n_min - 1], a.K, b.K, T)
    assert below.verdict == "unknown"


def test_summary_medians_are_over_the_decided_pairs_only():
    """An ``unknown`` record carries its inlier count (and nothing else): the medians of the
    decided pairs' figures must not take it in (decided n 40, 50, 60: median 50; with the
    unknown's 3 it would read 45)."""
    def rec(verdict, n, chi2):
        e = {"verdict": verdict, "reason": "3 PnP inliers of 9 matches (15 needed)" if verdict == "unknown" else None,
             "n": n, "median_px_truth": None, "median_px_optimum": None, "scale_px": None, "chi2": chi2,
             "dof": None if chi2 is None else 5, "p": None, "lr": None, "chi2_scale": 1.0, "r_deg": None,
             "sigma_r_deg": None, "t_dir_deg": None, "t_cm": None}
        return {"ref": "a", "query": "b", "verdict": verdict, "epipolar": e, "reprojection": None}

    s = summarise([rec("consistent", 40, 3.0), rec("disputed", 50, 40.0), rec("disputed", 60, 90.0),
                   rec("unknown", 3, None)])
    assert s["epipolar"]["median_n"] == 50.0 and s["epipolar"]["median_chi2"] == 40.0
    assert s["counts"] == {"consistent": 1, "disputed": 2, "unknown": 1}
