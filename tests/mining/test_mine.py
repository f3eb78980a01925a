"""End-to-end mining on a small synthetic room (exact normals), the result type, cache and CLI."""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from nerfels.cli import main
from nerfels.data.readers import open_sequence
from nerfels.data.synth import SynthConfig, write_synthetic_sequence
from nerfels.errors import ConfigError, DatasetError
from nerfels.geometry.numpy_ops import invert_pose
from nerfels.mining import MinedSet, MiningConfig, mine_dataset, mined_paths, split_observations
from nerfels.mining.mine import split_cone


@pytest.fixture(scope="session")
def room(tmp_path_factory):
    """A 16-frame, 160x120 synthetic room (7-Scenes layout, exact normals in .normal.npy)."""
    path = tmp_path_factory.mktemp("mining") / "room"
    write_synthetic_sequence(path, SynthConfig(frames=16, width=160, height=120), progress=False)
    return path


@pytest.fixture(scope="session")
def mined(room, tmp_path_factory):
    out = tmp_path_factory.mktemp("mined") / "room"
    m, reused = mine_dataset(room, out, MiningConfig(), progress=False)
    assert not reused
    return m, out


def exact_world_normals(room, name, T_world_cam):
    n = np.load(room / f"{name}.normal.npy").astype(np.float64)  # camera frame (scene.json)
    return n @ T_world_cam[:3, :3].T


def world_points(frame):
    v, u = np.meshgrid(np.arange(frame.height), np.arange(frame.width), indexing="ij")
    K, d = frame.K, frame.depth.astype(np.float64)
    p = np.stack([(u - K[0, 2]) / K[0, 0] * d, (v - K[1, 2]) / K[1, 1] * d, d], -1)
    return p @ frame.T_world_cam[:3, :3].T + frame.T_world_cam[:3, 3]


def test_counts_and_adaptive_t_f(mined):
    m, _ = mined
    c = m.meta["counts"]
    assert m.n_nerfels >= 6 and m.n_crops >= 4 * m.n_nerfels
    # t_f is chosen so that about 0.2 of the 3D keypoints pass (before spacing and cap)
    assert 0.1 <= c["candidates"] / c["keypoints_3d"] <= 0.3
    assert np.all(m.n_frames > m.meta["t_f"])
    assert np.all(m.view_angle_deg >= 10)
    assert c["nerfels"] == m.n_nerfels and c["crops"] == m.n_crops
    order = np.lexsort((m.frame_index, m.nerfel_index))
    np.testing.assert_array_equal(order, np.arange(m.n_crops))  # rows sorted by Nerfel, then frame
    for n in range(m.n_nerfels):  # every crop of a Nerfel comes from a different frame
        assert len(set(m.frame_index[m.crops_of(n)])) == len(m.crops_of(n)) >= 2
    kp = m.keypoint_xyz
    d = np.linalg.norm(kp[:, None] - kp[None], axis=-1) + np.eye(len(kp))
    assert d.min() >= 0.15  # min_spacing


def test_canonical_z_matches_exact_normals_on_planar_nerfels(room, mined):
    m, _ = mined
    seq = open_sequence(room)
    checked = 0
    for n in range(m.n_nerfels):
        normals = []
        for r in m.crops_of(n):
            frame = seq[int(m.frame_index[r])]
            near = (frame.depth > 0) & (np.linalg.norm(world_points(frame) - m.keypoint_xyz[n], axis=-1) <= m.radius)
            normals.append(exact_world_normals(room, frame.name, frame.T_world_cam)[near])
        normals = np.concatenate(normals)
        mean = normals.mean(0) / np.linalg.norm(normals.mean(0))
        spread = np.degrees(np.arccos(np.clip(normals @ mean, -1, 1))).max()
        z = m.T_world_nerfel[n, :3, 2]
        # z points toward the cameras
        to_cams = m.T_world_cam[m.crops_of(n), :3, 3] - m.keypoint_xyz[n]
        assert np.all(to_cams @ z > 0)
        if spread < 3.0:  # a planar region (wall, floor, picture)
            assert np.degrees(np.arccos(np.clip(z @ mean, -1, 1))) < 2.0
            checked += 1
    assert checked >= 3


