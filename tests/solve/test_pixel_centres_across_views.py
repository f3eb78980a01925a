"""The pixel-centre convention end to end (docs/results.md §3.55, issue 20): the synthetic
renderer (rays through ``K^-1 [u, v, 1]``), ``PinholeCamera.unproject`` / ``project`` and the
photometric term's sampler (``sample_bilinear``) place pixel centres alike.  A reference pixel's
colour, carried through its exact depth and the exact pose into the query, is best matched by
the query sampled at the projection itself: a half-pixel shift in x or y of any one of the
three conventions would move the minimum to +-0.5 px."""

import numpy as np
import pytest
import torch

from nerfels.data.synth import SynthConfig, antialiased_room_pair
from nerfels.geometry.camera import PinholeCamera
from nerfels.solve.patches import image_tensor, sample_bilinear

W, H = 128, 96


@pytest.fixture(scope="module")
def views():
    # antialiased (2 x 2 supersampled) colour, exact float depth: point-sampled textures alias
    # at this size and blunt the minimum (the renderer's own convention: tests/data/test_synth.py)
    config = SynthConfig(seed=0, frames=60, width=W, height=H)
    ref, query, T_query_ref = antialiased_room_pair(0, 4, config)
    np.testing.assert_allclose(T_query_ref, np.linalg.inv(query.T_world_cam) @ ref.T_world_cam, atol=1e-12)
    return config.K, [(ref.rgb, ref.depth, None), (query.rgb, query.depth, None)], T_query_ref


def _step(depth, rel=0.05):  # pixels beside a depth step (occlusion boundaries)
    d = depth.astype(np.float64)
    m = np.zeros(d.shape, bool)
    sx = np.abs(d[:, 1:] - d[:, :-1]) > rel * np.minimum(d[:, 1:], d[:, :-1])
    sy = np.abs(d[1:] - d[:-1]) > rel * np.minimum(d[1:], d[:-1])
    m[:, 1:] |= sx
    m[:, :-1] |= sx
    m[1:] |= sy
    m[:-1] |= sy
    return m


def _rms_at_offsets(K, frames, T_query_ref, offsets):
    (rgb_r, depth_r, _), (rgb_q, depth_q, _) = frames
    cam = PinholeCamera.from_K(K, W, H)
    keep = (depth_r > 0) & ~_step(depth_r)
    v, u = np.nonzero(keep)
    uv_r = torch.from_numpy(np.stack([u, v], 1).astype(np.float64))
    X_r = cam.unproject(uv_r, torch.from_numpy(depth_r[keep].astype(np.float64)))
    T = torch.from_numpy(T_query_ref)
    X_q = X_r @ T[:3, :3].T + T[:3, 3]
    uv_q, z_q = cam.project(X_q)
    uv_np, zq = uv_q.numpy(), z_q.numpy()
    inside = (uv_np[:, 0] >= 2) & (uv_np[:, 0] <= W - 3) & (uv_np[:, 1] >= 2) & (uv_np[:, 1] <= H - 3) & (zq > 0)
    ui, vi = np.round(uv_np[:, 0]).clip(0, W - 1).astype(int), np.round(uv_np[:, 1]).clip(0, H - 1).astype(int)
    seen = inside & (np.abs(depth_q[vi, ui] - zq) < 0.01 * zq) & ~_step(depth_q)[vi, ui]
    assert seen.sum() > 0.2 * W * H, f"only {seen.sum()} co-visible pixels"
    colours = torch.from_numpy(rgb_r[keep][seen].astype(np.float64) / 255.0)
    image = image_tensor(rgb_q)
    out = {}
    for dx, dy in offsets:
        s, _ = sample_bilinear(image, uv_q[seen] + torch.tensor([dx, dy], dtype=torch.float64))
        out[(dx, dy)] = float(((s - colours) ** 2).mean().sqrt()) * 255.0
    return out


def test_reference_colour_lands_at_the_projection_not_half_a_pixel_off(views):
    rms = _rms_at_offsets(*views, [(0.0, 0.0), (0.5, 0.0), (-0.5, 0.0), (0.0, 0.5), (0.0, -0.5)])
    at0 = rms[(0.0, 0.0)]
    for k, r in rms.items():
        if k != (0.0, 0.0):
            assert r > at0 * 1.1, f"offset {k}: RMS {r:.2f} not clearly above {at0:.2f} at the projection"


def test_minimum_is_within_a_tenth_of_a_pixel_of_the_projection(views):
    grid = [(round(dx, 2) + 0.0, round(dy, 2) + 0.0) for dx in np.arange(-0.3, 0.31, 0.1) for dy in np.arange(-0.3, 0.31, 0.1)]
    rms = _rms_at_offsets(*views, grid)
    best = min(rms, key=rms.get)
    assert max(abs(best[0]), abs(best[1])) <= 0.1 + 1e-9, f"minimum at {best} px: {rms[best]:.2f} against {rms[(0.0, 0.0)]:.2f}"
