"""How far down a collection is searched (nerfels.data.collection): sequences one and two
levels below the root are scenes, one three levels down is not (MAX_DEPTH = 2, as the
docstring says), a sequence's own subfolders and hidden or private folders are never
looked into, and a format filter keeps only its format.  Layout-only sequences (the
folders each format's ``detect`` looks for): nothing is opened."""

from __future__ import annotations

from pathlib import Path

import pytest

from nerfels.data.collection import MAX_DEPTH, find_collection
from nerfels.errors import DatasetError


def _scannet(path: Path) -> Path:
    (path / "color").mkdir(parents=True)
    (path / "pose").mkdir()
    return path


def _tum(path: Path) -> Path:
    path.mkdir(parents=True)
    (path / "rgb.txt").write_text("")
    (path / "depth.txt").write_text("")
    return path


def test_scenes_are_found_one_and_two_levels_down_and_not_three(tmp_path):
    assert MAX_DEPTH == 2
    root = tmp_path / "root"
    _scannet(root / "s1")
    _scannet(root / "group" / "s2")
    _tum(root / "group" / "s3")
    _scannet(root / "deep" / "er" / "s4")  # three levels down
    _scannet(root / "s1" / "inner")  # inside a sequence: not a scene of its own
    _scannet(root / ".hidden" / "s5")
    _scannet(root / "_private" / "s6")
    (root / "notes").mkdir()
    found = find_collection(root)
    assert found.names == ["group/s2", "group/s3", "s1"]
    assert [s.format for s in found.scenes] == ["scannet", "tum", "scannet"]
    assert all(s.path == root / s.name for s in found.scenes)
    only_tum = find_collection(root, format="tum")
    assert only_tum.names == ["group/s3"]
    assert find_collection(root / "s1") is None  # a sequence is never a collection
    assert find_collection(root / "group").names == ["s2", "s3"]
    assert find_collection(root / "deep").names == ["er/s4"]  # two levels below this root


def test_a_sequence_three_levels_down_alone_is_not_a_collection(tmp_path):
    _scannet(tmp_path / "root" / "a" / "b" / "seq")
    with pytest.raises(DatasetError, match=f"up to {MAX_DEPTH} levels down"):
        find_collection(tmp_path / "root")
    with pytest.raises(DatasetError, match=f"up to {MAX_DEPTH} levels down"):
        find_collection(tmp_path / "root", format="scannet")
