"""``--start FILE`` (issue 20, item 1): a refinement started from a pose file, on exact
``gt`` matches of a small synthetic sequence with noisy query keypoints.

Checked: ``eval --start FILE`` with the truth written to a results.json-shaped file
reproduces the ``--start gt`` run's poses to 1e-9, and a zero-iteration run seeded with a
run's own results.json returns that run's poses; the config records the file's resolved
path and the errors stay measured against the dataset's truth; a pair missing from the
file, or failed there, is that pair's failure with the reason; a non-rigid matrix, a NaN,
a missing file, a directory and (for ``eval``) a single matrix are one-line errors naming
the file (and the pair); ``solve --start FILE.txt`` (a float32-precision 4x4 matrix)
starts at the projected matrix, and so does ``solve --json``'s own output as a start;
``basin --start FILE`` centres its grid on the file's pose; the config records the file's
sha256, so a resume after its content changed is refused in one line (an unchanged one, or a
results.json of before the hash, resumes)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerfels.geometry.numpy_ops import is_rigid, nearest_rigid, relative_pose

W, H = 120, 90
NAMES = ("frame-000000", "frame-000001", "frame-000002")
PAIRS = [(NAMES[0], NAMES[1]), (NAMES[1], NAMES[2])]
EVAL = ["--method", "planar", "--features", "gt", "--keypoint-noise", "2", "--option", "iters=3",
        "--option", "patch_size=8", "--no-progress"]


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """A 3-frame synthetic sequence, its pairs file and the truth of each pair."""
    from nerfels.data import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("startfile")
    seq = write_synthetic_sequence(root / "seq", SynthConfig(frames=3, width=W, height=H), progress=False)
    pairs = root / "pairs.csv"
    pairs.write_text("ref,query,overlap,rot_deg,trans_m\n" + "".join(f"{r},{q},0.5,1,0.1\n" for r, q in PAIRS))
    s = open_sequence(seq)
    frames = {f.name: f for f in (s[0], s[1], s[2])}
    truth = {(r, q): relative_pose(frames[r].T_world_cam, frames[q].T_world_cam) for r, q in PAIRS}
    return seq, pairs, truth


def _eval(room, out, *extra):
    from nerfels.cli import main

    seq, pairs, _ = room
    status = main(["eval", str(seq), "--pairs", str(pairs), *EVAL, "--out", str(out), *extra])
    doc = json.loads((out / "results.json").read_text()) if status == 0 else None
    return status, doc


def _poses(doc):
    return {(r["ref"], r["query"]): r for r in doc["pairs"]}


def _results_file(path, records):
    path.write_text(json.dumps({"pairs": records}))
    return path


def test_eval_from_a_file_of_the_truth_is_the_gt_start(room, tmp_path):
    _, _, truth = room
    status, gt = _eval(room, tmp_path / "gt", "--start", "gt")
    assert status == 0
    start = _results_file(tmp_path / "truth.json", [{"ref": r, "query": q, "status": "ok",
                                                      "T_query_ref": truth[r, q].tolist()} for r, q in PAIRS])
    status, doc = _eval(room, tmp_path / "file", "--start", str(start))
    assert status == 0
    assert doc["config"]["start"] == str(start.resolve())
    a, b = _poses(gt), _poses(doc)
    assert set(a) == set(b) == set(PAIRS)
    for key in PAIRS:
        assert a[key]["status"] == b[key]["status"] == "ok"
        np.testing.assert_allclose(b[key]["T_query_ref"], a[key]["T_query_ref"], atol=1e-9, rtol=0)
        # the errors are the drift from the dataset's truth, as the gt run's
        assert b[key]["t_err_m"] == pytest.approx(a[key]["t_err_m"], abs=1e-9)
        assert b[key]["r_err_deg"] == pytest.approx(a[key]["r_err_deg"], abs=1e-7)
    # three iterations from the truth on noisy keypoints drift: the file's start was refined
    assert max(r["t_err_m"] for r in doc["pairs"]) > 1e-7


def test_eval_seeded_with_a_runs_results_starts_at_its_poses(room, tmp_path):
    status, pnp = _eval(room, tmp_path / "pnp")  # PnP's start, refined: poses off the truth
    assert status == 0
    status, doc = _eval(room, tmp_path / "seeded", "--start", str(tmp_path / "pnp" / "results.json"),
                        "--option", "iters=0")  # the last --option wins: no iteration, the start itself
    assert status == 0
    a, b = _poses(pnp), _poses(doc)
    for key in PAIRS:
        T = np.array(a[key]["T_query_ref"])
        assert not np.allclose(T, room[2][key], atol=1e-6)  # not the truth
        np.testing.assert_allclose(b[key]["T_query_ref"], nearest_rigid(T), atol=1e-12, rtol=0)
        assert b[key]["t_err_m"] == pytest.approx(a[key]["t_err_m"], abs=1e-9)  # against the dataset's truth


def test_a_pair_missing_or_failed_in_the_file_fails_with_the_reason(room, tmp_path):
    _, _, truth = room
    (r0, q0), (r1, q1) = PAIRS
    start = _results_file(tmp_path / "part.json", [
        {"ref": r0, "query": q0, "status": "ok", "T_query_ref": truth[r0, q0].tolist()}])
    status, doc = _eval(room, tmp_path / "part", "--start", str(start))
    assert status == 0
    recs = _poses(doc)
    assert recs[r0, q0]["status"] == "ok"
    assert recs[r1, q1]["status"] == "failed" and recs[r1, q1]["T_query_ref"] is None
    assert recs[r1, q1]["reason"] == f"--start {start.resolve()}: pair {r1} -> {q1} is not in the file"
    failed = _results_file(tmp_path / "failed.json", [
        {"ref": r0, "query": q0, "status": "ok", "T_query_ref": truth[r0, q0].tolist()},
        {"ref": r1, "query": q1, "status": "failed", "reason": "too few inliers", "T_query_ref": None}])
    status, doc = _eval(room, tmp_path / "failed", "--start", str(failed))
    assert status == 0
    rec = _poses(doc)[r1, q1]
    assert rec["status"] == "failed"
    assert rec["reason"] == f"--start {failed.resolve()}: pair {r1} -> {q1} is not ok there (too few inliers)"


def _one_line_error(capsys, argv):
    from nerfels.cli import main

    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    return err


def test_bad_start_files_are_one_line_errors(room, tmp_path, capsys):
    seq, pairs, truth = room
    (r0, q0), (r1, q1) = PAIRS
    argv = ["eval", str(seq), "--pairs", str(pairs), *EVAL, "--out", str(tmp_path / "run"), "--start"]
    skew = truth[r1, q1].copy()
    skew[:3, :3] *= 1.01  # a scale: no rigid transform
    nan = truth[r1, q1].copy()
    nan[0, 3] = np.nan
    for name, T, why in (("skew.json", skew, "T_query_ref is not a rigid transform: rotation part is not orthonormal"),
                         ("nan.json", nan, "T_query_ref is not finite")):
        bad = tmp_path / name
        text = json.dumps({"pairs": [{"ref": r0, "query": q0, "status": "ok", "T_query_ref": truth[r0, q0].tolist()},
                                     {"ref": r1, "query": q1, "status": "ok", "T_query_ref": T.tolist()}]})
        bad.write_text(text)  # json writes a NaN as NaN, and reads it back
        err = _one_line_error(capsys, argv + [str(bad)])
        assert err.startswith(f"nerfels eval: error: --start {bad}: pair {r1} -> {q1}: {why}"), err
    missing = tmp_path / "nowhere.json"
    assert _one_line_error(capsys, argv + [str(missing)]) == (
        f"nerfels eval: error: --start {missing}: no such file (a start is pnp, gt or a pose file)")
    assert _one_line_error(capsys, argv + [str(tmp_path)]) == (
        f"nerfels eval: error: --start {tmp_path}: is a directory, not a pose file (a start is pnp, gt or a pose file)")
    matrix = tmp_path / "one.txt"
    matrix.write_text("\n".join(" ".join(repr(float(v)) for v in row) for row in truth[r0, q0]))
    assert "one 4x4 matrix is one pair's start" in _one_line_error(capsys, argv + [str(matrix)])
    assert not (tmp_path / "run" / "results.json").exists()  # refused before any pair
    # solve: a text file of other than 16 numbers, and a bad matrix
    solve = ["solve", str(seq), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt", "--start"]
    short = tmp_path / "short.txt"
    short.write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n")
    assert _one_line_error(capsys, solve + [str(short)]) == (
        f"nerfels solve: error: --start {short}: a text start is 16 numbers (a 4x4 matrix), got 12")
    scaled = tmp_path / "scaled.txt"
    scaled.write_text("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    assert _one_line_error(capsys, solve + [str(scaled)]).startswith(
        f"nerfels solve: error: --start {scaled}: the matrix is not a rigid transform")


def test_json_booleans_in_a_start_matrix_are_refused_not_read_as_0_and_1(room, tmp_path, capsys):
    """Session 15's probe 6: ``[[true, false, false, 0], ...]`` (the identity, as numpy reads
    true / false as 1 / 0) was taken as a start.  Booleans anywhere in a matrix (a bare
    matrix, a results file's pair, ``{"T_query_ref": ...}``; one of 16 is enough) are one
    line naming the file and the place; the same matrix of numbers is taken."""
    from nerfels.methods.pnp import read_start_file

    seq, _, truth = room
    (r0, q0), _ = PAIRS
    eye = [[i == j for j in range(4)] for i in range(4)]
    one = [row[:] for row in truth[r0, q0].tolist()]
    one[3][3] = True  # a single true among numbers
    why = "holds true / false (JSON booleans) where numbers belong: a matrix is 16 numbers"
    solve = ["solve", str(seq), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt",
             "--option", "iters=0", "--start"]
    for name, doc, what in (("eye.json", eye, "the matrix"), ("one.json", one, "the matrix"),
                            ("wrapped.json", {"T_query_ref": eye}, "the matrix"),
                            ("pairs.json", {"pairs": [{"ref": r0, "query": q0, "status": "ok", "T_query_ref": one}]},
                             f"pair {r0} -> {q0}: T_query_ref")):
        path = tmp_path / name
        path.write_text(json.dumps(doc))
        assert _one_line_error(capsys, solve + [str(path)]) == f"nerfels solve: error: --start {path}: {what} {why}"
    numbers = tmp_path / "numbers.json"
    numbers.write_text(json.dumps([[float(v) for v in row] for row in eye]))
    np.testing.assert_array_equal(read_start_file(numbers).matrix, np.eye(4))


def test_solve_starts_at_a_matrix_file(room, tmp_path, capsys):
    from scipy.spatial.transform import Rotation

    from nerfels.cli import main

    seq, _, truth = room
    T = truth[PAIRS[0]].copy()
    T[:3, :3] = Rotation.from_rotvec([0.01, -0.02, 0.005]).as_matrix() @ T[:3, :3]  # 1.3 deg off the truth
    T[:3, 3] += [0.01, 0.0, -0.005]
    T32 = T.astype(np.float32).astype(np.float64)  # as a float32 file stores it: rigid to ~1e-7 only
    path = tmp_path / "start.txt"
    path.write_text("\n".join(" ".join(f"{v:.9g}" for v in row) for row in T32) + "\n")
    written = np.loadtxt(path)
    assert not is_rigid(written, tol=1e-9)[0]
    args = ["solve", str(seq), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt",
            "--keypoint-noise", "2", "--option", "iters=0", "--json"]
    assert main(args + ["--start", str(path)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["start"] == str(path) and rep["extras"]["start"] == str(path.resolve())
    init = np.array(rep["T_query_ref_init"])
    np.testing.assert_array_equal(init, nearest_rigid(written))
    assert is_rigid(init, tol=1e-12)[0]
    np.testing.assert_array_equal(rep["T_query_ref"], init)  # no iteration: the start itself
    # solve --json's own output is a start too (its T_query_ref)
    out = tmp_path / "solve.json"
    out.write_text(json.dumps(rep))
    assert main(args + ["--start", str(out)]) == 0
    np.testing.assert_array_equal(json.loads(capsys.readouterr().out)["T_query_ref_init"], init)


def test_basin_centres_its_grid_on_a_file_start(room, tmp_path):
    """``nerfels basin --start FILE``: the grid's centre and its zero-size cell are the
    file's (projected) pose, and basin.json records the file."""
    from nerfels.cli import main

    seq, _, truth = room
    T = truth[PAIRS[0]].copy()
    T[:3, 3] += [0.02, -0.01, 0.0]
    path = tmp_path / "start.json"
    path.write_text(json.dumps(T.tolist()))
    out = tmp_path / "basin"
    assert main(["basin", str(seq), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt",
                 "--keypoint-noise", "2", "--option", "iters=1", "--grid", "2", "--per-cell", "1", "--max-t", "0.05",
                 "--max-r", "2", "--start", str(path), "--no-progress", "--out", str(out)]) == 0
    doc = json.loads((out / "basin.json").read_text())
    assert doc["start"] == str(path)
    np.testing.assert_allclose(doc["T_query_ref_start"], nearest_rigid(T), atol=1e-12)  # the grid's centre
    (zero,) = [r for r in doc["runs"] if r["t_init_m"] == 0 and r["r_init_deg"] == 0]
    np.testing.assert_allclose(zero["T_query_ref_init"], nearest_rigid(T), atol=1e-12)


def test_basin_from_a_file_lacking_the_pair_names_the_file_not_pnp(room, tmp_path, capsys):
    """Session 15's probe 24: ``basin --start F`` for a pair F lacks (or has as failed) said
    "PnP failed on ... (--start F: ... is not in the file): no start", blaming PnP, which had
    solved.  Now the one line is the file's reason; nothing is written."""
    _, _, truth = room
    seq = room[0]
    (r0, q0), (r1, q1) = PAIRS
    other = _results_file(tmp_path / "other.json", [
        {"ref": r1, "query": q1, "status": "ok", "T_query_ref": truth[r1, q1].tolist()}])
    failed = _results_file(tmp_path / "failed.json", [
        {"ref": r0, "query": q0, "status": "failed", "reason": "too few inliers", "T_query_ref": None}])
    for path, why in ((other, "is not in the file"), (failed, "is not ok there (too few inliers)")):
        out = tmp_path / f"basin-{path.stem}"
        err = _one_line_error(capsys, ["basin", str(seq), "--ref", "0", "--query", "1", "--method", "planar",
                                       "--features", "gt", "--option", "iters=1", "--grid", "1", "--per-cell", "1",
                                       "--start", str(path), "--no-progress", "--out", str(out)])
        assert err == (f"nerfels basin: error: --start {path.resolve()}: pair {r0} -> {q0} {why}: "
                       f"no start for {r0} -> {q0}"), err
        assert "PnP failed" not in err and not out.exists()


def test_a_resume_whose_start_file_changed_is_refused(room, tmp_path, capsys):
    """The run's config records the start file's sha256: rerun unchanged, the finished pair is
    kept and the other run; after the file's content changes (its path the same), the resume is
    a one-line error; a results.json written before the hash was recorded resumes unchecked."""
    import hashlib

    _, _, truth = room
    (r0, q0), (r1, q1) = PAIRS
    records = [{"ref": r, "query": q, "status": "ok", "T_query_ref": truth[r, q].tolist()} for r, q in PAIRS]
    start = _results_file(tmp_path / "start.json", records)
    out = tmp_path / "run"
    status, first = _eval(room, out, "--start", str(start), "--max-pairs", "1")
    assert status == 0 and list(_poses(first)) == [(r0, q0)]
    assert first["config"]["start_sha256"] == hashlib.sha256(start.read_bytes()).hexdigest()
    status, doc = _eval(room, out, "--start", str(start))  # unchanged: resumed
    assert status == 0 and set(_poses(doc)) == set(PAIRS)
    assert _poses(doc)[r0, q0] == _poses(first)[r0, q0]  # kept, not rerun
    before = (out / "results.json").read_bytes()
    moved = truth[r1, q1].copy()
    moved[0, 3] += 0.01
    _results_file(start, [records[0], {**records[1], "T_query_ref": moved.tolist()}])
    seq, pairs, _ = room
    err = _one_line_error(capsys, ["eval", str(seq), "--pairs", str(pairs), *EVAL, "--out", str(out),
                                   "--start", str(start)])
    assert f"its run started from {start.resolve()}, which has changed since" in err, err
    assert "--overwrite" in err
    assert (out / "results.json").read_bytes() == before  # nothing written over the good run
    # a file of before (no start_sha256 in its config) resumes as it did
    old = json.loads(before)
    del old["config"]["start_sha256"]
    (out / "results.json").write_text(json.dumps(old))
    status, doc = _eval(room, out, "--start", str(start))
    assert status == 0 and _poses(doc)[r0, q0] == _poses(first)[r0, q0]


def test_a_start_file_holding_none_of_the_pairs_is_refused_before_any_pair(room, tmp_path, capsys):
    """Session 15's probe: a results.json of another pairs file (no pair in common) made every
    pair fail "not in the file" and the run exit 0; now one line, and no --out folder."""
    seq, pairs, truth = room
    other = _results_file(tmp_path / "other.json", [
        {"ref": NAMES[0], "query": NAMES[2], "status": "ok", "T_query_ref": np.eye(4).tolist()},
        {"ref": NAMES[2], "query": NAMES[0], "status": "failed", "reason": "x", "T_query_ref": None}])
    out = tmp_path / "run"
    err = _one_line_error(capsys, ["eval", str(seq), "--pairs", str(pairs), *EVAL, "--out", str(out),
                                   "--start", str(other)])
    assert err == (f"nerfels eval: error: --start {other.resolve()}: none of the 2 pairs to evaluate is in it "
                   f"(it holds 2 pairs, e.g. {NAMES[0]} -> {NAMES[2]}): the results of another pairs file or "
                   f"dataset?"), err
    assert not out.exists()
    # one pair in common (as a failure there) is enough: the run goes on, that pair fails with its reason
    (r0, q0), _ = PAIRS
    one = _results_file(tmp_path / "one.json", [{"ref": r0, "query": q0, "status": "failed", "reason": "y"}])
    status, doc = _eval(room, tmp_path / "one", "--start", str(one), "--max-pairs", "1")
    assert status == 0 and _poses(doc)[r0, q0]["reason"].endswith("is not ok there (y)")


@pytest.mark.parametrize("t, ok", [(1e6, True), (1e6 * (1 + 1e-9), False), (-1e300, False)])
def test_a_start_translation_past_a_million_metres_is_refused(tmp_path, t, ok):
    """Session 15's probe: ``solve --start`` with a translation of 1e300 m ran, overflowed
    the errors and the reprojection cost to inf (JSON null) and ended in a traceback in
    the text report; the bound is ``START_MAX_TRANSLATION_M`` = 1e6 m, on each component."""
    from nerfels.errors import ConfigError
    from nerfels.methods.pnp import START_MAX_TRANSLATION_M, read_start_file

    assert START_MAX_TRANSLATION_M == 1e6
    path = tmp_path / "t.txt"
    path.write_text(f"1 0 0 0\n0 1 0 {t!r}\n0 0 1 0\n0 0 0 1\n")
    if ok:
        assert read_start_file(path).matrix[1, 3] == t
    else:
        with pytest.raises(ConfigError, match=r"the matrix has a translation of [0-9.e+]+ m \(at most 1e\+06 m"):
            read_start_file(path)


def test_an_overflowing_rotation_is_refused_without_a_warning(tmp_path):
    import warnings

    from nerfels.errors import ConfigError
    from nerfels.methods.pnp import read_start_file

    path = tmp_path / "big.txt"
    path.write_text("1e308 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's "overflow encountered in matmul" was printed beside the error
        with pytest.raises(ConfigError, match="the matrix is not a rigid transform: rotation part is not orthonormal"):
            read_start_file(path)


def test_the_text_report_names_a_file_start_and_prints_a_missing_figure_as_n_a():
    """``solve``'s text report called every start but PnP's "truth" (a pose file's too), and a
    figure that was not finite (JSON null) ended the command in a TypeError traceback."""
    from nerfels.cli.solve import format_report

    rep = {"method": "planar", "ref": "a", "query": "b", "features": "gt", "status": "ok", "reason": "",
           "n_matches": 9, "n_inliers": 8, "start": "/x/start.txt",
           "errors": {"initial": {"t_err_m": None, "r_err_deg": 25.1294}, "final": {"t_err_m": 0.5, "r_err_deg": None}},
           "seconds": {"pnp": 0.1}, "loss_initial": {"reprojection": None, "total": 2.0},
           "loss_final": {"reprojection": 1.5, "total": None}, "extras": {}, "history": None}
    lines = format_report(rep).splitlines()
    assert lines[2] == "  initial (file) t_err n/a m   r_err 25.129 deg"
    assert lines[3] == "  final          t_err 0.5000 m   r_err n/a deg"
    assert lines[5:] == ["  loss reprojection  n/a -> 1.5", "  loss total         2 -> n/a"]
    assert format_report({**rep, "start": "gt"}).splitlines()[2].startswith("  initial (truth)")
    assert format_report({**rep, "start": "pnp"}).splitlines()[2].startswith("  initial (PnP)")


def test_a_collections_results_with_one_pair_in_two_scenes_is_refused(tmp_path):
    """A start is found by its frame names (a frame does not know its scene): a collection's
    results.json whose two scenes share frame names gave both scenes the last one's pose,
    silently; now one line naming the pair and the scenes.  A collection's file whose names
    do not repeat is read as before."""
    from nerfels.errors import ConfigError
    from nerfels.methods.pnp import read_start_file

    moved = np.eye(4)
    moved[0, 3] = 0.5
    recs = [{"scene": "kitchen", "ref": NAMES[0], "query": NAMES[1], "status": "ok", "T_query_ref": np.eye(4).tolist()},
            {"scene": "office", "ref": NAMES[0], "query": NAMES[1], "status": "ok", "T_query_ref": moved.tolist()}]
    both = _results_file(tmp_path / "both.json", recs)
    with pytest.raises(ConfigError, match=rf"pair {NAMES[0]} -> {NAMES[1]} is in two scenes \(kitchen, office\)"):
        read_start_file(both)
    apart = _results_file(tmp_path / "apart.json", [recs[0], {**recs[1], "query": NAMES[2]}])
    sf = read_start_file(apart)
    np.testing.assert_array_equal(sf.pose_for(NAMES[0], NAMES[2])[0], moved)
    np.testing.assert_array_equal(sf.pose_for(NAMES[0], NAMES[1])[0], np.eye(4))


@pytest.mark.parametrize("status", [None, "failed", "fallback", "OK"])
def test_only_an_ok_pair_is_a_start_whatever_else_its_status_says(tmp_path, status):
    """Session 15's plant: every status but "failed" taken as ok passed every test (theirs
    are "ok" and "failed"): a pair whose status is missing or anything but "ok" is not a
    start, even with a matrix, and says its status; its reason is the file's when it has one."""
    from nerfels.methods.pnp import read_start_file

    rec = {"ref": NAMES[0], "query": NAMES[1], "T_query_ref": np.eye(4).tolist()}
    if status is not None:
        rec["status"] = status
    sf = read_start_file(_results_file(tmp_path / "s.json", [rec]))
    T, reason = sf.pose_for(NAMES[0], NAMES[1])
    assert T is None and not sf.poses
    assert reason.endswith(f"is not ok there (status {status!r})"), reason