def test_crop_poses_reproject_exactly(room, mined):
    m, _ = mined
    seq = open_sequence(room)
    S = m.crop_size
    np.testing.assert_allclose(m.T_world_cam, seq.poses[m.frame_index], atol=1e-9)
    fx, fy, cx, cy = m.K_crop.T
    T_cam_nerfel = invert_pose(m.T_nerfel_cam)  # rigid inverse, as everywhere (se3_inverse)
    # the Nerfel's origin projects to the crop centre
    o = T_cam_nerfel[:, :3, 3]
    np.testing.assert_allclose(np.stack([fx * o[:, 0] / o[:, 2] + cx, fy * o[:, 1] / o[:, 2] + cy], 1),
                               np.full((m.n_crops, 2), (S - 1) / 2), atol=1e-6)
    # the 3D keypoint, projected with K_crop and inv(T_nerfel_cam), lands where its frame
    # projection lands after the crop's scale + shift ...
    kp = np.einsum("mij,mj->mi", T_cam_nerfel[:, :3, :3], m.keypoint_nerfel[m.nerfel_index]) + T_cam_nerfel[:, :3, 3]
    got = np.stack([fx * kp[:, 0] / kp[:, 2] + cx, fy * kp[:, 1] / kp[:, 2] + cy], 1)
    K = seq.K
    kc = np.einsum("mji,mj->mi", m.T_world_cam[:, :3, :3], m.keypoint_xyz[m.nerfel_index] - m.T_world_cam[:, :3, 3])
    uv = np.stack([K[0, 0] * kc[:, 0] / kc[:, 2] + K[0, 2], K[1, 1] * kc[:, 1] / kc[:, 2] + K[1, 2]], 1)
    want = np.stack([fx / K[0, 0] * (uv[:, 0] - K[0, 2]) + cx, fy / K[1, 1] * (uv[:, 1] - K[1, 2]) + cy], 1)
    np.testing.assert_allclose(got, want, atol=1e-6)
    # ... which is the detection, mapped into the crop, to within the association tolerance
    det = np.stack([fx / K[0, 0] * (m.keypoint_xy[:, 0] - K[0, 2]) + cx, fy / K[1, 1] * (m.keypoint_xy[:, 1] - K[1, 2]) + cy], 1)
    assert np.all(np.linalg.norm(got - det, axis=1) <= 2.0 * fx / K[0, 0] + 1e-9)
    assert np.all(np.linalg.norm(o, axis=1) > m.radius)


def test_crop_rgb_and_depth_match_the_frame_along_the_same_rays(room, mined):
    m, _ = mined
    seq = open_sequence(room)
    S, K = m.crop_size, seq.K
    g_v, g_u = np.meshgrid(np.arange(S), np.arange(S), indexing="ij")
    for r in np.linspace(0, m.n_crops - 1, 12).astype(int):
        frame = seq[int(m.frame_index[r])]
        fx, fy, cx, cy = m.K_crop[r]
        # the frame pixel on the ray of each crop pixel (same camera centre and rotation)
        u = K[0, 0] * (g_u - cx) / fx + K[0, 2]
        v = K[1, 1] * (g_v - cy) / fy + K[1, 2]
        L = min(max(int(np.floor(np.log2(K[0, 0] / fx))), 0), 4)  # upsampling crops use level 0
        img = torch.from_numpy(frame.rgb.astype(np.float64)).permute(2, 0, 1)[None]
        lvl = F.avg_pool2d(img, 2**L) if L > 0 else img
        h, w = lvl.shape[-2:]
        ul, vl = (u + 0.5) / 2**L - 0.5, (v + 0.5) / 2**L - 0.5
        grid = torch.from_numpy(np.stack([(ul + 0.5) / w * 2 - 1, (vl + 0.5) / h * 2 - 1], -1))[None]
        ref = F.grid_sample(lvl, grid, padding_mode="border", align_corners=False)[0].permute(1, 2, 0).numpy()
        inside = (u >= -0.5) & (u <= frame.width - 0.5) & (v >= -0.5) & (v <= frame.height - 0.5)
        ref = np.clip(np.round(ref), 0, 255) * inside[..., None]
        assert np.abs(m.rgb[r].astype(float) - ref).max() <= 1
        iu, iv = np.floor(u + 0.5).astype(int), np.floor(v + 0.5).astype(int)
        ok = (iu >= 0) & (iu < frame.width) & (iv >= 0) & (iv < frame.height)
        np.testing.assert_array_equal(m.depth[r][ok], frame.depth[iv[ok], iu[ok]])
        assert m.mask[r].sum() > 0.05 * S * S and not m.mask[r][~ok].any()


def test_split_observations_holds_out_the_widest_baseline():
    rng = np.random.default_rng(0)
    cluster = rng.normal([0, 0, 1], 0.05, (9, 3))
    far = np.array([[0.7, 0.0, 0.7]])
    dirs = np.concatenate([cluster[:4], far, cluster[4:]])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    val = split_observations(dirs, 0.2, 1, 3, rng)
    assert val.sum() == 2 and val[4]  # the isolated direction, plus a random one
    assert split_observations(dirs, 0.5, 3, 3, rng).sum() == 5
    assert split_observations(dirs, 0.9, 1, 3, rng).sum() == 7  # never fewer than min_train left
    assert not split_observations(dirs[:3], 0.2, 1, 3, rng).any()


