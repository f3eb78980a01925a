"""Every command that writes keeps an output that exists unless ``--overwrite`` (STYLE
principle 20; docs/testing.md, "Session 18: outputs kept, near misses").

Each case gives the command a DATASET (or SRC, or run folder) that does not exist: the
one line it ends with must be about the output, not the input, which shows the output
was refused before anything was read, let alone solved.  The output's bytes are checked
unchanged.  Before session 18 ``pairs``, ``solve --record`` / ``--save-history``,
``record``, ``diagnose``, ``basin``, ``compare``, ``bench``, ``synth`` and ``degrade``
(over an earlier output of theirs) replaced it, or got to the missing input first."""

from __future__ import annotations

import json

import pytest

from nerfels.cli import main

GONE = "no-such-dataset"  # relative to the test's working folder: never there
PAIR = ["--ref", "0", "--query", "1", "--method", "planar", "--features", "gt"]


def _refused(capsys, argv, *named):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 1, (rc, err)
    assert len(err.splitlines()) == 1, err
    for word in (*named, "--overwrite"):
        assert word in err, (word, err)
    assert GONE not in err  # the output was checked first
    return err


# (case, the files made first, argv built from the tmp folder); {t} is the tmp folder
CASES = [
    ("pairs", ["p.csv"], ["pairs", GONE, "--out", "{t}/p.csv"], ["--out", "p.csv"]),
    ("solve --record", ["r.rrd"], ["solve", GONE, *PAIR, "--record", "{t}/r.rrd"], ["--record", "r.rrd"]),
    ("solve --save-history", ["h.npz"], ["solve", GONE, *PAIR, "--save-history", "{t}/h.npz"],
     ["--save-history", "h.npz"]),
    ("record", ["r.rrd"], ["record", GONE, *PAIR, "--out", "{t}/r.rrd"], ["--out", "r.rrd"]),
    ("diagnose", ["d/diagnosis.json"], ["diagnose", GONE, *PAIR, "--out", "{t}/d"], ["--out", "diagnosis.json"]),
    ("basin", ["b/basin.png"], ["basin", GONE, *PAIR, "--out", "{t}/b"], ["--out", "basin.png"]),
    ("basin --record", ["b.rrd"], ["basin", GONE, *PAIR, "--out", "{t}/b", "--record", "{t}/b.rrd"],
     ["--record", "b.rrd"]),
    ("compare", ["c/table.md"], ["compare", GONE, "--out", "{t}/c"], ["--out", "table.md"]),
    ("bench", ["bench.json"], ["bench", "synth", "--out", "{t}/bench.json"], ["--out", "bench.json"]),
    ("synth", ["room/frame-000000.color.png"], ["synth", "{t}/room"], ["OUT", "room", "not empty"]),
    ("degrade", ["room-x/notes.txt"], ["degrade", GONE, "{t}/room-x"], ["OUT", "room-x", "not empty"]),
    ("demo --record", ["x.rrd"], ["demo", "--headless", "--out", "{t}/demo", "--record", "{t}/x.rrd",
                                  "--assets", GONE], ["--record", "x.rrd"]),
]


@pytest.mark.parametrize("case, files, argv, named", CASES, ids=[c[0] for c in CASES])
def test_an_existing_output_is_kept_and_named_before_any_input_is_read(tmp_path, capsys, monkeypatch, case, files,
                                                                        argv, named):
    monkeypatch.chdir(tmp_path)
    for name in files:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"a user's own output")
    _refused(capsys, [a.format(t=tmp_path) for a in argv], *named)
    for name in files:
        assert (tmp_path / name).read_bytes() == b"a user's own output"


def test_with_overwrite_the_check_lets_the_command_go_on(tmp_path, capsys, monkeypatch):
    # the same cases with --overwrite end on the missing input instead (or run: bench)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "p.csv").write_text("old")
    assert main(["pairs", GONE, "--out", str(tmp_path / "p.csv"), "--overwrite"]) == 1
    assert GONE in capsys.readouterr().err
    (tmp_path / "room").mkdir()
    (tmp_path / "room" / "notes.txt").write_text("x")
    assert main(["degrade", GONE, str(tmp_path / "room"), "--overwrite"]) == 1
    assert GONE in capsys.readouterr().err
    assert (tmp_path / "p.csv").read_text() == "old"  # an input that fails never reaches the write


def test_pairs_writes_a_new_file_keeps_it_on_a_rerun_and_replaces_it_with_overwrite(tmp_path, capsys):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    seq = write_synthetic_sequence(tmp_path / "S", SynthConfig(frames=6, width=64, height=48), progress=False)
    out = tmp_path / "p.csv"
    argv = ["pairs", str(seq), "--stride", "1", "--out", str(out)]
    assert main(argv) == 0
    first = out.read_bytes()
    out.write_text("ref,query,overlap,rot_deg,trans_m\n")  # the user's edit
    capsys.readouterr()
    _refused(capsys, argv, "--out", str(out))
    assert out.read_text() == "ref,query,overlap,rot_deg,trans_m\n"
    assert main([*argv, "--overwrite"]) == 0
    assert out.read_bytes() == first


