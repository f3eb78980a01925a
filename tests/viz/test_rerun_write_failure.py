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
    sink = RerunSink(out)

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
         "--features", "gt", "--option", "iters=20", "--out", str(out)],
        capture_output=True, text=True, timeout=120, env=env, cwd=root)
    took = time.monotonic() - start
    assert done.returncode == 1, (done.returncode, done.stdout, done.stderr)
    assert done.stderr.startswith(f"nerfels record: error: {out}: no room left on the disk for the recording (")
    assert done.stderr.endswith("; stopped, nothing written\n") and done.stderr.count("\n") == 1, done.stderr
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
        f"    with RerunSink({str(out)!r}) as sink:\n"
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
