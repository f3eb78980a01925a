"""scripts/c2f16_table.py (docs/results.md §3.70): the distances between two runs' ends, the stages at the
iteration cap and the subset of a run, on hand-built results whose figures are known."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def ct():
    return load_script("c2f16_table")


def _pose(deg_y: float, centre_cm: tuple) -> list:
    """A ``T_query_ref`` rotating deg_y about y whose query camera centre (in the reference) is centre_cm."""
    c, s = np.cos(np.radians(deg_y)), np.sin(np.radians(deg_y))
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ (np.asarray(centre_cm, np.float64) / 100)
    return T.tolist()


def _pair(q, r, t_cm, T, refine=None, warm=None, iters=50):
    ex = {"refine": refine or {"converged": "lm_step_tol", "iterations": 10}, "joint_config": {"iters": iters}}
    if warm is not None:
        ex["warm_starts"] = warm
    return {"ref": "a", "query": q, "status": "ok", "r_err_deg": r, "t_err_m": t_cm / 100, "T_query_ref": T,
            "extras": ex}


def _write(path, pairs):
    path.mkdir(parents=True)
    (path / "results.json").write_text(json.dumps({"pairs": pairs, "complete": True, "summary": {"x": 1}}))
    return str(path)


def test_distance_is_the_rotation_angle_and_the_camera_centre_gap(ct):
    # a rotation about y of 2 deg against 0.5 deg, centres 3 cm apart along x and 4 along z: 1.5 deg / 5 cm,
    # whatever the shared rotation does to the translation part of T (which alone would not give 5 cm)
    r, t = ct.distance(_pose(2.0, (10, 0, 0)), _pose(0.5, (7, 0, 4)))
    assert r == pytest.approx(1.5, abs=1e-9)
    assert t == pytest.approx(5.0, abs=1e-9)
    assert ct.distance(_pose(1.0, (1, 2, 3)), _pose(1.0, (1, 2, 3))) == pytest.approx((0.0, 0.0), abs=1e-6)


def test_caps_counts_the_solve_the_levels_and_the_stages(ct):
    # levels start at 0, 50, 62: the first ran its 50 (the cap), the second 12, the last 50 to 112
    levels = [{"sigma": 4.0, "start_step": 0}, {"sigma": 1.0, "start_step": 50}, {"sigma": 0.0, "start_step": 62}]
    p = _pair("q", 1, 1, _pose(0, (0, 0, 0)), refine={"converged": "", "iterations": 112, "levels": levels},
              warm=[{"lm_fd_step": 0.004, "converged": ""}, {"lm_fd_step": 0.001, "converged": "lm_step_tol"}])
    assert ct.caps(p) == {"solve": True, "levels": 2, "stages": 1}
    q = _pair("q", 1, 1, _pose(0, (0, 0, 0)), refine={"converged": "lm_cost_tol", "iterations": 30})
    assert ct.caps(q) == {"solve": False, "levels": 0, "stages": 0}
    # a capped level needs the config's own cap: 200 iterations are not reached by 112 steps
    assert ct.caps({**p, "extras": {**p["extras"], "joint_config": {"iters": 200}}})["levels"] == 0


def test_row_medians_ratios_and_distances(ct, tmp_path):
    z = (0, 0, 0)
    pnp = {k: _pair(k, r, t, _pose(0, z)) for k, r, t in (("1", 0.4, 2.0), ("2", 0.2, 1.0), ("3", 0.6, 3.0))}
    gt0 = {k: _pair(k, 0.1, 1.0, _pose(0, z)) for k in "123"}
    # from PnP: each end 1, 2, 3 deg / 0 cm from gt0's; its own from-truth end 0.5 deg beyond gt0's
    run = {k: _pair(k, 0.1 * i, i, _pose(float(i), z), refine={"converged": "" if i == 1 else "x"})
           for i, k in ((1, "1"), (2, "2"), (3, "3"))}
    own = {k: _pair(k, 0.05, 0.5, _pose(0.5, (0, 0, 2))) for k in "123"}
    r = ct.row(pnp, gt0, run, own, ["1", "2", "3"])
    assert r["n"] == 3 and r["r"] == pytest.approx(0.2) and r["t"] == pytest.approx(2.0)
    assert r["ratio_r"] == pytest.approx(0.2 / 0.4) and r["ratio_t"] == pytest.approx(2.0 / 2.0)
    assert r["to_gt0_r"] == pytest.approx(2.0) and r["to_gt0_t"] == pytest.approx(0.0, abs=1e-9)
    assert r["to_own_r"] == pytest.approx(1.5) and r["to_own_t"] == pytest.approx(2.0)
    assert r["gt_moved_r"] == pytest.approx(0.5) and r["gt_moved_t"] == pytest.approx(2.0)
    assert r["cap_solve"] == 1 and r["cap_any"] == 1
    assert "to_own_r" not in ct.row(pnp, gt0, run, None, ["1", "2", "3"])
    # the twin ends 1.5 deg from gt0's on every pair: the run is nearer on pair 1 (1 deg), farther on 2, 3
    twin = {k: _pair(k, 0.1, 1.0, _pose(1.5, z)) for k in "123"}
    near, far, p = ct.row(pnp, gt0, run, None, ["1", "2", "3"], twin)["nearer_r"]
    assert (near, far) == (1, 2) and p == pytest.approx(1.0)


def test_subset_keeps_the_listed_pairs_and_refuses_missing_ones(ct, tmp_path):
    run = _write(tmp_path / "run", [_pair(q, 1, 1, _pose(0, (0, 0, 0))) for q in ("00001", "00002", "00003")])
    csv = tmp_path / "p.csv"
    csv.write_text("ref,query,overlap\na,00001,0.5\na,00003,0.4\n")

    a = argparse.Namespace(run=run, pairs=str(csv), out=str(tmp_path / "out"))
    ct.subset(a)
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    assert [p["query"] for p in res["pairs"]] == ["00001", "00003"] and res["complete"] and "summary" not in res
    csv.write_text("ref,query\na,00001\na,00009\n")
    a.out = str(tmp_path / "out2")
    with pytest.raises(SystemExit, match="1 of the 2 pairs"):
        ct.subset(a)