def test_split_cone_holds_out_a_cap_of_directions_round_the_extreme_one():
    # an arc of viewing directions 0..55 deg in the x-z plane, 5 deg apart (12 views)
    a = np.radians(np.arange(0, 56, 5.0))
    dirs = np.stack([np.sin(a), np.zeros_like(a), np.cos(a)], 1)
    val = split_cone(dirs, 0.5, 20.0, 3)
    # the mean is at 27.5 deg, farthest from the 0 deg view: the axis
    np.testing.assert_array_equal(np.flatnonzero(val), [0, 1, 2, 3, 4])  # 0..20 deg
    # its nearest training view is 25 deg away: a baseline wider than the cone
    cos = dirs[val] @ dirs[~val].T
    assert np.degrees(np.arccos(cos.max(1)))[0] == pytest.approx(25.0)
    # the count cap binds: the 3 views nearest the axis
    np.testing.assert_array_equal(np.flatnonzero(split_cone(dirs, 0.25, 20.0, 3)), [0, 1, 2])
    assert split_cone(dirs, 0.9, 180.0, 3).sum() == 9  # never fewer than min_train left
    assert not split_cone(dirs[:3], 0.5, 20.0, 3).any()
    assert split_cone(dirs, 0.5, 0.0, 3).sum() == 1  # a zero cone: the axis alone


def test_mined_split_holds_out_each_nerfels_widest_observation_and_its_cone(mined):
    m, _ = mined
    cfg = MiningConfig()
    assert cfg.val_split == "cone"
    n_checked = 0
    for n in range(m.n_nerfels):
        rows = m.crops_of(n)
        d = m.T_nerfel_cam[rows, :3, 3]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        val = m.is_val[rows]
        n_max = min(round(cfg.val_fraction * len(rows)), len(rows) - cfg.min_train)
        if n_max < 1:
            assert not val.any()
            continue
        mean = d.mean(0) / np.linalg.norm(d.mean(0))
        axis = int(np.argmin(d @ mean))
        ang = np.degrees(np.arccos(np.clip(d @ d[axis], -1, 1)))
        assert val[axis]  # the most extreme viewing direction is held out
        assert 1 <= val.sum() <= n_max and ang[val].max() <= cfg.val_cone_deg + 1e-9
        assert ang[val].max() <= ang[~val].min()  # a cap: every training view lies outside
        # the axis's baseline to training exceeds the cone unless the count cap cut the cone short
        base = np.degrees(np.arccos(np.clip((d[axis] @ d[~val].T).max(), -1, 1)))
        if val.sum() < n_max:
            assert base > cfg.val_cone_deg
        n_checked += 1
    assert n_checked >= 3


def test_views(mined):
    m, _ = mined
    tr, va = m.train(), m.val()
    assert tr.n_crops + va.n_crops == m.n_crops and not tr.is_val.any() and va.is_val.all()
    assert tr.n_nerfels == m.n_nerfels
    i = m.crops_of(0, "val")
    np.testing.assert_array_equal(np.sort(np.concatenate([m.crops_of(0, "train"), i])), m.crops_of(0))
    cam = m.camera(0)
    assert (cam.fx, cam.cx, cam.width) == (m.K_crop[0, 0], m.K_crop[0, 2], m.crop_size)
    assert m.frame_name(0) in m.frame_names
    with pytest.raises(ValueError, match="split"):
        m.crops_of(0, "test")
    assert "Nerfels" in m.summary()


def test_save_load_round_trip(mined, tmp_path):
    m, _ = mined
    npz, js = m.save(tmp_path / "copy")
    assert (npz.name, js.name) == ("copy.npz", "copy.json")
    back = MinedSet.load(tmp_path / "copy.npz")
    for f in dataclasses.fields(MinedSet):
        a, b = getattr(m, f.name), getattr(back, f.name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape
            np.testing.assert_array_equal(a, b)
    assert back.frame_names == m.frame_names and back.radius == m.radius
    assert back.meta["config_hash"] == m.meta["config_hash"] and back.meta["t_f"] == m.meta["t_f"]
    assert not list(tmp_path.glob(".*tmp*"))  # temporary files are gone
    assert mined_paths(tmp_path / "copy.json") == (npz, js)


def test_load_errors(mined, tmp_path):
    with pytest.raises(DatasetError, match="missing"):
        MinedSet.load(tmp_path / "nothing")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="bad.npz"):
        MinedSet.load(tmp_path / "bad")
    np.savez(tmp_path / "partial.npz", rgb=np.zeros((1, 2, 2, 3), np.uint8))
    with pytest.raises(DatasetError, match="T_world_nerfel"):
        MinedSet.load(tmp_path / "partial")


