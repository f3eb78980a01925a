"""Overlap and pair selection on analytic scenes (planes and boxes ray-cast in numpy)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from nerfels.data.frame import Frame, Sequence
from nerfels.data.pairs import (
    PAIRS_HEADER,
    OverlapConfig,
    PairRecord,
    can_overlap,
    directional_overlap,
    find_pairs,
    frame_view,
    overlap,
    read_pairs_csv,
    relative_motion,
    search_pairs,
    write_pairs_csv,
)
from nerfels.data.reference import directional_overlap_reference
from nerfels.errors import ConfigError, DatasetError

W, H, F = 64, 48, 60.0
K = np.array([[F, 0.0, (W - 1) / 2], [0.0, F, (H - 1) / 2], [0.0, 0.0, 1.0]])


# ------------------------------------------------------------------ analytic scenes


def rot_y(deg: float) -> np.ndarray:  # [3, 3]
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def pose(R: np.ndarray = np.eye(3), c=(0.0, 0.0, 0.0)) -> np.ndarray:  # T_world_cam [4, 4]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, c
    return T


def render_depth(T_world_cam: np.ndarray, wall_z: float | None = 3.0, boxes=()) -> np.ndarray:
    """Z-depth ``[H, W]`` of the plane ``world z = wall_z`` and axis-aligned boxes.

    Rays go through pixel centres with direction ``R K^-1 [u, v, 1]`` (camera z = 1), so
    the ray parameter at a hit is the z-depth itself.
    """
    v, u = np.mgrid[0:H, 0:W].astype(float)
    d_cam = np.stack([(u - K[0, 2]) / F, (v - K[1, 2]) / F, np.ones_like(u)], -1)  # [H, W, 3]
    d = d_cam @ T_world_cam[:3, :3].T
    o = T_world_cam[:3, 3]
    t = np.full((H, W), np.inf)
    if wall_z is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            tw = (wall_z - o[2]) / d[..., 2]
        t = np.where(tw > 0, tw, t)
    for lo, hi in boxes:  # slab method
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (np.asarray(lo) - o) / d, (np.asarray(hi) - o) / d
        near = np.nanmax(np.minimum(t1, t2), -1)
        far = np.nanmin(np.maximum(t1, t2), -1)
        hit = (far >= near) & (near > 0)
        t = np.where(hit & (near < t), near, t)
    return np.where(np.isfinite(t), t, 0.0).astype(np.float32)


def make_frame(T_world_cam: np.ndarray, name: str = "f", **scene) -> Frame:
    return Frame(
        name=name,
        rgb=np.zeros((H, W, 3), np.uint8),
        depth=render_depth(T_world_cam, **scene),
        K=K.copy(),
        T_world_cam=T_world_cam,
    )


def make_sequence(poses: list[np.ndarray], **scene) -> Sequence:
    names = tuple(f"frame-{i:03d}" for i in range(len(poses)))
    frames = [make_frame(T, n, **scene) for T, n in zip(poses, names)]
    return Sequence(
        root=Path("/synthetic"),
        format="synthetic",
        names=names,
        K=K.copy(),
        poses=np.stack(poses),
        width=W,
        height=H,
        load_frame=lambda i: frames[i],
    )


# ---------------------------------------------------------------------- the overlap


@pytest.mark.parametrize("depth_check", [True, False])
def test_identical_frames_overlap_fully(depth_check):
    box = ((-0.3, -0.2, 1.5), (0.2, 0.3, 2.0))
    f = make_frame(pose(rot_y(10), (0.1, -0.2, 0.0)), boxes=[box])
    cfg = OverlapConfig(pixel_stride=1, depth_check=depth_check)
    assert overlap(f, f, cfg) == 1.0
    assert directional_overlap(f, f, cfg) == 1.0


@pytest.mark.parametrize("pixel_stride", [1, 4, 8])
@pytest.mark.parametrize("fraction", [0.1, 0.35, 0.6])
def test_sideways_translation_on_a_plane_overlaps_by_the_known_fraction(pixel_stride, fraction):
    # The image footprint on the plane at distance D is W D / F wide; shifting the camera
    # by `fraction` of it leaves 1 - fraction of each image visible in the other.
    D = 3.0
    tx = fraction * W * D / F
    a, b = make_frame(pose(), wall_z=D), make_frame(pose(c=(tx, 0.0, 0.0)), wall_z=D)
    cfg = OverlapConfig(pixel_stride=pixel_stride)
    tol = pixel_stride / W + 1e-9
    assert directional_overlap(a, b, cfg) == pytest.approx(1 - fraction, abs=tol)
    assert directional_overlap(b, a, cfg) == pytest.approx(1 - fraction, abs=tol)
    assert overlap(a, b, cfg) == pytest.approx(1 - fraction, abs=tol)
    # With every pixel, only the boundary column's rounding is left.
    if pixel_stride == 1:
        assert overlap(a, b, cfg) == pytest.approx(1 - fraction, abs=1.0 / W)


def test_a_closer_camera_sees_part_of_the_far_one_and_combine_picks_mean_or_min():
    # b halfway to the wall sees the central half (in each direction) of a's footprint:
    # a -> b = 1/4 and b -> a = 1, so the mean is 5/8 and the min 1/4.
    a, b = make_frame(pose(), wall_z=3.0), make_frame(pose(c=(0.0, 0.0, 1.5)), wall_z=3.0)
    mean, least = OverlapConfig(pixel_stride=2), OverlapConfig(pixel_stride=2, combine="min")
    tol = 2 * 2 / H
    assert directional_overlap(a, b, mean) == pytest.approx(0.25, abs=tol)
    assert directional_overlap(b, a, mean) == 1.0
    assert overlap(a, b, mean) == pytest.approx(0.625, abs=tol)
    assert overlap(a, b, least) == directional_overlap(a, b, mean)
    assert overlap(b, a, least) == overlap(a, b, least)


@pytest.mark.parametrize("depth_check", [True, False])
def test_a_query_looking_away_sees_nothing(depth_check):
    # Rotated 180 deg about y: every point is behind the query (and would project inside
    # the image with a flipped sign if z > 0 were not checked).
    a = make_frame(pose(), wall_z=3.0)
    b = make_frame(pose(rot_y(180.0)), wall_z=-3.0)
    cfg = OverlapConfig(pixel_stride=2, depth_check=depth_check)
    assert directional_overlap(a, b, cfg) == 0.0
    assert overlap(a, b, cfg) == 0.0
    side = make_frame(pose(rot_y(90.0)), wall_z=3.0)  # looks along +x, parallel to the wall
    assert directional_overlap(a, side, cfg) == 0.0


def test_occluder_lowers_overlap_only_with_the_depth_check():
    # b stands 1 m to the right of a; a box halfway to the wall, between their lines of
    # sight, hides from each camera a different patch of the wall that the other sees.
    wall = 4.0
    box = ((0.3, -0.3, 2.0), (0.7, 0.3, 2.3))
    Ta, Tb = pose(), pose(c=(1.0, 0.0, 0.0))
    on, off = OverlapConfig(pixel_stride=2), OverlapConfig(pixel_stride=2, depth_check=False)
    a, b = make_frame(Ta, wall_z=wall), make_frame(Tb, wall_z=wall)
    assert overlap(a, b, on) == pytest.approx(overlap(a, b, off), abs=1e-12)
    a, b = make_frame(Ta, wall_z=wall, boxes=[box]), make_frame(Tb, wall_z=wall, boxes=[box])
    assert overlap(a, b, off) > overlap(a, b, on) + 0.05
    assert directional_overlap(a, b, off) - directional_overlap(a, b, on) > 0.05
    assert directional_overlap(a, b, on) == pytest.approx(directional_overlap_reference(a, b, on), abs=1e-3)


def test_depth_tolerance_is_relative_or_absolute():
    # A 2 m wall seen by a at 2 m and by b with depth scaled by (1 + e): the check passes
    # iff e * 2 m * ... is within max(abs_tol, rel_tol * d).
    a = make_frame(pose(), wall_z=2.0)
    for scale, rel, abs_, expected in [
        (1.04, 0.05, 0.0, 1.0),  # |z - d| / d = 0.04 / 1.04 < 5 %
        (1.08, 0.05, 0.0, 0.0),  # 7.4 % > 5 %
        (1.08, 0.0, 0.2, 1.0),  # 0.16 m < 20 cm
        (1.08, 0.0, 0.1, 0.0),  # 0.16 m > 10 cm
    ]:
        b = Frame("b", a.rgb, (a.depth * scale).astype(np.float32), K, pose())
        cfg = OverlapConfig(pixel_stride=4, rel_tol=rel, abs_tol=abs_)
        assert directional_overlap(a, b, cfg) == expected, (scale, rel, abs_)


def test_missing_query_depth_counts_only_when_asked():
    a = make_frame(pose(), wall_z=2.0)
    holes = a.depth.copy()
    holes[:, : W // 2] = 0.0  # left half of the query has no measurement
    b = Frame("b", a.rgb, holes, K, pose())
    assert directional_overlap(a, b, OverlapConfig(pixel_stride=1)) == pytest.approx(0.5)
    assert directional_overlap(a, b, OverlapConfig(pixel_stride=1, missing_depth_counts=True)) == 1.0
    # The reference's own holes shrink the set of points, not the fraction.
    assert directional_overlap(b, a, OverlapConfig(pixel_stride=1)) == 1.0
    empty = Frame("e", a.rgb, np.zeros_like(a.depth), K, pose())
    assert overlap(empty, empty) == 0.0


def random_scene_frames(rng: np.random.Generator, n: int) -> list[Frame]:
    """Cameras scattered in front of a wall with boxes, yawed and pitched at random."""
    boxes = [((-1.0, -0.5, 2.0), (-0.2, 0.5, 2.6)), ((0.5, 0.0, 1.2), (1.1, 0.8, 1.5))]
    frames = []
    for i in range(n):
        R = rot_y(rng.uniform(-70, 70))
        pitch = math.radians(rng.uniform(-25, 25))
        Rx = np.array([[1, 0, 0], [0, math.cos(pitch), -math.sin(pitch)], [0, math.sin(pitch), math.cos(pitch)]])
        c = (rng.uniform(-2, 2), rng.uniform(-0.5, 0.5), rng.uniform(-1.5, 0.5))
        frames.append(make_frame(pose(R @ Rx, c), f"r{i}", wall_z=4.0, boxes=boxes))
    return frames


@pytest.mark.parametrize("cfg", [
    OverlapConfig(pixel_stride=3),
    OverlapConfig(pixel_stride=5, depth_check=False),
    OverlapConfig(pixel_stride=4, rel_tol=0.01, abs_tol=0.0, missing_depth_counts=True),
])
def test_fast_overlap_matches_the_per_pixel_reference(cfg):
    rng = np.random.default_rng(3)
    frames = random_scene_frames(rng, 6)
    # Knock holes into one depth map so that missing depth is exercised.
    d = frames[1].depth.copy()
    d[rng.random(d.shape) < 0.2] = 0.0
    frames[1] = Frame("holes", frames[1].rgb, d, K, frames[1].T_world_cam)
    values = []
    for a in frames:
        for b in frames:
            fast, slow = directional_overlap(a, b, cfg), directional_overlap_reference(a, b, cfg)
            m = len(frame_view(a, cfg).points_cam)
            # Identical up to a point flipping at an image border in the last bit.
            assert abs(fast - slow) <= 1.0 / m + 1e-12
            values.append(fast)
    assert 0.0 < np.mean(values) < 1.0  # the scene is not degenerate


def test_overlap_is_symmetric_and_accepts_views():
    frames = random_scene_frames(np.random.default_rng(5), 4)
    cfg = OverlapConfig(pixel_stride=4)
    for a in frames:
        for b in frames:
            assert overlap(a, b, cfg) == overlap(b, a, cfg)
            assert overlap(frame_view(a, cfg), frame_view(b, cfg), cfg) == overlap(a, b, cfg)
    with pytest.raises(ConfigError, match="pixel_stride=4"):
        overlap(frame_view(frames[0], cfg), frames[1], OverlapConfig(pixel_stride=2))


def test_frustum_prefilter_never_drops_an_overlapping_pair():
    rng = np.random.default_rng(11)
    frames = random_scene_frames(rng, 10)
    # Add cameras looking away from the scene, which the test must reject.
    frames += [make_frame(pose(rot_y(180 + rng.uniform(-30, 30)), (rng.uniform(-2, 2), 0, 0)), f"away{i}",
                          wall_z=4.0) for i in range(4)]
    cfg = OverlapConfig(pixel_stride=4, depth_check=False)  # the loosest overlap
    views = [frame_view(f, cfg) for f in frames]
    rejected = rejected_min = 0
    for i, a in enumerate(views):
        for b in views[i + 1 :]:
            ab, ba = directional_overlap(a, b, cfg), directional_overlap(b, a, cfg)
            if not can_overlap(a, b):
                rejected += 1
                assert ab == 0.0 and ba == 0.0
            if not can_overlap(a, b, combine="min"):
                rejected_min += 1
                assert min(ab, ba) == 0.0
    assert rejected >= 10 and rejected_min > rejected  # the test is not vacuous


# ---------------------------------------------------------------------- pair search


def sideways_sequence(n: int = 8, fraction: float = 0.15, D: float = 3.0) -> tuple[Sequence, float]:
    step = fraction * W * D / F
    return make_sequence([pose(c=(i * step, 0.0, 0.0)) for i in range(n)], wall_z=D), fraction


def test_find_pairs_selects_the_analytic_overlap_range():
    # Frames k apart overlap by 1 - 0.15 k: k = 2, 3 (0.7, 0.55) lie in [0.4, 0.8];
    # k = 1 (0.85) and k = 4 (0.4 - a stride's worth) are kept out by a margin.
    seq, fraction = sideways_sequence()
    cfg = OverlapConfig(pixel_stride=2)
    result = search_pairs(seq, stride=1, min_overlap=0.42, max_overlap=0.8, config=cfg, progress=False)
    got = [(p.ref, p.query) for p in result.pairs]
    want = [(seq.names[i], seq.names[j]) for i in range(len(seq)) for j in range(i + 1, len(seq)) if j - i in (2, 3)]
    assert got == want
    assert result.n_candidates == 28 and result.n_passed == len(want)
    assert result.n_tested + result.n_prefiltered == result.n_candidates
    for p in result.pairs:
        k = seq.index(p.query) - seq.index(p.ref)
        assert p.overlap == pytest.approx(1 - k * fraction, abs=2 / W)
        assert p.rot_deg == pytest.approx(0.0, abs=1e-6)
        assert p.trans_m == pytest.approx(k * fraction * W * 3.0 / F, abs=1e-9)
    # A frame stride scans frames 0, 2, 4, 6: only their pairs 2 apart (k = 2) pass.
    strided = find_pairs(seq, stride=2, min_overlap=0.42, max_overlap=0.8, config=cfg, progress=False)
    assert [(p.ref, p.query) for p in strided] == [(seq.names[i], seq.names[i + 2]) for i in (0, 2, 4)]


def test_pair_records_carry_the_analytic_relative_pose():
    # Cameras rotating about y while sliding: T_query_ref's angle is the yaw difference
    # and its translation norm the distance of the camera centres.
    yaws = [0.0, 7.0, 15.0, -6.0]
    centres = [(0.0, 0.0, 0.0), (0.3, 0.1, 0.0), (0.5, -0.1, 0.2), (-0.4, 0.0, -0.1)]
    seq = make_sequence([pose(rot_y(y), c) for y, c in zip(yaws, centres)], wall_z=4.0)
    pairs = find_pairs(seq, stride=1, min_overlap=0.0, max_overlap=1.0, config=OverlapConfig(pixel_stride=4),
                       progress=False)
    assert len(pairs) == 6
    for p in pairs:
        i, j = seq.index(p.ref), seq.index(p.query)
        assert i < j
        assert p.rot_deg == pytest.approx(abs(yaws[j] - yaws[i]), abs=1e-9)
        assert p.trans_m == pytest.approx(np.linalg.norm(np.subtract(centres[j], centres[i])), abs=1e-12)
        assert p.overlap == overlap(seq[i], seq[j], OverlapConfig(pixel_stride=4))
    T_wr, T_wq = pose(rot_y(20), (1, 2, 3)), pose(rot_y(-25), (1, 2, 3.5))
    assert relative_motion(T_wr, T_wq) == pytest.approx((45.0, 0.5))


def test_find_pairs_with_min_combine_uses_the_weaker_direction():
    # Frames along the optical axis: the one behind sees the one in front's view and more.
    seq = make_sequence([pose(c=(0.0, 0.0, z)) for z in (0.0, 0.5, 1.0, 1.5)], wall_z=3.0)
    for combine in ("mean", "min"):
        cfg = OverlapConfig(pixel_stride=2, combine=combine)
        pairs = find_pairs(seq, stride=1, min_overlap=0.3, max_overlap=0.9, config=cfg, progress=False)
        want = [(seq.names[i], seq.names[j]) for i in range(4) for j in range(i + 1, 4)
                if 0.3 <= overlap(seq[i], seq[j], cfg) <= 0.9]
        assert [(p.ref, p.query) for p in pairs] == want and want
        for p in pairs:
            assert p.overlap == overlap(seq[p.ref], seq[p.query], cfg)
    # (0, 3): a -> b is (1.5 / 3)^2 = 1/4 of the far view, b -> a all of it.
    assert overlap(seq[0], seq[3], OverlapConfig(pixel_stride=2, combine="min")) == pytest.approx(0.25, abs=0.1)


def test_zero_min_overlap_keeps_pairs_that_cannot_overlap():
    away = make_sequence([pose(), pose(rot_y(180.0))], wall_z=3.0)
    pairs = find_pairs(away, stride=1, min_overlap=0.0, max_overlap=0.5, progress=False)
    assert [(p.ref, p.query, p.overlap) for p in pairs] == [("frame-000", "frame-001", 0.0)]
    assert find_pairs(away, stride=1, min_overlap=0.01, progress=False) == []


def test_max_pairs_is_a_seeded_sorted_subset():
    seq = make_sequence([pose(c=(0.1 * i, 0.0, 0.0)) for i in range(12)], wall_z=3.0)
    cfg = OverlapConfig(pixel_stride=4)
    kwargs = dict(stride=1, min_overlap=0.3, max_overlap=0.95, config=cfg, progress=False)
    every = find_pairs(seq, **kwargs)
    assert len(every) > 20
    picks = {seed: find_pairs(seq, max_pairs=7, seed=seed, **kwargs) for seed in (0, 1)}
    for seed, pick in picks.items():
        assert len(pick) == 7 and set(pick) <= set(every)
        order = [(seq.index(p.ref), seq.index(p.query)) for p in pick]
        assert order == sorted(order)
        assert find_pairs(seq, max_pairs=7, seed=seed, **kwargs) == pick  # deterministic
    assert picks[0] != picks[1]
    assert find_pairs(seq, max_pairs=10_000, **kwargs) == every


def test_bad_search_arguments_raise_config_errors():
    seq, _ = sideways_sequence(3)
    for kwargs, field in [
        (dict(stride=0), "stride"),
        (dict(min_overlap=0.9, max_overlap=0.8), "min_overlap"),
        (dict(max_overlap=1.5), "max_overlap"),
        (dict(max_pairs=0), "max_pairs"),
    ]:
        with pytest.raises(ConfigError, match=field):
            find_pairs(seq, progress=False, **kwargs)
    with pytest.raises(ConfigError, match="pixel_stride"):
        OverlapConfig(pixel_stride=0)
    with pytest.raises(ConfigError, match="rel_tol"):
        OverlapConfig(rel_tol=-0.1)
    with pytest.raises(ConfigError, match="combine"):
        OverlapConfig(combine="max")
    with pytest.raises(ConfigError, match="abs_tol"):
        OverlapConfig(abs_tol=float("nan"))


# -------------------------------------------------------------------------- CSV


def test_csv_round_trip(tmp_path):
    pairs = [
        PairRecord("frame-000010", "frame-000020", 0.612345, 14.98765, 0.371234),
        PairRecord("a,b", 'q"x', 0.4, 0.0, 0.0),  # names that need quoting survive
    ]
    path = tmp_path / "pairs.csv"
    write_pairs_csv(path, pairs)
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(PAIRS_HEADER)
    assert lines[1] == "frame-000010,frame-000020,0.6123,14.9877,0.3712"
    back = read_pairs_csv(path)
    assert [(p.ref, p.query) for p in back] == [(p.ref, p.query) for p in pairs]
    for p, q in zip(back, pairs):
        assert (p.overlap, p.rot_deg, p.trans_m) == pytest.approx((q.overlap, q.rot_deg, q.trans_m), abs=5e-5)
    # Atomic replace: an existing file is overwritten and no temporary file is left.
    write_pairs_csv(path, pairs[:1])
    assert len(read_pairs_csv(path)) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pairs.csv"]
    write_pairs_csv(path, [])
    assert read_pairs_csv(path) == []
    with pytest.raises(DatasetError, match="does not exist"):
        write_pairs_csv(tmp_path / "missing" / "pairs.csv", pairs)


GOOD = "f1,f2,0.5,10.0,0.3"


@pytest.mark.parametrize("text, line, problem", [
    ("", None, "empty pairs file"),
    ("ref,query,overlap\n" + GOOD, 1, "expected the header"),
    (f"ref,query,overlap,rot_deg,trans_m\n{GOOD}\nf1,f3,0.5,10.0\n", 3, "expected 5 fields"),
    (f"ref,query,overlap,rot_deg,trans_m\n\n{GOOD}\nf1,f3,abc,1,1\n", 4, "overlap must be a number"),
    (f"ref,query,overlap,rot_deg,trans_m\n{GOOD}\nf1,f3,0.5,nan,1\n", 3, "rot_deg must be finite"),
    (f"ref,query,overlap,rot_deg,trans_m\n{GOOD}\nf1,f3,1.5,1,1\n", 3, r"overlap must be in \[0, 1\]"),
    (f"ref,query,overlap,rot_deg,trans_m\n{GOOD}\nf1,f3,0.5,181,1\n", 3, "rot_deg must be in"),
    (f"ref,query,overlap,rot_deg,trans_m\n{GOOD}\nf1,f3,0.5,1,-1\n", 3, "trans_m must be >= 0"),
    (f"ref,query,overlap,rot_deg,trans_m\n{GOOD}\n,f3,0.5,1,1\n", 3, "empty frame name"),
    (f"ref,query,overlap,rot_deg,trans_m\n{GOOD}\nf3,f3,0.5,1,1\n", 3, "same frame"),
    (f"ref,query,overlap,rot_deg,trans_m\n{GOOD}\n{GOOD}\n", 3, "repeats line 2"),
])
def test_malformed_csv_names_file_and_line(tmp_path, text, line, problem):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(DatasetError, match=problem) as info:
        read_pairs_csv(path)
    message = str(info.value)
    assert message.startswith(str(path))
    if line is not None:
        assert f"line {line}:" in message


def test_missing_csv_is_a_dataset_error(tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        read_pairs_csv(tmp_path / "nope.csv")


# -------------------------------------------------------------------------- CLI


def test_cli_writes_pairs_and_prints_a_summary(tmp_path, monkeypatch, capsys):
    import nerfels.data
    from nerfels.cli import main

    seq, _ = sideways_sequence()
    opened = {}

    def fake_open(path, format=None, **kwargs):
        opened.update(path=path, format=format)
        return seq

    monkeypatch.setattr(nerfels.data, "open_sequence", fake_open, raising=False)
    out = tmp_path / "pairs.csv"
    argv = ["pairs", "somewhere", "--out", str(out), "--stride", "1", "--min-overlap", "0.42",
            "--pixel-stride", "2", "--format", "synthetic"]
    assert main(argv) == 0
    assert opened == {"path": "somewhere", "format": "synthetic"}
    pairs = read_pairs_csv(out)
    assert len(pairs) == 11 and all(0.42 <= p.overlap <= 0.8 for p in pairs)
    summary = capsys.readouterr().out.strip().splitlines()[-1]
    # Frames 7 apart are shifted by 1.05 footprints: the frustum test skips that one.
    assert summary.startswith("8 frames scanned, 27 pairs tested (1 of 28 skipped") and "11 found in [0.42, 0.8]" in summary
    assert "median overlap 0.70" in summary and str(out) in summary

    # the same --out again: kept without --overwrite (STYLE principle 20), replaced with it
    assert main(argv + ["--max-pairs", "3"]) == 1
    assert "--overwrite" in capsys.readouterr().err and len(read_pairs_csv(out)) == 11
    assert main(argv + ["--max-pairs", "3", "--seed", "4", "--no-depth-check", "--combine", "min", "--overwrite"]) == 0
    assert len(read_pairs_csv(out)) == 3
    assert "3 kept" in capsys.readouterr().out
    # Bad values are reported without a traceback.
    assert main(argv + ["--pixel-stride", "0", "--overwrite"]) == 1
    assert "pixel_stride" in capsys.readouterr().err
