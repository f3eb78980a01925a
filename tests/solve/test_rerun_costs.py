"""The re-run's fixed costs (issue 21, docs/results.md §3.26): what the LM on the Nerfels
no longer computes twice, each against the computation it replaces.

- ``NerfelPatches.predict_retaining``: the same prediction as ``predict``, bit for bit,
  whose render the next ``predict_with_jacobian`` at the same pose reuses (the noise
  scales' pose, an accepted trial); at another pose it renders afresh;
- the LM run with the retained renders is the run without them, bit for bit, with
  fewer renders;
- ``render_baked(reuse_backward=True)``: the baked lookups' spatial Jacobian computed
  once for the three backward passes, the same forward values and the gradients of
  ``grid_sample``'s own backward to rounding (float64 bake: 1e-12);
- ``nerfels.render.crops.cached_box_pyramid``: ``box_pyramid`` bit for bit, a new entry
  when the image's content changes (in place too), the caller's float image left writable.
"""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

import nerfels.render.baked as baked_mod
import nerfels.render.crops as crops
import nerfels.solve.nerfel_patches as np_mod
from nerfels.render.baked import BakeConfig, _ReusedBackwardLookup, trilinear_spatial_jacobian
from nerfels.solve.joint import JointConfig, refine_pose
from nerfels.solve.nerfel_patches import NerfelPatches, bake_nerfels

from .test_nerfel_patches import R_S, _query_and_start

f64 = torch.float64
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _patches(dtype=f64, size=12):
    cam, T_rn, codes, T_qr, field, render, image, T0 = _query_and_start()
    grid = bake_nerfels(field, codes.to(dtype), T_rn, BakeConfig(resolution=24, radius=R_S))
    pm = NerfelPatches(None, codes, T_rn, T0, cam, render, baked=grid, patch_size=size, background=0.25)
    return pm, cam, image, T0, T_qr


class _Counting:
    """``pm``'s renders counted (``_render_per_ray`` and ``predict``)."""

    def __init__(self, pm):
        self.n = 0
        for name in ("_render_per_ray", "predict"):
            real = getattr(pm, name)

            def counted(*a, _real=real, **k):
                self.n += 1
                return _real(*a, **k)

            setattr(pm, name, counted)


class _WithoutRetaining:
    """``pm`` as a patch model without ``predict_retaining`` (the LM as before)."""

    def __init__(self, pm):
        self._pm = pm

    def __getattr__(self, name):
        if name == "predict_retaining":
            raise AttributeError(name)
        return getattr(self._pm, name)


def test_predict_retaining_is_predict_and_feeds_the_next_jacobian_at_that_pose_only():
    pm, _, _, T0, T_qr = _patches()
    ref = pm.predict(T0)
    kept = pm.predict_retaining(T0)
    assert torch.equal(kept.colour, ref.colour) and torch.equal(kept.mask, ref.mask)
    fresh_pred, fresh_J = pm.predict_with_jacobian(T0)  # nothing retained now: renders
    count = _Counting(pm)
    pm.predict_retaining(T0)
    pred, J = pm.predict_with_jacobian(T0.clone())  # the same pose (another tensor): no second render
    assert count.n == 1
    assert torch.equal(J, fresh_J) and torch.equal(pred.colour, fresh_pred.colour)
    assert float(J.abs().max()) > 0.1
    # used once: the next Jacobian at that pose renders again
    pm.predict_with_jacobian(T0)
    assert count.n == 2
    # another pose: the retained render is not used
    pm.predict_retaining(T0)
    pred_q, J_q = pm.predict_with_jacobian(T_qr)
    assert count.n == 4
    ref_q, refJ_q = _patches()[0].predict_with_jacobian(T_qr)
    assert torch.equal(J_q, refJ_q) and torch.equal(pred_q.colour, ref_q.colour)
    assert not torch.equal(J_q, J)


@pytest.mark.parametrize("weighting", ["noise", "paper"])
def test_lm_with_retained_renders_is_the_same_run_with_fewer_renders(weighting):
    runs, renders = {}, {}
    cfg = JointConfig.preset("fast", lambda_photo=1.0, iters=8) if weighting == "noise" else \
        JointConfig(solver="lm", lambda_photo=1.0, iters=8)
    for variant in ("retaining", "without"):
        pm, cam, image, T0, _ = _patches(dtype=torch.float32)
        count = _Counting(pm)
        model = pm if variant == "retaining" else _WithoutRetaining(pm)
        runs[variant] = refine_pose(T0, np.zeros((0, 3)), np.zeros((0, 2)), cam, image, model, cfg)
        renders[variant] = count.n
    a, b = runs["retaining"], runs["without"]
    assert np.array_equal(a.T_query_ref, b.T_query_ref)
    for key in ("total", "accepted", "damping"):
        assert np.array_equal(np.asarray(a.history[key]), np.asarray(b.history[key]), equal_nan=True), key
    n_accepted = int(np.sum(a.history["accepted"]))
    assert n_accepted >= 1 and a.loss_final["total"] < a.loss_initial["total"]
    # each accepted trial's render is the next Jacobian's; under noise so is the scales' render
    assert renders["without"] - renders["retaining"] == n_accepted + (weighting == "noise")


def _plain_lookup(monkeypatch):
    real = np_mod.render_baked
    monkeypatch.setattr(np_mod, "render_baked", lambda *a, reuse_backward=False, **k: real(*a, **k))


