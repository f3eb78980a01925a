"""Crops cut again at corrected frame poses (``replace_crops``, ``nerfels mine --poses
--replace-crops``) and the named pose file they read (``nerfels.data.io``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfels.cli import main
from nerfels.data.io import read_pose_file, with_poses, write_pose_file
from nerfels.data.readers import open_sequence
from nerfels.data.synth import SynthConfig, write_synthetic_sequence
from nerfels.errors import DatasetError
from nerfels.geometry.numpy_ops import invert_pose
from nerfels.geometry.se3 import se3_exp
from nerfels.mining import MinedSet, MiningConfig, mine_dataset, replace_crops

CROP_FIELDS = ("rgb", "depth", "mask", "K_crop", "T_nerfel_cam")
KEPT_FIELDS = ("nerfel_index", "frame_index", "keypoint_xy", "is_val", "T_world_nerfel", "keypoint_xyz")


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """A 12-frame, 160x120 synthetic room (exact poses and depth) and its mined set."""
    path = tmp_path_factory.mktemp("replace") / "room"
    write_synthetic_sequence(path, SynthConfig(frames=12, width=160, height=120), progress=False)
    m, _ = mine_dataset(path, path.parent / "room-mined", MiningConfig(), progress=False)
    return path, m, path.parent / "room-mined.npz"


def planted(seq, frame: str, xi) -> dict:
    """``{frame: T_world_cam Exp(xi)}``: one frame's pose moved by the twist ``xi`` (rad, m)."""
    E = se3_exp(torch.as_tensor(np.asarray(xi, np.float64))).numpy()
    return {frame: np.asarray(seq.poses[seq.index(frame)], np.float64) @ E}


def test_pose_file_round_trip_keeps_every_digit(tmp_path):
    rng = np.random.default_rng(0)
    xi = torch.as_tensor(rng.normal(size=(3, 6)) * [0.3, 0.3, 0.3, 1, 1, 1])
    T = se3_exp(xi).numpy()
    path = write_pose_file(tmp_path / "p.txt", ["a", "b", "c"], T, comment="three frames")
    back = read_pose_file(path)
    assert list(back) == ["a", "b", "c"]
    for n, t in zip("abc", T):
        np.testing.assert_array_equal(back[n], t)  # bit for bit


@pytest.mark.parametrize("line, says", [
    ("f1 1 0 0 0  0 1 0 0  0 0 1 0  0 0 0", "line 2 (frame f1): expected a name and 16 numbers"),
    ("f1 2 0 0 0  0 1 0 0  0 0 1 0  0 0 0 1", "line 2 (frame f1): pose is not a rigid transform"),
    ("f1 nan 0 0 0  0 1 0 0  0 0 1 0  0 0 0 1", "line 2 (frame f1): pose is not finite"),
    ("f1 x 0 0 0  0 1 0 0  0 0 1 0  0 0 0 1", "line 2 (frame f1): a value is not a number"),
    ("f0 1 0 0 0  0 1 0 0  0 0 1 0  0 0 0 1", "line 2 (frame f0): frame is named twice"),
])
def test_a_bad_pose_is_one_line_naming_the_file_and_frame(tmp_path, line, says):
    path = tmp_path / "bad.txt"
    path.write_text("f0 1 0 0 0  0 1 0 0  0 0 1 0  0 0 0 1\n" + line + "\n")
    with pytest.raises(DatasetError) as info:
        read_pose_file(path)
    msg = str(info.value)
    assert str(path) in msg and says in msg and "\n" not in msg
    with pytest.raises(DatasetError, match="pose file is missing"):
        read_pose_file(tmp_path / "none.txt")


def test_with_poses_overrides_the_frames_and_names_a_missing_one(room, tmp_path):
    path, _, _ = room
    seq = open_sequence(path)
    new = planted(seq, seq.names[3], [0.01, 0, 0, 0, 0.02, 0])
    over = with_poses(seq, new, "fix.txt")
    np.testing.assert_array_equal(over.poses[3], new[seq.names[3]])
    np.testing.assert_array_equal(over[3].T_world_cam, new[seq.names[3]])
    np.testing.assert_array_equal(over[4].T_world_cam, seq[4].T_world_cam)  # not named: the sequence's
    np.testing.assert_array_equal(over[3].rgb, seq[3].rgb)
    with pytest.raises(DatasetError, match=f"fix.txt.*no pose for frame {seq.names[0]} \\(11 of"):
        with_poses(seq, new, "fix.txt", frames=range(len(seq)))
    with pytest.raises(DatasetError, match="fix.txt.*frame nowhere is not a frame of"):
        with_poses(seq, {"nowhere": np.eye(4)}, "fix.txt")


def test_replace_crops_at_the_mined_poses_is_the_mined_set_bit_for_bit(room):
    path, m, _ = room
    again = replace_crops(m, open_sequence(path), progress=False)
    for k in CROP_FIELDS + KEPT_FIELDS:
        a, b = getattr(m, k), getattr(again, k)
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b, err_msg=k)


