"""nerfels.atomic: a failed write keeps the old file, a good one gets normal permissions."""

import os
import stat

import numpy as np
import pytest

from nerfels.atomic import atomic_write
from nerfels.eval.report import write_json_atomic
from nerfels.solve.events import Recorder, StageStart


def test_replaces_and_keeps_umask_permissions(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with atomic_write(target) as f:
        f.write("new")
    assert target.read_text() == "new"
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~mask  # not mkstemp's 0600
    assert list(tmp_path.iterdir()) == [target]  # no temporary file left behind


def test_failure_leaves_the_old_file(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"good")
    with pytest.raises(RuntimeError):
        with atomic_write(target, "wb") as f:
            f.write(b"half")
            raise RuntimeError("interrupted")
    assert target.read_bytes() == b"good"
    assert list(tmp_path.iterdir()) == [target]


def test_json_that_is_not_strict_writes_nothing(tmp_path):
    target = tmp_path / "r.json"
    write_json_atomic(target, {"a": 1})
    with pytest.raises(ValueError):
        write_json_atomic(target, {"a": float("nan")})
    assert target.read_text() == '{\n "a": 1\n}\n'


def test_recorder_save_is_atomic(tmp_path, monkeypatch):
    rec = Recorder()
    rec.on_event(StageStart(stage="refine", nerfel=None, config={}, T_query_ref=np.eye(4), info={}))
    path = rec.save(tmp_path / "h.npz")
    good = path.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(OSError):
        rec.save(path, overwrite=True)  # a replacement asked for, failing: the old file stays
    assert path.read_bytes() == good
    assert Recorder.load(path).events[0].stage == "refine"


def test_files_written_together_replace_none_when_one_write_fails(tmp_path):
    from nerfels.atomic import atomic_write_files

    a, b = tmp_path / "model.pt", tmp_path / "model.json"
    a.write_bytes(b"old model")
    b.write_text("old report")
    atomic_write_files([(a, b"new model"), (b, b"new report")])
    assert (a.read_bytes(), b.read_text()) == (b"new model", "new report")
    with pytest.raises(FileNotFoundError):  # the second file's folder is gone: its temporary cannot be made
        atomic_write_files([(a, b"newer model"), (tmp_path / "gone" / "model.json", b"newer report")])
    assert (a.read_bytes(), b.read_text()) == (b"new model", "new report")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.json", "model.pt"]  # the first temporary removed
