"""``nerfels diagnose`` end to end on a tiny synthetic sequence with exact poses and exact
(``gt``) matches: the documented keys exist and are finite; at the truth the reprojection
term has no gradient, no shift and its cost slices are minimal at offset 0; every shift
in the file is ``-H^+ g`` of the gradient and Hessian next to it; the patches add up to
the photometric term; the marks are the poses' twist coordinates about the truth; the
final pose and its errors are the solve's; a PNG is written; bad input is one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerfels.cli import main

W, H = 120, 90


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    return write_synthetic_sequence(tmp_path_factory.mktemp("diagnose") / "seq",
                                    SynthConfig(frames=2, width=W, height=H), progress=False)


ARGS = ["--ref", "0", "--query", "1", "--method", "planar", "--features", "gt", "--option", "preset=noise",
        "--option", "patch_size=8", "--option", "iters=4", "--slice-n", "5"]


@pytest.fixture(scope="module")
def diagnosis(seq, tmp_path_factory):
    out = tmp_path_factory.mktemp("diag") / "out"
    assert main(["diagnose", str(seq), *ARGS, "--start", "gt", "--out", str(out)]) == 0
    return json.loads((out / "diagnosis.json").read_text()), out


def test_keys_exist_and_are_finite(diagnosis):
    doc, out = diagnosis
    assert (out / "diagnosis.png").stat().st_size > 10_000
    assert doc["start"] == "gt" and doc["method"] == "planar"
    fields = ("gradient", "hessian", "shift_t_m", "shift_r_deg", "sigma_t_m", "sigma_r_deg")
    for pose in ("gt", "start", "final"):
        at = doc["at"][pose]
        for term in ("reprojection", "photometric", "joint"):
            for f in fields:
                a = np.asarray(at["terms"][term][f], float)  # null (unseen) would be nan here
                assert np.isfinite(a).all(), (pose, term, f)
        assert len(at["patches"]) >= 1
        for p in at["patches"]:
            for f in (*fields[:2], "shift_t_m", "shift_r_deg", "centre_px", "pull_px"):
                assert np.isfinite(np.asarray(p[f], float)).all()
    sl = doc["slices"]
    assert sl["axes"] == ["rx", "ry", "rz", "tx", "ty", "tz"] and len(sl["offsets_t_m"]) == 5
    assert sl["offsets_t_m"][2] == 0 and sl["offsets_r_deg"][-1] == 2.0
    for term in ("reprojection", "photometric", "total"):
        assert np.isfinite(np.asarray(sl["terms"][term], float)).all() and np.shape(sl["terms"][term]) == (6, 5)
    assert set(doc["ratio"]["gt"]) == {"trace_r", "trace_t", "sigma_r", "sigma_t"}


def test_at_the_truth_on_exact_data(diagnosis):
    doc, _ = diagnosis
    rep = doc["at"]["gt"]["terms"]["reprojection"]
    # (the pose files' text precision leaves ~1e-9 m: PnP's own error here)
    assert np.abs(rep["gradient"]).max() < 1e-8 * np.abs(rep["hessian"]).max()
    assert rep["shift_t_m"] < 1e-7 and rep["shift_r_deg"] < 1e-5
    assert rep["rank"] == 6
    sl = np.asarray(doc["slices"]["terms"]["reprojection"], float)
    assert (np.argmin(sl, 1) == 2).all() and sl[:, 2].max() < 1e-12
    # the start is the truth; the marks are the twist coordinates about it
    np.testing.assert_allclose(doc["slices"]["marks"]["gt"], 0, atol=1e-12)
    np.testing.assert_allclose(doc["slices"]["marks"]["start"], 0, atol=1e-12)
    assert doc["errors"]["start"]["t_err_m"] < 1e-9
    fin = np.asarray(doc["slices"]["marks"]["final"])
    assert np.linalg.norm(fin[3:]) == pytest.approx(doc["errors"]["final"]["t_err_m"], rel=0.5, abs=1e-6)


def test_every_shift_is_minus_the_pseudo_inverse_step(diagnosis):
    from nerfels.solve.information import pseudo_inverse

    doc, _ = diagnosis
    for pose in ("gt", "final"):
        at = doc["at"][pose]
        for t in (*at["terms"].values(), *at["patches"]):
            H_plus = pseudo_inverse(np.asarray(t["hessian"]))[0]
            np.testing.assert_allclose(t["shift"], -H_plus @ np.asarray(t["gradient"]), rtol=1e-9, atol=1e-15)
        pho = at["terms"]["photometric"]
        np.testing.assert_allclose(np.sum([p["gradient"] for p in at["patches"]], 0), pho["gradient"],
                                   rtol=1e-9, atol=1e-14)
        # planar + reprojection in the cost: the joint Hessian is the sum
        np.testing.assert_allclose(at["terms"]["joint"]["hessian"],
                                   np.add(pho["hessian"], at["terms"]["reprojection"]["hessian"]), rtol=1e-12)


def test_the_ratios_are_photometric_over_reprojection_of_the_files_own_figures(diagnosis):
    """``ratio``: photometric over reprojection of the fisher's rotation and translation
    traces and of the per-axis deviations, recomputed from the terms in the same file
    (neither ratio is near 1 here, so an inverted one shows; a block taken from the
    wrong corner mixes radians and metres)."""
    doc, _ = diagnosis
    assert doc["ratio"]
    for pose, ratio in doc["ratio"].items():
        p, r = doc["at"][pose]["terms"]["photometric"], doc["at"][pose]["terms"]["reprojection"]
        Fp, Fr = np.asarray(p["fisher"], float), np.asarray(r["fisher"], float)
        want_r, want_t = np.trace(Fp[:3, :3]) / np.trace(Fr[:3, :3]), np.trace(Fp[3:, 3:]) / np.trace(Fr[3:, 3:])
        assert ratio["trace_r"] == pytest.approx(want_r, rel=1e-12) and ratio["trace_t"] == pytest.approx(want_t, rel=1e-12)
        assert abs(np.log(want_r)) > 0.1 and abs(np.log(want_t)) > 0.1, pose  # an inverted ratio shows
        np.testing.assert_allclose(ratio["sigma_r"], np.divide(p["sigma_r_deg"], r["sigma_r_deg"]), rtol=1e-12)
        np.testing.assert_allclose(ratio["sigma_t"], np.divide(p["sigma_t_m"], r["sigma_t_m"]), rtol=1e-12)


def test_final_pose_is_the_solve_s(seq, diagnosis, capsys):
    doc, _ = diagnosis
    assert main(["solve", str(seq), *[a for a in ARGS if not a.startswith("--slice") and a != "5"], "--start", "gt",
                 "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(doc["T_query_ref"]["final"], rep["T_query_ref"], atol=1e-12)
    assert doc["errors"]["final"]["t_err_m"] == pytest.approx(rep["errors"]["final"]["t_err_m"], abs=1e-12)


def test_bad_input_is_one_line(seq, tmp_path, capsys):
    assert main(["diagnose", str(seq), "--ref", "0", "--query", "1", "--method", "pnp", "--features", "gt",
                 "--out", str(tmp_path / "a")]) == 1
    assert "no photometric refinement to diagnose" in capsys.readouterr().err
    assert main(["diagnose", str(seq), *ARGS[:-1], "4", "--out", str(tmp_path / "b")]) == 1
    assert "--slice-n must be an odd integer" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_nerfels_method_is_diagnosed_too(tmp_path_factory, tmp_path):
    """The ``nerfels`` method's refinement (baked Nerfels, inverted codes) goes through the
    same capture: the figures exist, photometric only the joint objective is that term."""
    from ..methods.conftest import make_nerfels_scene

    scene = make_nerfels_scene(tmp_path_factory.getbasetemp())  # shared with tests/methods when run together
    out = tmp_path / "n"
    assert main(["diagnose", str(scene.seq), "--ref", "frame-000000", "--query", "frame-000001", "--model",
                 str(scene.model), "--method", "nerfels", "--features", "gt", "--keypoint-noise", "1",
                 "--option", "preset=noise", "--option", "reprojection=false", "--option", "iters=6",
                 "--option", "inversion_iters=6", "--option", "inversion_hypotheses=2", "--option", "patch_size=8",
                 "--slice-n", "3", "--inversion-cache", str(tmp_path / "inv"), "--out", str(out)]) == 0
    doc = json.loads((out / "diagnosis.json").read_text())
    assert len(list((tmp_path / "inv").glob("*.npz"))) >= 1  # --inversion-cache kept the inverted Nerfels
    assert doc["at"]["final"]["terms"]["joint"]["rank"] >= 1 and len(doc["at"]["gt"]["patches"]) >= 1
    assert doc["at"]["final"]["in_cost"] == ["photometric"]
    for k in ("gt", "start", "final"):
        pho = doc["at"][k]["terms"]["photometric"]
        assert np.isfinite(pho["gradient"]).all() and np.isfinite(pho["hessian"]).all()
    # the joint objective is the photometric term alone here, its step the photometric one
    np.testing.assert_allclose(doc["at"]["start"]["terms"]["joint"]["shift"],
                               doc["at"]["start"]["terms"]["photometric"]["shift"], atol=1e-12)
