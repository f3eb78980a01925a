"""Tests for nerfels.data.synth: exact geometry, colours, normals, files, determinism."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from nerfels.data import synth
from nerfels.data.synth import (
    Scene,
    SynthConfig,
    build_room,
    camera_rays,
    cast_rays,
    cast_rays_brute_force,
    look_at,
    pixel_grid,
    render_frame,
    room_trajectory,
    write_synthetic_sequence,
)
from nerfels.data.synth_room import PHOTO_ASPECT, load_texture
from nerfels.errors import ConfigError, DatasetError
from nerfels.geometry.numpy_ops import relative_pose, rotation_angle_deg

W, H = 160, 120


@pytest.fixture(scope="module")
def config() -> SynthConfig:
    return SynthConfig(seed=3, frames=12, width=W, height=H)


@pytest.fixture(scope="module")
def room(config) -> Scene:
    return build_room(config)


@pytest.fixture(scope="module")
def poses(room, config) -> np.ndarray:
    return room_trajectory(room, config)[0]


@pytest.fixture(scope="module")
def written(tmp_path_factory, config) -> Path:
    return write_synthetic_sequence(tmp_path_factory.mktemp("synth") / "seq", config, progress=False)


def _backproject(K, T_world_cam, depth):  # depth [H, W] -> world points [H * W, 3]
    uv = pixel_grid(depth.shape[1], depth.shape[0])
    _, dirs = camera_rays(K, T_world_cam, uv)
    return T_world_cam[:3, 3] + dirs * depth.reshape(-1, 1).astype(np.float64)


def _project(K, T_world_cam, points):  # world [N, 3] -> (uv [N, 2], z [N])
    p = (points - T_world_cam[:3, 3]) @ T_world_cam[:3, :3]
    q = p @ K.T
    return q[:, :2] / q[:, 2:], p[:, 2]


def _plane_scene(ambient: float = 1.0) -> tuple[Scene, np.ndarray]:
    """A 20 m floor quad at z = 0 with a random 64x64 texture, 1 texel per cm, texel (0, 0) at the origin."""
    tex = np.random.default_rng(7).integers(0, 256, (1, 64, 64, 3), dtype=np.uint8)
    c = np.array([[-10, -10, 0], [10, -10, 0], [10, 10, 0], [-10, 10, 0]], float)
    tris = c[[[0, 1, 2], [0, 2, 3]]]
    uv = tris[..., :2] * 100.0  # texel = world cm
    scene = Scene(
        triangles=tris, face_texture=np.zeros(2, np.int32), face_uv=uv,
        face_color=np.zeros((2, 3, 3), np.float32), face_tint=np.ones((2, 3), np.float32),
        textures=tex, texture_names=("random",), light_position=np.array([0.0, 0.0, 5.0]), ambient=ambient,
    )
    return scene, tex[0]


def test_depth_is_z_and_pixel_centres_are_integers():
    """Looking straight down from 1.5 m at a textured floor: every depth is exactly 1.5
    (z-depth, not ray length); normals face the camera; and the colour at pixel (u, v) is
    the texture sampled at the world point of the ray K^-1 [u, v, 1] (a half-pixel
    error would move it by 0.4 texels of a random texture and fail)."""
    scene, tex = _plane_scene()
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    T = look_at(np.array([0.013, -0.021, 1.5]), np.array([0.013, -0.021, 0.0]), np.array([0.0, 1.0, 0.0]))
    rgb, depth, normals = render_frame(scene, K, T, 64, 48)
    np.testing.assert_allclose(depth, 1.5, atol=1e-6)
    np.testing.assert_allclose(normals.reshape(-1, 3), np.tile([0.0, 0.0, -1.0], (64 * 48, 1)), atol=1e-6)
    X = _backproject(K, T, depth)
    np.testing.assert_allclose(X[:, 2], 0.0, atol=1e-6)
    # Slow, obvious bilinear lookup of the texture at each pixel's world point.
    xy = X[:, :2] * 100.0
    x0, y0 = np.floor(xy[:, 0]).astype(int), np.floor(xy[:, 1]).astype(int)
    fx, fy = (xy[:, 0] - x0)[:, None], (xy[:, 1] - y0)[:, None]
    t = tex.astype(np.float64)
    at = lambda y, x: t[y % 64, x % 64]  # noqa: E731
    want = (at(y0, x0) * (1 - fx) + at(y0, x0 + 1) * fx) * (1 - fy) + (at(y0 + 1, x0) * (1 - fx) + at(y0 + 1, x0 + 1) * fx) * fy
    assert np.abs(rgb.reshape(-1, 3).astype(np.float64) - want).max() <= 0.5 + 1e-3


def test_fast_render_path_matches_cast_rays(room, poses, config):
    """render_frame's per-face folded path equals the straightforward cast_rays."""
    T = poses[4]
    rgb, depth, normals = render_frame(room, config.K, T, W, H)
    o, d = camera_rays(config.K, T, pixel_grid(W, H))
    hits = cast_rays(room, o, d)
    assert (hits.face >= 0).all(), "a closed room has no background"
    np.testing.assert_allclose(depth.ravel(), hits.t, rtol=1e-6)
    np.testing.assert_array_equal(rgb.reshape(-1, 3), np.round(hits.colors * 255).astype(np.uint8))
    np.testing.assert_allclose(normals.reshape(-1, 3), hits.normals @ T[:3, :3], atol=1e-6)


