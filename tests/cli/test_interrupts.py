"""Every command ends with 128 + the signal on Ctrl-C (130) and SIGTERM (143), with one
last line on stderr that says what it kept, in a real subprocess signalled at a known
point (a line it printed, a file it opened, a method that says it started), never after
a fixed sleep.

The bug: ``nerfels demo`` (``make demo``) interrupted while serving its viewer exited 0,
so a script or ``make`` went on as if it had finished: the viewer's ``wait`` catches the
``KeyboardInterrupt`` to close its server and the demo returned 0; ``main`` only knew
of SIGTERM and SIGHUP that a command had caught (``nerfels.cli._signals``).  ``eval``,
``train``, ``record`` and ``basin`` are signalled in ``test_signals.py``,
``test_record_signals.py`` and ``test_basin_workers.py``.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from nerfels.methods import PoseResult, register
from tests.viz.helpers import default_signals

REPO = Path(__file__).resolve().parents[2]
WAIT_S = 240  # bound of every wait (the demo solves for ~30-60 s on the loaded 2 cores)
MARK_ENV = "NERFELS_TEST_HOLD_MARK"  # the held method touches this file when it starts


class HeldMethod:
    """A method that says it started (touches ``$NERFELS_TEST_HOLD_MARK``) and then waits,
    sleeping, until the test's signal ends the process (at most ``WAIT_S``)."""

    name = "held"

    def __init__(self, context):
        self.context = context

    def estimate(self, ref, query, observers=()):
        Path(os.environ[MARK_ENV]).touch()
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            time.sleep(0.05)
        return PoseResult.failed("never signalled", n_matches=0)


register("held")(HeldMethod)


class Run:
    """``python -m nerfels.cli ARGV`` (this checkout, signals at their defaults) with its
    stdout and stderr read line by line as they come."""

    def __init__(self, argv: list[str], cwd: Path, env: dict | None = None, imports: tuple[str, ...] = ()):
        head = (["-c", "".join(f"import {m}\n" for m in imports) + "from nerfels.cli import console\nconsole()\n"]
                if imports else ["-m", "nerfels.cli"])
        self.proc = subprocess.Popen([sys.executable, *head, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, preexec_fn=default_signals, cwd=cwd,
                                     env={**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1",
                                          **(env or {})})
        self.out: list[str] = []
        self.err: list[str] = []
        self.readers = [threading.Thread(target=lambda s=s, d=d: d.extend(s), daemon=True)
                        for s, d in ((self.proc.stdout, self.out), (self.proc.stderr, self.err))]
        for r in self.readers:
            r.start()

    def signal_when(self, ready, sig: int, what: str) -> int:
        """Wait until ``ready()`` (the test fails if the command ends first), send ``sig``,
        and return the exit status; the process is killed and reaped whatever happens."""
        try:
            deadline = time.monotonic() + WAIT_S
            while not ready():
                assert self.proc.poll() is None, f"ended before {what}: " + "".join(self.err)[-3000:]
                assert time.monotonic() < deadline, f"{what} never came: " + "".join(self.err)[-3000:]
                time.sleep(0.05)
            self.proc.send_signal(sig)
            rc = self.proc.wait(timeout=WAIT_S)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
        for r in self.readers:
            r.join(timeout=WAIT_S)
        return rc

    def last_err(self) -> str:
        lines = "".join(self.err).strip().splitlines()
        return lines[-1] if lines else ""


def how(sig: int) -> str:
    return "interrupted" if sig == signal.SIGINT else f"interrupted by {signal.Signals(sig).name}"


@pytest.fixture(scope="module")
def demo_scene(tmp_path_factory) -> Path:
    """A folder the demo renders its scene into once (the later runs reuse it)."""
    return tmp_path_factory.mktemp("demo-scene") / "scene"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_demo_signalled_while_serving_exits_128_plus_the_signal_and_says_what_it_kept(demo_scene, tmp_path, sig):
    out = tmp_path / "demo"
    run = Run(["demo", "--out", str(out), "--scene", str(demo_scene), "--quiet", "--port", "0"], cwd=tmp_path)
    rc = run.signal_when(lambda: any(line.startswith("viewer: ") for line in run.out), sig, "the viewer's line")
    assert rc == 128 + sig, (rc, "".join(run.err)[-2000:])  # SIGINT: 0 before the fix
    assert "Traceback" not in "".join(run.err)
    assert run.last_err() == (f"nerfels demo: {how(sig)}; kept the demo scene {demo_scene}, {out / 'demo.rrd'}, "
                              f"{out / 'demo.npz'}, {out / 'demo.json'}")
    assert all((out / f).is_file() for f in ("demo.rrd", "demo.npz", "demo.json"))


def test_demo_interrupted_while_solving_keeps_only_the_scene(demo_scene, tmp_path):
    out = tmp_path / "demo"
    run = Run(["demo", "--out", str(out), "--scene", str(demo_scene), "--quiet", "--headless"], cwd=tmp_path)
    # the recording's temporary file is open: the pair is being solved
    rc = run.signal_when(lambda: out.is_dir() and any(p.name.endswith(".tmp") for p in out.iterdir()),
                         signal.SIGINT, "the recording")
    assert rc == 130, (rc, "".join(run.err)[-2000:])
    assert run.last_err() == f"nerfels demo: interrupted; kept the demo scene {demo_scene}"
    assert sorted(p.name for p in out.iterdir()) == []  # no recording, history or summary, no temporary


@pytest.fixture(scope="module")
def seq(tmp_path_factory) -> Path:
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    return write_synthetic_sequence(tmp_path_factory.mktemp("interrupts") / "seq",
                                    SynthConfig(frames=4, width=40, height=30), progress=False)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_solve_signalled_mid_solve_writes_nothing(seq, tmp_path, sig):
    mark = tmp_path / "started"
    rrd, history = tmp_path / "r.rrd", tmp_path / "h.npz"
    run = Run(["solve", str(seq), "--ref", "0", "--query", "1", "--method", "held", "--features", "gt",
               "--record", str(rrd), "--save-history", str(history)], cwd=tmp_path, env={MARK_ENV: str(mark)},
              imports=("tests.cli.test_interrupts",))
    rc = run.signal_when(mark.exists, sig, "the method")
    assert rc == 128 + sig, (rc, "".join(run.err)[-2000:])
    assert run.last_err() == f"nerfels solve: {how(sig)}; nothing written"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["started"]


def test_eval_ctrl_c_in_a_real_process_keeps_its_finished_pairs(seq, tmp_path):
    """In process (``test_signals.py``) the signal is raised by the method; here Ctrl-C
    comes from outside, as a user's does, while the first pair is being solved."""
    from nerfels.data.pairs import PairRecord, write_pairs_csv

    pairs = tmp_path / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord("frame-000000", "frame-000001", 0.5, 10.0, 0.3)])
    mark, out = tmp_path / "started", tmp_path / "run"
    run = Run(["eval", str(seq), "--pairs", str(pairs), "--method", "held", "--features", "gt", "--out", str(out),
               "--no-progress"], cwd=tmp_path, env={MARK_ENV: str(mark)}, imports=("tests.cli.test_interrupts",))
    rc = run.signal_when(mark.exists, signal.SIGINT, "the method")
    assert rc == 130, (rc, "".join(run.err)[-2000:])
    assert run.last_err() == "nerfels eval: interrupted; nothing written"
    assert not out.exists()  # nothing finished: no folder left behind


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_view_signalled_while_serving(seq, tmp_path, sig):
    run = Run(["view", str(seq), "--method", "planar", "--features", "gt", "--port", "0"], cwd=tmp_path)
    rc = run.signal_when(lambda: any(line.startswith("nerfels view: serving") for line in run.out), sig,
                         "the viewer's line")
    assert rc == 128 + sig, (rc, "".join(run.err)[-2000:])
    assert run.last_err() == f"nerfels view: {how(sig)}; nothing written"


