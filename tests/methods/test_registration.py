"""Depth-to-colour registration (``nerfels.methods.registration``): the ``K_depth`` it means is
the one ``resample_depth`` applies, and the photometric estimate at the truth recovers a
misregistration planted on the synthetic room."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.data.io import resample_depth
from nerfels.data.synth import SynthConfig, build_room, render_frame, room_trajectory
from nerfels.geometry.numpy_ops import relative_pose
from nerfels.methods.direct import DirectConfig, bilinear
from nerfels.methods.registration import (DepthRegistration, RegistrationPair, fit_depth_registration,
                                          registration_costs)

PLANTED = DepthRegistration(1.02, 1.5, -1.0)


@pytest.fixture(scope="module")
def room():
    config = SynthConfig(frames=60, width=320, height=240)
    scene = build_room(config)
    poses, _ = room_trajectory(scene, config)
    frames = {i: render_frame(scene, config.K, poses[i], config.width, config.height)[:2] for i in (0, 8, 16)}
    return config.K.copy(), frames, poses


def _misregistered(depth: np.ndarray, reg: DepthRegistration, K: np.ndarray) -> np.ndarray:
    """The raw depth map a depth camera with registration ``reg`` would give: raw(u_d) = depth(u_c(u_d))."""
    H, W = depth.shape
    vd, ud = np.mgrid[0:H, 0:W].astype(np.float64)
    uc = reg.scale * (ud - K[0, 2]) + K[0, 2] + reg.dx
    vc = reg.scale * (vd - K[1, 2]) + K[1, 2] + reg.dy
    z, _, _, inside = bilinear(depth.astype(np.float64), uc.ravel(), vc.ravel())
    return np.where(inside, z, 0.0).reshape(H, W)


def test_K_depth_is_the_map_resample_depth_applies(room):
    K, frames, _ = room
    depth = frames[0][1]
    # seen from a depth camera with the planted registration, then resampled back by the loader's path
    raw = resample_depth(depth, K, PLANTED.K_depth(K), depth.shape[1], depth.shape[0])
    back = resample_depth(raw, PLANTED.K_depth(K), K, depth.shape[1], depth.shape[0])
    inner = np.zeros(depth.shape, bool)
    inner[10:-10, 10:-10] = True
    ok = inner & (back > 0)
    rel = np.abs(back[ok] - depth[ok]) / depth[ok]
    assert ok.sum() > 0.95 * inner.sum()
    assert np.median(rel) < 1e-3 and np.mean(rel < 0.01) > 0.97  # nearest-neighbour twice: edges move a pixel
    # the inverse map of DepthRegistration reads the depth map where resample_depth put it
    u, v = np.array([40.0, 200.0, 300.0]), np.array([30.0, 120.0, 220.0])
    ud, vd = PLANTED.depth_pixels(u, v, K)
    Kd = PLANTED.K_depth(K)
    np.testing.assert_allclose(K[0, 0] / Kd[0, 0] * (ud - Kd[0, 2]) + K[0, 2], u, atol=1e-12)
    np.testing.assert_allclose(K[1, 1] / Kd[1, 1] * (vd - Kd[1, 2]) + K[1, 2], v, atol=1e-12)


def test_the_estimate_recovers_a_planted_misregistration(room):
    K, frames, poses = room
    pairs = [RegistrationPair(frames[a][0], _misregistered(frames[a][1], PLANTED, K), frames[b][0],
                              relative_pose(poses[a], poses[b])) for a, b in ((0, 8), (8, 16), (16, 8))]
    cfg = DirectConfig(direct_pixels=1000)
    fit = fit_depth_registration(pairs, K, shift_px=2.0, shift_step=0.5, scale_range=0.03, scale_step=0.01,
                                 fine_step=0.25, config=cfg)
    reg = fit.registration
    # measured: scale 1.02, dx 1.25, dy -1.25 (the cost is shallow: a quarter pixel either way)
    assert abs(reg.scale - PLANTED.scale) <= 0.01
    assert abs(reg.dx - PLANTED.dx) <= 0.5 and abs(reg.dy - PLANTED.dy) <= 0.5
    assert fit.cost < fit.cost_identity
    # unregistered pairs: the estimate stays at the identity
    clean = [RegistrationPair(p.ref_rgb, frames[a][1], p.query_rgb, p.T_query_ref)
             for p, a in zip(pairs, (0, 8, 16))]
    costs = registration_costs(clean, K, [DepthRegistration(), PLANTED], cfg).sum(1)
    assert costs[0] < costs[1]