def test_cast_rays_matches_brute_force(room, poses, config):
    """Embree + float64 re-intersection against every-ray-every-triangle Moller-Trumbore."""
    rng = np.random.default_rng(0)
    uv = rng.uniform([-0.5, -0.5], [W - 0.5, H - 0.5], (200, 2))
    for T in poses[[0, 7]]:
        o, d = camera_rays(config.K, T, uv)
        fast, slow = cast_rays(room, o, d), cast_rays_brute_force(room, o, d)
        np.testing.assert_array_equal(fast.face >= 0, slow.face >= 0)
        np.testing.assert_allclose(fast.t, slow.t, atol=1e-9)
        np.testing.assert_allclose(fast.points, slow.points, atol=1e-9)
        # Faces may differ only where a ray hits an edge shared by coplanar triangles.
        np.testing.assert_allclose(fast.colors, slow.colors, atol=1e-9)
        np.testing.assert_allclose(np.abs((fast.normals * slow.normals).sum(1)), 1.0, atol=1e-9)


@pytest.mark.parametrize("a, b", [(0, 3), (2, 9), (5, 6)])
def test_two_views_agree_exactly(room, poses, config, a, b):
    """Back-project frame a's (float) depth, project into frame b at the exact sub-pixel
    location and re-cast b's ray there: the surface b sees is the same point (1e-6 m) with
    the same colour wherever it is not hidden by something nearer, and b never sees
    *behind* a point that a saw (that would be a hole or an inconsistent depth)."""
    K = config.K
    rgb_a, depth_a, _ = render_frame(room, K, poses[a], W, H)
    X = _backproject(K, poses[a], depth_a)
    uv, z_pred = _project(K, poses[b], X)
    inside = (z_pred > 0) & (uv[:, 0] > -0.5) & (uv[:, 0] < W - 0.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < H - 0.5)
    o, d = camera_rays(K, poses[b], uv[inside])
    hits = cast_rays(room, o, d)
    dz = hits.t - z_pred[inside]
    assert (dz < 1e-6).all(), f"b sees up to {dz.max():.3g} m behind a's surface"
    covisible = np.abs(dz) < 1e-6
    assert covisible.sum() > 0.2 * H * W, f"only {covisible.sum()} co-visible pixels"
    np.testing.assert_allclose(hits.points[covisible], X[inside][covisible], atol=1e-6)
    # Colours are functions of the surface point: equal up to uint8 rounding.
    col_b = np.round(hits.colors[covisible] * 255)
    col_a = rgb_a.reshape(-1, 3)[inside][covisible].astype(np.float64)
    assert np.abs(col_b - col_a).max() <= 1.0


