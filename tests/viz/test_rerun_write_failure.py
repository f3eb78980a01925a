"""A recording rerun cannot write (a full disk: its file-writer thread dies) is one line
naming the file, the old recording untouched and no temporary file left (issue 24's probe:
`record` on a full disk)."""

from __future__ import annotations

import pytest

pytest.importorskip("rerun")

from nerfels.errors import NerfelsError  # noqa: E402
from nerfels_viz.rerun_sink import RerunSink  # noqa: E402


def test_a_dead_writer_is_one_line_and_keeps_the_old_file(tmp_path, monkeypatch):
    out = tmp_path / "run.rrd"
    out.write_bytes(b"the good recording")
    sink = RerunSink(out, overwrite=True)  # a replacement asked for: a failed one keeps the old file

    def dead(*args, **kwargs):
        raise RuntimeError("File-writer thread shut down prematurely")

    monkeypatch.setattr(sink.rec, "flush", dead)
    with pytest.raises(NerfelsError, match=rf"{out}: the recording could not be written \(File-writer") as info:
        sink.close()
    assert "\n" not in str(info.value)
    assert out.read_bytes() == b"the good recording" and sorted(p.name for p in tmp_path.iterdir()) == ["run.rrd"]


def test_record_on_a_full_disk_stops_before_the_solve_in_one_line(full_disk, tmp_path_factory, monkeypatch, capsys):
    """Session 8's probe: `record` on a full disk solved the pair to the end and only then
    said the recording could not be written.  Now the room is checked first."""
    import nerfels.pipeline
    from nerfels.cli import main
    from nerfels_viz.cli_record import RECORDING_HEADROOM
    from tests.helpers import fill_disk
    from tests.viz.helpers import tiny_sequence

    seq = tiny_sequence(tmp_path_factory, "full-record")
    solves = []
    prepare = nerfels.pipeline.prepare_pair
    monkeypatch.setattr(nerfels.pipeline, "prepare_pair", lambda *a, **k: solves.append(1) or prepare(*a, **k))
    argv = ["record", str(seq), "--ref", "0", "--query", "1", "--method", "pnp", "--features", "gt"]
    roomy = tmp_path_factory.mktemp("roomy") / "run.rrd"
    assert main([*argv, "--out", str(roomy)]) == 0 and solves == [1]  # the real prepare_pair runs
    assert roomy.stat().st_size < RECORDING_HEADROOM  # this pair's whole recording fits the headroom
    out = full_disk / "run.rrd"
    fill_disk(full_disk, 64 * 1024)  # less than this pair's recording (about 250 KB)
    capsys.readouterr()
    assert main([*argv, "--out", str(out)]) == 1
    captured = capsys.readouterr()
    assert captured.err == f"nerfels record: error: {out}: No space left on device (disk full)\n"
    assert solves == [1] and captured.out == ""  # nothing solved, nothing printed
    assert sorted(p.name for p in full_disk.iterdir()) == ["filler"]  # no temporary left


def test_record_stops_in_one_line_when_the_disk_fills_during_the_recording(full_disk, tmp_path_factory):
    """Session 9's "rerun can still hang if the disk fills during a recording": the real
    command, with room for the start check but not for the recording, ends within
    seconds, exit 1, one line naming --out and the cause on stderr (rerun's own log
    lines silenced), no temporary left and the good recording at --out untouched."""
    import os
    import subprocess
    import sys
    import time
    from pathlib import Path

    from nerfels_viz.cli_record import RECORDING_HEADROOM
    from nerfels_viz.rerun_sink import ROOM_RESERVE
    from tests.helpers import fill_disk
    from tests.viz.helpers import tiny_sequence

    seq = tiny_sequence(tmp_path_factory, "fills-record", frames=2, width=160, height=120)  # planar: ~1.4 MB
    out = full_disk / "run.rrd"
    good = os.urandom(100_000)
    out.write_bytes(good)
    fill_disk(full_disk, RECORDING_HEADROOM + ROOM_RESERVE)  # passes the start check, not the recording
    root = Path(__file__).resolve().parents[2]
    env = {k: v for k, v in os.environ.items() if k != "RUST_LOG"} | {
        "PYTHONPATH": str(root) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    start = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "nerfels.cli", "record", str(seq), "--ref", "0", "--query", "1", "--method", "planar",
         "--features", "gt", "--option", "iters=20", "--out", str(out), "--overwrite"],  # replacing it, as asked
        capture_output=True, text=True, timeout=120, env=env, cwd=root)
    took = time.monotonic() - start
    assert done.returncode == 1, (done.returncode, done.stdout, done.stderr)
    # Two one-line endings, by timing: the room check before a row sees the disk full (alone, ~6 s),
    # or, on a loaded machine, rerun's writer fills it first and its flush times out (the path of
    # the next test).  Either names --out and says the disk is full, and nothing is published.
    room = (f"nerfels record: error: {out}: no room left on the disk for the recording (", "; stopped, nothing written\n")
    wedge = (f"nerfels record: error: {out}: the recording could not be written (", "; the disk is full\n")
    assert any(done.stderr.startswith(a) and done.stderr.endswith(b) for a, b in (room, wedge)), done.stderr
    assert done.stderr.count("\n") == 1, done.stderr
    assert "wrote" not in done.stdout and "Traceback" not in done.stderr
    assert sorted(p.name for p in full_disk.iterdir()) == ["filler", "run.rrd"]  # no .tmp left
    assert out.read_bytes() == good
    assert took < 60, took  # about 6 s alone on 2 cores (imports and the pair), never a hang


