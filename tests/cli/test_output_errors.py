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
    assert main(["pairs", str(scene / "seq"), "--out", str(out), "--max-pairs", "3"]) == 1
    _one_line(capsys, "No space left on device", "(disk full)")
    assert out.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["pairs.csv"]


def test_file_problem_only_for_path_errors():
    assert file_problem(OSError(errno.EISDIR, "Is a directory", "/tmp/.x.tmp", None, "/tmp/x")) == "/tmp/x: Is a directory"
    assert file_problem(OSError(errno.EROFS, "Read-only file system", "/ro/f")) == "/ro/f: Read-only file system"
    assert file_problem(OSError(errno.ECONNREFUSED, "Connection refused")) is None  # not a path: a traceback to see
    assert file_problem(BrokenPipeError(errno.EPIPE, "Broken pipe")) is None


def test_a_path_under_a_file_names_the_path_given_not_the_temporary(scene, tmp_path, capsys):
    """Issue 24's probe, tried again: `solve --save-history afile/h.npz` named the atomic
    writer's `afile/.h.npz.XXXXXXXX.tmp`, a name the user never gave."""
    afile = tmp_path / "afile"
    afile.write_text("keep")
    assert main(["solve", str(scene / "seq"), "--ref", "frame-000000", "--query", "frame-000010", "--method", "pnp",
                 "--features", "gt", "--save-history", str(afile / "h.npz")]) == 1
    assert _one_line(capsys).endswith(f"nerfels solve: error: {afile / 'h.npz'}: Not a directory")
    assert afile.read_text() == "keep"
    assert file_problem(OSError(errno.ENOTDIR, "Not a directory", "/d/f/.h.npz.ab12cd34.tmp")) == "/d/f/h.npz: Not a directory"
    assert file_problem(OSError(errno.EROFS, "Read-only file system", ".x.tmp")) == ".x.tmp: Read-only file system"
    assert file_problem(OSError(errno.ENOSPC, "No space left on device", "/d/.r.rrd.1494.c7e8c250.tmp")) \
        == "/d/r.rrd: No space left on device (disk full)"  # the rerun sink's temporary
    assert file_problem(OSError(errno.ENOTDIR, "Not a directory", "rel/.h.npz.ab12cd34.tmp")) == "rel/h.npz: Not a directory"
