"""``nerfels train-many`` signalled in a real subprocess (session 19 left it untested: "no
known point short of a real training per scene"): a collection of two scenes, the first
trained before, the second training when the signal comes, at a known point (its first
periodic checkpoint exists), never after a fixed sleep.  Ctrl-C exits 130 and SIGTERM 143,
the last stderr line says what was kept (the finished scene, the summary, how to go on), the
finished scene's model and report are untouched, the interrupted scene holds a complete
checkpoint (loadable, at the iteration the signal stopped) and no report, nothing half
written is left (no temporary), and the same command then continues that scene from its
checkpoint to the end."""

from __future__ import annotations

import json
import shutil
import signal
from pathlib import Path

import pytest

from tests.cli.test_interrupts import Run, how

# a tiny training: the tiny room's mined set (no mining), few rays, small reports
TRAIN_ARGS = ("--batch-rays 64 --val-every 1000000 --val-crops 2 --final-val-crops 4 --no-footprint --no-tsne "
              "--strip 0 --cross-view 0 --checkpoint-every 5 --checkpoint-minutes 1000")


@pytest.fixture(scope="module")
def collection(tmp_path_factory):
    """Two scenes ``a`` and ``b`` (copies of the tiny room) and the mined set both train on."""
    from tests.helpers import tiny_room

    base = tmp_path_factory.getbasetemp()
    seq, _ = tiny_room(base)
    root = tmp_path_factory.mktemp("many") / "coll"
    for name in ("a", "b"):
        shutil.copytree(seq, root / name)
    return root, base / "tiny_room" / "mined.npz"


def _argv(root: Path, mined: Path, out: Path, iters: int, *more: str) -> list[str]:
    return ["train-many", str(root), "--out", str(out), "--iters", str(iters),
            "--train-args", f"{TRAIN_ARGS} --mined {mined}", *more]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_train_many_signalled_keeps_the_finished_scene_and_a_resumable_checkpoint(collection, tmp_path, sig, capsys):
    from nerfels.cli import main
    from nerfels.train import load_checkpoint

    root, mined = collection
    out = tmp_path / "many"
    assert main(_argv(root, mined, out, 3, "--scenes", "a")) == 0  # scene a finished before
    capsys.readouterr()
    a_files = {p.name: p.read_bytes() for p in (out / "a").iterdir() if p.name != "train.log"}
    assert {"model.pt", "model.json"} <= set(a_files)

    run = Run(_argv(root, mined, out, 1_000_000), cwd=tmp_path)
    ckpt = out / "b" / "model.pt"
    rc = run.signal_when(ckpt.exists, sig, "scene b's first checkpoint")
    assert rc == 128 + sig, (rc, "".join(run.err)[-2000:])
    assert "Traceback" not in "".join(run.err)
    assert run.last_err() == (f"nerfels train-many: {how(sig)}; kept 1 finished scenes under {out} and "
                              f"{out / 'summary.md'}; rerun the same command to continue (every scene resumes "
                              f"from its checkpoint)")
    # a untouched; b a complete checkpoint at the interrupted iteration and no report; no temporary
    assert {p.name: p.read_bytes() for p in (out / "a").iterdir() if p.name != "train.log"} == a_files
    stopped = load_checkpoint(ckpt).iteration
    assert stopped >= 5
    assert not (out / "b" / "model.json").exists()
    assert sorted(p.name for p in out.iterdir()) == ["a", "b", "summary.json", "summary.md"]
    assert sorted(p.name for p in (out / "b").iterdir()) == ["model.pt", "train.log"]
    summary = json.loads((out / "summary.json").read_text())  # a done, b not run to its end
    assert [(r["scene"], r["status"], r["model"] is not None) for r in summary["scenes"]] == [
        ("a", "done", True), ("b", "not run", False)]

    # the same command (a shorter budget) goes on: a skipped, b resumed from its checkpoint
    assert main(_argv(root, mined, out, stopped + 2)) == 0
    said = capsys.readouterr().out
    assert "2 scenes: 1 done before, 1 to train (train)" in said
    assert f"resumed {ckpt} at iteration {stopped}" in (out / "b" / "train.log").read_text()
    assert load_checkpoint(ckpt).iteration == stopped + 2
    assert json.loads((out / "b" / "model.json").read_text())["iters"] == stopped + 2