def test_written_files_agree_within_a_millimetre(written, room, config):
    """The files alone are consistent to 1 mm: depth PNGs hold z rounded to the millimetre
    (so a PNG pixel is within 0.5 mm of the exact z at its centre); back-projecting frame
    a's PNG depth and projecting into b predicts b's exact depth at that sub-pixel spot
    within 1 mm (0.5 mm rounding of a, stretched by at most 2x from a's ray to b's z).
    Read through the 7-Scenes reader, as every tool will read it."""
    from nerfels.data import open_sequence

    seq = open_sequence(written)
    assert seq.format == "7scenes" and len(seq) == config.frames and (seq.width, seq.height) == (W, H)
    np.testing.assert_allclose(seq.K, config.K, atol=1e-8)
    a, b = seq[1], seq[4]
    for f in (a, b):
        rgb, depth, _ = render_frame(room, config.K, f.T_world_cam, W, H)
        np.testing.assert_array_equal(f.rgb, rgb)
        assert np.abs(f.depth - depth).max() <= 0.5e-3 + 1e-6
    X = _backproject(seq.K, a.T_world_cam, a.depth)
    uv, z_pred = _project(seq.K, b.T_world_cam, X)
    inside = (z_pred > 0) & (uv[:, 0] > -0.5) & (uv[:, 0] < W - 0.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < H - 0.5)
    o, d = camera_rays(seq.K, b.T_world_cam, uv[inside])
    z_true = cast_rays(room, o, d).t
    dz = z_true - z_pred[inside]
    covisible = np.abs(dz) < 0.01  # nearer surfaces (occluders) are centimetres or more in front
    assert covisible.sum() > 0.2 * H * W
    assert np.abs(dz[covisible]).max() <= 1e-3
    assert (dz < 1e-3).all()


def test_room_normals_are_the_walls_normals(room, poses, config, written):
    """Floor, ceiling and wall pixels (found from their world points) have the walls'
    inward normals; the float16 files hold the same normals."""
    L, D, Hr = room.description["room_size"]
    checked = 0
    for i in (0, 6):
        T = poses[i]
        _, depth, normals = render_frame(room, config.K, T, W, H)
        X = _backproject(config.K, T, depth)
        n_world = normals.reshape(-1, 3) @ T[:3, :3].T
        for mask, want in [
            (np.abs(X[:, 2]) < 1e-6, [0, 0, 1]), (np.abs(X[:, 2] - Hr) < 1e-6, [0, 0, -1]),
            (np.abs(X[:, 0]) < 1e-6, [1, 0, 0]), (np.abs(X[:, 0] - L) < 1e-6, [-1, 0, 0]),
            (np.abs(X[:, 1]) < 1e-6, [0, 1, 0]), (np.abs(X[:, 1] - D) < 1e-6, [0, -1, 0]),
        ]:
            np.testing.assert_allclose(n_world[mask], np.broadcast_to(want, n_world[mask].shape), atol=1e-6)
            checked += mask.sum()
        stored = np.load(written / f"frame-{i:06d}.normal.npy")
        assert stored.dtype == np.float16 and stored.shape == (H, W, 3)
        np.testing.assert_allclose(stored, normals, atol=1e-3)
    assert (np.abs(np.abs(X[:, 2])) < 1e-6).sum() > 100, "no floor in view"
    assert checked > 0.5 * 2 * H * W


def test_scene_json_and_layout(written, config):
    info = json.loads((written / "scene.json").read_text())
    assert info["generator"] == synth.GENERATOR and info["seed"] == config.seed
    assert info["frames"] == config.frames and [info["width"], info["height"]] == [W, H]
    np.testing.assert_allclose(info["K"], config.K)
    assert "camera" in info["files"]["normal"].lower()
    types = {o["type"] for o in info["scene"]["objects"]}
    assert {"room", "photo"} <= types and len(types) >= 4
    assert np.loadtxt(written / "camera-intrinsics.txt").shape == (3, 3)
    assert not list(written.parent.glob(".seq.*")), "temporary folders left behind"


def test_trajectory_gives_wide_baselines_at_the_default_length(room):
    """Frames 10 apart on the default 60-frame loop: 10-50 degrees, median 15-40, 0.3-1.5 m apart; smooth and closed."""
    cfg = SynthConfig(seed=3)
    poses, _ = room_trajectory(room, cfg)
    assert poses.shape == (60, 4, 4)
    j = (np.arange(60) + 10) % 60
    rot = rotation_angle_deg(relative_pose(poses, poses[j])[:, :3, :3])
    dist = np.linalg.norm(poses[:, :3, 3] - poses[j, :3, 3], axis=1)
    assert 15 <= np.median(rot) <= 40 and rot.max() < 55, rot
    assert 0.3 <= np.median(dist) <= 1.5, dist
    step = np.linalg.norm(np.diff(poses[np.r_[0:60, 0], :3, 3], axis=0), axis=1)
    assert step.max() < 1.6 * step.min() + 0.05, "steps along the loop should be even, including the closing one"


