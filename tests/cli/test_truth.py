"""``nerfels truth`` end to end on a synthetic room with exact poses and ``gt`` matches: the
documented keys of truth.json, the PNG, the summary's counts, the printed verdict; a pose
file with a planted rotation reads disputed through the command; and every input error
(a dataset without poses, a frame not in it, a bad pairs row, no matches, an existing
--out) is one line naming the file, field or value, exit 1 (as every command), nothing written."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from nerfels.cli import main

PAIRS_HEADER = "ref,query,overlap,rot_deg,trans_m\n"
GT = ["--features", "gt", "--keypoint-noise", "0.5"]


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    return write_synthetic_sequence(tmp_path_factory.mktemp("truth-cli") / "room",
                                    SynthConfig(frames=48, width=160, height=120), progress=False)


def _pairs(path, rows):
    path.write_text(PAIRS_HEADER + "".join(f"{a},{b},0.6,20.0,0.3\n" for a, b in rows))
    return path


@pytest.fixture(scope="module")
def run(room, tmp_path_factory):
    base = tmp_path_factory.mktemp("truth-run")
    pairs = _pairs(base / "pairs.csv", [("frame-000000", "frame-000003"), ("frame-000003", "frame-000006"),
                                       ("frame-000009", "frame-000012")])
    out = base / "out"
    assert main(["truth", str(room), "--pairs", str(pairs), *GT, "--out", str(out)]) == 0
    return json.loads((out / "truth.json").read_text()), out


def test_truth_json_keys_png_and_summary(run):
    doc, out = run
    assert (out / "truth.png").stat().st_size > 10_000
    assert set(doc) >= {"dataset", "pairs_file", "config", "summary", "pairs"}
    assert doc["config"]["features"] == "gt" and doc["config"]["inliers"] == "auto"
    assert doc["config"]["level"] == 0.95 and doc["config"]["keypoint_noise_px"] == 0.5
    assert len(doc["pairs"]) == 3
    keys = {"verdict", "reason", "n", "median_px_truth", "median_px_optimum", "scale_px", "chi2", "dof", "p", "lr",
            "chi2_scale", "r_deg", "sigma_r_deg", "t_dir_deg", "t_cm"}
    for p in doc["pairs"]:
        assert set(p) >= {"ref", "query", "verdict", "n_matches", "n_inliers", "epipolar", "reprojection", "T_truth",
                          "T_epipolar", "T_reprojection"}
        assert set(p["epipolar"]) == keys and set(p["reprojection"]) == keys
        assert p["epipolar"]["dof"] == 5 and p["reprojection"]["dof"] == 6
        assert p["verdict"] == "consistent", p  # the exact room
        assert 0 < p["epipolar"]["p"] <= 1 and p["n_inliers"] <= p["n_matches"]
        T, T_e = np.array(p["T_truth"]), np.array(p["T_epipolar"])
        assert T.shape == T_e.shape == (4, 4)
    s = doc["summary"]
    assert s["pairs"] == 3 and s["counts"] == {"consistent": 3, "disputed": 0, "unknown": 0}
    assert s["epipolar"]["counts"] == s["counts"]
    assert s["epipolar"]["median_chi2"] == pytest.approx(np.median([p["epipolar"]["chi2"] for p in doc["pairs"]]))
    assert s["reprojection"]["counts"]["unknown"] == 0
    assert s["epipolar"]["chi2_scale_to_median"] == pytest.approx(s["epipolar"]["median_chi2"] / 4.3515, rel=1e-4)
    assert doc["config"]["chi2_scale"] == 1.0


def test_one_pair_prints_its_verdict(room, tmp_path, capsys):
    # (a planted pose file is judged in tests/eval/test_truth.py: the gt matches read the poses,
    # so the command would make them agree with a planted one)
    assert main(["truth", str(room), "--ref", "frame-000009", "--query", "12", *GT, "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("frame-000009 -> frame-000012: truth consistent with the matches (chi2 ")
    assert out[0].endswith(" on 5 dof)")
    assert out[1].startswith("1 pairs: consistent 1, disputed 0, unknown 0; median chi2 ")
    doc = json.loads((tmp_path / "a" / "truth.json").read_text())
    assert doc["pairs_file"] is None and doc["pairs"][0]["query"] == "frame-000012"


def _fails(capsys, argv, *words):
    status = main(argv)
    err = capsys.readouterr().err.strip()
    assert status == 1, err
    assert len(err.splitlines()) == 1 and err.startswith("nerfels truth: error: "), err
    for w in words:
        assert w in err, (w, err)
    return err


def test_input_errors_are_one_line_exit_1_and_write_nothing(room, tmp_path, capsys):
    out = tmp_path / "out"
    # a frame the dataset lacks, in a pairs file: the file, the pair and the frame named
    pairs = _pairs(tmp_path / "p.csv", [("frame-000000", "frame-000003"), ("frame-000001", "frame-000999")])
    _fails(capsys, ["truth", str(room), "--pairs", str(pairs), *GT, "--out", str(out)], "p.csv", "pair 2",
           "'frame-000999'")
    _fails(capsys, ["truth", str(room), "--ref", "0", "--query", "frame-x", *GT, "--out", str(out)], "--query",
           "'frame-x'")
    # a bad row: the file, the line and the field
    bad = tmp_path / "bad.csv"
    bad.write_text(PAIRS_HEADER + "frame-000000,frame-000003,zero,20.0,0.3\n")
    _fails(capsys, ["truth", str(room), "--pairs", str(bad), *GT, "--out", str(out)], "bad.csv", "line 2", "overlap",
           "'zero'")
    # a dataset without poses: the reader names the missing pose file
    noposes = tmp_path / "noposes"
    shutil.copytree(room, noposes)
    (noposes / "frame-000003.pose.txt").unlink()
    _fails(capsys, ["truth", str(noposes), "--ref", "0", "--query", "3", *GT, "--out", str(out)], "frame-000003")
    # a pose that is not a rigid transform (-inf: a lost track): the reader names the file
    nanpose = tmp_path / "nanpose"
    shutil.copytree(room, nanpose)
    (nanpose / "frame-000003.pose.txt").write_text(("-inf " * 4 + "\n") * 4)
    _fails(capsys, ["truth", str(nanpose), "--ref", "0", "--query", "3", *GT, "--out", str(out)],
           "frame-000003.pose.txt", "nan or inf")
    # no matches: a reference image without a keypoint (black)
    black = tmp_path / "black"
    shutil.copytree(room, black)
    from PIL import Image

    img = black / "frame-000000.color.png"
    Image.new("RGB", Image.open(img).size).save(img)
    _fails(capsys, ["truth", str(black), "--ref", "0", "--query", "3", *GT, "--out", str(out)], "no feature matches",
           "frame-000000 -> frame-000003")
    # neither --pairs nor --ref/--query
    _fails(capsys, ["truth", str(room), *GT, "--out", str(out)], "--pairs", "--ref")
    assert not out.exists()


def test_a_non_empty_out_needs_overwrite_or_its_older_name_force(room, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    argv = ["truth", str(room), "--ref", "0", "--query", "3", *GT, "--out", str(out)]
    _fails(capsys, argv, str(out), "--overwrite")
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert main([*argv, "--overwrite"]) == 0
    assert main([*argv, "--force"]) == 0  # the flag's older name, as every command's --force
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt", "truth.json", "truth.png"]
    assert (out / "keep.txt").read_text() == "mine"


def test_help_has_an_example(capsys):
    with pytest.raises(SystemExit):
        main(["truth", "--help"])
    text = capsys.readouterr().out
    assert "examples:" in text and "nerfels truth ../shared/data/hololens-000 --pairs" in text


def test_workers_give_the_same_records(room, run, tmp_path):
    # two processes, each opening the sequence; the records in the pairs' order, equal to one process's
    doc, _ = run
    pairs = _pairs(tmp_path / "pairs.csv", [(p["ref"], p["query"]) for p in doc["pairs"]])
    out = tmp_path / "w2"
    assert main(["truth", str(room), "--pairs", str(pairs), *GT, "--workers", "2", "--quiet", "--out", str(out)]) == 0
    assert json.loads((out / "truth.json").read_text())["pairs"] == doc["pairs"]
