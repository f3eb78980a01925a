"""`nerfels record` stopped mid-solve by SIGTERM or SIGINT ends with 128 + the signal's
number and leaves no half-written `.rrd` or `.tmp` (issue 24's probe, tried again: record
ignored both signals and left a `.tmp`)."""

from __future__ import annotations

import os
import resource
import signal

import psutil
import pytest

from tests.viz.helpers import signal_when_ready

pytest.importorskip("rerun")

WAIT_S = 60  # bounded waits: start-up and exit under a loaded 2-core machine


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("recsig") / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=30, width=160, height=120), progress=False)
    return root


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_record_signalled_mid_solve_exits_and_leaves_nothing(seq, tmp_path, sig):
    out = tmp_path / "r.rrd"
    waited = resource.getrusage(resource.RUSAGE_CHILDREN)  # CPU of the children this process waited for so far
    run = signal_when_ready(
        ["record", str(seq), "--ref", "frame-000000", "--query", "frame-000010", "--method", "planar", "--features",
         "gt", "--threads", "1", "--option", "preset=paper", "--option", "iters=10000", "--out", str(out)],
        sig, ready=lambda proc: any(p.name.endswith(".tmp") for p in tmp_path.iterdir()),  # the sink is open: solving
        what="recording", timeout=WAIT_S, settle=1.0, at_signal=lambda proc: psutil.Process(proc.pid).cpu_times())
    rc, err, before = run.rc, run.err, run.at_signal
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert rc == 128 + sig, (rc, err[-1500:])
    assert err.strip().splitlines()[-1].startswith("nerfels record: interrupted") and "Traceback" not in err
    assert os.listdir(tmp_path) == []  # neither the .rrd nor its .tmp
    # Stopped at once, in CPU terms (wall seconds depend on the load): the interpreter's
    # finalisation (about 0.6-1.0 CPU s with torch, 4-6 s wall at load 18) is skipped
    # once the work is saved (``nerfels.cli.console``); 0.07 CPU s measured.
    spent = (after.ru_utime + after.ru_stime - waited.ru_utime - waited.ru_stime) - (before.user + before.system)
    assert spent < 0.5, spent


@pytest.mark.parametrize("command", ["record", "basin"])
def test_a_recording_path_that_is_a_folder_is_refused_before_solving(seq, tmp_path, capsys, command):
    """Issue 24's probe, tried again: `basin --record d.rrd` with d.rrd a folder said so
    only after the whole map was computed."""
    from nerfels.cli import main

    folder = tmp_path / "d.rrd"
    folder.mkdir()
    pair = ["--ref", "frame-000000", "--query", "frame-000010", "--method", "planar", "--features", "gt"]
    argv = (["record", str(seq), *pair, "--out", str(folder)] if command == "record" else
            ["basin", str(seq), *pair, "--grid", "1", "--per-cell", "1", "--out", str(tmp_path / "b"),
             "--record", str(folder)])
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].endswith(f"{folder}: is a folder; name the .rrd file to write"), err
    assert [p.name for p in tmp_path.iterdir()] == ["d.rrd"] and list(folder.iterdir()) == []
