"""An output the command cannot write is one line naming the path, exit 1, no traceback and
nothing half-written (issue 24's probe: an output path that is an existing file or
folder, a full disk)."""

from __future__ import annotations

import errno
import os

import pytest

from nerfels.cli import file_problem, main


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("outerr")
    write_synthetic_sequence(root / "seq", SynthConfig(frames=30, width=160, height=120), progress=False)
    assert main(["pairs", str(root / "seq"), "--out", str(root / "pairs.csv"), "--max-pairs", "3"]) == 0
    return root


def _one_line(capsys, *needles):
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "Traceback" not in err and all(n in err for n in needles), err
    return err


def test_pairs_over_a_folder_names_the_folder(scene, tmp_path, capsys):
    folder = tmp_path / "adir"
    folder.mkdir()
    assert main(["pairs", str(scene / "seq"), "--out", str(folder), "--max-pairs", "3"]) == 1
    _one_line(capsys, f"{folder}: Is a directory")
    assert list(folder.iterdir()) == [] and [p.name for p in tmp_path.iterdir()] == ["adir"]  # no .tmp left


def test_eval_into_a_file_and_under_a_file(scene, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("keep")
    for out in (afile, afile / "sub"):
        assert main(["eval", str(scene / "seq"), "--pairs", str(scene / "pairs.csv"), "--method", "pnp",
                     "--out", str(out)]) == 1
        _one_line(capsys, str(afile))
    assert afile.read_text() == "keep"


def test_full_disk_is_one_line_and_leaves_the_old_file(scene, tmp_path, capsys, monkeypatch):
    out = tmp_path / "pairs.csv"
    out.write_text("old\n")

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    # --overwrite: the user asked for the file to be replaced; the full disk keeps it
    assert main(["pairs", str(scene / "seq"), "--out", str(out), "--max-pairs", "3", "--overwrite"]) == 1
    _one_line(capsys, "No space left on device", "(disk full)")
    assert out.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["pairs.csv"]


def test_file_problem_only_for_path_errors():
    assert file_problem(OSError(errno.EISDIR, "Is a directory", "/tmp/.x.tmp", None, "/tmp/x")) == "/tmp/x: Is a directory"
    assert file_problem(OSError(errno.EROFS, "Read-only file system", "/ro/f")) == "/ro/f: Read-only file system"
    assert file_problem(OSError(errno.ECONNREFUSED, "Connection refused")) is None  # not a path: a traceback to see
    assert file_problem(BrokenPipeError(errno.EPIPE, "Broken pipe")) is None


def test_a_path_under_a_file_names_the_path_given_not_the_temporary(scene, tmp_path, capsys):
    """Issue 24's probe, tried again: `solve --save-history afile/h.npz` named the atomic
    writer's `afile/.h.npz.XXXXXXXX.tmp`, a name the user never gave.  (Since session 17
    `solve` refuses it before solving, naming the flag; `file_problem` still names the path
    given for the writes that fail later.)"""
    afile = tmp_path / "afile"
    afile.write_text("keep")
    assert main(["solve", str(scene / "seq"), "--ref", "frame-000000", "--query", "frame-000010", "--method", "pnp",
                 "--features", "gt", "--save-history", str(afile / "h.npz")]) == 1
    assert _one_line(capsys).endswith(f"nerfels solve: error: --save-history {afile / 'h.npz'}: {afile} is a file, "
                                      f"not a folder")
    assert afile.read_text() == "keep"
    assert file_problem(OSError(errno.ENOTDIR, "Not a directory", "/d/f/.h.npz.ab12cd34.tmp")) == "/d/f/h.npz: Not a directory"
    assert file_problem(OSError(errno.EROFS, "Read-only file system", ".x.tmp")) == ".x.tmp: Read-only file system"
    assert file_problem(OSError(errno.ENOSPC, "No space left on device", "/d/.r.rrd.1494.c7e8c250.tmp")) \
        == "/d/r.rrd: No space left on device (disk full)"  # the rerun sink's temporary
    assert file_problem(OSError(errno.ENOTDIR, "Not a directory", "rel/.h.npz.ab12cd34.tmp")) == "rel/h.npz: Not a directory"


# ---- bad input across the commands (session 10's sweep): exit non-zero, one line naming
# the command and the file / flag / field / value, no traceback, nothing written

def _commands(scene, out):
    """A valid command line of each command, its output under ``out`` (``_out``: an empty folder)."""
    seq, pair = str(scene / "seq"), ["--ref", "frame-000000", "--query", "frame-000010"]
    one = [*pair, "--features", "gt"]
    return {
        "eval": ["eval", seq, "--pairs", str(scene / "pairs.csv"), "--method", "pnp", "--features", "gt",
                 "--workers", "1", "--threads", "1", "--out", str(out / "eval")],
        "solve": ["solve", seq, *one, "--method", "pnp", "--threads", "1"],
        "diagnose": ["diagnose", seq, *one, "--method", "planar", "--threads", "1", "--slice-n", "3",
                     "--out", str(out / "diag")],
        "record": ["record", seq, *one, "--method", "planar", "--out", str(out / "r.rrd")],
        "basin": ["basin", seq, *one, "--method", "planar", "--grid", "1", "--out", str(out / "basin.json")],
        "pairs": ["pairs", seq, "--max-pairs", "3", "--out", str(out / "p.csv")],
        "train": ["train", seq, "--iters", "1", "--out", str(out / "t" / "model.pt")],
        "mine": ["mine", seq, "--out", str(out / "m" / "mined")],
    }


def _out(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    return out


def _nothing_in(out):
    assert sorted(p.name for p in out.rglob("*")) == []


def _only_line(capsys, start):
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert "Traceback" not in err and len(lines) == 1 and lines[0].startswith(start), err
    return lines[0]


COMMANDS = ["eval", "solve", "diagnose", "record", "basin", "pairs", "train"]


@pytest.mark.parametrize("command", COMMANDS)
def test_an_unknown_flag_is_one_line_naming_the_command(scene, tmp_path, capsys, command):
    out = _out(tmp_path)
    # argparse printed its usage block, then "nerfels: error: unrecognized arguments" without the command
    with pytest.raises(SystemExit) as exc:
        main([*_commands(scene, out)[command], "--bogus-flag", "3"])
    assert exc.value.code == 2
    assert _only_line(capsys, "") == (f"nerfels {command}: error: unrecognized arguments: --bogus-flag 3 "
                                      f"(see `nerfels {command} --help`)")
    with pytest.raises(SystemExit) as exc:
        main([*_commands(scene, out)[command], "--seed", "two"])
    assert exc.value.code == 2
    _only_line(capsys, f"nerfels {command}: error: argument --seed: invalid int value: 'two'")
    _nothing_in(out)


@pytest.mark.parametrize("command", COMMANDS)
def test_a_missing_dataset_is_one_line_naming_it(scene, tmp_path, capsys, command):
    out = _out(tmp_path)
    argv = _commands(scene, out)[command]
    argv[1] = str(tmp_path / "nope")
    assert main(argv) == 1
    assert _only_line(capsys, f"nerfels {command}: error: ") == (
        f"nerfels {command}: error: {tmp_path / 'nope'}: dataset folder is missing")
    _nothing_in(out)


@pytest.mark.parametrize("command", ["eval", "solve", "diagnose", "record", "basin"])
def test_a_non_finite_or_unknown_option_is_one_line(scene, tmp_path, capsys, command):
    out = _out(tmp_path)
    argv = [a if a != "pnp" else "planar" for a in _commands(scene, out)[command]]
    assert main([*argv, "--option", "lambda_photo=nan"]) == 1
    _only_line(capsys, f"nerfels {command}: error: planar option 'lambda_photo': must be a number, not NaN, got 'nan'")
    assert main([*argv, "--option", "lambda_photo=inf"]) == 1
    assert "lambda_photo" in _only_line(capsys, f"nerfels {command}: error: ")
    assert main([*argv, "--option", "nosuchkey=1"]) == 1
    assert "option 'nosuchkey'" in _only_line(capsys, f"nerfels {command}: error: ")
    _nothing_in(out)


@pytest.mark.parametrize("rows, words", [
    ("ref,overlap\nframe-000000,0.4\n", "line 1: expected the header ref,query,overlap,rot_deg,trans_m"),
    ("ref,query,overlap,rot_deg,trans_m\nframe-000000,frame-999999,0.4,45,0.5\n",
     "pair 1 (frame-000000, frame-999999): no frame named 'frame-999999'"),
    ("ref,query,overlap,rot_deg,trans_m\nframe-000000,frame-000010,abc,45,0.5\n",
     "line 2: overlap must be a number, found 'abc'"),
    ("ref,query,overlap,rot_deg,trans_m\nframe-000000,frame-000010,0.4,inf,0.5\n",
     "line 2: rot_deg must be finite, found 'inf'"),
])
def test_a_bad_pairs_file_is_one_line_naming_the_file_and_field(scene, tmp_path, capsys, rows, words):
    out = _out(tmp_path)
    csv = tmp_path / "bad.csv"
    csv.write_text(rows)
    argv = _commands(scene, out)["eval"]
    argv[argv.index("--pairs") + 1] = str(csv)
    assert main(argv) == 1
    assert words in _only_line(capsys, f"nerfels eval: error: {csv}: ")
    _nothing_in(out)


def test_a_folder_for_the_pairs_file_says_so(scene, tmp_path, capsys):
    out = _out(tmp_path)
    argv = _commands(scene, out)["eval"]
    argv[argv.index("--pairs") + 1] = str(scene / "seq")
    assert main(argv) == 1
    assert _only_line(capsys, "") == f"nerfels eval: error: {scene / 'seq'}: is a folder, not a pairs file"


@pytest.mark.parametrize("command", ["eval", "diagnose", "record", "basin", "pairs", "train", "mine"])
def test_an_output_under_a_file_is_one_line_naming_it(scene, tmp_path, capsys, command):
    afile = tmp_path / "afile"
    afile.write_text("keep")
    assert main(_commands(scene, afile)[command]) == 1
    assert str(afile) in _only_line(capsys, f"nerfels {command}: error: ")
    assert afile.read_text() == "keep" and [p.name for p in tmp_path.iterdir()] == ["afile"]


def test_train_checks_its_flags_before_mining(scene, tmp_path, capsys):
    """``--lr nan`` was found only once the mining had run (minutes on real data)."""
    out = _out(tmp_path)
    argv = _commands(scene, out)["train"]
    assert main([*argv, "--lr", "nan"]) == 1
    assert _only_line(capsys, "") == "nerfels train: error: TrainConfig.lr must be a number, not NaN, got nan"
    _nothing_in(out)  # nothing mined


def test_record_refuses_a_negative_information_count(scene, tmp_path, capsys):
    out = _out(tmp_path)
    assert main([*_commands(scene, out)["record"], "--information", "-1"]) == 1  # was a silent "none"
    assert _only_line(capsys, "") == ("nerfels record: error: --information must be an integer >= 0 (refine steps; "
                                      "0: none), got -1")
    _nothing_in(out)


def test_a_bad_option_reads_the_same_with_workers(scene, tmp_path, capsys):
    """A worker's ConfigError came back as "ConfigError: planar option ..."; the serial run's line."""
    out = _out(tmp_path)
    argv = [a if a != "pnp" else "planar" for a in _commands(scene, out)["eval"]]
    argv[argv.index("--workers") + 1] = "2"
    assert main([*argv, "--option", "lambda_photo=nan"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == (
        "nerfels eval: error: planar option 'lambda_photo': must be a number, not NaN, got 'nan'")
    _nothing_in(out)


@pytest.mark.parametrize("command", ["solve", "diagnose", "record", "basin"])
def test_a_pair_of_one_frame_is_refused(scene, tmp_path, capsys, command):
    """``--ref 0 --query frame-000000`` solved the frame against itself (a pairs file's row is refused)."""
    out = _out(tmp_path)
    argv = _commands(scene, out)[command]
    argv[argv.index("--ref") + 1], argv[argv.index("--query") + 1] = "0", "frame-000000"
    assert main(argv) == 1
    assert _only_line(capsys, "") == (f"nerfels {command}: error: ref '0' and query 'frame-000000' are the same "
                                      f"frame 'frame-000000' of {scene / 'seq'}; a pair needs two frames")
    _nothing_in(out)
