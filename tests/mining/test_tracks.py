"""3D keypoint association and Nerfel selection against constructed ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.mining.reference import associate_reference
from nerfels.mining.tracks import (AssociationConfig, TrackSelectionConfig, Tracks, _tracks_from_labels, associate,
                                   backproject, choose_t_f, max_view_angle, sample_keypoint_depth, select_tracks,
                                   space_out)

K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
W, H = 640, 480


def look_at(centre, target):
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = centre
    return T


def scene(rng, n_points=60, n_frames=10):
    """Points on a 2x2 m patch at z ~ 3, cameras on an arc, all looking at its centre."""
    pts = np.stack([rng.uniform(-1, 1, n_points), rng.uniform(-0.8, 0.8, n_points), 3 + rng.uniform(-0.3, 0.3, n_points)], 1)
    ang = np.linspace(-0.5, 0.5, n_frames)
    poses = np.stack([look_at(np.array([2.5 * np.sin(a), 0.2 * np.cos(3 * a), 3 - 2.5 * np.cos(a)]), np.array([0, 0, 3.0]))
                      for a in ang])
    return pts, poses


def observe(pts, poses, rng, noise_px=0.0, n_distractors=0):
    """Exact projections of visible points (+ distractor keypoints), shuffled per frame."""
    frame, xy, z, truth = [], [], [], []
    for f, T in enumerate(poses):
        Tcw = np.linalg.inv(T)
        p = pts @ Tcw[:3, :3].T + Tcw[:3, 3]
        uv = p[:, :2] / p[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
        vis = np.flatnonzero((p[:, 2] > 0) & (uv[:, 0] > 0) & (uv[:, 0] < W - 1) & (uv[:, 1] > 0) & (uv[:, 1] < H - 1))
        vis = vis[rng.random(len(vis)) < 0.85]  # not every point is detected in every frame
        fxy = uv[vis] + rng.normal(0, noise_px, (len(vis), 2)) if noise_px else uv[vis]
        fz = p[vis, 2]
        # distractors: random pixels at random depths (different 3D places)
        dxy = rng.uniform([0, 0], [W - 1, H - 1], (n_distractors, 2))
        dz = rng.uniform(1, 6, n_distractors)
        order = rng.permutation(len(vis) + n_distractors)
        frame.append(np.full(len(order), f))
        xy.append(np.concatenate([fxy, dxy])[order])
        z.append(np.concatenate([fz, dz])[order])
        truth.append(np.concatenate([vis, -1 - np.arange(n_distractors) - 1000 * f])[order])
    frame, xy, z, truth = map(np.concatenate, (frame, xy, z, truth))
    xyz = np.concatenate([backproject(xy[frame == f], z[frame == f], K, poses[f]) for f in range(len(poses))])
    return frame, xy, xyz, truth


def partition(tracks: Tracks) -> set[frozenset]:
    return {frozenset(tracks.obs_keypoint[tracks.observations(t)].tolist()) for t in range(len(tracks))}


def test_exact_projections_form_one_track_per_point():
    rng = np.random.default_rng(0)
    pts, poses = scene(rng)
    frame, xy, xyz, truth = observe(pts, poses, rng, n_distractors=30)
    tracks = associate(frame, xy, xyz, K, poses)
    want = {frozenset(np.flatnonzero(truth == p).tolist()) for p in np.unique(truth)}
    assert partition(tracks) == want
    # each real point seen in many frames is one track with all its frames, in frame order
    for t in range(len(tracks)):
        s = tracks.observations(t)
        assert len(set(truth[tracks.obs_keypoint[s]])) == 1
        assert np.all(np.diff(tracks.obs_frame[s]) > 0)
    longest = int(np.argmax(tracks.n_frames))
    p = truth[tracks.obs_keypoint[tracks.observations(longest)][0]]
    assert tracks.n_frames[longest] >= 8
    np.testing.assert_allclose(tracks.xyz[longest], pts[p], atol=1e-9)


def test_noisy_observations_still_associate():
    rng = np.random.default_rng(1)
    pts, poses = scene(rng, n_points=40)
    frame, xy, _, truth = observe(pts, poses, rng, noise_px=0.3)
    # depth from the exact point, 1 mm noise
    z = np.array([(np.linalg.inv(poses[f]) @ np.append(pts[t], 1))[2] for f, t in zip(frame, truth)])
    z += rng.normal(0, 0.001, len(z))
    xyz = np.concatenate([backproject(xy[frame == f], z[frame == f], K, poses[f]) for f in range(len(poses))])
    tracks = associate(frame, xy, xyz, K, poses, AssociationConfig(merge_radius=0.02, max_reproj_px=2.0))
    want = {frozenset(np.flatnonzero(truth == p).tolist()) for p in np.unique(truth)}
    assert partition(tracks) == want


def test_close_distinct_points_stay_apart_and_reprojection_rejects():
    # two points 1 cm apart (inside merge_radius 1.5 cm), each detected in both frames
    poses = np.stack([look_at(np.array([0.0, 0, 0]), np.array([0, 0, 3.0])),
                      look_at(np.array([0.3, 0, 0]), np.array([0, 0, 3.0]))])
    pts = np.array([[0.0, 0, 3], [0.01, 0, 3]])
    frame = np.array([0, 0, 1, 1])
    which = np.array([0, 1, 1, 0])
    xy, z = [], []
    for f, p in zip(frame, which):
        q = np.linalg.inv(poses[f]) @ np.append(pts[p], 1)
        xy.append(q[:2] / q[2] * 500 + [319.5, 239.5])
        z.append(q[2])
    xy, z = np.array(xy), np.array(z)
    xyz = np.concatenate([backproject(xy[frame == f], z[frame == f], K, poses[f]) for f in (0, 1)])
    tracks = associate(frame, xy, xyz, K, poses)
    assert partition(tracks) == {frozenset({0, 3}), frozenset({1, 2})}
    # the same 3D places, but one pixel 3 px off: the reprojection test refuses that link
    xy2 = xy.copy()
    xy2[3] += [3.0, 0]
    tracks = associate(frame, xy2, xyz, K, poses)
    assert partition(tracks) == {frozenset({0}), frozenset({3}), frozenset({1, 2})}


def test_fast_association_matches_reference():
    rng = np.random.default_rng(3)
    pts, poses = scene(rng, n_points=25, n_frames=6)
    # clustered points (pairs 5-20 mm apart) to exercise mutual-nearest and cleaning rules
    pts = np.concatenate([pts, pts[:10] + rng.normal(0, 0.01, (10, 3))])
    frame, xy, _, truth = observe(pts, poses, rng, noise_px=0.5)
    z = np.array([(np.linalg.inv(poses[f]) @ np.append(pts[t], 1))[2] for f, t in zip(frame, truth)])
    z += rng.normal(0, 0.003, len(z))
    xyz = np.concatenate([backproject(xy[frame == f], z[frame == f], K, poses[f]) for f in range(len(poses))])
    config = AssociationConfig(merge_radius=0.02, max_reproj_px=4.0)
    fast = partition(associate(frame, xy, xyz, K, poses, config))
    slow = {frozenset(s) for s in associate_reference(frame, xy, xyz, K, poses, config)}
    assert fast == slow
    assert any(len(s) > 2 for s in fast)  # the test data does make long tracks


def test_sample_keypoint_depth_rejects_edges_and_outside():
    depth = np.full((10, 10), 2.0, np.float32)
    depth[:, 6:] = 3.0  # a depth edge between columns 5 and 6
    depth[2, 2] = 0.0
    xy = np.array([[1.0, 5.0], [5.4, 5.0], [6.4, 5.0], [8.0, 5.0], [20.0, 5.0], [2.2, 2.1], [3.0, 2.0]])
    z = sample_keypoint_depth(depth, xy)
    np.testing.assert_array_equal(z, [2.0, 0.0, 0.0, 3.0, 0.0, 0.0, 2.0])  # invalid neighbours do not veto


def test_max_view_angle_matches_pairwise_loop():
    rng = np.random.default_rng(4)
    poses = np.stack([look_at(rng.normal(0, 1, 3), np.array([0, 0, 5.0])) for _ in range(8)])
    labels = rng.integers(0, 12, 60)
    frame = rng.integers(0, 8, 60)
    # one observation per (track, frame): de-duplicate
    _, first = np.unique(labels * 100 + frame, return_index=True)
    labels, frame = labels[first], frame[first]
    xyz = rng.normal(0, 0.5, (len(labels), 3)) + [0, 0, 5]
    tracks = _tracks_from_labels(labels, frame, np.arange(len(labels)), np.zeros((len(labels), 2)), xyz,
                                 np.ones(len(labels), np.float32))
    got = max_view_angle(tracks, poses)
    for t in range(len(tracks)):
        s = tracks.observations(t)
        d = poses[tracks.obs_frame[s], :3, 3] - tracks.xyz[t]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        want = max((np.degrees(np.arccos(np.clip(a @ b, -1, 1))) for a in d for b in d), default=0.0)
        assert got[t] == pytest.approx(want, abs=1e-6)


def test_choose_t_f_is_closest_to_target():
    n = np.array([2] * 50 + [3] * 30 + [5] * 15 + [9] * 5)  # 100 tracks
    eligible = np.ones(100, bool)
    # counts with n > t_f: t_f=1 -> 100, 2 -> 50, 3 -> 20, 4 -> 20, 5..8 -> 5, 9 -> 0
    assert choose_t_f(n, eligible, 20) == 4  # tie between 3 and 4 goes to the larger
    assert choose_t_f(n, eligible, 45) == 2
    assert choose_t_f(n, eligible, 3) == 8
    assert choose_t_f(n, eligible, 1000) == 1
    eligible[80:95] = False  # the 5-frame tracks fail the angle test
    assert choose_t_f(n, eligible, 5) == 8


def test_select_tracks_adaptive_fraction_spacing_and_cap():
    rng = np.random.default_rng(5)
    n_tracks = 400
    lengths = rng.integers(1, 12, n_tracks)
    labels = np.repeat(np.arange(n_tracks), lengths)
    frame = np.concatenate([rng.permutation(12)[:k] for k in lengths])
    centres = rng.uniform(-2, 2, (n_tracks, 3)) + [0, 0, 6]
    xyz = centres[labels]
    poses = np.stack([look_at(np.array([3 * np.sin(a), 0, 3 * (1 - np.cos(a))]), np.array([0, 0, 6.0]))
                      for a in np.linspace(-0.6, 0.6, 12)])
    tracks = _tracks_from_labels(labels, frame, np.arange(len(labels)), np.zeros((len(labels), 2)), xyz,
                                 np.ones(len(labels), np.float32))
    sel = select_tracks(tracks, poses, TrackSelectionConfig(min_spacing=0.0, max_nerfels=None, min_view_angle_deg=5))
    n3d = int((tracks.n_frames >= 2).sum())
    assert sel.n_keypoints_3d == n3d
    angle = max_view_angle(tracks, poses)
    ok = (tracks.n_frames >= 2) & (angle >= 5)
    counts = {t: int((ok & (tracks.n_frames > t)).sum()) for t in range(1, 12)}
    assert abs(counts[sel.t_f] - 0.2 * n3d) == min(abs(c - 0.2 * n3d) for c in counts.values())
    assert abs(sel.n_candidates / n3d - 0.2) < 0.06
    assert np.all(tracks.n_frames[sel.tracks] > sel.t_f)
    assert np.all(np.diff(tracks.n_frames[sel.tracks]) <= 0)  # longest first
    # spacing and cap
    sel2 = select_tracks(tracks, poses, TrackSelectionConfig(min_spacing=0.8, max_nerfels=None, min_view_angle_deg=5))
    p = tracks.xyz[sel2.tracks]
    d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p)) * 10
    assert d.min() >= 0.8 and sel2.n_spaced < sel2.n_candidates
    sel3 = select_tracks(tracks, poses, TrackSelectionConfig(min_spacing=0.8, max_nerfels=7, min_view_angle_deg=5))
    np.testing.assert_array_equal(sel3.tracks, sel2.tracks[:7])
    fixed = select_tracks(tracks, poses,
                          TrackSelectionConfig(target_fraction=None, t_f=9, min_spacing=0, max_nerfels=None))
    assert fixed.t_f == 9 and np.all(tracks.n_frames[fixed.tracks] >= 10)


def test_space_out_is_greedy_and_maximal():
    rng = np.random.default_rng(6)
    pts = rng.uniform(0, 1, (300, 3))
    keep = space_out(pts, 0.2)
    kept = pts[keep]
    d = np.linalg.norm(kept[:, None] - kept[None], axis=-1) + np.eye(len(kept))
    assert d.min() >= 0.2
    dropped = np.setdiff1d(np.arange(300), keep)
    for i in dropped:  # each dropped point has an earlier kept point closer than the spacing
        close = keep[(keep < i) & (np.linalg.norm(pts[keep] - pts[i], axis=1) < 0.2)]
        assert len(close)
    assert keep[0] == 0


def test_config_errors():
    with pytest.raises(ConfigError, match="exactly one"):
        TrackSelectionConfig(target_fraction=0.2, t_f=3)
    with pytest.raises(ConfigError, match="t_f"):
        TrackSelectionConfig(target_fraction=None, t_f=0)
    with pytest.raises(ConfigError, match="merge_radius"):
        AssociationConfig(merge_radius=-1)
    with pytest.raises(ConfigError, match="max_nerfels"):
        TrackSelectionConfig(max_nerfels=0)
    with pytest.raises(ValueError, match="frame indices"):
        associate(np.array([0, 5]), np.zeros((2, 2)), np.zeros((2, 3)), K, np.stack([np.eye(4)] * 2))