def test_a_planted_pose_error_moves_only_its_frames_crops_and_is_undone_by_the_truth(room):
    """The room's truth is exact: a frame's pose moved by Exp(xi) re-cuts that frame's crops
    with T_nerfel_cam Exp(xi) (the sphere still centred in each crop, its pixels other ones),
    and cutting those crops again at the exact poses gives the mined set back bit for bit."""
    path, m, _ = room
    seq = open_sequence(path)
    f = int(np.bincount(m.frame_index).argmax())  # the frame with most crops
    name = m.frame_names[f]
    xi = np.array([0.004, -0.006, 0.002, 0.01, -0.005, 0.008])  # ~0.4 deg, ~1.4 cm
    wrong = with_poses(seq, planted(seq, name, xi), "wrong.txt")
    B = replace_crops(m, wrong, progress=False)
    rows = m.frame_index == f
    E = se3_exp(torch.as_tensor(xi)).numpy()
    np.testing.assert_allclose(B.T_nerfel_cam[rows], m.T_nerfel_cam[rows] @ E, atol=1e-9)
    for k in CROP_FIELDS:  # the other frames' crops untouched
        np.testing.assert_array_equal(getattr(B, k)[~rows], getattr(m, k)[~rows], err_msg=k)
    # each crop still frames its sphere: the Nerfel origin projects to the crop's centre
    o = invert_pose(B.T_nerfel_cam[rows])[:, :3, 3]
    u = B.K_crop[rows, 0] * o[:, 0] / o[:, 2] + B.K_crop[rows, 2]
    np.testing.assert_allclose(u, (m.crop_size - 1) / 2, atol=1e-6)
    # the misplaced crops show other pixels (a ~2 px shift on 32 px crops of a textured room)
    diff = np.abs(B.rgb[rows].astype(float) - m.rgb[rows].astype(float)).mean()
    assert diff > 2.0
    back = replace_crops(B, with_poses(wrong, {name: seq.poses[f]}, "truth.txt"), progress=False)
    for k in CROP_FIELDS:
        np.testing.assert_array_equal(getattr(back, k), getattr(m, k), err_msg=k)


def test_cli_mine_poses_replace_crops(room, tmp_path, capsys):
    path, m, npz = room
    seq = open_sequence(path)
    f = int(np.bincount(m.frame_index).argmax())
    name = m.frame_names[f]
    poses = np.asarray(seq.poses, np.float64).copy()
    poses[f] = planted(seq, name, [0.004, -0.006, 0.002, 0.01, -0.005, 0.008])[name]
    pfile = write_pose_file(tmp_path / "fixed.txt", seq.names, poses)
    out = tmp_path / "fixed"
    args = ["mine", str(path), "--out", str(out), "--poses", str(pfile), "--replace-crops", str(npz), "--quiet"]
    assert main(args) == 0
    assert capsys.readouterr().out.startswith("mined ")
    got = MinedSet.load(out)
    want = replace_crops(m, with_poses(seq, read_pose_file(pfile), pfile), progress=False)
    for k in CROP_FIELDS + KEPT_FIELDS:
        np.testing.assert_array_equal(getattr(got, k), getattr(want, k), err_msg=k)
    assert got.meta["poses_file"]["replaced"] == str(npz) and got.meta["config_hash"] != m.meta["config_hash"]
    assert main(args) == 0 and capsys.readouterr().out.startswith("reused ")
    # a frame without a pose: one line naming the file and the frame, nothing written
    short = write_pose_file(tmp_path / "short.txt", seq.names[1:], poses[1:])
    bad = ["mine", str(path), "--out", str(tmp_path / "no"), "--poses", str(short), "--replace-crops", str(npz),
           "--quiet"]
    assert main(bad) == 1
    err = capsys.readouterr().err.strip()
    assert str(short) in err and f"no pose for frame {seq.names[0]}" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "no.npz").exists()
    # --replace-crops needs --poses
    assert main(["mine", str(path), "--out", str(tmp_path / "no"), "--replace-crops", str(npz), "--quiet"]) == 1
    assert "--poses" in capsys.readouterr().err


def test_mining_with_a_pose_file_uses_its_poses(room, tmp_path):
    """``--poses`` without ``--replace-crops`` mines afresh at the file's poses: the sequence's
    own poses written to a file mine the same set (under another cache key), and a file
    missing a frame used is refused before mining."""
    path, m, _ = room
    seq = open_sequence(path)
    pfile = write_pose_file(tmp_path / "same.txt", seq.names, seq.poses)
    got, reused = mine_dataset(path, tmp_path / "same", MiningConfig(), poses_file=pfile, progress=False)
    assert not reused and got.meta["config_hash"] != m.meta["config_hash"]
    for k in CROP_FIELDS + KEPT_FIELDS:
        np.testing.assert_array_equal(getattr(got, k), getattr(m, k), err_msg=k)
    short = write_pose_file(tmp_path / "short.txt", seq.names[:-1], seq.poses[:-1])
    with pytest.raises(DatasetError, match=f"short.txt: no pose for frame {seq.names[-1]}"):
        mine_dataset(path, tmp_path / "short", MiningConfig(), poses_file=short, progress=False)
    assert not (tmp_path / "short.npz").exists()
