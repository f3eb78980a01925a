"""``RerunSink``'s temporary file after the constructor returned and before ``__enter__``
(session 19 left the window open: a Ctrl-C there, in ``with RerunSink(path) as sink:``,
meets no ``with`` block, so no abort ran and ``.demo.rrd.<pid>.<id>.tmp`` stayed).  The
sink now removes its temporary when it is collected or the process ends unless it was
closed (published) first: the interrupt planted at that point leaves the folder as it was,
a closed sink's recording is kept, and an aborted one's temporary is gone as before."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from nerfels_viz.rerun_sink import RerunSink

REPO = Path(__file__).resolve().parents[2]


def _enter_interrupted(self):
    raise KeyboardInterrupt  # the Ctrl-C between the constructor's return and the with block


def test_a_ctrl_c_before_enter_leaves_no_temporary(tmp_path, monkeypatch):
    monkeypatch.setattr(RerunSink, "__enter__", _enter_interrupted)
    rrd = tmp_path / "demo.rrd"
    with pytest.raises(KeyboardInterrupt):
        with RerunSink(rrd) as sink:
            raise AssertionError("the block ran")  # pragma: no cover
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # before session 20: ['.demo.rrd.<pid>.<id>.tmp']


def test_a_sink_never_closed_leaves_no_temporary_when_its_process_ends(tmp_path):
    # constructed and dropped on the floor (a script's bug, or the same Ctrl-C at its top level):
    # the process ends with the sink alive, and the temporary goes with it
    rrd = tmp_path / "run.rrd"
    code = ("import sys; from pathlib import Path; from nerfels_viz.rerun_sink import RerunSink; "
            "sink = RerunSink(Path(sys.argv[1])); "
            "print(sorted(p.name.endswith('.tmp') for p in Path(sys.argv[1]).parent.iterdir()))")
    r = subprocess.run([sys.executable, "-c", code, str(rrd)], capture_output=True, text=True, timeout=300,
                       env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "[True]"  # the temporary existed while the sink lived
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_closed_sink_keeps_its_recording_and_an_aborted_one_nothing(tmp_path):
    import gc

    rrd = tmp_path / "a.rrd"
    with RerunSink(rrd) as sink:
        pass
    del sink
    gc.collect()  # the finaliser of a published recording removes nothing
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.rrd"] and rrd.stat().st_size > 0
    with pytest.raises(ValueError):
        with RerunSink(tmp_path / "b.rrd"):
            raise ValueError("stopped")
    gc.collect()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.rrd"]


def test_a_ctrl_c_inside_the_constructor_removes_the_temporary_before_the_caller_sees_it(tmp_path, monkeypatch):
    # rerun starting its writer or the first row logged, after the temporary exists (the
    # coordinator's fix in session 19): removed before the interrupt reaches the caller, not
    # only once the half-built sink is collected (the traceback keeps it alive here)
    def interrupted(self, *a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(RerunSink, "_log_static", interrupted)
    try:
        RerunSink(tmp_path / "demo.rrd")
    except KeyboardInterrupt:
        left = sorted(p.name for p in tmp_path.iterdir())
    assert left == []


def test_a_compare_runs_failing_constructor_keeps_its_parents_temporary(tmp_path, monkeypatch):
    main = RerunSink(tmp_path / "c.rrd")
    real = RerunSink._log_static

    def fails_for_a_run(self, *a, **k):
        if self.parent is not None:
            raise RuntimeError("a run's first row failed")
        return real(self, *a, **k)

    monkeypatch.setattr(RerunSink, "_log_static", fails_for_a_run)
    with pytest.raises(RuntimeError):
        RerunSink(tmp_path / "c.rrd", parent=main, root="runs/a", label="a")
    assert main.tmp_path.exists()  # the parent's recording goes on
    main.abort()
    assert sorted(p.name for p in tmp_path.iterdir()) == []
