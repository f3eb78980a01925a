"""scripts/mean_ends.py's averages against closed forms: the chordal mean of rotations spread
symmetrically about one is that one, of one rotation is itself; the mean pose's centre is the mean
of the centres (not of the translations); the distance of a pose from itself is 0 and from a known
offset is that offset."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tests.helpers import load_script


def _script():
    return load_script("mean_ends")


def _pose(R: np.ndarray, centre: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ centre
    return T


def test_symmetric_rotations_average_to_their_centre():
    m = _script()
    R0 = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    d = Rotation.from_rotvec([0.0, 0.02, -0.01]).as_matrix()
    Rs = np.stack([R0 @ d, R0 @ d.T])
    assert np.allclose(m.rotation_mean(Rs), R0, atol=1e-12)
    assert np.allclose(m.rotation_mean(R0[None]), R0, atol=1e-12)
    # an asymmetric set does not average to R0 (the test can fail)
    assert not np.allclose(m.rotation_mean(np.stack([R0 @ d, R0])), R0, atol=1e-6)


def test_mean_pose_takes_the_mean_centre():
    m = _script()
    R1 = Rotation.from_rotvec([0.01, 0.0, 0.0]).as_matrix()
    R2 = Rotation.from_rotvec([-0.01, 0.0, 0.0]).as_matrix()
    c1, c2 = np.array([0.1, 0.2, 0.3]), np.array([0.3, -0.2, 0.1])
    T = m.pose_mean(np.stack([_pose(R1, c1), _pose(R2, c2)]))
    assert np.allclose(T[:3, :3], np.eye(3), atol=1e-12)
    assert np.allclose(-T[:3, :3].T @ T[:3, 3], (c1 + c2) / 2, atol=1e-12)
    # the mean of the translations would differ here: the rotations differ
    t_mean = (_pose(R1, c1)[:3, 3] + _pose(R2, c2)[:3, 3]) / 2
    assert not np.allclose(T[:3, 3], t_mean, atol=1e-6)


def test_distance_reads_a_known_offset():
    m = _script()
    R = Rotation.from_rotvec([0.2, 0.1, -0.3]).as_matrix()
    A = _pose(R, np.array([0.5, 0.0, 1.0]))
    B = _pose(Rotation.from_rotvec(np.radians(0.7) * np.array([0, 0, 1.0])).as_matrix() @ R, np.array([0.5, 0.03, 1.0]))
    r, t = m.distance(A, A)
    assert r == 0.0 and t == 0.0
    r, t = m.distance(A, B)
    assert np.isclose(r, 0.7, atol=1e-9) and np.isclose(t, 3.0, atol=1e-9)


def test_the_chordal_mean_is_a_rotation_when_the_sum_is_nearest_a_reflection():
    # three half-turns about x, y and z (slightly unequal) sum to about -I, whose nearest
    # orthogonal matrix is a reflection: the mean must be the best *rotation*, det +1,
    # with tr(R^T S) no smaller than that of any sampled rotation
    m = _script()
    Rs = np.stack([Rotation.from_rotvec(a * np.eye(3)[i]).as_matrix()
                   for i, a in enumerate(np.radians([178.0, 179.0, 180.0]))])
    S = Rs.sum(0)
    assert np.linalg.det(S) < 0
    R = m.rotation_mean(Rs)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0, atol=1e-12)
    best = np.trace(R.T @ S)
    samples = Rotation.random(20000, random_state=0).as_matrix()
    assert best >= np.einsum("kji,ji->k", samples, S).max() - 1e-12


def test_report_reads_each_run_against_t_query_ref_on_the_pairs_every_run_solved(tmp_path, monkeypatch):
    # two runs whose poses are the truth turned by +1 and -1 degree about z on the query
    # side (T = Rz G): each errs 1 degree and 2 |t_xy| sin(0.5 deg) in translation, their
    # centres are the truth's, so their mean is the truth (0 / 0) and they lie 2 degrees and
    # 0 cm apart; a pair one run failed (its fallback pose stored) is left out
    import json
    import types

    import nerfels.data

    m = _script()
    A = _pose(Rotation.from_rotvec([0.2, -0.4, 0.1]).as_matrix(), np.array([1.0, -0.5, 2.0]))
    G = _pose(Rotation.from_rotvec([0.05, 0.3, -0.2]).as_matrix(), np.array([0.3, 0.1, -0.2]))
    frames = {"r": A, "q": A @ np.linalg.inv(G), "x": A @ np.linalg.inv(G) @ np.linalg.inv(G)}
    assert np.allclose(np.linalg.inv(frames["q"]) @ frames["r"], G)
    seq = types.SimpleNamespace(find_frame=lambda name: types.SimpleNamespace(T_world_cam=frames[name]))
    monkeypatch.setattr(nerfels.data, "open_sequence", lambda path: seq)
    theta = np.radians(1.0)
    runs = []
    for sign, other in ((1, "failed"), (-1, "ok")):
        Rz = np.eye(4)
        Rz[:3, :3] = Rotation.from_rotvec([0.0, 0.0, sign * theta]).as_matrix()
        pairs = [{"ref": "r", "query": "q", "status": "ok", "T_query_ref": (Rz @ G).tolist()},
                 {"ref": "q", "query": "x", "status": other, "T_query_ref": np.eye(4).tolist()}]
        run = tmp_path / f"run{sign}"
        run.mkdir()
        (run / "results.json").write_text(json.dumps({"pairs": pairs}))
        runs.append(run)
    doc = m.report("unused", runs)
    assert doc["pairs"] == 1
    t_err_cm = 100.0 * 2.0 * np.linalg.norm(G[:2, 3]) * np.sin(theta / 2)
    for run in runs:
        r, t = doc["median_error"][str(run)]
        assert np.isclose(r, 1.0, atol=1e-9) and np.isclose(t, t_err_cm, atol=1e-9)
    assert np.allclose(doc["median_error"]["mean"], [0.0, 0.0], atol=1e-6)
    (between,) = doc["median_between"].values()
    assert np.isclose(between[0], 2.0, atol=1e-9) and np.isclose(between[1], 0.0, atol=1e-9)


def test_error_vectors_read_a_known_rotation_and_centre_offset():
    m = _script()
    R = Rotation.from_rotvec([0.2, 0.1, -0.3]).as_matrix()
    G = _pose(R, np.array([0.5, 0.0, 1.0]))
    axis = np.array([2.0, -1.0, 2.0]) / 3.0
    T = _pose(Rotation.from_rotvec(np.radians(0.4) * axis).as_matrix() @ R, np.array([0.5, -0.02, 1.01]))
    r, c = m.error_vectors(T, G)
    assert np.allclose(r, 0.4 * axis, atol=1e-9)  # log(R_T R_G^T): the truth's chart, in degrees
    assert np.allclose(c, [0.0, -2.0, 1.0], atol=1e-9)
    assert np.isclose(np.linalg.norm(r), m.distance(T, G)[0], atol=1e-9)
    assert m.cosine(np.array([1.0, 0, 0]), np.array([0, 2.0, 0])) == 0.0
    assert np.isclose(m.cosine(np.array([1.0, 1, 0]), np.array([-2.0, -2, 0])), -1.0)
    assert m.cosine(np.zeros(3), np.ones(3)) == 0.0


def _drifted(G: np.ndarray, rotvec_deg: np.ndarray, dc_m: np.ndarray) -> np.ndarray:
    """G moved by a rotation ``rotvec_deg`` in the truth's chart and its centre by ``dc_m``."""
    R = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix() @ G[:3, :3]
    return _pose(R, -G[:3, :3].T @ G[:3, 3] + dc_m)