def test_same_seed_gives_identical_files(tmp_path):
    """Same seed -> byte-identical files, rendered by one worker thread or two."""
    cfg = SynthConfig(seed=11, frames=2, width=48, height=36)
    one = write_synthetic_sequence(tmp_path / "one", cfg, progress=False, workers=1)
    two = write_synthetic_sequence(tmp_path / "two", cfg, progress=False, workers=2)
    other = write_synthetic_sequence(tmp_path / "other", replace(cfg, seed=12), progress=False)
    files = sorted(p.name for p in one.iterdir())
    assert files == sorted(p.name for p in two.iterdir()) and len(files) == 2 * 4 + 2
    for name in files:
        assert (one / name).read_bytes() == (two / name).read_bytes(), name
    assert (one / "frame-000000.color.png").read_bytes() != (other / "frame-000000.color.png").read_bytes()


def test_mesh_orbit_renders_valid_depth(tmp_path):
    """A vertex-coloured icosphere: every hit lies on the sphere's facets (between the
    inscribed and circumscribed radius), the sphere is framed with background round it,
    and colours come from the vertex colours (pure green stays green)."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    sphere.apply_translation([1.0, 2.0, 0.3])
    sphere.visual.vertex_colors = np.tile([0, 200, 0, 255], (len(sphere.vertices), 1)).astype(np.uint8)
    path = tmp_path / "sphere.ply"
    sphere.export(path)
    cfg = SynthConfig(seed=0, frames=3, width=64, height=48)
    out = write_synthetic_sequence(tmp_path / "orbit", cfg, mesh=path, progress=False)
    info = json.loads((out / "scene.json").read_text())
    assert info["scene"]["kind"] == "mesh" and info["trajectory"]["type"] == "orbit"
    r_in = 0.5 * np.cos(np.radians(10))  # icosphere(3) facets are within ~5 degrees of the sphere
    for i in range(3):
        depth = cv2.imread(str(out / f"frame-{i:06d}.depth.png"), cv2.IMREAD_UNCHANGED)
        rgb = cv2.imread(str(out / f"frame-{i:06d}.color.png"))[:, :, ::-1]
        T = np.loadtxt(out / f"frame-{i:06d}.pose.txt")
        hit = depth > 0
        assert 0.1 < hit.mean() < 0.8 and hit[24, 32], "sphere centred and framed"
        assert not hit[0].any() and not hit[-1].any() and not hit[:, 0].any() and not hit[:, -1].any()
        X = _backproject(cfg.K, T, depth / 1000.0)[hit.ravel()]
        r = np.linalg.norm(X - [1.0, 2.0, 0.3], axis=1)
        assert r.min() > r_in - 2e-3 and r.max() < 0.5 + 2e-3
        assert (rgb[hit][:, [0, 2]] == 0).all() and (rgb[hit][:, 1] > 40).all()
        assert (rgb[~hit] == 0).all()


def test_textured_mesh_uses_its_texture(tmp_path):
    """An .obj quad with UVs and a PNG texture: the rendered centre shows the texel the UVs point to."""
    import trimesh
    from PIL import Image

    img = np.zeros((8, 8, 3), np.uint8)
    img[:4, :4] = [255, 0, 0]  # top-left quarter red (UV v near 1)
    img[4:, 4:] = [0, 0, 255]  # bottom-right blue
    quad = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]], process=False)
    quad.visual = trimesh.visual.TextureVisuals(uv=[[0, 0], [1, 0], [1, 1], [0, 1]], image=Image.fromarray(img))
    quad.export(tmp_path / "quad.obj")
    cfg = SynthConfig(ambient=1.0)
    scene = synth.load_mesh_scene(tmp_path / "quad.obj", cfg)
    assert len(scene.textures) == 1 and (scene.face_texture == 0).all()
    K = np.array([[50.0, 0, 15.5], [0, 50.0, 15.5], [0, 0, 1]])
    for point, colour in [((0.2, 0.8), [255, 0, 0]), ((0.8, 0.2), [0, 0, 255]), ((0.2, 0.2), [0, 0, 0])]:
        c = np.array([*point, 0.0])
        T = look_at(c + [0, 0, 2.0], c, np.array([0.0, 1.0, 0.0]))
        rgb, depth, _ = render_frame(scene, K, T, 32, 32)
        np.testing.assert_allclose(depth[14:18, 14:18], 2.0, atol=1e-6)
        np.testing.assert_array_equal(rgb[15, 15], colour)


def test_keeps_any_non_empty_folder_unless_overwrite_and_survives_interruption(tmp_path, monkeypatch):
    from nerfels.errors import OutputExistsError

    cfg = SynthConfig(seed=0, frames=2, width=32, height=24)
    foreign = tmp_path / "notes"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    with pytest.raises(OutputExistsError, match=f"^out {foreign} exists and is not empty; pass overwrite=True"):
        write_synthetic_sequence(foreign, cfg, progress=False)
    assert (foreign / "keep.txt").read_text() == "mine"

    out = write_synthetic_sequence(tmp_path / "seq", cfg, progress=False)
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    calls = []

    def failing_render(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real_render(*args, **kwargs)

    real_render = synth.render_frame
    monkeypatch.setattr(synth, "render_frame", failing_render)
    with pytest.raises(KeyboardInterrupt):
        write_synthetic_sequence(out, replace(cfg, seed=5), overwrite=True, progress=False)
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before, "the good scene was touched"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes", "seq"], "partial folder left behind"

    # Session 20: a previous synth output is kept too (one line naming the folder, nothing
    # rendered: no temporary folder), and replaced with overwrite=True, as a foreign folder is.
    with pytest.raises(OutputExistsError, match=f"^out {out} exists and is not empty; pass overwrite=True"):
        write_synthetic_sequence(out, replace(cfg, seed=5), progress=False)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes", "seq"]
    write_synthetic_sequence(out, replace(cfg, seed=5), overwrite=True, progress=False)
    assert json.loads((out / "scene.json").read_text())["seed"] == 5
    write_synthetic_sequence(foreign, cfg, overwrite=True, progress=False)
    assert not (foreign / "keep.txt").exists() and (foreign / "scene.json").exists()


def test_cli_writes_a_readable_sequence(tmp_path, capsys):
    from nerfels.cli import main
    from nerfels.data import open_sequence

    assert main(["synth", str(tmp_path / "s"), "--frames", "2", "--width", "40", "--height", "30", "--seed", "4"]) == 0
    assert "frames/s" in capsys.readouterr().out
    seq = open_sequence(tmp_path / "s")
    assert len(seq) == 2 and seq[1].rgb.shape == (30, 40, 3) and (seq[1].depth > 0).all()
    assert main(["synth", str(tmp_path / "t"), "--frames", "0"]) == 1
    assert "SynthConfig.frames" in capsys.readouterr().err


def test_config_validation_names_the_field():
    with pytest.raises(ConfigError, match="SynthConfig.width must be at least 8, got 4"):
        SynthConfig(width=4)
    with pytest.raises(ConfigError, match="mesh_up"):
        SynthConfig(mesh_up="w")


def test_missing_or_bad_mesh_file_is_a_dataset_error(tmp_path):
    with pytest.raises(DatasetError, match="missing"):
        synth.load_mesh_scene(tmp_path / "none.ply", SynthConfig())
    (tmp_path / "bad.ply").write_text("not a mesh")
    with pytest.raises(DatasetError, match="bad.ply"):
        synth.load_mesh_scene(tmp_path / "bad.ply", SynthConfig())


def test_photo_aspects_match_the_images():
    for name, aspect in PHOTO_ASPECT.items():
        img, found = load_texture(name)
        assert img.shape == (512, 512, 3) and abs(found - aspect) < 1e-9, name


# --------------------------------------------------------------------------- supersampling


def _down_view(scene_K=None):
    """Straight down from 1.5 m at the random-texture floor: 1.5 texels a pixel (f = 100), so
    a point-sampled pixel aliases the texture and its box mean differs from its centre."""
    K = np.array([[100.0, 0, 23.5], [0, 100.0, 17.5], [0, 0, 1]]) if scene_K is None else scene_K
    T = look_at(np.array([0.013, -0.021, 1.5]), np.array([0.013, -0.021, 0.0]), np.array([0.0, 1.0, 0.0]))
    return K, T


def test_subpixel_offsets_are_a_centred_regular_grid():
    np.testing.assert_array_equal(synth.subpixel_offsets(1), [[0.0, 0.0]])
    o = synth.subpixel_offsets(4)
    assert o.shape == (16, 2)
    np.testing.assert_allclose(np.unique(o[:, 0]), [-0.375, -0.125, 0.125, 0.375])
    np.testing.assert_allclose(o.mean(0), 0.0, atol=1e-15)  # centred on the integer pixel centre
    assert len({tuple(x) for x in o}) == 16 and (np.abs(o) < 0.5).all()
    with pytest.raises(ValueError, match="supersample"):
        synth.subpixel_offsets(0)


def test_supersample_one_is_the_centre_ray_bit_for_bit(room, poses, config):
    """N = 1 is today's render: the colour is round(255 c) of the centre rays' colours of
    ``_cast_from_point``, the same arrays as without the argument."""
    T = poses[2]
    plain = render_frame(room, config.K, T, W, H)
    one = render_frame(room, config.K, T, W, H, supersample=1)
    for a, b in zip(plain, one):
        np.testing.assert_array_equal(a, b)
    dirs = T[:3, :3] @ synth._camera_directions(config.K.tobytes(), W, H)
    colours = synth._cast_from_point(room, T[:3, 3].copy(), dirs)[3]
    np.testing.assert_array_equal(one[0].reshape(-1, 3), np.round(colours.T * 255.0).astype(np.uint8))


def test_supersampled_colour_is_the_mean_of_its_subpixel_rays():
    """On the textured floor, render_frame's N = 4 colour equals the mean of the colours that
    the slow reference (every ray against every triangle) gives at the 16 sub-pixel points
    ``(u + (k + 0.5) / 4 - 0.5, v + ...)``: a grid shifted or scaled by a quarter pixel
    would move each sample by 0.375 texels of a random texture and fail. Depth and normals
    stay the centre ray's, bit for bit."""
    scene, _ = _plane_scene()
    K, T = _down_view()
    rgb4, depth4, normals4 = render_frame(scene, K, T, 48, 36, supersample=4)
    rgb1, depth1, normals1 = render_frame(scene, K, T, 48, 36)
    np.testing.assert_array_equal(depth4, depth1)
    np.testing.assert_array_equal(normals4, normals1)
    rng = np.random.default_rng(1)
    pix = np.stack([rng.integers(0, 48, 60), rng.integers(0, 36, 60)], 1).astype(np.float64)  # [P, 2]
    k = (np.arange(4) + 0.5) / 4 - 0.5
    sub = (pix[:, None, None, :] + np.stack(np.meshgrid(k, k), -1)[None]).reshape(-1, 2)  # [P * 16, 2]
    hits = cast_rays_brute_force(scene, *camera_rays(K, T, sub))
    want = hits.colors.reshape(len(pix), 16, 3).mean(1) * 255.0  # [P, 3]
    got = rgb4[pix[:, 1].astype(int), pix[:, 0].astype(int)].astype(np.float64)
    assert np.abs(got - want).max() <= 0.5 + 1e-6
    assert np.abs(rgb1.astype(float) - rgb4).mean() > 5.0, "the texture should alias at 1.5 texels a pixel"


