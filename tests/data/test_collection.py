"""Scene collections: detection, per-scene pairs with a scene column, info over scenes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from nerfels.cli import main as cli_main
from nerfels.data.collection import find_collection, open_dataset, scene_seed, search_collection_pairs
from nerfels.data.frame import Sequence
from nerfels.data.pairs import PairRecord, read_pairs_csv, search_pairs, write_pairs_csv
from nerfels.errors import ConfigError, DatasetError

N_FRAMES = 6


@pytest.fixture(scope="module")
def collection(tmp_path_factory) -> Path:
    """Three tiny synthetic scenes: two at the top, one a level deeper, and clutter that
    is not a scene (a hidden folder holding a sequence, a folder of notes)."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("collection")
    for name, seed in (("scene-b", 1), ("scene-a", 0), ("nested/scene-c", 2)):
        write_synthetic_sequence(root / name, SynthConfig(seed=seed, frames=N_FRAMES, width=40, height=30),
                                 progress=False)
    shutil.copytree(root / "scene-a", root / ".hidden")
    (root / "notes").mkdir()
    (root / "notes" / "readme.txt").write_text("not a scene")
    return root


def test_a_folder_of_sequences_is_a_collection_and_a_sequence_is_not(collection):
    found = find_collection(collection)
    assert found.names == ["nested/scene-c", "scene-a", "scene-b"]  # sorted, hidden and notes skipped
    assert [s.format for s in found.scenes] == ["7scenes"] * 3
    assert found["nested/scene-c"].path == collection / "nested" / "scene-c"
    assert len(found["scene-a"].open()) == N_FRAMES
    assert find_collection(collection / "scene-a") is None
    assert isinstance(open_dataset(collection / "scene-a"), Sequence)
    assert open_dataset(collection).names == found.names
    with pytest.raises(DatasetError, match="no scene named 'scene-z'"):
        found["scene-z"]


def test_a_folder_without_sequences_is_named(collection, tmp_path):
    with pytest.raises(DatasetError, match=r"notes: matches no known dataset format.*nor does any subfolder"):
        find_collection(collection / "notes")
    with pytest.raises(DatasetError, match="dataset folder is missing"):
        find_collection(tmp_path / "absent")
    with pytest.raises(DatasetError, match="is not a tum sequence, nor a folder of tum sequences"):
        find_collection(collection, format="tum")


def test_collection_pairs_are_each_scenes_own_pairs_with_its_seed(collection, tmp_path, capsys):
    out = tmp_path / "pairs.csv"
    assert cli_main(["pairs", str(collection), "--out", str(out), "--stride", "1", "--min-overlap", "0",
                     "--max-overlap", "1", "--max-pairs", "4", "--seed", "3"]) == 0
    printed = capsys.readouterr().out
    assert out.read_text().splitlines()[0] == "scene,ref,query,overlap,rot_deg,trans_m"
    pairs = read_pairs_csv(out)
    scenes = find_collection(collection)
    for scene in scenes.scenes:
        mine = [p for p in pairs if p.scene == scene.name]
        assert len(mine) == 4
        # The same draw as `nerfels pairs` on that scene alone with the scene's seed.
        alone = search_pairs(scene.open(), stride=1, min_overlap=0, max_overlap=1, max_pairs=4,
                             seed=scene_seed(3, scene.name), progress=False).pairs
        assert [(p.ref, p.query) for p in mine] == [(p.ref, p.query) for p in alone]
        assert [p.overlap for p in mine] == pytest.approx([p.overlap for p in alone], abs=5e-5)
        assert f"{scene.name}: " in printed and f"(seed {scene_seed(3, scene.name)})" in printed
    assert "12 pairs from 3 scenes" in printed
    # Seeds differ per scene (the draw of one scene does not repeat another's by construction).
    assert len({scene_seed(3, n) for n in scenes.names}) == 3
    by_scene = search_collection_pairs(scenes, stride=1, min_overlap=0, max_overlap=1, max_pairs=4, seed=3,
                                       progress=False)
    found = [p for result in by_scene.values() for p in result.pairs]
    assert [(p.scene, p.ref, p.query) for p in found] == [(p.scene, p.ref, p.query) for p in pairs]
    assert [p.rot_deg for p in found] == pytest.approx([p.rot_deg for p in pairs], abs=5e-5)  # 4 decimals


def test_single_sequence_pairs_file_is_unchanged(collection, tmp_path):
    out = tmp_path / "pairs.csv"
    assert cli_main(["pairs", str(collection / "scene-a"), "--out", str(out), "--stride", "1",
                     "--min-overlap", "0", "--max-overlap", "1"]) == 0
    assert out.read_text().splitlines()[0] == "ref,query,overlap,rot_deg,trans_m"
    assert all(p.scene is None for p in read_pairs_csv(out))
    assert len(read_pairs_csv(out)) == N_FRAMES * (N_FRAMES - 1) // 2


def test_scene_pairs_csv_round_trip_and_errors(tmp_path):
    pairs = [PairRecord("f1", "f2", 0.5, 10.0, 0.25, "s1"), PairRecord("f1", "f2", 0.6, 12.5, 0.5, "s2")]
    path = tmp_path / "p.csv"
    write_pairs_csv(path, pairs)  # the same frame names in two scenes are two pairs
    assert read_pairs_csv(path) == pairs
    with pytest.raises(ConfigError, match="with and without a scene"):
        write_pairs_csv(tmp_path / "mixed.csv", [pairs[0], PairRecord("f1", "f3", 0.5, 10.0, 0.25)])
    head = "scene,ref,query,overlap,rot_deg,trans_m\n"
    for body, message in (
        ("s1,f1,f2,0.5,10,0.2\ns1,f1,f2,0.5,10,0.2\n", r"line 3: pair \(f1, f2\) in scene 's1' repeats line 2"),
        (" ,f1,f2,0.5,10,0.2\n", "line 2: empty scene name"),
        ("s1,f1,f2,0.5,10\n", "line 2: expected 6 fields"),
    ):
        path.write_text(head + body)
        with pytest.raises(DatasetError, match=message):
            read_pairs_csv(path)


def test_info_reports_every_scene_and_the_totals(collection, capsys):
    assert cli_main(["info", str(collection), "--json", "--depth-samples", "2"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["collection"] is True and info["scenes_count"] == 3
    assert [s["name"] for s in info["scenes"]] == ["nested/scene-c", "scene-a", "scene-b"]
    assert info["frames"] == 3 * N_FRAMES
    assert info["trajectory_m"] == pytest.approx(sum(s["trajectory_m"] for s in info["scenes"]))
    for s in info["scenes"]:
        alone = find_collection(collection)[s["name"]].open()
        assert s["frames"] == N_FRAMES and s["trajectory_m"] == pytest.approx(alone.trajectory_length())
    assert cli_main(["info", str(collection), "--depth-samples", "2"]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"collection {collection}: 3 scenes, {3 * N_FRAMES} frames")
    assert sum(line.startswith(("nested/scene-c ", "scene-a ", "scene-b ")) for line in text.splitlines()) == 3