def test_two_groups_sharing_a_drift_err_the_same_way_and_opposite_drifts_do_not(tmp_path, monkeypatch):
    """Group A: every run the truth moved by +d (their mean is that pose); group B: two runs +d +/- n
    (their chordal mean is +d exactly, by symmetry), then a group C at -d: the means' distance and the
    cosine between their error vectors against closed forms (0 and 1; 2|d| and -1)."""
    import json
    import types

    m = _script()
    frames = {f"{i:05d}": _pose(Rotation.from_rotvec([0.1 * i, -0.05, 0.2]).as_matrix(), np.array([0.1 * i, 0.0, 0.3]))
              for i in range(4)}
    T_world_cam = {k: np.linalg.inv(v) for k, v in frames.items()}
    fake = types.SimpleNamespace(find_frame=lambda name: types.SimpleNamespace(T_world_cam=T_world_cam[name]))
    import nerfels.data

    monkeypatch.setattr(nerfels.data, "open_sequence", lambda dataset: fake)
    pairs = [("00000", "00001"), ("00002", "00003")]
    d_r, d_c = np.array([0.3, 0.0, -0.4]), np.array([0.01, 0.0, 0.0])  # |d_r| = 0.5 deg
    n_r = np.array([0.0, 0.2, 0.0])

    def run(name, rot, dc):
        rows = []
        for ref, query in pairs:
            G = frames[query] @ np.linalg.inv(frames[ref])  # T_query_ref
            rows.append({"ref": ref, "query": query, "status": "ok", "T_query_ref": _drifted(G, rot, dc).tolist()})
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps({"pairs": rows}))
        return tmp_path / name

    A = [run("a1", d_r, d_c), run("a2", d_r, d_c)]
    B = [run("b1", d_r + n_r, d_c), run("b2", d_r - n_r, d_c)]
    C = [run("c1", -d_r, -d_c), run("c2", -d_r, -d_c)]
    same = m.compare_groups("x", A, B)
    assert same["pairs"] == 2
    # B's two rotations are symmetric about +d only to first order (n and d do not commute)
    assert same["median"]["between_r_deg"] < 0.01 and same["median"]["cos_r"] > 0.9999
    assert np.isclose(same["median"]["a_r_deg"], 0.5, atol=1e-9)
    assert np.isclose(same["median"]["between_c_cm"], 0.0, atol=1e-9) and np.isclose(same["median"]["cos_c"], 1.0)
    opposite = m.compare_groups("x", A, C)
    assert np.isclose(opposite["median"]["between_r_deg"], 1.0, atol=1e-9)
    assert np.isclose(opposite["median"]["cos_r"], -1.0) and opposite["cos_r_positive"] == 0
    assert np.isclose(opposite["median"]["between_c_cm"], 2.0, atol=1e-9)


