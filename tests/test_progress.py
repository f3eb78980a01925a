"""Progress in a log: with stderr not a terminal, a loop's progress is a few whole lines
(start, each further tenth, end), never a carriage return (``nerfels.progress``)."""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from nerfels.progress import ENV, LineProgress, progress, wants_bar

ROOT = Path(__file__).resolve().parents[1]


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_log_gets_lines_at_start_each_tenth_and_end():
    out = io.StringIO()
    bar = LineProgress(total=250, desc="eval", unit="pair", file=out)
    for i in range(250):
        bar.update(1)
        bar.set_postfix(failed=i // 100, refresh=False)
    bar.close()
    bar.close()  # once only
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert lines[0] == "eval: 0/250 pair"
    # 10%, 20%, ... 90%: each crossing once, at the first count past it
    assert [int(re.search(r": (\d+)/250", ln).group(1)) for ln in lines[1:-1]] == [25 * k for k in range(1, 10)]
    assert re.fullmatch(r"eval: 225/250 pair \(90%\), \d+\.\d s, failed=2", lines[-2])
    assert re.fullmatch(r"eval: done, 250/250 pair in \d+\.\d s, failed=2", lines[-1])


def test_iteration_resume_and_unknown_totals():
    out = io.StringIO()
    assert list(LineProgress(range(7), desc="d", unit="frame", file=out)) == list(range(7))
    lines = out.getvalue().splitlines()  # 7 steps: every one crosses a tenth but the last, which is the end line
    assert len(lines) == 1 + 6 + 1 and lines[-1].startswith("d: done, 7/7 frame")
    out = io.StringIO()
    bar = LineProgress(total=100, initial=55, desc="train", file=out)  # resumed at 55%
    for _ in range(45):
        bar.update()
    bar.close()
    counts = [ln.split()[1] for ln in out.getvalue().splitlines()[1:-1]]
    assert counts == ["60/100", "70/100", "80/100", "90/100"]
    out = io.StringIO()
    bar = LineProgress(desc="train", unit="it", file=out)  # no total (a time limit): each doubling
    for _ in range(1000):
        bar.update()
    bar.close()
    lines = out.getvalue().splitlines()
    assert [int(ln.split()[1]) for ln in lines[1:-1]] == [2 ** k for k in range(10)]
    assert lines[-1].startswith("train: done, 1000 it in")
    out = io.StringIO()
    LineProgress(total=5, disable=True, file=out).close()
    assert out.getvalue() == ""


def test_the_bar_is_tqdm_on_a_terminal_only(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    assert wants_bar(_Terminal()) and not wants_bar(io.StringIO())
    term = _Terminal()
    bar = progress(total=3, file=term)
    assert type(bar).__module__.startswith("tqdm")
    bar.update(3)
    bar.close()
    assert "\r" in term.getvalue()  # tqdm redraws in place there
    assert isinstance(progress(total=3, file=io.StringIO(), disable=True), LineProgress)
    monkeypatch.setenv(ENV, "lines")
    assert not wants_bar(_Terminal())
    monkeypatch.setenv(ENV, "bar")
    assert wants_bar(io.StringIO())


@pytest.mark.timeout(120)
def test_commands_with_stderr_to_a_file_write_a_few_plain_lines(tmp_path):
    """``nerfels synth`` (40 frames) then ``nerfels pairs`` on it (780 candidate pairs, the
    issue's case), each with stderr to a file, as in ``... > log 2>&1``."""
    env = {k: v for k, v in os.environ.items() if k != ENV}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    logs = {}
    for name, args in (("synth", ["synth", str(tmp_path / "s"), "--frames", "40", "--width", "48", "--height", "36"]),
                       ("pairs", ["pairs", str(tmp_path / "s"), "--out", str(tmp_path / "p.csv"), "--stride", "1",
                                  "--pixel-stride", "4"])):
        log = tmp_path / f"{name}.log"
        with log.open("w") as f:
            proc = subprocess.run([sys.executable, "-m", "nerfels.cli", *args], stdout=f, stderr=subprocess.STDOUT,
                                  env=env, cwd=tmp_path, timeout=110)
        assert proc.returncode == 0, log.read_text()
        logs[name] = log.read_text()
    for name, text in logs.items():
        assert "\r" not in text, name
    synth = [ln for ln in logs["synth"].splitlines() if ln.startswith("synth s:")]
    assert synth[0] == "synth s: 0/40 frame" and synth[-1].startswith("synth s: done, 40/40 frame in ")
    assert len(synth) == 11  # start, 10% ... 90%, end
    for desc, n in (("back-projecting", 40), ("overlap", 40 * 39 // 2)):
        lines = [ln for ln in logs["pairs"].splitlines() if ln.startswith(desc + ":")]
        assert 2 <= len(lines) <= 11 and lines[-1].startswith(f"{desc}: done, {n}/{n} "), logs["pairs"]
    assert len(logs["pairs"].splitlines()) <= 30


def test_progress_false_writes_nothing(tmp_path, capsys, monkeypatch):
    """A loop's own ``progress`` flag still turns its lines off (and on)."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    monkeypatch.delenv(ENV, raising=False)
    write_synthetic_sequence(tmp_path / "a", SynthConfig(frames=3, width=16, height=12), progress=False)
    assert capsys.readouterr().err == ""
    write_synthetic_sequence(tmp_path / "b", SynthConfig(frames=3, width=16, height=12), progress=True)
    err = capsys.readouterr().err
    assert err.splitlines()[0] == "synth b: 0/3 frame" and err.splitlines()[-1].startswith("synth b: done, 3/3")
