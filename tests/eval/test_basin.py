"""``nerfels.eval.basin`` and ``nerfels basin``: every start lies at exactly its cell's
translation and rotation from the centre, in directions reproducible by seed; a small
basin run (planar, gt features, tiny synthetic pair) writes strict JSON whose starts are
the grid and whose errors are those of the stored final poses against the stored ground
truth (itself the frames' relative pose), and a PNG of the asked size; bad values are
one-line errors that leave no output."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from nerfels.cli import main
from nerfels.errors import ConfigError
from nerfels.eval.basin import BasinConfig, basin_starts, cell_shares, grid_magnitudes, start_seed
from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose
from nerfels.solve.joint import perturb_pose


def _centre() -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    T[:3, 3] = [0.4, -0.1, 1.2]
    return T


def test_grid_magnitudes_are_even_from_zero_and_the_start_itself_for_one_cell():
    ts, rs = grid_magnitudes(BasinConfig(grid=5, max_t_m=0.2, max_r_deg=10.0))
    np.testing.assert_allclose(ts, [0.0, 0.05, 0.1, 0.15, 0.2], atol=1e-15)
    np.testing.assert_allclose(rs, [0.0, 2.5, 5.0, 7.5, 10.0], atol=1e-15)
    ts, rs = grid_magnitudes(BasinConfig(grid=1, max_t_m=0.07, max_r_deg=3.0))
    assert ts.tolist() == [0.0] and rs.tolist() == [0.0]  # --grid 1: the start itself
    (start,) = basin_starts(np.eye(4), BasinConfig(grid=1, per_cell=1, max_t_m=0.07, max_r_deg=3.0))
    np.testing.assert_allclose(start.T_query_ref_init, np.eye(4), atol=1e-12)


def test_every_start_is_exactly_its_cells_perturbation_and_reproducible_by_seed():
    config = BasinConfig(grid=3, max_t_m=0.3, max_r_deg=12.0, per_cell=4, seed=7)
    T0 = _centre()
    starts = basin_starts(T0, config)
    ts, rs = grid_magnitudes(config)
    assert len(starts) == 3 * 3 * 4
    assert sorted({(s.i_t, s.i_r, s.k) for s in starts}) == [(i, j, k) for i in range(3) for j in range(3)
                                                              for k in range(4)]
    for s in starts:
        assert (s.t_init_m, s.r_init_deg) == (ts[s.i_t], rs[s.i_r])
        t, r = pose_errors_np(s.T_query_ref_init, T0)
        assert abs(t - s.t_init_m) < 1e-9 and abs(r - s.r_init_deg) < 1e-9, (s.i_t, s.i_r, t, r)
        assert s.seed == start_seed(config, s.i_t, s.i_r, s.k) == (7, s.i_t, s.i_r, s.k)
        np.testing.assert_array_equal(s.T_query_ref_init, perturb_pose(T0, s.t_init_m, s.r_init_deg, s.seed))
    # the same config gives the same starts; the starts of one cell point different ways
    again = basin_starts(T0, config)
    for a, b in zip(starts, again):
        np.testing.assert_array_equal(a.T_query_ref_init, b.T_query_ref_init)
    corner = [s.T_query_ref_init[:3, 3] - T0[:3, 3] for s in starts if (s.i_t, s.i_r) == (2, 2)]
    dirs = np.array(corner) / 0.3
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-12)
    assert np.abs(dirs @ dirs.T - np.eye(4)).max() > 1e-3  # not one direction repeated
    other = basin_starts(T0, config.replace(seed=8))
    assert not np.allclose(other[-1].T_query_ref_init, starts[-1].T_query_ref_init)


def test_cell_shares_count_converged_runs_per_cell():
    config = BasinConfig(grid=2, per_cell=2)
    runs = [{"cell": [0, 0], "converged": True}, {"cell": [0, 0], "converged": False},
            {"cell": [1, 0], "converged": True}]
    share, n = cell_shares(runs, config)
    assert n.tolist() == [[2, 0], [1, 0]]
    assert share[0, 0] == 0.5 and share[1, 0] == 1.0 and np.isnan(share[0, 1]) and np.isnan(share[1, 1])


def test_basin_centre_reads_the_new_key_and_an_older_files():
    """The grid's centre is ``T_query_ref_start`` / ``start_errors``; a basin.json written before
    they were named so holds it under ``T_query_ref_pnp`` / ``pnp_errors`` (whatever the start),
    and ``basin_centre`` reads both; a file with neither, or a malformed centre, is a one-line
    error naming the key."""
    from nerfels.errors import ConfigError
    from nerfels.eval.basin import CENTRE_KEY, basin_centre

    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.3]
    err = {"t_err_m": 0.01, "r_err_deg": 0.5}
    new_doc = {"start": "gt", CENTRE_KEY: T.tolist(), "start_errors": err}
    old_doc = {"start": "gt", "T_query_ref_pnp": T.tolist(), "pnp_errors": err}
    for doc in (new_doc, old_doc):
        T_c, e = basin_centre(json.loads(json.dumps(doc)))
        np.testing.assert_array_equal(T_c, T)
        assert e == err
    # a document with both (none is written so) reads the new key
    both = {**old_doc, CENTRE_KEY: np.eye(4).tolist(), "start_errors": {"t_err_m": 0.0, "r_err_deg": 0.0}}
    np.testing.assert_array_equal(basin_centre(both)[0], np.eye(4))
    with pytest.raises(ConfigError, match="no grid centre"):
        basin_centre({"start": "pnp"})
    with pytest.raises(ConfigError, match="T_query_ref_pnp must be a finite 4 x 4"):
        basin_centre({"T_query_ref_pnp": [[1.0, 0.0], [0.0, 1.0]]})


@pytest.mark.parametrize("field,value", [("grid", 0), ("max_t_m", -0.1), ("max_r_deg", -1.0), ("max_r_deg", 200.0),
                                         ("per_cell", 0), ("max_t_m", float("nan"))])
def test_config_refuses_bad_values(field, value):
    with pytest.raises(ConfigError, match=f"BasinConfig.{field} must be"):
        BasinConfig(**{field: value})


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory) -> Path:
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("basin") / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=3, width=160, height=120), progress=False)
    return root


def _strict_json(path: Path) -> dict:
    def refuse(token):
        raise AssertionError(f"{path}: non-strict JSON token {token}")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_small_basin_run_writes_the_grid_its_errors_and_the_map(seq_path, tmp_path, capsys):
    from nerfels.data.readers import open_sequence

    out = tmp_path / "b"
    rc = main(["basin", str(seq_path), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt",
               "--option", "iters=12", "--grid", "2", "--per-cell", "1", "--max-t", "0.1", "--max-r", "4",
               "--no-progress", "--out", str(out)])
    assert rc == 0
    assert "of 4 starts converged" in capsys.readouterr().out
    doc = _strict_json(out / "basin.json")
    assert doc["method"] == "planar" and doc["complete"] is True and len(doc["runs"]) == 4
    assert doc["grid"] == {"t_init_m": [0.0, 0.1], "r_init_deg": [0.0, 4.0]}
    seq = open_sequence(seq_path)
    T_gt = relative_pose(seq[0].T_world_cam, seq[1].T_world_cam)
    np.testing.assert_allclose(doc["T_query_ref_gt"], T_gt, atol=1e-12)
    T_pnp = np.array(doc["T_query_ref_start"])  # the centre: PnP's pose here
    cells = set()
    for run in doc["runs"]:
        i_t, i_r = run["cell"]
        cells.add((i_t, i_r))
        assert (run["t_init_m"], run["r_init_deg"]) == (doc["grid"]["t_init_m"][i_t], doc["grid"]["r_init_deg"][i_r])
        t0, r0 = pose_errors_np(np.array(run["T_query_ref_init"]), T_pnp)
        assert abs(t0 - run["t_init_m"]) < 1e-9 and abs(r0 - run["r_init_deg"]) < 1e-9
        assert run["status"] == "ok", run["reason"]
        t, r = pose_errors_np(np.array(run["T_query_ref"]), T_gt)
        assert run["t_err_m"] == pytest.approx(t, abs=1e-12) and run["r_err_deg"] == pytest.approx(r, abs=1e-9)
        assert run["converged"] == (t <= 0.05 and r <= 1.0)
        assert run["seconds"] > 0
    assert cells == {(0, 0), (0, 1), (1, 0), (1, 1)}
    # the unperturbed start is PnP on exact gt matches: it stays converged
    assert doc["runs"][0]["cell"] == [0, 0] and doc["runs"][0]["converged"]
    share = np.array(doc["share_converged"])
    for (i_t, i_r) in cells:
        (run,) = [r for r in doc["runs"] if r["cell"] == [i_t, i_r]]
        assert share[i_t, i_r] == float(run["converged"])
    png = (out / "basin.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and struct.unpack(">II", png[16:24]) == (640, 560)


@pytest.mark.parametrize("argv,expected", [
    (["--grid", "0"], "--grid must be an integer in [1, 25], got 0"),
    (["--max-t", "-0.5"], "--max-t must be >= 0 metres, got -0.5"),
    (["--max-r", "-2"], "--max-r must be in [0, 180] degrees, got -2.0"),
    (["--per-cell", "0"], "--per-cell must be an integer in [1, 20], got 0"),
    (["--method", "pnp"], "method 'pnp' has no PnP stage to start from a given pose"),
    (["--option", "init_perturb_m=0.1"], "nerfels basin perturbs the start itself"),
])
def test_bad_values_are_one_line_errors_and_write_nothing(seq_path, tmp_path, capsys, argv, expected):
    out = tmp_path / "b"
    base = ["basin", str(seq_path), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt",
            "--no-progress", "--out", str(out)]
    assert main(base + argv) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("nerfels basin: error:") and expected in err, err
    assert not (out / "basin.json").exists()