def test_supersampling_converges_to_the_pixel_box_integral():
    """The pixel's box integral of the floor's colour, by brute force (64 x 64 slow-reference
    rays a pixel): the 4 x 4 mean is within 2 grey levels RMS of it (measured 1.06), a tenth of
    the point sample's error (the aliasing: 19.9 grey levels on this texture), and 8 x 8
    nearer still (0.42)."""
    scene, _ = _plane_scene()
    K, T = _down_view()
    w, h = 48, 36
    renders = {n: render_frame(scene, K, T, w, h, supersample=n)[0].astype(np.float64) for n in (1, 4, 8)}
    rng = np.random.default_rng(2)
    pix = np.stack([rng.integers(0, w, 12), rng.integers(0, h, 12)], 1).astype(np.float64)
    k = (np.arange(64) + 0.5) / 64 - 0.5
    grid = np.stack(np.meshgrid(k, k), -1).reshape(-1, 2)
    box = np.stack([cast_rays_brute_force(scene, *camera_rays(K, T, p + grid), chunk=1024).colors.mean(0) * 255
                    for p in pix])  # [P, 3]
    at = lambda img: img[pix[:, 1].astype(int), pix[:, 0].astype(int)]  # noqa: E731
    err = {n: float(np.sqrt(((at(r) - box) ** 2).mean())) for n, r in renders.items()}
    assert err[1] > 15.0, err
    assert err[4] < 2.0 and err[4] < err[1] / 10, err
    assert err[8] < err[4], err


