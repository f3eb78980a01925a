"""``nerfels.render.crops.planar_warp``, the one planar-patch prediction (the training
validation's planar baseline and the viewer's planar column): at the query pixels where
the solver's ``nerfels.solve.patches.PlanarPatches`` puts its samples it gives back the
reference colours those samples carry (the forward and the inverse map agree); on an
image of its own pixel coordinates it returns the inverse of the closed-form plane
homography (``nerfels.train.validate.plane_homography``); points behind either camera
are not valid."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nerfels.render.crops import planar_warp

W, H = 96, 72


def _pose(rng, scale) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(0, scale, 3)).as_matrix()
    T[:3, 3] = rng.normal(0, scale, 3)
    return T


def _K(fx, fy, cx, cy) -> np.ndarray:
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def test_planar_warp_inverts_planar_patches():
    import torch

    from nerfels.geometry.camera import PinholeCamera
    from nerfels.solve.patches import PlanarPatches, image_tensor

    rng = np.random.default_rng(1)
    ref = (rng.random((H, W, 3)) * 255).astype(np.uint8)
    K = _K(80.0, 82.0, (W - 1) / 2, (H - 1) / 2)
    Kq = K.copy()
    Kq[0, 2] += 1.5
    xy = np.array([[30.2, 40.7], [60.5, 20.1]])
    z = np.array([2.0, 3.5])
    T = _pose(rng, 0.03)
    cam, camq = PinholeCamera.from_K(K, W, H), PinholeCamera.from_K(Kq, W, H)
    planar = PlanarPatches(image_tensor(ref), xy, z, cam, camq, size=8)
    pred = planar.predict(torch.as_tensor(T))
    for p in range(2):
        uv, colour, mask = pred.uv[p].numpy(), pred.colour[p].numpy(), pred.mask[p].numpy()
        got, valid = planar_warp(ref, K, Kq, T, float(z[p]), uv)
        assert mask.sum() > 40 and valid[mask].all()
        np.testing.assert_allclose(got[mask], colour[mask], atol=1e-9)
    flip = np.diag([-1.0, 1.0, -1.0, 1.0])  # the query faces away from the plane
    _, valid = planar_warp(ref, K, Kq, flip, 2.0, np.array([[40.0, 30.0]]))
    assert not valid.any()
    with pytest.raises(ValueError, match="plane_z"):
        planar_warp(ref, K, Kq, T, 0.0, np.zeros((1, 2)))


def test_planar_warp_is_the_inverse_plane_homography():
    """An image whose colour is its own pixel position: the warp returns, at each
    destination pixel, the source position ``H^-1 [u, v, 1]`` of the homography of the
    plane (bilinear interpolation is exact on a linear image), for the validation's
    crops (different intrinsics, a pose with rotation)."""
    from nerfels.train.validate import plane_homography

    S = 32
    v, u = np.meshgrid(np.arange(S, dtype=np.float64), np.arange(S, dtype=np.float64), indexing="ij")
    coords = np.stack([u, v, np.zeros_like(u)], -1)  # [S, S, 3]
    K_t, K_v = _K(40.0, 40.0, 15.5, 15.5), _K(35.0, 36.0, 14.0, 16.5)
    rng = np.random.default_rng(4)
    for _ in range(3):
        T_v_t = _pose(rng, 0.05)
        d = float(rng.uniform(0.8, 2.0))
        uv = np.stack([u, v], -1)
        got, valid = planar_warp(coords, K_t, K_v, T_v_t, d, uv)
        Hm = plane_homography(K_t, K_v, T_v_t, np.array([0.0, 0.0, 1.0]), d)
        q = np.concatenate([uv, np.ones((S, S, 1))], -1) @ np.linalg.inv(Hm).T
        q = q[..., :2] / q[..., 2:]
        inside = (q >= 0).all(-1) & (q[..., 0] <= S - 1) & (q[..., 1] <= S - 1)
        assert valid.mean() > 0.5
        np.testing.assert_array_equal(valid, inside)
        np.testing.assert_allclose(got[valid][:, :2], q[valid], atol=1e-9)


def test_fill_is_opencvs_constant_border():
    """``fill``: the validation's planar baseline as it was computed with
    ``cv2.warpPerspective(..., WARP_INVERSE_MAP, BORDER_CONSTANT)``: the same colours
    (float32 rounding), the edge pixels blended with the fill included."""
    import cv2

    from nerfels.train.validate import plane_homography

    S = 32
    rng = np.random.default_rng(5)
    src = rng.random((S, S, 3)).astype(np.float32)
    K_t, K_v = _K(40.0, 40.0, 15.5, 15.5), _K(33.0, 35.0, 15.0, 16.0)
    v, u = np.meshgrid(np.arange(S, dtype=np.float64), np.arange(S, dtype=np.float64), indexing="ij")
    for fill in (0.0, 1.0):
        T_v_t = _pose(rng, 0.08)
        d = 1.3
        Hm = plane_homography(K_t, K_v, T_v_t, np.array([0.0, 0.0, 1.0]), d)
        want = cv2.warpPerspective(src, np.linalg.inv(Hm), (S, S), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=(fill,) * 4)
        got, valid = planar_warp(src, K_t, K_v, T_v_t, d, np.stack([u, v], -1), fill=fill)
        assert 0.3 < valid.mean() < 1.0  # the warp leaves the source: the border rule is exercised
        blended = ~valid & (got != fill).any(-1)
        assert blended.any()
        np.testing.assert_allclose(got, want, atol=1e-5)
