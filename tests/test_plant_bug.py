"""scripts/plant_bug.py and the plant files (docs/testing.md, "The planted-bug check"): every
plant of every ``scripts/plants_*.py`` still changes the code it names (its old text occurs
exactly once, its test files exist), and a plant that no longer applies is reported as NOT
PLANTED with a failing exit status, never counted or passed over silently."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers import load_script

ROOT = Path(__file__).resolve().parents[1]
PLANT_FILES = sorted(ROOT.glob("scripts/plants_*.py"))


@pytest.fixture
def plant_bug(monkeypatch):
    monkeypatch.chdir(ROOT)  # the plants name files relative to the repository root
    return load_script("plant_bug")


def test_there_are_plant_files():
    assert {p.name for p in PLANT_FILES} >= {"plants_wave.py", "plants_wave7.py", "plants_wave8.py",
                                              "plants_wave12.py", "plants_unrun.py"}


@pytest.mark.parametrize("plants_file", PLANT_FILES, ids=lambda p: p.name)
def test_every_plant_still_applies_to_the_code_it_names(plant_bug, plants_file):
    """A refactor that moves a planted line makes its plant stale: update the plant (the same
    mistake in the new text) rather than leave a check that plants nothing."""
    plants = plant_bug.load_plants(str(plants_file))
    assert plants
    stale = {p[0]: plant_bug.stale(p) for p in plants if plant_bug.stale(p)}
    assert not stale, stale
    for where, path, old, new, tests in plants:
        assert old != new and tests, where


def _stub_pytest(returncodes: list[int], seen: list[str]):
    """A stand-in for ``plant_bug._pytest`` (the plants' real test runs are not this test's
    subject): records the planted file's text at each call, answers the given exit codes."""
    import subprocess

    def run(tests):
        seen.append(Path("target.py").read_text())
        return subprocess.CompletedProcess(tests, returncodes.pop(0), stdout="", stderr="")

    return run


@pytest.fixture
def plant_folder(plant_bug, tmp_path, monkeypatch):
    """``make(target, plants, returncodes)``: a working folder of ``target.py`` (the text
    ``target``), an empty ``test_target.py`` and ``plants.py`` (``plants``), with
    ``plant_bug``'s test runs answered by ``returncodes`` in turn (``_stub_pytest``);
    returns the list the stand-in records ``target.py``'s text in at each run."""
    monkeypatch.chdir(tmp_path)

    def make(target: str, plants: str, returncodes: list[int]) -> list[str]:
        Path("target.py").write_text(target)
        Path("test_target.py").write_text("")
        Path("plants.py").write_text(plants)
        seen: list[str] = []
        monkeypatch.setattr(plant_bug, "_pytest", _stub_pytest(list(returncodes), seen))
        return seen

    return make


def test_a_stale_plant_is_reported_and_the_batch_fails(plant_bug, plant_folder, capsys):
    seen = plant_folder("x = a + b\n",
                        "PLANTS = [\n"
                        "    ('sign', 'target.py', 'a + b', 'a - b', ['test_target.py']),\n"
                        "    ('moved on', 'target.py', 'a * b', 'a / b', ['test_target.py']),\n"
                        "    ('file gone', 'gone.py', 'a', 'b', ['test_target.py']),\n"
                        "]\n",
                        [0, 1])  # clean passes, planted fails
    assert plant_bug.batch("plants.py", None) == 1
    out = capsys.readouterr().out
    rows = {line.split(" | ")[0].strip("| "): line for line in out.splitlines() if line.startswith("| ")}
    assert "CAUGHT" in rows["sign"]
    assert "NOT PLANTED (0 matches in target.py)" in rows["moved on"]
    assert "NOT PLANTED (gone.py is gone)" in rows["file gone"]
    assert "caught 1 of 3" in out and "NOT PLANTED 2 of 3" in out and "moved on; file gone" in out
    # One clean run and one planted run, for the plant that applies only; the file restored.
    assert seen == ["x = a + b\n", "x = a - b\n"]
    assert Path("target.py").read_text() == "x = a + b\n"
    assert plant_bug.check(["plants.py"]) == 1
    assert "NOT PLANTED 'moved on': 0 matches in target.py" in capsys.readouterr().out


def test_a_batch_whose_plants_all_apply_exits_0(plant_bug, plant_folder, capsys):
    # 'a + b' occurs twice: ambiguous, so NOT PLANTED; 'x = a + b' once.
    plant_folder("x = a + b\ny = a + b\n",
                 "PLANTS = [('sign', 'target.py', 'x = a + b', 'x = a - b', ['test_target.py'])]\n",
                 [0, 0])  # planted run passes: MISSED
    assert plant_bug.batch("plants.py", None) == 0
    out = capsys.readouterr().out
    assert "MISSED" in out and "caught 0 of 1" in out and "NOT PLANTED" not in out
    assert plant_bug.check(["plants.py"]) == 0
    Path("plants.py").write_text("PLANTS = [('twice', 'target.py', 'a + b', 'a - b', ['test_target.py'])]\n")
    assert plant_bug.check(["plants.py"]) == 1
    assert "NOT PLANTED 'twice': 2 matches in target.py" in capsys.readouterr().out


def test_a_plant_in_several_places_applies_all_or_is_not_planted(plant_bug, plant_folder, capsys):
    seen = plant_folder("key = (seed, x)\nrng = make(seed)\n",
                        "PLANTS = [\n"
                        "    ('seed dropped', 'target.py', ('key = (seed, x)', 'make(seed)'), ('key = (x,)', 'make(0)'),"
                        " ['test_target.py']),\n"
                        "    ('one place moved on', 'target.py', ('key = (seed, x)', 'make(seed, 1)'), ('a', 'b'),"
                        " ['test_target.py']),\n"
                        "]\n",
                        [0, 1])
    assert plant_bug.batch("plants.py", None) == 1
    out = capsys.readouterr().out
    assert seen == ["key = (seed, x)\nrng = make(seed)\n", "key = (x,)\nrng = make(0)\n"]  # both edits at once
    assert Path("target.py").read_text() == "key = (seed, x)\nrng = make(seed)\n"
    assert "NOT PLANTED (1/0 matches in target.py)" in out and "caught 1 of 2" in out
    with pytest.raises(ValueError, match="must pair up"):
        plant_bug.planted("x", ("a", "b"), ("c",))