def test_synth_interrupted_keeps_no_half_scene(tmp_path):
    """synth renders into a temporary folder and renames it when complete: an interrupt
    leaves neither OUT nor the temporary."""
    out = tmp_path / "room"
    run = Run(["synth", str(out), "--frames", "400", "--width", "64", "--height", "48"], cwd=tmp_path)
    rc = run.signal_when(lambda: any(p.name != "room" for p in tmp_path.iterdir())
                         and any(tmp_path.rglob("*.png")), signal.SIGINT, "the first frame")
    assert rc == 130, (rc, "".join(run.err)[-2000:])
    assert run.last_err() == "nerfels synth: interrupted; nothing written"
    assert list(tmp_path.iterdir()) == []


def test_kept_text_names_what_a_command_wrote_or_nothing():
    import argparse

    from nerfels.cli import kept_text
    from nerfels.cli._signals import note_written

    args = argparse.Namespace(_written=[], _kept=None)
    assert kept_text(args) == kept_text(None) == "nothing written"
    note_written(args, Path("a/b.rrd"))
    note_written(args, "the checkpoint at iteration 3 in m.pt")
    assert kept_text(args) == "kept a/b.rrd, the checkpoint at iteration 3 in m.pt"
    args._kept = lambda a: "kept 2 finished pairs in r.json"
    assert kept_text(args) == "kept 2 finished pairs in r.json"  # the command's own account first
    args._kept = lambda a: 1 / 0
    assert kept_text(args).startswith("(what was kept could not be read: ")
    note_written(argparse.Namespace(), "x")  # no list: nothing to record, no error


def test_kept_text_falls_back_to_the_files_when_the_commands_account_is_empty():
    import argparse

    from nerfels.cli import kept_text

    args = argparse.Namespace(_written=[Path("a/b.rrd")], _kept=lambda a: "")
    assert kept_text(args) == "kept a/b.rrd"  # not an empty "interrupted; " line
    args._kept = lambda a: None
    assert kept_text(args) == "kept a/b.rrd"


def test_kept_records_counts_the_saved_list_or_says_none(tmp_path):
    from nerfels.cli._signals import kept_records

    path = tmp_path / "results.json"
    assert kept_records(path, "pairs", "pairs") is None  # nothing saved
    for broken in ("{not json", '{"config": {}}', '{"pairs": 3}', "[1, 2]"):
        path.write_text(broken)
        assert kept_records(path, "pairs", "pairs") is None, broken  # no readable list: nothing to name
    path.write_text('{"pairs": [{}, {}, {}]}')
    assert kept_records(path, "pairs", "pairs", "; rerun") == f"kept 3 finished pairs in {path}; rerun"
