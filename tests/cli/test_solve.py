"""``nerfels solve``: the JSON report's documented fields, the text report, the Recorder
saved by ``--save-history`` (inversion and refine steps), and errors a user can act on."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from nerfels.cli import main
from nerfels.solve.events import Recorder

from ..methods.conftest import make_nerfels_scene

FAST = ["--option", "preset=paper", "--option", "iters=10", "--option", "inversion_iters=6", "--option", "inversion_hypotheses=2",
        "--option", "patch_size=8"]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return make_nerfels_scene(tmp_path_factory.getbasetemp())  # shared with tests/methods when run together


def _solve(scene, *extra):
    return ["solve", str(scene.seq), "--ref", "frame-000000", "--query", "frame-000001", "--model", str(scene.model),
            "--features", "gt", "--keypoint-noise", "1", "--threads", "1", *FAST, *extra]


@pytest.fixture(autouse=True)
def _restore_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_json_report_and_history(scene, tmp_path, capsys):
    hist = tmp_path / "run.npz"
    assert main(_solve(scene, "--json", "--save-history", str(hist))) == 0
    rep = json.loads(capsys.readouterr().out)
    for key in ("ref", "query", "method", "status", "reason", "n_matches", "n_inliers", "errors", "seconds",
                "loss_initial", "loss_final", "T_query_ref", "T_query_ref_init", "extras"):
        assert key in rep, key
    assert rep["method"] == "nerfels" and rep["status"] == "ok" and rep["ref"] == "frame-000000"
    for which in ("initial", "final"):
        e = rep["errors"][which]
        assert np.isfinite(e["t_err_m"]) and np.isfinite(e["r_err_deg"])
    assert {"features", "pnp", "select", "invert", "bake", "refine", "total"} == set(rep["seconds"])
    assert set(rep["loss_initial"]) == set(rep["loss_final"]) == {"reprojection", "photometric", "total"}
    assert np.array(rep["T_query_ref"]).shape == (4, 4)
    n = rep["extras"]["n_selected"]
    assert n >= 1 and len(rep["extras"]["inversion"]) == n
    # the errors are those of the reported poses against the ground truth
    from nerfels.data.readers import open_sequence
    from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose

    seq = open_sequence(scene.seq)
    T_gt = relative_pose(seq[0].T_world_cam, seq[1].T_world_cam)
    t, r = pose_errors_np(np.array(rep["T_query_ref"]), T_gt)
    assert rep["errors"]["final"] == pytest.approx({"t_err_m": t, "r_err_deg": r}, rel=1e-12)
    # the recording holds the whole pair
    rec = Recorder.load(hist)
    assert {e.nerfel for e in rec.steps("inversion")} == set(range(n))
    assert len(rec.steps("inversion", nerfel=0)) == 7 and len(rec.steps("refine")) == 11
    np.testing.assert_allclose(rec.steps("refine")[-1].T_query_ref, np.array(rep["T_query_ref"]), atol=1e-12)
    assert rec.history("refine", "total")[0] == pytest.approx(rep["loss_initial"]["total"], rel=1e-12)


def test_text_report_and_other_methods(scene, capsys):
    assert main(["solve", str(scene.seq), "--ref", "0", "--query", "2", "--method", "colour", "--features", "gt",
                 "--option", "preset=paper", "--option", "iters=5"]) == 0
    out = capsys.readouterr().out
    assert "colour on frame-000000 -> frame-000002 (gt): ok" in out
    assert "initial (PnP)" in out and "final" in out and "loss total" in out and "refine" in out
    assert main(["solve", str(scene.seq), "--ref", "0", "--query", "2", "--method", "pnp", "--features", "gt",
                 "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["errors"]["initial"] == rep["errors"]["final"] and rep["loss_initial"] is None


def test_errors_name_the_problem(scene, tmp_path, capsys):
    assert main(["solve", str(scene.seq), "--ref", "frame-000000", "--query", "nope", "--method", "pnp",
                 "--features", "gt"]) == 1
    assert "frame 'nope'" in capsys.readouterr().err
    assert main(["solve", str(scene.seq), "--ref", "0", "--query", "1", "--features", "gt",
                 "--model", str(tmp_path / "missing.pt")]) == 1
    assert "missing.pt" in capsys.readouterr().err
    assert main(["solve", str(scene.seq), "--ref", "0", "--query", "1", "--features", "gt"]) == 1
    assert "--model" in capsys.readouterr().err


@pytest.mark.parametrize("flag, value, problem", [
    ("--save-history", "{folder}", "--save-history {folder}: is a folder; name the file to write"),
    ("--save-history", "{folder}/no/h.npz", "--save-history {folder}/no/h.npz: folder {folder}/no does not exist"),
    ("--record", "{folder}", "--record must name a .rrd file, got '{folder}'"),
    ("--record", "{folder}/r.txt", "--record must name a .rrd file, got '{folder}/r.txt'"),
    ("--record", "{folder}/d.rrd", "--record {folder}/d.rrd: is a folder; name the .rrd file to write"),
    ("--record", "{folder}/no/r.rrd", "--record {folder}/no/r.rrd: folder {folder}/no does not exist"),
    ("--save-history", "{folder}/f/h.npz", "--save-history {folder}/f/h.npz: {folder}/f is a file, not a folder"),
])
def test_an_output_that_cannot_be_written_is_refused_before_the_solve(scene, tmp_path, capsys, monkeypatch, flag,
                                                                      value, problem):
    """``solve --save-history FOLDER`` (or a missing folder, ``--record FOLDER``) solved the
    pair, then ended in "FOLDER: Is a directory" (session 17): minutes of a nerfels solve
    lost to a typo, where ``record --out`` and ``basin --record`` refuse first."""
    import nerfels.pipeline

    (tmp_path / "d.rrd").mkdir()
    (tmp_path / "f").write_text("keep")

    def no_solve(*args, **kwargs):
        raise AssertionError("the pair was opened before the outputs were checked")

    monkeypatch.setattr(nerfels.pipeline, "open_pair", no_solve)
    argv = ["solve", str(scene.seq), "--ref", "0", "--query", "1", "--method", "pnp", "--features", "gt",
            flag, value.format(folder=tmp_path)]
    assert main(argv) == 1
    assert capsys.readouterr().err == f"nerfels solve: error: {problem.format(folder=tmp_path)}\n"