@pytest.mark.parametrize("dtype,tol", [(f64, 1e-12), (torch.float32, 1e-5)])
def test_reused_lookup_jacobian_is_grid_samples_backward(monkeypatch, dtype, tol):
    pm, _, _, T0, _ = _patches(dtype=dtype)
    pred, J = pm.predict_with_jacobian(T0)
    _plain_lookup(monkeypatch)
    pred0, J0 = pm.predict_with_jacobian(T0)
    assert torch.equal(pred.colour, pred0.colour)  # the forward is grid_sample itself
    scale = float(J0.abs().max())
    assert scale > 0.1 and float((J - J0).abs().max()) <= tol * scale


def test_trilinear_spatial_jacobian_on_cells_borders_and_block_edges():
    g = torch.Generator().manual_seed(0)
    atlas = torch.randn(1, 4, 6, 5, 14, dtype=f64, generator=g)
    c = torch.rand(400, 3, dtype=f64, generator=g) * 2 - 1
    c[:6] = torch.tensor([[1.0, 0.2, 0.3], [-1.0, 0.1, 0.1], [0.3, 1.0, -1.0], [2 / 13 - 1, 0.5, 0.5],
                          [0.0, 0.0, 0.0], [1 - 1e-9, -1 + 1e-9, 0.25]], dtype=f64)  # borders, a vertex
    c.requires_grad_(True)
    out = F.grid_sample(atlas, c.reshape(1, 1, 1, -1, 3), mode="bilinear", padding_mode="border", align_corners=True)
    J = trilinear_spatial_jacobian(atlas, c.detach())  # [N, 4, 3]
    for ch in range(4):
        (g_ref,) = torch.autograd.grad(out[0, ch].sum(), c, retain_graph=True)
        torch.testing.assert_close(J[:, ch], g_ref, rtol=0, atol=1e-12)
    # through the Function: three backward passes, one Jacobian, grid_sample's gradients
    calls = []
    real = baked_mod.trilinear_spatial_jacobian

    def counted(*a):
        calls.append(1)
        return real(*a)

    baked_mod.trilinear_spatial_jacobian = counted
    try:
        out2 = _ReusedBackwardLookup.apply(atlas, c)
        assert torch.equal(out2, out)
        w = torch.randn(4, 400, dtype=f64, generator=g)
        for ch in range(3):
            (g2,) = torch.autograd.grad((out2[0, :, 0, 0] * w).sum() + out2[0, ch].sum(), c, retain_graph=True)
            (g1,) = torch.autograd.grad((out[0, :, 0, 0] * w).sum() + out[0, ch].sum(), c, retain_graph=True)
            torch.testing.assert_close(g2, g1, rtol=0, atol=1e-12)
    finally:
        baked_mod.trilinear_spatial_jacobian = real
    assert len(calls) == 1


def test_cached_box_pyramid_is_box_pyramid_and_follows_the_content():
    crops._PYRAMID_CACHE.clear()
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (37, 50, 3), dtype=np.uint8)
    first = crops.cached_box_pyramid(img, 2)
    ref = crops.box_pyramid(img, 2)
    assert len(first) == 3 and all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(first, ref))
    assert crops.cached_box_pyramid(img.copy(), 2)[1] is first[1]  # same content: the cached levels
    more = crops.cached_box_pyramid(img, 4)  # more levels than cached: extended
    assert len(more) == 5 and all(np.array_equal(a, b) for a, b in zip(more, crops.box_pyramid(img, 4)))
    assert crops.cached_box_pyramid(img, 9)[-1].shape[:2] == crops.box_pyramid(img, 9)[-1].shape[:2]
    img[3, 4] = 255 - img[3, 4]  # changed in place: another key
    changed = crops.cached_box_pyramid(img, 2)
    assert not np.array_equal(changed[0], first[0]) and np.array_equal(changed[1], crops.box_pyramid(img, 2)[1])
    with pytest.raises(ValueError):
        changed[0][0, 0, 0] = 1.0  # shared levels are read-only
    f = rng.random((16, 16, 3)).astype(np.float32)
    crops.cached_box_pyramid(f, 1)
    f[0, 0, 0] = 2.0  # the caller's float image stays writable
    for k in range(crops.PYRAMID_CACHE_SIZE + 2):
        crops.cached_box_pyramid(np.full((8, 8, 3), k, np.uint8), 1)
    assert len(crops._PYRAMID_CACHE) == crops.PYRAMID_CACHE_SIZE


def test_extract_crops_same_with_cached_pyramid(monkeypatch):
    from nerfels.geometry import PinholeCamera

    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    depth = np.full((120, 160), 2.0, np.float32)
    cam = PinholeCamera(fx=130.0, fy=130.0, cx=79.5, cy=59.5, width=160, height=120)
    T_wn = np.tile(np.eye(4), (3, 1, 1))
    T_wn[:, :3, 3] = [[0.0, 0.0, 1.5], [0.3, -0.1, 2.0], [-0.2, 0.1, 6.0]]
    crops._PYRAMID_CACHE.clear()
    a = crops.extract_crops(rgb, depth, cam, np.eye(4), T_wn, 0.4, 16)
    monkeypatch.setattr(crops, "cached_box_pyramid", crops.box_pyramid)
    b = crops.extract_crops(rgb, depth, cam, np.eye(4), T_wn, 0.4, 16)
    assert a.level.max() >= 1  # a far crop samples a coarser level
    for name in ("rgb", "depth", "mask", "K_crop", "level", "ok"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