def test_synth_keeps_its_own_earlier_output_too(tmp_path, capsys):
    # before session 18 a previous synth output was replaced without asking (a foreign one was kept)
    out = tmp_path / "S"
    argv = ["synth", str(out), "--frames", "3", "--width", "32", "--height", "24", "--quiet", "--workers", "1"]
    assert main(argv) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    _refused(capsys, [*argv[:2], "--seed", "1", *argv[2:]], "OUT", str(out))
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert main([*argv[:2], "--seed", "1", *argv[2:], "--overwrite"]) == 0
    assert json.loads((out / "scene.json").read_text())["config"]["seed"] == 1
    assert main([*argv[:2], "--seed", "2", *argv[2:], "--force"]) == 0  # --force: the older name


def test_mine_reuses_the_same_settings_and_keeps_a_set_of_other_settings(tmp_path, capsys):
    from tests.helpers import tiny_room

    seq, _ = tiny_room(tmp_path)
    out = tmp_path / "m"
    argv = ["mine", str(seq), "--out", str(out), "--quiet", "--crop-size", "12", "--max-nerfels", "8"]
    assert main(argv) == 0
    npz = tmp_path / "m.npz"
    first = npz.read_bytes()
    assert main(argv) == 0 and "reused" in capsys.readouterr().out  # the same settings: reused, rc 0
    err = _refused(capsys, [*argv, "--max-nerfels", "6"], "--out", str(npz))
    assert "other settings" in err
    assert npz.read_bytes() == first
    assert main([*argv, "--max-nerfels", "6", "--overwrite"]) == 0
    assert npz.read_bytes() != first


def test_mine_dataset_keeps_a_set_of_other_settings_when_asked(tmp_path):
    # nerfels train's --mined-out goes through the same check (overwrite=False without --overwrite)
    from nerfels.errors import OutputExistsError
    from nerfels.mining import MiningConfig, mine_dataset
    from tests.helpers import tiny_room

    seq, _ = tiny_room(tmp_path)
    out = tmp_path / "tiny_room" / "mined"
    before = out.with_suffix(".npz").read_bytes()
    with pytest.raises(OutputExistsError, match=r"^--mined-out .*mined.npz exists; it was mined with other settings"):
        mine_dataset(seq, out, MiningConfig(crop_size=12, max_nerfels=15, min_spacing=0.3), progress=False,
                     overwrite=False, flag="--mined-out")
    assert out.with_suffix(".npz").read_bytes() == before
    _, reused = mine_dataset(seq, out, MiningConfig(crop_size=12, max_nerfels=16, min_spacing=0.3), progress=False,
                             overwrite=False)
    assert reused  # the same settings are no replacement: reused as before


def test_a_previous_demo_s_own_files_pass_the_check_and_others_do_not(tmp_path, capsys, monkeypatch):
    # make demo reruns: the files DIR/demo.json names are the demo's own (the same bits each
    # time); the run then goes on to the assets (missing here), past the output check
    monkeypatch.chdir(tmp_path)
    demo = tmp_path / "demo"
    demo.mkdir()
    for name in ("demo.rrd", "demo.npz"):
        (demo / name).write_bytes(b"previous demo")
    (demo / "demo.json").write_text(json.dumps({"recording": str(demo / "demo.rrd"), "history": str(demo / "demo.npz"),
                                                "scene": str(demo / "scene")}))
    assert main(["demo", "--headless", "--out", str(demo), "--assets", GONE]) == 1
    assert GONE in capsys.readouterr().err  # past the check: its files are the demo's own
    (demo / "demo.json").write_text(json.dumps({"recording": str(tmp_path / "elsewhere.rrd"),
                                                "history": str(tmp_path / "elsewhere.npz"), "scene": "s"}))
    _refused(capsys, ["demo", "--headless", "--out", str(demo), "--assets", GONE], "--record", "demo.rrd")
    assert (demo / "demo.rrd").read_bytes() == b"previous demo"


def test_demo_keeps_a_scene_folder_of_the_user_s(tmp_path):
    from nerfels.data.demo import ensure_scene, load_assets
    from nerfels.errors import OutputExistsError

    scene = tmp_path / "mine"
    scene.mkdir()
    (scene / "frame-000000.color.png").write_bytes(b"a user's scene")
    with pytest.raises(OutputExistsError, match="--scene .* is not the demo scene; pass --overwrite"):
        ensure_scene(load_assets(), scene, progress=False, keep="--scene")
    assert (scene / "frame-000000.color.png").read_bytes() == b"a user's scene"