def test_cache_reuses_and_changed_config_recomputes(room, mined):
    m, out = mined
    npz, js = mined_paths(out)
    before = npz.stat().st_mtime_ns
    again, reused = mine_dataset(room, out, MiningConfig(), progress=False)
    assert reused and npz.stat().st_mtime_ns == before
    np.testing.assert_array_equal(again.rgb, m.rgb)
    time.sleep(0.01)
    other, reused = mine_dataset(room, out, MiningConfig(crop_size=20), progress=False)
    assert not reused and other.crop_size == 20 and npz.stat().st_mtime_ns != before
    assert json.loads(js.read_text())["config_hash"] != m.meta["config_hash"]
    # back to the first config: recomputed, and the same result as the first time
    third, reused = mine_dataset(room, out, MiningConfig(), progress=False)
    assert not reused
    np.testing.assert_array_equal(third.rgb, m.rgb)
    np.testing.assert_array_equal(third.is_val, m.is_val)


def test_config_validation():
    with pytest.raises(ConfigError, match="crop_size"):
        MiningConfig(crop_size=1)
    with pytest.raises(ConfigError, match="exactly one"):
        MiningConfig(t_f=3)
    with pytest.raises(ConfigError, match="val_fraction"):
        MiningConfig(val_fraction=1.0)
    with pytest.raises(ConfigError, match="val_split"):
        MiningConfig(val_split="random")
    with pytest.raises(ConfigError, match="val_cone_deg"):
        MiningConfig(val_cone_deg=-1.0)
    with pytest.raises(ConfigError, match="no field"):
        MiningConfig.from_dict({"crop": 3})
    c = MiningConfig.preset("paper")
    assert (c.radius, c.target_fraction, c.crop_size, c.max_nerfels) == (0.3, 0.2, 80, None)
    assert MiningConfig.preset("cpu") == MiningConfig()
    with pytest.raises(ConfigError, match="unknown mining preset 'x'; expected one of cpu, paper"):
        MiningConfig.preset("x")
    assert MiningConfig.from_dict(MiningConfig().to_dict()) == MiningConfig()
    # to_dict is a copy: changing it leaves the frozen config (and its cache key) alone
    opts = MiningConfig(feature_options={"max_keypoints": 100})
    opts.to_dict()["feature_options"]["max_keypoints"] = 5
    assert opts.feature_options == {"max_keypoints": 100}


def test_cli_mine(room, tmp_path, capsys):
    out = tmp_path / "cli"
    args = ["mine", str(room), "--out", str(out), "--max-frames", "10", "--crop-size", "16", "--quiet"]
    assert main(args) == 0
    line = capsys.readouterr().out
    assert line.startswith("mined ") and "crops of 16x16" in line
    m = MinedSet.load(out)
    assert m.crop_size == 16 and len(m.meta["frames_used"]) == 10
    assert main(args) == 0 and capsys.readouterr().out.startswith("reused ")
    assert main(["mine", str(room), "--out", str(out), "--crop-size", "1", "--quiet"]) == 1
    assert "crop_size" in capsys.readouterr().err
    assert main(["mine", str(room / "missing"), "--out", str(out), "--quiet"]) == 1


def test_mine_real_hololens(shared_data, tmp_path):
    config = MiningConfig(max_nerfels=24, max_crops_per_nerfel=6, min_view_angle_deg=3)  # 6 frames span little
    m, _ = mine_dataset(shared_data / "hololens-000", tmp_path / "holo", config, max_frames=6, progress=False)
    assert m.n_nerfels >= 5 and m.n_crops >= 2 * m.n_nerfels
    assert m.meta["counts"]["frames"] == 6
    # poses of the crops are the sequence's, and the origin projects to each crop's centre
    seq = open_sequence(shared_data / "hololens-000", max_frames=6)
    np.testing.assert_allclose(m.T_world_cam, seq.poses[m.frame_index], atol=1e-9)
    # (rigid inverse: HoloLens rotations are orthonormal only to ~1e-5)
    o = invert_pose(m.T_nerfel_cam)[:, :3, 3]
    u = m.K_crop[:, 0] * o[:, 0] / o[:, 2] + m.K_crop[:, 2]
    np.testing.assert_allclose(u, (m.crop_size - 1) / 2, atol=1e-6)
    assert m.mask.mean() > 0.1