def test_supersample_in_config_scene_json_and_cli(tmp_path, capsys):
    """``supersample`` round-trips through scene.json's config, is recorded beside it, changes
    the colour files only (depth and normals are the centre ray's), and is range-checked."""
    from nerfels.cli import main

    cfg = SynthConfig(seed=4, frames=2, width=40, height=30, supersample=3)
    aa = write_synthetic_sequence(tmp_path / "aa", cfg, progress=False)
    info = json.loads((aa / "scene.json").read_text())
    assert info["supersample"] == 3 and "box filter" in info["colour_filter"]
    assert SynthConfig(**info["config"]) == cfg
    assert main(["synth", str(tmp_path / "pt"), "--frames", "2", "--width", "40", "--height", "30", "--seed", "4",
                 "--quiet"]) == 0
    point = tmp_path / "pt"
    assert json.loads((point / "scene.json").read_text())["config"]["supersample"] == 1
    for name in ("frame-000001.depth.png", "frame-000001.normal.npy", "frame-000001.pose.txt"):
        assert (aa / name).read_bytes() == (point / name).read_bytes(), name
    assert (aa / "frame-000001.color.png").read_bytes() != (point / "frame-000001.color.png").read_bytes()
    assert main(["synth", str(tmp_path / "cli"), "--frames", "2", "--width", "40", "--height", "30", "--seed", "4",
                 "--supersample", "3", "--quiet"]) == 0
    assert (tmp_path / "cli" / "frame-000000.color.png").read_bytes() == (aa / "frame-000000.color.png").read_bytes()
    assert main(["synth", str(tmp_path / "bad"), "--supersample", "0"]) == 1
    assert "SynthConfig.supersample" in capsys.readouterr().err


