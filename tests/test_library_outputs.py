"""Library functions that write a file keep an existing one unless ``overwrite=True``, as
the commands keep theirs without ``--overwrite`` (STYLE principle 20).

The audit (docs/testing.md, "Session 19"): the Python API's and the public writers'
outputs.  Before, ``Recorder.save``, ``RerunSink`` (and ``CompareSink``, ``BasinSink``),
``compare_runs`` and ``nerfels.demo_scene`` (over a folder that is another synthetic
scene) replaced what was there silently; the commands checked before calling them.
"""

from __future__ import annotations

import inspect

import numpy as np
import pytest

import nerfels
from nerfels.errors import OutputExistsError
from nerfels.solve.events import Recorder, StepState

from .eval.test_report import _write_run, fake_run


def _recorder() -> Recorder:
    rec = Recorder()
    rec.on_event(StepState(stage="refine", step=0, T_query_ref=np.eye(4), losses={"total": 1.0}, lr=0.0))
    return rec


def test_writers_take_overwrite_with_the_commands_default():
    from nerfels.eval.report import compare_runs
    from nerfels_viz.rerun_sink import RerunSink

    from nerfels.data.degrade import write_degraded_sequence
    from nerfels.data.synth import write_synthetic_sequence

    for fn in (nerfels.evaluate, nerfels.demo_scene, Recorder.save, RerunSink.__init__, compare_runs,
               write_synthetic_sequence, write_degraded_sequence):  # the last two since session 20
        assert inspect.signature(fn).parameters["overwrite"].default is False, fn
        assert "force" not in inspect.signature(fn).parameters, fn  # one keyword, the rule's


def test_recorder_save_keeps_an_existing_file(tmp_path):
    path = tmp_path / "run.npz"
    path.write_bytes(b"an earlier history")
    with pytest.raises(OutputExistsError, match=r"^path .*run\.npz exists; pass overwrite=True to replace it"):
        _recorder().save(path)
    assert path.read_bytes() == b"an earlier history" and sorted(p.name for p in tmp_path.iterdir()) == ["run.npz"]
    assert _recorder().save(path, overwrite=True) == path
    assert Recorder.load(path).history("refine", "total").tolist() == [1.0]
    assert _recorder().save(tmp_path / "new.npz").is_file()  # a new path needs nothing


def test_rerun_sink_keeps_an_existing_recording_before_recording_anything(tmp_path):
    pytest.importorskip("rerun")
    from nerfels_viz.rerun_sink import BasinSink, CompareSink, RerunSink

    path = tmp_path / "run.rrd"
    path.write_bytes(b"an earlier recording")
    for make in (lambda: RerunSink(path), lambda: CompareSink(path, ["a", "b"]), lambda: BasinSink(path)):
        with pytest.raises(OutputExistsError, match=r"run\.rrd exists; pass overwrite=True"):
            make()
        assert sorted(p.name for p in tmp_path.iterdir()) == ["run.rrd"]  # no temporary opened
    assert path.read_bytes() == b"an earlier recording"
    with RerunSink(path, overwrite=True):
        pass
    assert path.read_bytes() != b"an earlier recording"


def test_compare_runs_keeps_its_files(tmp_path):
    from nerfels.eval.report import compare_runs

    a = _write_run(tmp_path / "a", fake_run("pnp", "sift", [(0.1, 2.0), (0.3, 4.0)]))
    b = _write_run(tmp_path / "b", fake_run("planar", "sift", [(0.05, 1.0), (0.2, 3.0)]))
    out = tmp_path / "cmp"
    out.mkdir()
    (out / "notes.txt").write_text("the user's")  # a folder's other files never count
    compare_runs([a, b], out)
    table = (out / "table.md").read_text()
    with pytest.raises(OutputExistsError, match=r"out_dir .*cmp: table\.md, curves\.png, compare\.json exist; "
                                                r"pass overwrite=True to replace them"):
        compare_runs([b, a], out)
    assert (out / "table.md").read_text() == table
    compare_runs([b, a], out, overwrite=True)
    assert (out / "table.md").read_text() != table and (out / "notes.txt").read_text() == "the user's"


def test_demo_scene_keeps_a_folder_that_is_not_the_demo_scene(tmp_path, monkeypatch):
    """Another synthetic scene (a folder that is no synth output was already refused, by
    ``write_synthetic_sequence``'s own check) was rendered over."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    folder = write_synthetic_sequence(tmp_path / "mine", SynthConfig(frames=2, width=32, height=24), progress=False)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    with pytest.raises(OutputExistsError, match=r"folder .*mine exists and is not empty; it is not the demo scene; "
                                                r"pass overwrite=True to replace it"):
        nerfels.demo_scene(folder)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before

    # overwrite=True goes on to render (stopped here: the render takes seconds)
    class Rendered(Exception):
        pass

    def render(out, *a, **k):
        raise Rendered(str(out))

    monkeypatch.setattr("nerfels.data.synth.write_synthetic_sequence", render)
    with pytest.raises(Rendered):
        nerfels.demo_scene(folder, overwrite=True)


def test_the_demo_renders_over_a_stale_scene_of_its_own_and_keeps_a_users_folder(tmp_path, monkeypatch):
    """``nerfels demo`` (and ``make demo``) where a demo room already exists: the scene cache
    (``ensure_scene`` without ``keep``) renders over a stale synthetic scene in its folder,
    passing ``overwrite=True`` since session 20's writers keep their earlier output, and a
    folder of the user's is still kept, by the writer's one line."""
    from nerfels.data import demo, synth
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    stale = write_synthetic_sequence(tmp_path / "scene", SynthConfig(frames=2, width=32, height=24), progress=False)
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "keep.txt").write_text("mine")
    calls = []

    class Rendered(Exception):
        pass

    real = synth.write_synthetic_sequence

    def spy(out, *a, **k):
        calls.append((out, k.get("overwrite", False)))
        if k.get("overwrite"):
            raise Rendered(str(out))  # stopped here: the render takes seconds
        return real(out, *a, **k)

    monkeypatch.setattr(synth, "write_synthetic_sequence", spy)
    with pytest.raises(Rendered):
        demo.ensure_scene(demo.load_assets(), stale, progress=False)
    with pytest.raises(OutputExistsError, match=f"^out {mine} exists and is not empty; pass overwrite=True"):
        demo.ensure_scene(demo.load_assets(), mine, progress=False)
    assert calls == [(stale, True), (mine, False)]
    assert (mine / "keep.txt").read_text() == "mine"
