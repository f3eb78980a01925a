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
