"""Readers for the four RGB-D formats, on tiny folders written here with known content."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nerfels.cli import main as cli_main
from nerfels.data import FORMATS, detect_format, open_sequence
from nerfels.data.io import resample_depth
from nerfels.data.reference import resample_depth_reference
from nerfels.data.readers.tum import associate, interpolate_poses
from nerfels.errors import ConfigError, DatasetError

W, H = 16, 12  # colour size of the synthetic frames


# ---------------------------------------------------------------------------- writers


def make_K(f: float, cx: float, cy: float, fy: float | None = None) -> np.ndarray:
    return np.array([[f, 0.0, cx], [0.0, f if fy is None else fy, cy], [0.0, 0.0, 1.0]])


def random_pose(rng: np.random.Generator) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    T[:3, 3] = rng.uniform(-2, 2, 3)
    return T


def write_rgb(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]))  # cv2 writes BGR


def write_depth(path: Path, raw: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), raw)


def rgb_pattern(i: int, h: int = H, w: int = W) -> np.ndarray:
    """A colour image unique to frame ``i`` whose channels differ (catches BGR/RGB swaps)."""
    v, u = np.mgrid[:h, :w]
    return np.stack([(u * 10 + i) % 256, (v * 20 + i) % 256, np.full_like(u, 200 - i)], axis=-1).astype(np.uint8)


def depth_pattern(i: int, h: int = H, w: int = W) -> np.ndarray:
    """uint16 depth with a 0 and a 65535 pixel and otherwise distinct values."""
    raw = (1000 + 7 * np.arange(h * w).reshape(h, w) + 100 * i).astype(np.uint16)
    raw[0, 0], raw[1, 1] = 0, 65535
    return raw


def write_sevenscenes(root: Path, ids=(0, 2, 10), K=None, seed=0) -> dict:
    """A 7-Scenes folder; returns the truth written (poses by name, K)."""
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    K = make_K(20.0, 7.5, 5.5) if K is None else K
    np.savetxt(root / "camera-intrinsics.txt", K)
    poses = {}
    for i in reversed(ids):  # written out of order: the reader must sort
        name = f"frame-{i:06d}"
        write_rgb(root / f"{name}.color.png", rgb_pattern(i))
        write_depth(root / f"{name}.depth.png", depth_pattern(i))
        poses[name] = random_pose(rng)
        np.savetxt(root / f"{name}.pose.txt", poses[name])
        np.save(root / f"{name}.normal.npy", np.zeros((2, 2, 3)))  # extra files are ignored
    (root / "scene.json").write_text("{}")
    return {"poses": poses, "K": K}


def write_hololens(root: Path, stems=("00003", "00005", "00001"), seed=1) -> dict:
    rng = np.random.default_rng(seed)
    K = make_K(18.0, 7.2, 5.1, fy=18.5)
    (root / "images").mkdir(parents=True)
    np.savetxt(root / "K.txt", K)
    ordered = sorted(stems)
    poses = [random_pose(rng) for _ in ordered]
    for k, stem in enumerate(ordered):
        write_rgb(root / "images" / f"{stem}.png", rgb_pattern(k))
        write_depth(root / "depth" / f"{stem}.png", depth_pattern(k))
    np.savetxt(root / "poses.txt", np.array([T.reshape(-1) for T in poses]))
    return {"poses": poses, "K": K, "names": ordered}


def write_scannet(root: Path, ids=(0, 10, 2, 1), bad_pose_ids=(2,), seed=2) -> dict:
    """Colour 16x12, depth 8x6 with K_color = K_depth scaled by 2 (pixel-centre rule)."""
    rng = np.random.default_rng(seed)
    K_depth = make_K(10.0, 3.5, 2.5)
    K_color = make_K(20.0, 2 * (3.5 + 0.5) - 0.5, 2 * (2.5 + 0.5) - 0.5)
    for sub in ("color", "depth", "pose", "intrinsic"):
        (root / sub).mkdir(parents=True)
    for name, K in (("intrinsic_color.txt", K_color), ("intrinsic_depth.txt", K_depth)):
        K4 = np.eye(4)
        K4[:3, :3] = K
        np.savetxt(root / "intrinsic" / name, K4)
    poses, depths = {}, {}
    for i in ids:
        # JPEG is lossy: a flat colour survives it, which is all this test needs of colour.
        write_rgb(root / "color" / f"{i}.jpg", np.full((H, W, 3), (10 * i, 50, 90), np.uint8))
        depths[i] = (2000 + 13 * np.arange(48).reshape(6, 8) + i).astype(np.uint16)
        depths[i][3, 4] = 0
        write_depth(root / "depth" / f"{i}.png", depths[i])
        T = random_pose(rng)
        if i in bad_pose_ids:
            T[:] = -np.inf  # ScanNet's marker of a tracking failure
        poses[i] = T
        np.savetxt(root / "pose" / f"{i}.txt", T)
    return {"poses": poses, "depths": depths, "K": K_color, "K_depth": K_depth}


def write_tum(root: Path, n_rgb: int = 6, drop_depth: tuple[int, ...] = (3,), K_file: np.ndarray | None = None) -> dict:
    """A TUM folder: rgb at 30 Hz, depth 5 ms later (one missing), ground truth at 100 Hz.

    Ground truth moves at constant velocity v and spins about z at constant rate w, so
    interpolation at any time in range has a closed form.
    """
    t0, v, w = 1305031102.0, np.array([0.3, -0.1, 0.2]), 0.8
    rgb_t = t0 + 0.0333 * np.arange(n_rgb)
    for sub in ("rgb", "depth"):
        (root / sub).mkdir(parents=True)
    rgb_lines, depth_lines = ["# color images", "# file: 'rgbd_dataset_freiburg2_test.bag'", "# timestamp filename"], ["# depth"]
    for k, t in enumerate(rgb_t):
        stamp = f"{t:.6f}"
        write_rgb(root / "rgb" / f"{stamp}.png", rgb_pattern(k))
        rgb_lines.append(f"{stamp} rgb/{stamp}.png")
        if k in drop_depth:
            continue
        dstamp = f"{t + 0.005:.6f}"
        raw = np.full((H, W), 5000 + 500 * k, np.uint16)
        raw[2, 3] = 0
        write_depth(root / "depth" / f"{dstamp}.png", raw)
        depth_lines.append(f"{dstamp} depth/{dstamp}.png")
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    gt_t = t0 - 0.01 + 0.01 * np.arange(int(0.0333 * n_rgb / 0.01) + 3)
    gt = ["# ground truth trajectory", "# timestamp tx ty tz qx qy qz qw"]
    for t in gt_t:
        p = v * (t - t0)
        q = Rotation.from_rotvec([0, 0, w * (t - t0)]).as_quat()  # xyzw
        gt.append(f"{t:.4f} " + " ".join(f"{x:.17g}" for x in (*p, *q)))
    (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    if K_file is not None:
        np.savetxt(root / "camera-intrinsics.txt", K_file)

    def truth(t: float) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec([0, 0, w * (t - t0)]).as_matrix()
        T[:3, 3] = v * (t - t0)
        return T

    return {"rgb_t": rgb_t, "truth": truth}


# ------------------------------------------------------------------------- 7-Scenes


def test_sevenscenes_reads_values_exactly(tmp_path):
    truth = write_sevenscenes(tmp_path / "seq")
    assert detect_format(tmp_path / "seq") == "7scenes"
    seq = open_sequence(tmp_path / "seq")
    assert seq.format == "7scenes"
    assert seq.names == ("frame-000000", "frame-000002", "frame-000010")
    assert (seq.width, seq.height) == (W, H)
    np.testing.assert_array_equal(seq.K, truth["K"])
    assert seq.K_depth is None
    for k, (name, i) in enumerate(zip(seq.names, (0, 2, 10))):
        f = seq[k]
        assert f.name == name and seq[name] is f
        np.testing.assert_array_equal(f.T_world_cam, truth["poses"][name])
        np.testing.assert_array_equal(seq.poses[k], truth["poses"][name])
        np.testing.assert_array_equal(f.rgb, rgb_pattern(i))  # RGB order, lossless PNG
        assert f.rgb.dtype == np.uint8 and f.depth.dtype == np.float32
        raw = depth_pattern(i)
        expected = (raw / 1000.0).astype(np.float32)
        expected[(raw == 0) | (raw == 65535)] = 0
        np.testing.assert_allclose(f.depth, expected, rtol=1e-7, atol=0)
        assert f.depth[0, 0] == 0 and f.depth[1, 1] == 0
        assert f.K_depth is None


def test_sevenscenes_sorts_frame_numbers_numerically(tmp_path):
    root = tmp_path / "seq"
    write_sevenscenes(root, ids=(0,))
    for i in (9, 10):  # unpadded names: "frame-10" sorts before "frame-9" as text
        for ext in (".color.png", ".depth.png", ".pose.txt"):
            src = root / f"frame-000000{ext}"
            (root / f"frame-{i}{ext}").write_bytes(src.read_bytes())
    assert open_sequence(root).names == ("frame-000000", "frame-9", "frame-10")


def test_sevenscenes_max_frames_and_intrinsics_in_parent(tmp_path):
    # 3DMatch keeps camera-intrinsics.txt in the scene folder above seq-01/.
    write_sevenscenes(tmp_path / "scene" / "seq-01")
    (tmp_path / "scene" / "seq-01" / "camera-intrinsics.txt").rename(tmp_path / "scene" / "camera-intrinsics.txt")
    seq = open_sequence(tmp_path / "scene" / "seq-01", "7scenes", max_frames=2)
    assert seq.names == ("frame-000000", "frame-000002")
    assert seq.K[0, 0] == 20.0


def plane_depth(K: np.ndarray, w: int, h: int, n: np.ndarray, d: float) -> np.ndarray:
    """Depth (z) of the plane n . X = d seen through K, at every pixel centre ``[h, w]``."""
    v, u = np.mgrid[:h, :w].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T  # [h, w, 3] with z = 1
    return d / (rays @ n)


def test_sevenscenes_K_depth_resampling_preserves_planes(tmp_path):
    """7-Scenes style: depth camera f=585-like, colour f=525-like, same size, shared centre."""
    w, h = 64, 48
    K_depth = make_K(58.5, 31.5, 23.5)
    K_color = make_K(52.5, 31.5, 23.5)
    root = tmp_path / "seq"
    root.mkdir()
    np.savetxt(root / "camera-intrinsics.txt", K_depth)
    n = np.array([0.2, -0.1, 1.0])
    n /= np.linalg.norm(n)
    z_tilted = plane_depth(K_depth, w, h, n, 1.8)
    for i, z in enumerate((np.full((h, w), 1.5), z_tilted)):
        name = f"frame-{i:06d}"
        write_rgb(root / f"{name}.color.png", np.zeros((h, w, 3), np.uint8))
        write_depth(root / f"{name}.depth.png", np.round(z * 1000).astype(np.uint16))
        np.savetxt(root / f"{name}.pose.txt", np.eye(4))

    seq = open_sequence(root, K=K_color)
    np.testing.assert_array_equal(seq.K, K_color)
    np.testing.assert_array_equal(seq.K_depth, K_depth)
    flat, tilted = seq[0], seq[1]
    np.testing.assert_array_equal(flat.K_depth, K_depth)

    # Colour pixels whose centre sees inside the depth image's area must have depth.
    v, u = np.mgrid[:h, :w].astype(np.float64)
    ud = (u - K_color[0, 2]) * K_depth[0, 0] / K_color[0, 0] + K_depth[0, 2]
    vd = (v - K_color[1, 2]) * K_depth[1, 1] / K_color[1, 1] + K_depth[1, 2]
    inside = (ud >= -0.5) & (ud < w - 0.5) & (vd >= -0.5) & (vd < h - 0.5)
    assert 0.5 < inside.mean() < 1.0  # the depth camera sees less: the border is empty
    assert (flat.depth[inside] == np.float32(1.5)).all()
    assert (flat.depth[~inside] == 0).all()

    # A tilted plane keeps its depth up to the nearest-neighbour step of one depth pixel.
    exact = plane_depth(K_color, w, h, n, 1.8)
    step = max(np.abs(np.diff(z_tilted, axis=0)).max(), np.abs(np.diff(z_tilted, axis=1)).max())
    err = np.abs(tilted.depth[inside] - exact[inside])
    assert err.max() <= step + 1e-3  # + 0.5 mm of uint16 rounding
    assert np.median(err) < 0.5 * step


# --------------------------------------------------------------- depth resampling


@pytest.mark.parametrize(
    "Kd, Kc, size_d, size_c",
    [
        (make_K(10.0, 4.5, 3.5), make_K(8.7, 4.1, 3.2), (10, 8), (10, 8)),  # shrink (7-Scenes)
        (make_K(10.0, 4.5, 3.5), make_K(23.3, 11.0, 8.1), (10, 8), (23, 17)),  # magnify (ScanNet)
        (make_K(10.0, 4.5, 3.5, fy=11.0), make_K(13.0, 5.0, 2.0, fy=7.0), (10, 8), (12, 7)),  # mixed, shifted
    ],
)
def test_resample_depth_matches_reference(Kd, Kc, size_d, size_c):
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.5, 4.0, (size_d[1], size_d[0])).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = 0
    fast = resample_depth(depth, Kd, Kc, *size_c)
    slow = resample_depth_reference(depth, Kd, Kc, *size_c)
    assert fast.shape == (size_c[1], size_c[0])
    np.testing.assert_array_equal(fast, slow)
    assert set(np.unique(fast)) <= set(np.unique(depth))  # nearest-neighbour: no new values


def test_resample_depth_keeps_the_nearest_depth():
    """Halving the focal length puts 2x2 depth pixels on one colour pixel: the nearest wins."""
    depth = np.array([[3.0, 2.0, 4.0, 4.0], [5.0, 0.0, 1.0, 0.0]], np.float32)
    Kd = make_K(10.0, 1.5, 0.5)
    Kc = make_K(5.0, 0.5 * (1.5 + 0.5) - 0.5, 0.5 * (0.5 + 0.5) - 0.5)  # the 0.5x scaling rule
    out = resample_depth(depth, Kd, Kc, 2, 1)
    np.testing.assert_array_equal(out, [[2.0, 1.0]])  # zeros (invalid) never win


def test_resample_depth_exact_magnification():
    depth = np.arange(1, 13, dtype=np.float32).reshape(3, 4)
    Kd = make_K(10.0, 1.5, 1.0)
    Kc = make_K(30.0, 3 * (1.5 + 0.5) - 0.5, 3 * (1.0 + 0.5) - 0.5)
    np.testing.assert_array_equal(resample_depth(depth, Kd, Kc, 12, 9), np.kron(depth, np.ones((3, 3), np.float32)))


# ------------------------------------------------------------------------- HoloLens


def test_hololens_reads_values_in_sorted_name_order(tmp_path):
    truth = write_hololens(tmp_path / "holo")
    assert detect_format(tmp_path / "holo") == "hololens"
    seq = open_sequence(tmp_path / "holo")
    assert seq.names == ("00001", "00003", "00005")
    np.testing.assert_array_equal(seq.K, truth["K"])
    for k in range(3):
        np.testing.assert_array_equal(seq[k].T_world_cam, truth["poses"][k])
        np.testing.assert_array_equal(seq[k].rgb, rgb_pattern(k))
        raw = depth_pattern(k)
        expected = (raw / 1000.0).astype(np.float32)
        expected[raw == 0] = 0  # 65535 is a (far) value here, not an invalid marker
        np.testing.assert_allclose(seq[k].depth, expected, rtol=1e-7, atol=0)
    assert seq[0].depth[1, 1] == np.float32(65.535)


# -------------------------------------------------------------------------- ScanNet


def test_scannet_numeric_order_skips_bad_poses_and_resamples_depth(tmp_path):
    truth = write_scannet(tmp_path / "scene0000_00")
    assert detect_format(tmp_path / "scene0000_00") == "scannet"
    with pytest.warns(UserWarning, match=r"skipped 1 frame.*inf/nan: 2$"):
        seq = open_sequence(tmp_path / "scene0000_00")
    assert seq.names == ("0", "1", "10")
    assert (seq.width, seq.height) == (W, H)
    np.testing.assert_array_equal(seq.K, truth["K"])
    np.testing.assert_array_equal(seq.K_depth, truth["K_depth"])
    for k, i in enumerate((0, 1, 10)):
        f = seq[k]
        np.testing.assert_array_equal(f.T_world_cam, truth["poses"][i])
        assert f.depth.shape == (H, W) and f.rgb.shape == (H, W, 3)
        # K_color is K_depth scaled by exactly 2: each depth pixel becomes a 2x2 block.
        expected = np.kron((truth["depths"][i] / 1000.0).astype(np.float32), np.ones((2, 2), np.float32))
        expected[expected == 0] = 0
        np.testing.assert_array_equal(f.depth, expected)
        assert (f.depth[6:8, 8:10] == 0).all()


# ------------------------------------------------------------------------------ TUM


def test_tum_association_interpolation_and_intrinsics(tmp_path):
    root = tmp_path / "rgbd_dataset_freiburg2_test"
    truth = write_tum(root)
    assert detect_format(root) == "tum"
    with pytest.warns(UserWarning, match="using 5 of 6 colour frames: 1 have no depth"):
        seq = open_sequence(root)
    kept = [0, 1, 2, 4, 5]  # frame 3 has no depth
    assert seq.names == tuple(f"{truth['rgb_t'][k]:.6f}" for k in kept)
    np.testing.assert_array_equal(seq.K, make_K(520.9, 325.1, 249.7, fy=521.0))
    for j, k in enumerate(kept):
        f = seq[j]
        np.testing.assert_allclose(f.T_world_cam, truth["truth"](float(truth["rgb_t"][k])), atol=1e-9)
        np.testing.assert_array_equal(f.rgb, rgb_pattern(k))
        expected = np.full((H, W), (5000 + 500 * k) / 5000, np.float32)  # 5000 units per metre
        expected[2, 3] = 0
        np.testing.assert_allclose(f.depth, expected, rtol=1e-7, atol=0)


def test_tum_intrinsics_sources(tmp_path):
    K_file = make_K(600.0, 300.0, 200.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert open_sequence(write_tum_at(tmp_path / "rgbd_dataset_freiburg1_x", K_file=K_file)).K.tolist() == K_file.tolist()
        np.testing.assert_array_equal(
            open_sequence(write_tum_at(tmp_path / "rgbd_dataset_freiburg3_x")).K, make_K(535.4, 320.1, 247.6, fy=539.2)
        )
        np.testing.assert_array_equal(open_sequence(write_tum_at(tmp_path / "my_capture")).K, make_K(525.0, 319.5, 239.5))
        K_arg = make_K(111.0, 8.0, 6.0)
        np.testing.assert_array_equal(open_sequence(write_tum_at(tmp_path / "again"), K=K_arg).K, K_arg)


def write_tum_at(root: Path, **kwargs) -> Path:
    write_tum(root, **kwargs)
    return root


def test_associate_is_one_to_one_by_increasing_difference():
    a = np.array([0.0, 0.010, 0.100])
    b = np.array([0.012, 0.004, 0.5])
    # 0.010 <-> 0.012 (diff 0.002) is taken first, so 0.0 gets 0.004; 0.1 has nothing within 0.02.
    assert associate(a, b, 0.02) == [(0, 1), (1, 0)]


def test_interpolate_poses_rule():
    t_gt = np.array([0.0, 0.01, 0.10])
    trans = np.array([[0.0, 0, 0], [1.0, 0, 0], [5.0, 0, 0]])
    quat = Rotation.from_rotvec([[0, 0, 0], [0, 0, 0.1], [0, 0, 0.5]]).as_quat()
    T, ok = interpolate_poses(np.array([0.0025, 0.015, 0.05, 0.11, 0.2]), t_gt, trans, quat, 0.02)
    np.testing.assert_array_equal(ok, [True, True, False, True, False])
    np.testing.assert_allclose(T[0, :3, 3], [0.25, 0, 0], atol=1e-12)  # interpolated
    np.testing.assert_allclose(T[0, :3, :3], Rotation.from_rotvec([0, 0, 0.025]).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(T[1, :3, 3], [1.0, 0, 0])  # gap to 0.10 > tolerance: nearest (0.01)
    np.testing.assert_allclose(T[3, :3, 3], [5.0, 0, 0])  # past the end: nearest


# ------------------------------------------------------------------ detection, errors


def test_format_registry_and_cli_choices_agree():
    import argparse

    from nerfels.cli import info

    parser = argparse.ArgumentParser()
    info.add_arguments(parser)
    choices = next(a.choices for a in parser._actions if a.dest == "format")
    assert list(choices) == list(FORMATS) == ["7scenes", "hololens", "scannet", "tum"]


def test_unrecognised_folder_lists_every_format(tmp_path):
    (tmp_path / "notes.txt").write_text("hi")
    with pytest.raises(DatasetError) as exc:
        open_sequence(tmp_path)
    msg = str(exc.value)
    assert str(tmp_path) in msg
    for expected in ("7scenes", "frame-XXXXXX.color", "hololens", "poses.txt", "scannet", "intrinsic_color", "tum", "rgb.txt"):
        assert expected in msg


def test_bad_arguments(tmp_path):
    write_sevenscenes(tmp_path / "seq")
    with pytest.raises(DatasetError, match="missing"):
        open_sequence(tmp_path / "absent")
    with pytest.raises(ConfigError, match="unknown dataset format 'kitti'"):
        open_sequence(tmp_path / "seq", "kitti")
    with pytest.raises(ConfigError, match="K argument.*3x3"):
        open_sequence(tmp_path / "seq", K=np.eye(4))
    with pytest.raises(ConfigError, match="max_frames must be >= 1"):
        open_sequence(tmp_path / "seq", max_frames=0)


def _corrupt_pose(T: np.ndarray, how: str) -> np.ndarray:
    T = T.copy()
    if how == "scaled":
        T[:3, :3] *= 1.01
    elif how == "reflected":
        T[:3, 0] *= -1
    elif how == "nan":
        T[1, 2] = np.nan
    return T


@pytest.mark.parametrize("how, message", [("scaled", "not orthonormal"), ("reflected", "determinant -1"), ("nan", "nan or inf")])
def test_sevenscenes_rejects_bad_poses(tmp_path, how, message):
    truth = write_sevenscenes(tmp_path / "seq")
    path = tmp_path / "seq" / "frame-000002.pose.txt"
    np.savetxt(path, _corrupt_pose(truth["poses"]["frame-000002"], how))
    with pytest.raises(DatasetError, match=message) as exc:
        open_sequence(tmp_path / "seq")
    assert exc.value.path == path


def _bad_sevenscenes(root: Path, case: str) -> tuple[Path, str]:
    """Break one thing in a 7-Scenes folder; return the file the error must name and a message regex."""
    if case == "missing depth":
        (root / "frame-000002.depth.png").unlink()
        return root / "frame-000002.depth.png", "3 colour images, 2 depth images and 3 pose files"
    if case == "malformed number":
        (root / "frame-000010.pose.txt").write_text("1 0 0 0\n0 1 0 0.5x\n0 0 1 0\n0 0 0 1\n")
        return root / "frame-000010.pose.txt", "line 2: cannot parse '0.5x'"
    if case == "short pose":
        (root / "frame-000010.pose.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n")
        return root / "frame-000010.pose.txt", "expected 4 lines of 4 numbers, found 3"
    if case == "bad intrinsics":
        (root / "camera-intrinsics.txt").write_text("20 0 7.5\n0 20\n0 0 1\n")
        return root / "camera-intrinsics.txt", "3x3 or 4x4"
    if case == "skewed intrinsics":
        np.savetxt(root / "camera-intrinsics.txt", np.array([[20, 1, 7.5], [0, 20, 5.5], [0, 0, 1]]))
        return root / "camera-intrinsics.txt", "zero skew"
    if case == "no intrinsics":
        (root / "camera-intrinsics.txt").unlink()
        return root / "camera-intrinsics.txt", "missing"
    if case == "8-bit depth":
        write_depth(root / "frame-000000.depth.png", np.zeros((H, W), np.uint8))
        return root / "frame-000000.depth.png", "16-bit PNG, found uint8"
    if case == "depth size":
        write_depth(root / "frame-000000.depth.png", np.zeros((H // 2, W // 2), np.uint16))
        return root / "frame-000000.depth.png", "depth is 8x6 but colour"
    if case == "undecodable colour":
        (root / "frame-000000.color.png").write_bytes(b"not a png")
        return root / "frame-000000.color.png", "cannot be decoded"
    raise AssertionError(case)


@pytest.mark.parametrize(
    "case",
    [
        "missing depth",
        "malformed number",
        "short pose",
        "bad intrinsics",
        "skewed intrinsics",
        "no intrinsics",
        "8-bit depth",
        "depth size",
        "undecodable colour",
    ],
)
def test_sevenscenes_bad_input_fails_at_open_naming_the_file(tmp_path, case):
    write_sevenscenes(tmp_path / "seq")
    path, message = _bad_sevenscenes(tmp_path / "seq", case)
    with pytest.raises(DatasetError, match=message) as exc:
        open_sequence(tmp_path / "seq")
    assert exc.value.path == path
    assert str(path) in str(exc.value)


def test_later_frames_are_checked_at_load_time(tmp_path):
    write_sevenscenes(tmp_path / "seq")
    write_rgb(tmp_path / "seq" / "frame-000002.color.png", rgb_pattern(0, h=H + 1))
    write_depth(tmp_path / "seq" / "frame-000010.depth.png", np.zeros((H, W + 2), np.uint16))
    seq = open_sequence(tmp_path / "seq")  # only the first frame is decoded at open time
    seq[0]
    with pytest.raises(DatasetError, match=f"colour is {W}x{H + 1}, expected {W}x{H}") as exc:
        seq[1]
    assert exc.value.path.name == "frame-000002.color.png"
    with pytest.raises(DatasetError, match=f"depth is {W + 2}x{H}") as exc:
        seq[2]
    assert exc.value.path.name == "frame-000010.depth.png"


def test_hololens_bad_input(tmp_path):
    write_hololens(tmp_path / "a")
    lines = (tmp_path / "a" / "poses.txt").read_text().splitlines()
    (tmp_path / "a" / "poses.txt").write_text("\n".join(lines[:2]) + "\n")
    with pytest.raises(DatasetError, match="2 poses but 3 images") as exc:
        open_sequence(tmp_path / "a")
    assert exc.value.path.name == "poses.txt"

    write_hololens(tmp_path / "b")
    rows = np.loadtxt(tmp_path / "b" / "poses.txt")
    rows[1, :3] *= 2
    np.savetxt(tmp_path / "b" / "poses.txt", rows)
    with pytest.raises(DatasetError, match="line 2: pose is not a rigid transform") as exc:
        open_sequence(tmp_path / "b")
    assert exc.value.path.name == "poses.txt"

    write_hololens(tmp_path / "c")
    (tmp_path / "c" / "depth" / "00003.png").unlink()
    with pytest.raises(DatasetError, match="3 colour images but 2 depth images") as exc:
        open_sequence(tmp_path / "c")
    assert exc.value.path == tmp_path / "c" / "depth" / "00003.png"

    write_hololens(tmp_path / "d")
    (tmp_path / "d" / "poses.txt").write_text((tmp_path / "a" / "poses.txt").read_text() + "1 2 3\n")
    with pytest.raises(DatasetError, match="line 3: expected 16 numbers"):
        open_sequence(tmp_path / "d")


def test_scannet_bad_input(tmp_path):
    truth = write_scannet(tmp_path / "a", bad_pose_ids=())
    np.savetxt(tmp_path / "a" / "pose" / "10.txt", _corrupt_pose(truth["poses"][10], "scaled"))
    with pytest.raises(DatasetError, match="not a rigid transform") as exc:
        open_sequence(tmp_path / "a")
    assert exc.value.path == tmp_path / "a" / "pose" / "10.txt"

    write_scannet(tmp_path / "b", bad_pose_ids=())
    (tmp_path / "b" / "color" / "1.jpg").unlink()
    with pytest.raises(DatasetError, match="3 colour images, 4 depth images") as exc:
        open_sequence(tmp_path / "b")
    assert exc.value.path == tmp_path / "b" / "color" / "1.jpg"

    write_scannet(tmp_path / "c", bad_pose_ids=())
    (tmp_path / "c" / "intrinsic" / "intrinsic_depth.txt").unlink()
    with pytest.raises(DatasetError, match="missing") as exc:
        open_sequence(tmp_path / "c")
    assert exc.value.path.name == "intrinsic_depth.txt"


def test_tum_bad_input(tmp_path):
    root = tmp_path / "a"
    write_tum(root, drop_depth=())
    lines = (root / "groundtruth.txt").read_text().splitlines()
    lines[4] = lines[4].replace(" ", " nope ", 1)
    (root / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match="line 5: expected 8 numbers") as exc:
        open_sequence(root)
    assert exc.value.path.name == "groundtruth.txt"

    root = tmp_path / "b"
    write_tum(root, drop_depth=())
    lines = (root / "groundtruth.txt").read_text().splitlines()
    lines[3] = "x" + lines[3][1:]
    (root / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match="line 4: cannot parse 'x"):
        open_sequence(root)

    root = tmp_path / "c"
    write_tum(root, drop_depth=())
    victim = sorted((root / "depth").glob("*.png"))[2]
    victim.unlink()
    with pytest.raises(DatasetError, match="missing.*depth.txt") as exc:
        open_sequence(root)
    assert exc.value.path == victim

    root = tmp_path / "d"
    write_tum(root, drop_depth=())
    (root / "rgb.txt").write_text("# nothing\n1305031102.0 rgb/a.png extra\n")
    with pytest.raises(DatasetError, match="line 2: expected 'timestamp filename'") as exc:
        open_sequence(root)
    assert exc.value.path.name == "rgb.txt"

    root = tmp_path / "e"
    write_tum(root, drop_depth=())
    (root / "groundtruth.txt").unlink()
    with pytest.raises(DatasetError, match="missing") as exc:
        open_sequence(root)
    assert exc.value.path.name == "groundtruth.txt"


# ---------------------------------------------------------------------------- CLI


def test_cli_info_json_and_text(tmp_path, capsys):
    truth = write_sevenscenes(tmp_path / "seq")
    assert cli_main(["info", str(tmp_path / "seq"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "7scenes" and info["frames"] == 3
    assert (info["width"], info["height"]) == (W, H)
    assert info["K"] == truth["K"].tolist() and info["K_depth"] is None
    # Valid raw depth over frames 0, 2, 10: min is frame 0's pixel 1 (pixel 0 is invalid), max in frame 10.
    assert info["depth_min_m"] == pytest.approx(1.007, abs=1e-6)
    raw10 = depth_pattern(10)
    assert info["depth_max_m"] == pytest.approx(raw10[raw10 != 65535].max() / 1000, abs=1e-6)
    assert info["depth_frames_sampled"] == 3
    c = np.array([truth["poses"][n][:3, 3] for n in ("frame-000000", "frame-000002", "frame-000010")])
    assert info["trajectory_m"] == pytest.approx(np.linalg.norm(np.diff(c, axis=0), axis=1).sum(), rel=1e-12)

    assert cli_main(["info", str(tmp_path / "seq"), "--depth-samples", "2"]) == 0
    out = capsys.readouterr().out
    assert "format       7scenes" in out
    assert f"resolution   {W} x {H}" in out
    assert "sampled over 2 evenly spaced frames" in out

    assert cli_main(["info", str(tmp_path / "nothing-here")]) == 1
    assert "dataset folder is missing" in capsys.readouterr().err
