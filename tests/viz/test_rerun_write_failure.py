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