def test_a_row_bigger_than_the_disk_ends_in_one_line_not_a_hang(full_disk):
    """A row that overfills the disk at once wedges rerun 0.41's file writer (its
    ``flush`` never returned, nor the interpreter's exit; found on this tmpfs): the
    sink gives up after ``FLUSH_TIMEOUT`` in one line, never disconnects the wedged
    stream, asks the console script to skip the finalisation, and the process ends."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from nerfels_viz.rerun_sink import FLUSH_TIMEOUT
    from tests.helpers import fill_disk

    out = full_disk / "run.rrd"
    out.write_bytes(b"the good recording")
    fill_disk(full_disk, 256 << 10)
    root = Path(__file__).resolve().parents[2]
    script = (
        "import os, numpy as np\n"
        "import nerfels.cli\n"
        "from nerfels.errors import NerfelsError\n"
        "from nerfels_viz.rerun_sink import RerunSink\n"
        "try:\n"
        f"    with RerunSink({str(out)!r}, overwrite=True) as sink:\n"
        "        sink._log('big', sink.rr.Points3D(np.random.default_rng(0).random((100000, 3))))\n"
        "except NerfelsError as exc:\n"
        "    print(exc, flush=True)\n"
        "os._exit(3 if nerfels.cli._SKIP_FINALISATION else 4)  # as console() ends after a write failure\n")
    env = {k: v for k, v in os.environ.items() if k != "RUST_LOG"} | {
        "PYTHONPATH": str(root) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, cwd=root,
                          timeout=FLUSH_TIMEOUT + 45)
    assert done.returncode == 3, (done.returncode, done.stdout, done.stderr)
    assert done.stdout.startswith(f"{out}: ") and done.stdout.count("\n") == 1, done.stdout
    assert "could not be written" in done.stdout or "no room" in done.stdout
    assert done.stderr == ""  # rerun's own log lines on it are silenced
    assert sorted(p.name for p in full_disk.iterdir()) == ["filler", "run.rrd"]
    assert out.read_bytes() == b"the good recording"


_LIBRARY_CALLER = """\
import gc, sys, numpy as np
import nerfels_viz.rerun_sink as rs
from nerfels.errors import NerfelsError
if sys.argv[3] == "unguarded":  # the control: the sink without its exit guard
    rs._abandon = lambda rec: None
rs.FLUSH_TIMEOUT = 2.0  # a wedged writer never finishes: 2 s of waiting tells it as 15 do
try:
    with rs.RerunSink(sys.argv[1], overwrite=True) as sink:
        sink._log('big', sink.rr.Points3D(np.random.default_rng(0).random((100000, 3))))
except NerfelsError as exc:
    print(exc, flush=True)
del sink
gc.collect()
with rs.RerunSink(sys.argv[2], overwrite=True) as good:  # the process records on: another sink, on a roomy disk
    good._log('small', good.rr.Points3D(np.zeros((3, 3))))
del good
gc.collect()  # its collection sweeps rerun's orphaned streams: the wedged one is none of them
print('exiting', flush=True)
sys.exit(5)
"""


def _library_caller(full_disk, folder, guard):
    """The script above on a fresh full disk, its output into files under ``folder``."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from tests.helpers import fill_disk

    for p in full_disk.iterdir():  # a fresh disk for each call
        p.unlink()
    out = full_disk / "run.rrd"
    out.write_bytes(b"the good recording")
    fill_disk(full_disk, 256 << 10)
    root = Path(__file__).resolve().parents[2]
    env = {k: v for k, v in os.environ.items() if k != "RUST_LOG"} | {
        "PYTHONPATH": str(root) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    with open(folder / f"{guard}.out", "w") as so, open(folder / f"{guard}.err", "w") as se:
        proc = subprocess.Popen([sys.executable, "-c", _LIBRARY_CALLER, str(out), str(folder / "good.rrd"), guard],
                                stdout=so, stderr=se, text=True, env=env, cwd=root)
    return out, proc


def test_a_library_caller_exits_promptly_after_a_wedged_writer(full_disk, tmp_path):
    """Not the console script (no ``skip_finalisation``, no ``os._exit``): a plain script whose
    sink's writer wedged on a full disk catches the one-line error, records on with another
    sink, and exits with its own status at once, its interpreter finalised as usual.  The
    control, the same script with the sink's exit guard (``_abandon``) disabled, usually is still
    waiting on the wedged writer 10 s after its error line (collecting the sink hangs; the wedge
    is a race, so the control's hang is not asserted)."""
    import subprocess
    import time

    start = time.monotonic()
    out, proc = _library_caller(full_disk, tmp_path, "guarded")
    try:
        proc.wait(timeout=60)
    finally:
        proc.kill()
        proc.wait()
    took = time.monotonic() - start
    assert took < 40, took  # measured 6-7 s at load 4 on 2 cores: the imports, the 2 s flush timeout
    stdout, stderr = (tmp_path / "guarded.out").read_text(), (tmp_path / "guarded.err").read_text()
    assert proc.returncode == 5, (proc.returncode, stdout, stderr)
    lines = stdout.splitlines()
    assert lines[0].startswith(f"{out}: ") and "could not be written" in lines[0] and lines[1:] == ["exiting"], stdout
    assert stderr == "" and out.read_bytes() == b"the good recording"
    assert (tmp_path / "good.rrd").stat().st_size > 0  # the later sink wrote its recording
    _, proc = _library_caller(full_disk, tmp_path, "unguarded")
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None and not (tmp_path / "unguarded.out").read_text():
            time.sleep(0.2)
        assert "could not be written" in (tmp_path / "unguarded.out").read_text()
        # Without the guard the process usually waits on the wedged writer forever (the hang the
        # guard prevents), but rerun's wedge is a race: in one fresh-clone run of 3 the unguarded
        # control exited.  So the control shows the failure it reproduces, not a required hang.
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass
    finally:
        proc.kill()
        proc.wait()