def _runs_with_drifts(tmp_path, monkeypatch, drifts: dict[str, dict[tuple[str, str], tuple]]) -> dict[str, object]:
    """Runs ``name -> {pair: (rotvec_deg, centre offset m) or None (failed)}`` on four frames of
    a fake sequence (``nerfels.data.open_sequence`` patched): each run's folder by name."""
    import json
    import types

    import nerfels.data

    frames = {f"{i:05d}": _pose(Rotation.from_rotvec([0.1 * i, -0.05, 0.2]).as_matrix(), np.array([0.1 * i, 0.0, 0.3]))
              for i in range(4)}
    T_world_cam = {k: np.linalg.inv(v) for k, v in frames.items()}
    fake = types.SimpleNamespace(find_frame=lambda name: types.SimpleNamespace(T_world_cam=T_world_cam[name]))
    monkeypatch.setattr(nerfels.data, "open_sequence", lambda dataset: fake)
    out = {}
    for name, per_pair in drifts.items():
        rows = []
        for (ref, query), drift in per_pair.items():
            G = frames[query] @ np.linalg.inv(frames[ref])
            T = G if drift is None else _drifted(G, np.asarray(drift[0], float), np.asarray(drift[1], float))
            rows.append({"ref": ref, "query": query, "status": "failed" if drift is None else "ok",
                         "T_query_ref": T.tolist()})
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps({"pairs": rows}))
        out[name] = tmp_path / name
    return out


P1, P2 = ("00000", "00001"), ("00002", "00003")


def test_vs_reads_the_pairs_every_run_of_both_groups_solved_and_counts_each_direction_apart(tmp_path, monkeypatch):
    """B's second run failed the second pair: only the first pair is compared (a pair group A
    and B's first run solved is not every run's).  On it both groups err the same way in
    rotation and opposite ways in the centre: positive rotation cosines 1, positive centre
    cosines 0."""
    m = _script()
    d_r, d_c = [0.3, 0.0, -0.4], [0.01, 0.0, 0.0]
    minus = [-0.01, 0.0, 0.0]
    runs = _runs_with_drifts(tmp_path, monkeypatch, {
        "a1": {P1: (d_r, d_c), P2: (d_r, d_c)}, "a2": {P1: (d_r, d_c), P2: (d_r, d_c)},
        "b1": {P1: (d_r, minus), P2: (d_r, minus)}, "b2": {P1: (d_r, minus), P2: None}})
    vs = m.compare_groups("x", [runs["a1"], runs["a2"]], [runs["b1"], runs["b2"]])
    assert vs["pairs"] == 1 and [r["pair"] for r in vs["per_pair"]] == [list(P1)]
    assert (vs["cos_r_positive"], vs["cos_c_positive"]) == (1, 0)
    assert np.isclose(vs["median"]["cos_r"], 1.0) and np.isclose(vs["median"]["cos_c"], -1.0)


def test_main_prints_the_first_groups_mean_as_a_and_the_vs_groups_as_b(tmp_path, monkeypatch, capsys):
    """Group A errs 0.5 degrees (its runs' mean), group B 1.0: ``main`` prints them in that
    order, and its JSON says which folders each group held."""
    import json

    m = _script()
    small, big, c0 = [0.3, 0.0, -0.4], [0.6, 0.0, -0.8], [0.0, 0.0, 0.0]
    runs = _runs_with_drifts(tmp_path, monkeypatch, {
        "a1": {P1: (small, c0)}, "a2": {P1: (small, c0)}, "b1": {P1: (big, c0)}, "b2": {P1: (big, c0)}})
    out = tmp_path / "vs.json"
    assert m.main(["x", str(runs["a1"]), str(runs["a2"]), "--vs", str(runs["b1"]), str(runs["b2"]),
                   "--json", str(out)]) == 0
    said = capsys.readouterr().out
    assert "the mean of the 2 runs (A) against the mean of the 2 --vs runs (B), 1 pairs every run solved:" in said
    assert "error A 0.500 deg / 0.00 cm, B 1.000 / 0.00; A to B 0.500 / 0.00" in said
    doc = json.loads(out.read_text())
    assert doc["vs"]["group_a"] == [str(runs["a1"]), str(runs["a2"])]
    assert doc["vs"]["group_b"] == [str(runs["b1"]), str(runs["b2"])]