@pytest.mark.parametrize("value", [True, False, 2.0, 0, 17, None])
def test_supersample_takes_integers_only_not_booleans(value):
    """Session 15's probe: ``SynthConfig(supersample=True)`` was taken (bool is an int to
    Python) and written to scene.json as ``true``; every non-integer and out-of-range value
    is one ConfigError naming the field, 1 and 16 are taken."""
    from nerfels.errors import ConfigError

    with pytest.raises(ConfigError, match=r"SynthConfig.supersample must be an integer in \[1, 16\]"):
        SynthConfig(supersample=value)
    assert SynthConfig(supersample=1).supersample == 1 and SynthConfig(supersample=16).supersample == 16


INTEGER_FIELDS = {"seed": 3, "frames": 2, "width": 40, "height": 30, "n_objects": 2, "n_photos": 1, "supersample": 2}


@pytest.mark.parametrize("name", sorted(INTEGER_FIELDS))
def test_integer_fields_take_numpy_integers_as_plain_ints_and_refuse_booleans(name, tmp_path):
    """Session 15's leftover: ``SynthConfig(supersample=np.int64(2))`` was refused although
    ``render_frame`` takes it (an integer read from an array).  Every integer field takes
    numpy integers of any width and keeps them as Python ints (scene.json then holds a plain
    number, which json could not write from an np.int64); booleans (Python's and numpy's, ints
    to Python) and floats, even whole ones, stay refused, naming the field."""
    value = INTEGER_FIELDS[name]
    for kind in (np.int64, np.int32, np.uint16):
        cfg = SynthConfig(**{name: kind(value)})
        assert getattr(cfg, name) == value and type(getattr(cfg, name)) is int, (name, kind)
        assert cfg == SynthConfig(**{name: value})
    for bad in (True, np.True_, float(value), value + 0.5, str(value), None):
        with pytest.raises(ConfigError, match=rf"SynthConfig\.{name} must be an integer"):
            SynthConfig(**{name: bad})
    if name in ("frames", "width", "height", "seed"):  # the sequence written from numpy integers
        small = {"frames": np.int64(2), "width": np.int64(40), "height": np.int64(30)}
        cfg = SynthConfig(**{**small, name: np.int64(value)})
        write_synthetic_sequence(tmp_path / "seq", cfg, progress=False)
        written = json.loads((tmp_path / "seq" / "scene.json").read_text())["config"]
        assert written[name] == value and SynthConfig(**written) == cfg
