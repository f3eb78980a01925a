"""``nerfels.data.degrade``: each planted cause is the identity at zero magnitude, plants
what it says at a non-zero one, and never touches the truth (the pose files)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from nerfels.data import degrade as D
from nerfels.data.synth import SynthConfig, build_room, render_frame, room_trajectory, write_synthetic_sequence
from nerfels.errors import ConfigError, DatasetError

W, H = 64, 48


@pytest.fixture(scope="module")
def config() -> SynthConfig:
    return SynthConfig(seed=3, frames=6, width=W, height=H)


@pytest.fixture(scope="module")
def clean(tmp_path_factory, config) -> Path:
    return write_synthetic_sequence(tmp_path_factory.mktemp("clean") / "room", config, progress=False, workers=1)


@pytest.fixture(scope="module")
def room(config):
    scene = build_room(config)
    poses, _ = room_trajectory(scene, config)
    return scene, poses


def _rgb(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def _depth(path: Path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


def test_all_off_is_an_identical_copy(clean, tmp_path, config):
    out = D.write_degraded_sequence(clean, tmp_path / "copy", D.DegradeConfig(seed=5), progress=False)
    for i in range(config.frames):
        s = f"frame-{i:06d}"
        assert np.array_equal(_rgb(out / f"{s}.color.png"), _rgb(clean / f"{s}.color.png"))
        assert np.array_equal(_depth(out / f"{s}.depth.png"), _depth(clean / f"{s}.depth.png"))
        assert np.array_equal(np.load(out / f"{s}.normal.npy"), np.load(clean / f"{s}.normal.npy"))
    record = json.loads((out / D.DEGRADE_FILE).read_text())
    assert record["causes"] == [] and record["frames"] == {}


def test_truth_is_untouched_with_every_cause_on(clean, tmp_path, config):
    cfg = D.parse_degrade_options(["blur_samples=2"], ["all"])
    out = D.write_degraded_sequence(clean, tmp_path / "all", cfg, progress=False)
    names = [f"frame-{i:06d}.pose.txt" for i in range(config.frames)] + ["camera-intrinsics.txt", "scene.json"]
    for name in names:
        assert (out / name).read_bytes() == (clean / name).read_bytes(), name
    changed = sum(not np.array_equal(_rgb(out / f"frame-{i:06d}.color.png"), _rgb(clean / f"frame-{i:06d}.color.png"))
                  for i in range(config.frames))
    assert changed == config.frames
    record = json.loads((out / D.DEGRADE_FILE).read_text())
    assert len(record["causes"]) == 7 and record["config"]["rs_tau"] == 0.10


def test_exposure_is_recovered_by_least_squares(clean, tmp_path, config):
    cfg = D.DegradeConfig(seed=1, gain_sigma=0.1, wb_sigma=0.05, bias_sigma=0.03)
    out = D.write_degraded_sequence(clean, tmp_path / "exp", cfg, progress=False)
    frames = json.loads((out / D.DEGRADE_FILE).read_text())["frames"]
    for i in range(config.frames):
        s = f"frame-{i:06d}"
        a = _rgb(clean / f"{s}.color.png").reshape(-1, 3) / 255.0
        b = _rgb(out / f"{s}.color.png").reshape(-1, 3) / 255.0
        gains, bias = D.exposure_draws(cfg, i)
        assert np.allclose(frames[s]["gains"], gains) and frames[s]["bias"] == pytest.approx(bias)
        for c in range(3):
            keep = (b[:, c] > 0.5 / 255) & (b[:, c] < 254.5 / 255)  # not clipped
            A = np.stack([a[keep, c], np.ones(keep.sum())], 1)
            g, o = np.linalg.lstsq(A, b[keep, c], rcond=None)[0]
            assert abs(g - gains[c]) < 3e-3 and abs(o - bias) < 1.5e-3, (i, c, g, gains[c], o, bias)
    assert np.std([np.log(frames[k]["gains"]).mean() for k in frames]) > 0.02  # frames really differ


def test_depth_shift_moves_a_step_by_exactly_dx_dy():
    d = np.full((40, 50), 3.0)
    d[10:25, 12:30] = 1.0  # a box in front of a wall
    for dx, dy in [(3, -2), (0, 4), (-5, 0)]:
        s = D.shift_depth(d, dx, dy)
        v, u = np.nonzero(s == 1.0)
        assert (v.min(), v.max(), u.min(), u.max()) == (10 + dy, 24 + dy, 12 + dx, 29 + dx)
        inside = np.zeros_like(d, bool)
        inside[max(dy, 0):40 + min(dy, 0), max(dx, 0):50 + min(dx, 0)] = True
        assert np.all(s[~inside] == 0) and np.all(s[inside] > 0)
    # a fractional shift: bilinear on a smooth ramp (exact for a linear one), nearest at the step
    ramp = 2.0 + 0.01 * np.arange(50)[None, :] + 0.02 * np.arange(40)[:, None]
    s = D.shift_depth(ramp, 0.5, 0.25)
    assert np.abs(s[1:, 1:] - (ramp[1:, 1:] - 0.005 - 0.005)).max() < 1e-12
    s = D.shift_depth(d, 0.5, 0.0)
    assert set(np.unique(s[:, 1:])) <= {1.0, 3.0}  # no mixed depth across the step


def test_depth_noise_std_matches_its_model_on_a_flat_wall():
    for z, (a, b) in [(1.0, (0.002, 0.0)), (3.0, (0.0014, 0.00022)), (4.0, (0.0, 0.001))]:
        cfg = D.DegradeConfig(seed=2, depth_noise_a=a, depth_noise_b=b)
        wall = np.full((200, 200), z)
        d = D.degrade_depth(wall, cfg, 0)
        sigma = a + b * z**2
        assert np.std(d - z) == pytest.approx(sigma, rel=0.03)
        assert abs(np.mean(d - z)) < 4 * sigma / 200
    q = D.degrade_depth(np.full((50, 50), 2.0), D.DegradeConfig(depth_noise_a=0.003, depth_quant_m=0.004), 1)
    assert np.abs(q / 0.004 - np.round(q / 0.004)).max() < 1e-9 and len(np.unique(q)) > 3


def test_depth_edges_act_only_near_steps():
    d = np.full((60, 60), 4.0)
    d[20:40, 20:40] = 1.5
    cfg = D.DegradeConfig(seed=4, edge_px=2, edge_hole_prob=0.4, edge_flying_prob=0.3)
    e = D.degrade_depth(d, cfg, 0)
    step = D.depth_steps(d, 0.05)
    near = cv2.dilate(step.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert np.array_equal(e[~near], d[~near])
    holes, moved = (e == 0) & near, (e != d) & (e > 0) & near
    assert holes.mean() / near.mean() == pytest.approx(0.4, abs=0.08)
    assert moved.mean() / near.mean() == pytest.approx(0.3, abs=0.08)
    assert e[moved].min() >= 1.5 and e[moved].max() <= 4.0
    assert np.array_equal(D.degrade_depth(d, D.DegradeConfig(edge_px=2), 0), d)  # probabilities 0


def test_pose_interpolation_is_the_geodesic():
    from scipy.spatial.transform import Rotation

    T0, T1 = np.eye(4), np.eye(4)
    T1[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.3]).as_matrix()
    T1[:3, 3] = [0.2, -0.1, 0.05]
    poses = np.stack([T0, T1])
    assert np.array_equal(D.pose_at(poses, 1.0), T1) and np.array_equal(D.pose_at(poses, 2.0), T0)  # closed
    Ta = D.pose_at(poses, 0.25)
    assert Rotation.from_matrix(Ta[:3, :3]).as_rotvec() == pytest.approx([0, 0, 0.075], abs=1e-12)
    assert np.abs(D.pose_at(poses, 0.5) @ D.pose_at(poses, 0.5) - T1).max() < 1e-12  # half then half
    Tt = np.eye(4)
    Tt[:3, 3] = [1.0, 2.0, 3.0]
    assert np.abs(D.pose_at(np.stack([T0, Tt]), 0.3)[:3, 3] - [0.3, 0.6, 0.9]).max() < 1e-12


def test_blur_with_zero_exposure_or_zero_motion_is_the_sharp_render(room, config):
    scene, poses = room
    rgb, _, _ = render_frame(scene, config.K, poses[2], W, H)
    c0 = D.render_colour(scene, config.K, poses, 2, W, H, blur_exposure=0.0)
    assert np.array_equal(np.round(c0 * 255).astype(np.uint8), rgb)
    still = np.stack([poses[2]] * config.frames)
    c1 = D.render_colour(scene, config.K, still, 2, W, H, blur_exposure=0.5, blur_samples=6)
    assert np.abs(c1 - c0).max() < 1e-12
    cb = D.render_colour(scene, config.K, poses, 2, W, H, blur_exposure=0.5, blur_samples=4)
    mean = np.mean([D.render_colour(scene, config.K, np.stack([D.pose_at(poses, 2 + s)] * 3), 0, W, H)
                    for s in (-0.1875, -0.0625, 0.0625, 0.1875)], axis=0)
    assert np.abs(cb - mean).max() < 1e-12 and np.abs(cb - c0).mean() > 1e-3


def test_render_causes_keep_the_sequences_supersampling(room, config):
    """A supersampled room's blur re-render filters each sub-frame as the room was: with no
    blur its colour is ``render_frame(..., supersample=2)``'s exactly, and blur averages
    the supersampled sub-frames."""
    scene, poses = room
    rgb2, _, _ = render_frame(scene, config.K, poses[2], W, H, supersample=2)
    c2 = D.render_colour(scene, config.K, poses, 2, W, H, supersample=2)
    assert np.array_equal(np.round(c2 * 255).astype(np.uint8), rgb2)
    assert np.abs(c2 - D.render_colour(scene, config.K, poses, 2, W, H)).mean() > 1e-3
    cb = D.render_colour(scene, config.K, poses, 2, W, H, blur_exposure=0.5, blur_samples=2, supersample=2)
    mean = np.mean([D.render_colour(scene, config.K, np.stack([D.pose_at(poses, 2 + s)] * 3), 0, W, H, supersample=2)
                    for s in (-0.125, 0.125)], axis=0)
    assert np.abs(cb - mean).max() < 1e-12


def test_rolling_shutter_with_zero_tau_is_the_global_render(room, config):
    scene, poses = room
    c0 = D.render_colour(scene, config.K, poses, 3, W, H)
    assert np.array_equal(D.render_colour(scene, config.K, poses, 3, W, H, rs_tau=0.0), c0)
    tau = 0.3
    rs = D.render_colour(scene, config.K, poses, 3, W, H, rs_tau=tau)
    assert np.abs(rs[H // 2] - c0[H // 2]).max() < 1e-12  # the centre row keeps the frame's pose
    top = D.render_colour(scene, config.K, np.stack([D.pose_at(poses, 3 - tau / 2)] * 2), 0, W, H)
    assert np.abs(rs[0] - top[0]).max() < 1e-12
    assert np.abs(rs - c0).mean() > 1e-3


def test_bad_input_is_one_line(clean, tmp_path):
    with pytest.raises(ConfigError, match="unknown key 'gian_sigma'"):
        D.parse_degrade_options(["gian_sigma=1"])
    with pytest.raises(ConfigError, match="depth_shift_px='1' is not two numbers"):
        D.parse_degrade_options(["depth_shift_px=1"])
    with pytest.raises(ConfigError, match="edge_flying_prob"):
        D.parse_degrade_options(["edge_hole_prob=0.8", "edge_flying_prob=0.5"])
    with pytest.raises(ConfigError, match="unknown preset"):
        D.parse_degrade_options([], ["blurr"])
    assert D.parse_degrade_options(["rs_tau=0.2"], ["rolling-shutter"]).rs_tau == 0.2  # --set overrides
    with pytest.raises(DatasetError, match="scene.json"):
        D.write_degraded_sequence(tmp_path, tmp_path / "x", D.DegradeConfig(), progress=False)
    once = D.write_degraded_sequence(clean, tmp_path / "once", D.DegradeConfig(gain_sigma=0.1), progress=False)
    with pytest.raises(DatasetError, match="itself a degraded copy"):
        D.write_degraded_sequence(once, tmp_path / "twice", D.DegradeConfig(), progress=False)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "keep.txt").write_text("mine")
    from nerfels.errors import OutputExistsError

    with pytest.raises(OutputExistsError, match=f"^out {tmp_path / 'busy'} exists and is not empty; pass overwrite"):
        D.write_degraded_sequence(clean, tmp_path / "busy", D.DegradeConfig(), progress=False)
    assert (tmp_path / "busy" / "keep.txt").read_text() == "mine"
    # session 20: an earlier degraded copy is kept too unless overwrite=True (before: replaced)
    kept = {p.name: p.read_bytes() for p in once.iterdir()}
    with pytest.raises(OutputExistsError, match=f"^out {once} exists and is not empty; pass overwrite=True"):
        D.write_degraded_sequence(clean, once, D.DegradeConfig(gain_sigma=0.2), progress=False)
    assert {p.name: p.read_bytes() for p in once.iterdir()} == kept
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no partial folder left
    D.write_degraded_sequence(clean, once, D.DegradeConfig(gain_sigma=0.2), overwrite=True, progress=False)
    assert json.loads((once / D.DEGRADE_FILE).read_text())["config"]["gain_sigma"] == 0.2
    D.write_degraded_sequence(clean, tmp_path / "busy", D.DegradeConfig(), overwrite=True, progress=False)
    assert not (tmp_path / "busy" / "keep.txt").exists()


def test_cli_writes_and_rejects(clean, tmp_path, capsys):
    from nerfels.cli import main

    assert main(["degrade", str(clean), str(tmp_path / "reg"), "--set", "depth_shift_px=2,1", "--quiet"]) == 0
    a = _depth(clean / "frame-000001.depth.png")
    b = _depth(tmp_path / "reg" / "frame-000001.depth.png")
    assert np.array_equal(b[1:, 2:], a[:-1, :-2])
    assert main(["degrade", str(clean), str(tmp_path / "bad"), "--set", "rs_tau=fast"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["nerfels degrade: error: degrade: rs_tau='fast' is not a number"]


def test_the_help_lists_every_preset_as_defined_and_the_edges_as_assumed():
    """``nerfels degrade --help``'s preset lines hold each preset's keys and values exactly
    (``PRESETS``), and the depth-edge preset is said to be assumed (HoloLens' holes are no
    more frequent near depth steps than elsewhere, docs/results.md §3.41)."""
    import re

    from nerfels.cli.degrade import EPILOG
    from nerfels.data.degrade import PRESETS

    block = EPILOG.split("Presets")[1].split("\n\n")[0]
    lines = {m.group(1): m.group(0) for m in re.finditer(r"^  ([a-z-]+) +(.*(?:\n {10,}.*)*)", block, re.M)}
    assert set(lines) == set(PRESETS)
    for name, preset in PRESETS.items():
        if name == "all":
            continue
        given = {k: tuple(float(x) for x in v.split(",")) for k, v in re.findall(r"(\w+)=(\d[\d.,]*\d|\d)", lines[name])}
        want = {k: tuple(float(x) for x in (v if isinstance(v, tuple) else (v,))) for k, v in preset.items()}
        assert {k: given[k] for k in want} == want, name
    assert "assumed, not measured" in lines["depth-edges"] and "26%" in lines["depth-edges"]


@pytest.mark.parametrize("axis", [0, 1])
def test_depth_shift_moves_a_step_the_same_at_an_exact_half_pixel_whatever_its_parity(axis):
    """At a shift of exactly 0.5 px a depth step takes its nearest sample: a step at an even and
    at an odd column (row) moves the same way (halves-to-even rounding moved only one of them)."""
    starts = []
    for c in (12, 13):
        d = np.full((30, 40), 3.0)
        if axis == 1:
            d[:, c:] = 1.0
        else:
            d[c:, :] = 1.0
        s = D.shift_depth(d, 0.5 if axis == 1 else 0.0, 0.5 if axis == 0 else 0.0)
        line = s[5, 1:] if axis == 1 else s[1:, 5]
        first = 1 + int(np.argmax(line == 1.0))
        assert set(np.unique(line)) <= {1.0, 3.0}  # no mixed depth across the step
        starts.append(first - c)
    assert starts[0] == starts[1], starts
