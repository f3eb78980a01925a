"""Signals and process hygiene of the console script (``nerfels.cli._signals``, ``main``):
SIGTERM and SIGHUP save the work Ctrl-C saves (a training checkpoint, the evaluation's
finished pairs, also with worker processes) and exit with 128 + the signal; a closed
stdout ends quietly with 141; an evaluation that fails before writing anything leaves
no ``--out`` folder.

Subprocess tests wait for a line or a file before signalling, never a fixed sleep, and
every wait is bounded.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from nerfels.cli import main
from nerfels.cli._signals import Terminated, interrupt_on_signals, stdout_closed
from nerfels.data.pairs import PairRecord, write_pairs_csv
from nerfels.methods import register
from tests.viz.helpers import default_signals

from ..eval.test_harness import HOLD_ENV, PerturbedGroundTruth
from ..methods.conftest import make_nerfels_scene

EVAL_TESTS = Path(__file__).resolve().parents[1] / "eval"
N_FRAMES = 6
WAIT_S = 120  # bound of every wait for a subprocess (the 2 cores are shared)


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> tuple[Path, Path, list[tuple[str, str]]]:
    """(sequence folder, pairs CSV, pair keys): 6 synthetic 40 x 30 frames, all 15 pairs."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("signals")
    seq = write_synthetic_sequence(root / "seq", SynthConfig(frames=N_FRAMES, width=40, height=30), progress=False)
    names = [f"frame-{i:06d}" for i in range(N_FRAMES)]
    keys = [(names[i], names[j]) for i in range(N_FRAMES) for j in range(i + 1, N_FRAMES)]
    pairs = root / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord(r, q, 0.5, 10.0, 0.3) for r, q in keys])
    return seq, pairs, keys


class SignalAfter(PerturbedGroundTruth):
    """``perturbed-gt`` that sends its own process ``signum`` before its pair number
    ``signal_after + 1`` (options arrive as strings from ``--option``)."""

    def estimate(self, ref, query, observers=()):
        if self.calls == int(self.opts["signal_after"]):  # calls: the estimates made so far
            signal.raise_signal(int(self.opts["signum"]))
        return super().estimate(ref, query, observers)


register("signal-after")(SignalAfter)


