"""scripts/blend_ends.py (docs/results.md §3.68): blends of two runs' poses and their errors against
a dataset's truth, on poses whose answers are known in closed form."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.helpers import load_script
from tests.viz.helpers import tiny_sequence


@pytest.fixture(scope="module")
def be():
    return load_script("blend_ends")


def _pose(rotvec_deg, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    T[:3, 3] = t
    return T


def test_blend_ends_and_midpoint(be):
    A, B = _pose([0, 0, 0], [0, 0, 0]), _pose([0, 0, 2.0], [0.02, 0, 0])
    np.testing.assert_allclose(be.blend(A, B, 0.0), A, atol=1e-12)
    np.testing.assert_allclose(be.blend(A, B, 1.0), B, atol=1e-12)
    np.testing.assert_allclose(be.blend(A, B, 0.25), _pose([0, 0, 0.5], [0.005, 0, 0]), atol=1e-12)


def test_errors_are_least_at_the_planted_weight(be):
    rng = np.random.default_rng(0)
    A, B, truth = {}, {}, {}
    for i in range(5):
        k = ("r", str(i))
        A[k] = _pose(rng.normal(size=3), rng.normal(size=3) * 0.01)
        B[k] = _pose(rng.normal(size=3), rng.normal(size=3) * 0.01)
        truth[k] = be.blend(A[k], B[k], 0.3)
    w = np.linspace(0, 1, 11)
    keys, errs = be.blend_errors(A, B, truth, w)
    assert len(keys) == 5
    np.testing.assert_allclose(errs[:, 3], 0.0, atol=1e-9)
    # rotation error along the geodesic is linear in |w - 0.3|: 0.7 of A-to-B's angle at w = 1
    ang = [np.degrees(Rotation.from_matrix(A[k][:3, :3].T @ B[k][:3, :3]).magnitude()) for k in keys]
    np.testing.assert_allclose(errs[:, -1, 0], 0.7 * np.array(ang), rtol=1e-9)
    np.testing.assert_allclose(errs[:, 0, 0], 0.3 * np.array(ang), rtol=1e-9)


def _results(path, poses):
    path.mkdir()
    pairs = [{"ref": r, "query": q, "status": "ok", "T_query_ref": T.tolist()} for (r, q), T in poses.items()]
    pairs.append({"ref": "x", "query": "y", "status": "failed", "T_query_ref": None})
    (path / "results.json").write_text(json.dumps({"pairs": pairs}))
    return str(path / "results.json")


def test_main_against_a_real_sequence(be, tmp_path_factory, capsys):
    from nerfels.data.readers import open_sequence
    from nerfels.geometry.numpy_ops import relative_pose

    root = tiny_sequence(tmp_path_factory, "blend", frames=3)
    seq = open_sequence(root)
    n = seq.names
    gt = {(n[0], n[1]): relative_pose(seq[n[0]].T_world_cam, seq[n[1]].T_world_cam),
          (n[1], n[2]): relative_pose(seq[n[1]].T_world_cam, seq[n[2]].T_world_cam)}
    # A is off by +1 deg about z, B by -1 deg: the midpoint is the truth
    off = {+1: _pose([0, 0, 1.0], [0.01, 0, 0]), -1: _pose([0, 0, -1.0], [-0.01, 0, 0])}
    tmp = tmp_path_factory.mktemp("runs")
    a = _results(tmp / "a", {k: off[+1] @ T for k, T in gt.items()})
    b = _results(tmp / "b", {k: off[-1] @ T for k, T in gt.items()})
    out = tmp / "blend.json"
    assert be.main([str(root), a, b, "--steps", "4", "--json", str(out)]) == 0
    table = json.loads(out.read_text())
    assert table["pairs"] == 2 and table["best_w"] == 0.5
    rows = {r["w"]: r for r in table["rows"]}
    assert rows[0.5]["r_deg"] == pytest.approx(0.0, abs=1e-6)
    assert rows[0.0]["r_deg"] == pytest.approx(1.0, abs=1e-3)
    assert rows[0.5]["nearer_r"] == 2
    assert "picked after the fact" in capsys.readouterr().out


def test_runs_with_no_common_pair_fail_in_one_line(be, tmp_path_factory):
    root = tiny_sequence(tmp_path_factory, "blend-none", frames=2)
    tmp = tmp_path_factory.mktemp("runs-none")
    a = _results(tmp / "a", {("p", "q"): np.eye(4)})
    b = _results(tmp / "b", {("s", "t"): np.eye(4)})
    with pytest.raises(SystemExit, match="share no solved pair"):
        be.main([str(root), a, b])
    with pytest.raises(SystemExit, match="not a readable results.json"):
        be.main([str(root), str(tmp / "missing.json"), b])
