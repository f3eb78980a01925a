"""``model.pt`` and ``model.json`` as one pair (session 8's probe: `train` on a full disk
could leave a new ``model.pt`` beside the previous run's ``model.json``, and nothing
said so).  Both files carry one id; a write that fails replaces neither; the loader
refuses a report that is not its model's, in one line naming the report."""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest

from nerfels.cli import main
from nerfels.errors import DatasetError
from tests.helpers import fill_disk


def _train(mined_path: Path, out: Path, seed: int, *extra: str) -> int:
    return main(["train", "unused-dataset", "--out", str(out), "--mined", str(mined_path) + ".npz", "--iters", "2",
                 "--batch-rays", "64", "--no-footprint", "--no-tsne", "--quiet", "--strip", "0", "--cross-view", "0",
                 "--threads", "1", "--seed", str(seed), *extra])


@pytest.fixture(scope="module")
def mined_path(tiny_mined, tmp_path_factory):
    path = tmp_path_factory.mktemp("pair") / "m"
    tiny_mined.save(path)
    return path


def test_train_writes_one_id_into_the_model_and_its_report(mined_path, tmp_path):
    import json

    from nerfels.train import load_checkpoint, load_model
    from nerfels.train.checkpoint import REPORT_ID

    out = tmp_path / "model.pt"
    assert _train(mined_path, out, 0) == 0
    report = json.loads(out.with_suffix(".json").read_text())
    mark = load_checkpoint(out).meta[REPORT_ID]
    assert re.fullmatch(r"[0-9a-f]{32}", mark) and report[REPORT_ID] == mark and report["iters"] == 2
    assert load_model(out).codes.shape[0] == report["n_nerfels"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.json", "model.pt"]  # no temporaries


def test_the_loader_refuses_another_runs_report_in_one_line_naming_it(mined_path, tmp_path):
    from nerfels.train import load_checkpoint, load_model

    a, b = tmp_path / "a" / "model.pt", tmp_path / "b" / "model.pt"
    assert _train(mined_path, a, 0) == 0 and _train(mined_path, b, 1) == 0
    shutil.copy(a.with_suffix(".json"), b.with_suffix(".json"))  # a pair half-renamed, or mixed by hand
    with pytest.raises(DatasetError) as info:
        load_model(b)
    from nerfels.train.checkpoint import REPORT_ID

    mark_a, mark_b = load_checkpoint(a).meta[REPORT_ID], load_checkpoint(b).meta[REPORT_ID]
    assert mark_a != mark_b
    assert str(info.value) == (
        f"{b.with_suffix('.json')}: is not the report of model.pt (model.pt holds report id {mark_b}, the report "
        f"{mark_a}; the training stopped before, or between, writing the two: finish it with `nerfels train "
        f"--resume`, or remove model.json)")
    from types import SimpleNamespace

    from nerfels.cli.train_many import _write_summary

    status = {"a": ("done", "report exists: skipped"), "b": ("done", "report exists: skipped")}
    _write_summary(tmp_path, [SimpleNamespace(name="a"), SimpleNamespace(name="b")], "model.pt", "train", status)
    assert status["a"] == ("done", "report exists: skipped")  # train-many calls a mixed pair failed, not done
    assert status["b"] == ("failed", f"model.json {str(info.value).split(': ', 1)[1]}")
    b.with_suffix(".json").unlink()
    assert load_model(b).codes.shape == load_model(a).codes.shape  # a model copied without its report loads
    assert load_model(Path("assets/demo/model.pt")).codes.shape[0] > 0  # a pair from before the ids: neither has one


# ---- a real full disk (``full_disk``, tests/conftest.py; skips where a tmpfs cannot be mounted)


def test_a_retraining_whose_report_does_not_fit_leaves_a_pair_the_loader_refuses(mined_path, full_disk, capsys):
    """The second training's checkpoint fits, its report does not: the model on disk is
    then that checkpoint and the report the first run's, and the loader refuses them.
    (Before the ids the same pair -- left when the strip or another writer filled the
    disk after the checkpoint -- was read silently.)"""
    from nerfels.train import load_model

    full = full_disk
    out = full / "model.pt"
    assert _train(mined_path, out, 0) == 0
    js = out.with_suffix(".json")
    old_report = js.read_bytes()
    stat = os.statvfs(full)
    room = -(-out.stat().st_size // stat.f_frsize) * stat.f_frsize  # the model's temporary fits (whole pages)
    fill_disk(full, room)
    capsys.readouterr()
    assert _train(mined_path, out, 1, "--overwrite") == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last == f"nerfels train: error: {js}: No space left on device (disk full)"
    assert js.read_bytes() == old_report  # the first run's report, untouched
    assert sorted(p.name for p in full.iterdir()) == ["filler", "model.json", "model.pt"]  # no temporaries
    with pytest.raises(DatasetError) as info:
        load_model(out)
    assert str(info.value) == (
        f"{js}: is not the report of model.pt (model.pt is a checkpoint of a training that did not write its "
        f"report; the training stopped before, or between, writing the two: finish it with `nerfels train "
        f"--resume`, or remove model.json)")