@pytest.fixture
def sigint_at_default():
    """Python's own Ctrl-C handler in this process, as at a terminal (a job started with
    ``&`` inherits SIGINT ignored, and ``main`` leaves an ignored signal ignored)."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


@pytest.fixture
def sigterm_guard():
    """A SIGTERM / SIGHUP handler that fails the test instead of killing pytest when
    ``main`` does not install its own; yields it to check that ``main`` restores it."""

    def unhandled(signum, frame):
        raise AssertionError(f"{signal.Signals(signum).name} reached the test's handler")

    before = {s: signal.signal(s, unhandled) for s in (signal.SIGTERM, signal.SIGHUP)}
    yield unhandled
    for s, old in before.items():
        signal.signal(s, old)


@pytest.fixture(autouse=True)
def _restore_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def _results(out: Path) -> dict:
    return json.loads((out / "results.json").read_text())


def _keys(results: dict) -> list[tuple[str, str]]:
    return [(p["ref"], p["query"]) for p in results["pairs"]]


def _calls(log: Path) -> list[tuple[str, str]]:
    return [tuple(line.split(",")) for line in log.read_text().splitlines()] if log.exists() else []


# ---- the handler itself ----------------------------------------------------------------


def test_first_signal_raises_later_ones_are_recorded_and_handlers_restored(sigterm_guard):
    signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as under nohup: must stay ignored
    with interrupt_on_signals() as received:
        assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
        with pytest.raises(Terminated) as exc:
            signal.raise_signal(signal.SIGTERM)
        assert isinstance(exc.value, KeyboardInterrupt) and exc.value.signum == signal.SIGTERM
        signal.raise_signal(signal.SIGTERM)  # during the cleanup the first one started: no raise
        signal.raise_signal(signal.SIGHUP)  # ignored, not seen
        assert received == [signal.SIGTERM, signal.SIGTERM]
    assert signal.getsignal(signal.SIGTERM) is sigterm_guard
    assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN

    # Outside the main thread Python cannot set handlers: nothing is installed.
    seen = []

    def in_thread():
        with interrupt_on_signals() as received:
            seen.append((signal.getsignal(signal.SIGTERM), received))

    t = threading.Thread(target=in_thread)
    t.start()
    t.join()
    assert seen == [(sigterm_guard, [])]


def test_ctrl_c_watched_raises_each_time_and_is_recorded(sigterm_guard, sigint_at_default):
    """``ctrl_c=True`` (``main``'s): SIGINT raises a ``KeyboardInterrupt`` every time it comes,
    a second one too (it breaks a slow cleanup, as Python's own handler does), and is
    recorded; a later SIGTERM during that cleanup is recorded only.  Without ``ctrl_c`` SIGINT
    is Python's own handler's, as before, and never recorded."""
    before = signal.getsignal(signal.SIGINT)
    with interrupt_on_signals(ctrl_c=True) as received:
        for _ in range(2):
            with pytest.raises(KeyboardInterrupt) as exc:
                signal.raise_signal(signal.SIGINT)
            assert isinstance(exc.value, Terminated) and exc.value.signum == signal.SIGINT
        signal.raise_signal(signal.SIGTERM)  # during the cleanup: recorded, no raise
        assert received == [signal.SIGINT, signal.SIGINT, signal.SIGTERM]
    assert signal.getsignal(signal.SIGINT) is before
    with interrupt_on_signals() as received:
        assert signal.getsignal(signal.SIGINT) is before
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
        assert received == []


@pytest.mark.parametrize("first, then, status", [(signal.SIGINT, None, 130), (signal.SIGTERM, signal.SIGINT, 143)])
def test_a_command_that_catches_the_interrupt_and_returns_ends_with_the_first_signal(monkeypatch, capsys,
                                                                                   sigterm_guard, sigint_at_default,
                                                                                   first, then, status):
    """A command that stops on Ctrl-C and returns 0 (the demo's and the viewer's servers):
    ``main`` still ends with 128 + the signal that stopped it, the first one when a second
    came during its cleanup, and says so in its one line."""
    import nerfels.cli.info as info

    def serve(args):
        for sig in (first, then):
            if sig is not None:
                try:
                    signal.raise_signal(sig)
                except KeyboardInterrupt:
                    pass  # the server closes and returns, as ViewerApp.wait does
        return 0

    monkeypatch.setattr(info, "run", serve)
    assert main(["info", "."]) == status
    how = "interrupted" if first == signal.SIGINT else "interrupted by SIGTERM"
    assert capsys.readouterr().err.strip().splitlines()[-1] == f"nerfels info: {how}; nothing written"


def test_stdout_closed_tells_a_gone_reader(monkeypatch, tmp_path):
    r, w = os.pipe()
    with os.fdopen(w, "w") as stream:
        monkeypatch.setattr(sys, "stdout", stream)
        assert stdout_closed() is False  # a reader is there
        os.close(r)
        assert stdout_closed() is True
    with open(tmp_path / "file.txt", "w") as stream:
        monkeypatch.setattr(sys, "stdout", stream)
        assert stdout_closed() is False  # a file has no reader to lose


def test_main_reports_a_signal_a_command_handled_and_reraises_other_broken_pipes(monkeypatch, capsys,
                                                                                 sigterm_guard):
    """A command that stops early on the interrupt and returns (the viewer's server does)
    still exits 143 with the line; a BrokenPipeError that is not stdout's is a bug and
    is not hidden as 141."""
    from nerfels.cli import info

    def stops_early(args):
        try:
            signal.raise_signal(signal.SIGTERM)
        except KeyboardInterrupt:
            return 0  # stopped serving, as ViewerApp.wait does
        raise AssertionError("SIGTERM did not interrupt")

    monkeypatch.setattr(info, "run", stops_early)  # build_parser reads it from the module
    assert main(["info", "."]) == 128 + signal.SIGTERM
    assert capsys.readouterr().err == "nerfels info: interrupted by SIGTERM; nothing written\n"

    def other_pipe(args):
        raise BrokenPipeError("a worker's pipe")

    monkeypatch.setattr(info, "run", other_pipe)
    with pytest.raises(BrokenPipeError, match="a worker's pipe"):
        main(["info", "."])


# ---- eval in this process: the exit status, the saved pairs, resuming -----------------------


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_eval_signalled_saves_finished_pairs_and_resumes(scene, tmp_path, capsys, sigterm_guard, sigint_at_default,
                                                         signum):
    seq, pairs, keys = scene
    log = tmp_path / "calls.txt"
    previous = signal.getsignal(signum)  # sigterm_guard's, or Python's own for SIGINT (sigint_at_default)

    def argv(out: Path, signal_after: int) -> list[str]:
        return ["eval", str(seq), "--pairs", str(pairs), "--method", "signal-after", "--features", "gt",
                "--out", str(out), "--no-progress", "--option", f"signal_after={signal_after}",
                "--option", f"signum={int(signum)}", "--option", f"log={log}"]

    out = tmp_path / "run"
    assert main(argv(out, 3)) == 128 + signum
    how = "interrupted" if signum == signal.SIGINT else f"interrupted by {signal.Signals(signum).name}"
    assert capsys.readouterr().err == (f"nerfels eval: {how}; kept 3 finished pairs in {out / 'results.json'}; "
                                       "rerun the same command to resume\n")
    assert signal.getsignal(signum) is previous  # main put the previous handler back
    first = _results(out)
    assert _keys(first) == keys[:3] and first["complete"] is False and first["summary"]["n_pairs"] == 3
    # The same command resumes: a fresh method signals before its 4th pair again.
    assert main(argv(out, 3)) == 128 + signum
    second = _results(out)
    assert _keys(second) == keys[:6] and second["pairs"][:3] == first["pairs"]
    assert _calls(log) == keys[:6]  # no finished pair was ever rerun
    # A signal before the first pair: the folders the run created are removed again.
    capsys.readouterr()
    assert main(argv(tmp_path / "new" / "run", 0)) == 128 + signum
    assert not (tmp_path / "new").exists()
    assert capsys.readouterr().err == f"nerfels eval: {how}; nothing written\n"


def test_eval_that_fails_before_writing_leaves_no_out_folder(scene, tmp_path, capsys):
    seq, pairs, keys = scene
    bad = tmp_path / "bad"
    shutil.copytree(seq, bad)
    (bad / "frame-000002.depth.png").write_bytes(b"not a png")
    bad_pairs = tmp_path / "pairs.csv"
    write_pairs_csv(bad_pairs, [PairRecord("frame-000002", "frame-000003", 0.5, 10.0, 0.3)])
    common = ["--pairs", str(bad_pairs), "--features", "gt", "--no-progress"]

    out = tmp_path / "runs" / "a" / "b"
    assert main(["eval", str(bad), *common, "--out", str(out)]) == 1
    assert "frame-000002.depth.png: cannot be decoded" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()
    assert main(["eval", str(seq), *common, "--option", "nonsense=1", "--out", str(out)]) == 1
    assert "unknown pnp option 'nonsense'" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()
    # A folder that was there before is the user's: kept, even empty.
    mine = tmp_path / "mine"
    mine.mkdir()
    assert main(["eval", str(bad), *common, "--out", str(mine)]) == 1
    assert mine.is_dir() and not any(mine.iterdir())


# ---- subprocesses: worker processes, training, a closed pipe -----------------------------


def _wait_for(condition, proc: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        if proc.poll() is not None:
            raise AssertionError(f"ended (rc {proc.returncode}) before {what}: {proc.stderr.read()[-2000:]}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"no {what} within {WAIT_S} s")
        time.sleep(0.05)


def _group_gone(pgid: int) -> bool:
    """True once no process of the group is left (zombies still count, briefly)."""
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


def test_eval_workers_signalled_as_a_group_stop_quietly_and_keep_pairs(scene, tmp_path, capsys):
    """The whole process group gets SIGHUP (a closed terminal; systemd and ``kill --
    -PGID`` send SIGTERM the same way): the workers ignore it, the main process saves the
    finished pairs, stops them, prints one line and exits 129; no process is left
    behind.  SIGHUP is the harder case: multiprocessing's resource tracker ignores
    SIGINT and SIGTERM by itself but not SIGHUP (killed, it printed tracebacks)."""
    seq, pairs, keys = scene
    signum = signal.SIGHUP
    out, log = tmp_path / "run", tmp_path / "calls.txt"
    argv = ["eval", str(seq), "--pairs", str(pairs), "--method", "perturbed-gt", "--features", "gt",
            "--out", str(out), "--no-progress", "--option", "sleep_s=0.5", "--option", f"log={log}"]
    # Once results.json lists 3 pairs, every pair that starts is held until the workers are
    # killed (test_harness.HOLD_ENV, in the command's environment only: not the run's config),
    # so the signal, sent once the 3 are saved, always lands in an unfinished run.  (Before,
    # 15 pairs of 0.5 s on 2 workers left a window of ~3.5 s for the signal: with 0.25 s the
    # whole run once finished first, rc 0, on the loaded 2 cores.)  The 0.5 s pairs keep the
    # run from finishing before the 3 are saved (saves are at most a second apart).
    results = out / "results.json"
    hold = {HOLD_ENV: f"{results}:3"}
    script = ("import sys; sys.path.insert(0, sys.argv[1]); import test_harness\n"  # registers perturbed-gt
              "from nerfels.cli import main\n"
              "sys.exit(main(sys.argv[2:]))\n")
    proc = subprocess.Popen([sys.executable, "-c", script, str(EVAL_TESTS), *argv, "--workers", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, **hold},
                            preexec_fn=default_signals)  # SIGHUP not ignored, whatever pytest inherited
    try:
        _wait_for(lambda: results.exists() and len(json.loads(results.read_text())["pairs"]) >= 3, proc,
                  "3 pairs in results.json")
        os.killpg(proc.pid, signum)
        _, err = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 128 + signum, err
    assert _group_gone(proc.pid)
    first = _results(out)
    assert err == (f"nerfels eval: interrupted by {signal.Signals(signum).name}; kept {len(first['pairs'])} finished "
                   f"pairs in {results}; rerun the same command to resume\n")  # workers printed nothing
    started = _calls(log)  # logged when a pair starts
    assert first["complete"] is False and 3 <= len(first["pairs"]) < len(keys)
    assert set(_keys(first)) <= set(started)
    assert len(first["pairs"]) >= len(started) - 2  # only the two running pairs are lost

    # Resume in this process (workers do not change the config): only the missing pairs run.
    assert main(argv) == 0
    capsys.readouterr()
    final = _results(out)
    assert final["complete"] is True and _keys(final) == keys
    assert [p for p in final["pairs"] if (p["ref"], p["query"]) in set(_keys(first))] == first["pairs"]
    assert sorted(_calls(log)[len(started):]) == sorted(set(keys) - set(_keys(first)))


@pytest.fixture(scope="module")
def nerfels_scene(tmp_path_factory):
    return make_nerfels_scene(tmp_path_factory.getbasetemp())  # shared with tests/methods when run together


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_train_signalled_leaves_a_resumable_checkpoint(nerfels_scene, tmp_path, capsys, signum):
    """No periodic checkpoint is due, so the checkpoint holds exactly the iterations the
    signal interrupted; ``--resume`` continues from there.  The one interrupted line (the
    last of stderr) names the checkpoint and its iteration."""
    from nerfels.train import load_checkpoint

    out = tmp_path / "model.pt"
    argv = ["train", str(nerfels_scene.seq), "--out", str(out), "--mined", str(nerfels_scene.mined),
            "--batch-rays", "64", "--val-every", "5", "--val-crops", "4", "--final-val-crops", "8",
            "--checkpoint-every", "1000000", "--checkpoint-minutes", "1000", "--no-footprint", "--no-tsne",
            "--strip", "0"]
    proc = subprocess.Popen([sys.executable, "-m", "nerfels.cli", *argv, "--iters", "1000000"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"},
                            preexec_fn=default_signals)  # SIGINT not ignored, whatever pytest inherited (a `&` job)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)  # stdout, line by line
    reader.start()
    try:
        _wait_for(lambda: any(line.startswith("iter 5:") for line in lines), proc, "the validation line at iter 5")
        assert not out.exists()  # no periodic checkpoint yet
        proc.send_signal(signum)
        err = proc.stderr.read()
        proc.wait(timeout=WAIT_S)
        reader.join(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signum, err[-2000:]
    how = "interrupted" if signum == signal.SIGINT else "interrupted by SIGTERM"
    said = re.fullmatch(rf"nerfels train: {how}; kept the checkpoint at iteration (\d+) in {re.escape(str(out))} "
                        r"\(continue with --resume\)", err.strip().splitlines()[-1])
    assert "Traceback" not in err and said is not None, err[-2000:]
    done = int(said.group(1))
    assert done >= 5 and load_checkpoint(out).iteration == done

    assert main([*argv, "--resume", "--iters", str(done + 3), "--quiet"]) == 0
    assert f"resumed {out} at iteration {done}" in capsys.readouterr().out
    assert load_checkpoint(out).iteration == done + 3
    assert json.loads(out.with_suffix(".json").read_text())["iters"] == done + 3


def test_closed_stdout_ends_quietly(scene):
    """``nerfels solve ... | head -1`` once head has gone: no traceback, status 141."""
    seq, _, _ = scene
    r, w = os.pipe()
    os.close(r)  # the reader is gone before the first write
    try:
        proc = subprocess.run([sys.executable, "-m", "nerfels.cli", "solve", str(seq), "--ref", "0", "--query", "1",
                               "--method", "pnp", "--features", "gt"],
                              stdout=w, stderr=subprocess.PIPE, text=True, timeout=WAIT_S)
    finally:
        os.close(w)
    assert (proc.returncode, proc.stderr) == (128 + signal.SIGPIPE, "")
