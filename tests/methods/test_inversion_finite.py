"""Never a NaN Nerfel (``solve.inversion``, "Never a NaN Nerfel"): an inversion whose
code or canonical pose comes out non-finite -- a crop with a NaN colour, a model whose
weights are NaN, a memo holding such a result -- raises ``InversionError`` with one line
naming the Nerfel and the part, and the ``nerfels`` method fails that pair with that
reason instead of handing NaN to the bake and the refinement (the same pair with the
model as trained is `ok`: test_nerfels_method.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from nerfels.data.readers import open_sequence
from nerfels.methods import MethodContext, get_method
from nerfels.methods.memo import InversionMemo
from nerfels.solve.inversion import (InversionConfig, InversionError, check_finite, inversion_key, invert_keypoints,
                                     invert_nerfel, reference_crop)

from ..solve.test_inversion import PlaneScene, _codes

FAST = {"preset": "paper", "iters": 5, "inversion_iters": 4, "inversion_hypotheses": 2, "patch_size": 8}


@pytest.fixture(scope="module")
def plane():
    return PlaneScene()


def test_a_crop_with_a_nan_colour_fails_the_nerfel_with_one_line(plane):
    crop = plane.crop(16)
    cfg = InversionConfig(iters=4, ray_budget=None, prune_every=0, crop_size=16, n_hypotheses=2)
    ok = invert_nerfel(plane.field, crop, cfg, plane.render, up_cam=plane.up, code0=_codes(2))
    assert check_finite(ok) is ok  # a finite result passes untouched
    from nerfels.render.crops import INSIDE

    rgb = crop.rgb.clone()
    inside = torch.nonzero(crop.classes.reshape(-1) == INSIDE)[:, 0]
    rgb.view(-1, 3)[int(inside[len(inside) // 2])] = float("nan")  # one inside pixel's colour
    bad = dataclasses.replace(crop, rgb=rgb)
    with pytest.raises(InversionError) as info:
        invert_nerfel(plane.field, bad, cfg, plane.render, up_cam=plane.up, code0=_codes(2), nerfel=7)
    msg = str(info.value)
    assert "\n" not in msg and "Nerfel 7" in msg and "non-finite" in msg
    assert "code" in msg or "canonical pose" in msg


def test_check_finite_names_the_part_and_counts_it(plane):
    cfg = InversionConfig(iters=2, ray_budget=None, prune_every=0, crop_size=16, n_hypotheses=1)
    res = invert_nerfel(plane.field, plane.crop(16), cfg, plane.render, up_cam=plane.up, code0=_codes(1))
    T = res.T_cam_nerfel.clone()
    T[0, 3] = float("inf")
    with pytest.raises(InversionError, match=r"Nerfel 3 at \(1, 2\) gave a non-finite canonical pose .*1 of 16 "):
        check_finite(res.copy(T_cam_nerfel=T), 3, "at (1, 2)")
    code = res.code.clone()
    code[:] = float("nan")
    with pytest.raises(InversionError, match=r"the Nerfel gave a non-finite code \(3 of 3 "):
        check_finite(res.copy(code=code))


def _nan_model(scene):
    """The scene's model, loaded afresh, with one decoder weight matrix NaN."""
    from nerfels.train import load_model

    model = load_model(scene.model)
    weight = next(p for p in model.decoder.parameters() if p.dim() == 2)
    with torch.no_grad():
        weight.fill_(float("nan"))
    return model


@pytest.mark.parametrize("batch", [False, True])
def test_a_model_with_nan_weights_raises_for_the_keypoints(nerfels_scene, batch):
    seq = open_sequence(nerfels_scene.seq)
    ref = seq[0]
    model = _nan_model(nerfels_scene)
    from nerfels.geometry.camera import PinholeCamera

    cam = PinholeCamera.from_K(ref.K, ref.width, ref.height)
    v, u = np.nonzero(np.isfinite(ref.depth) & (ref.depth > 0.5))
    xy = np.array([[u[len(u) // 2], v[len(v) // 2]]], np.float64)
    z = ref.depth[v[len(v) // 2], u[len(u) // 2]][None].astype(np.float64)
    cfg = InversionConfig.preset("cpu", iters=3, n_hypotheses=2, crop_size=12)
    with pytest.raises(InversionError, match=r"Nerfel 0 (at step \d+ )?gave a non-finite"):
        invert_keypoints(model, ref.rgb, ref.depth, cam, xy, z, cfg, skip_unusable=True, batch=batch)


def test_the_nerfels_method_fails_the_pair_with_the_reason(nerfels_scene):
    seq = open_sequence(nerfels_scene.seq)
    ref, query = seq[0], seq[1]
    ctx = MethodContext(features="gt", keypoint_noise_px=1.0, seed=3, model_path=nerfels_scene.model, options=FAST)
    method = get_method("nerfels", ctx)
    nan = _nan_model(nerfels_scene)
    method.patches.model.decoder.load_state_dict(nan.decoder.state_dict())
    res = method.estimate(ref, query)
    assert res.status == "failed" and res.T_query_ref is None
    assert "\n" not in res.reason and "non-finite" in res.reason and "Nerfel" in res.reason
    assert "refine" not in res.seconds  # nothing was refined on NaN Nerfels


def test_a_memo_holding_a_non_finite_result_is_not_reused(nerfels_scene):
    """A stored result (e.g. an inversion cache written before this check) is checked
    before it is handed out."""
    seq = open_sequence(nerfels_scene.seq)
    ref = seq[0]
    from nerfels.geometry.camera import PinholeCamera
    from nerfels.train import load_model

    model = load_model(nerfels_scene.model)
    cam = PinholeCamera.from_K(ref.K, ref.width, ref.height)
    v, u = np.nonzero(np.isfinite(ref.depth) & (ref.depth > 0.5))
    xy = np.array([[u[len(u) // 3], v[len(v) // 3]]], np.float64)
    z = ref.depth[v[len(v) // 3], u[len(u) // 3]][None].astype(np.float64)
    cfg = InversionConfig.preset("cpu", iters=2, n_hypotheses=1, crop_size=12)
    memo = InversionMemo().bind(model)
    (first,) = invert_keypoints(model, ref.rgb, ref.depth, cam, xy, z, cfg, memo=memo)
    (again,) = invert_keypoints(model, ref.rgb, ref.depth, cam, xy, z, cfg, memo=memo)
    assert again.reused and torch.equal(again.code, first.code)
    crop = reference_crop(ref.rgb, ref.depth, cam, xy[0], float(z[0]), model.radius, cfg.crop_size,
                          antialias=cfg.antialias)
    key = inversion_key(memo.model_digest, crop, cfg.replace(seed=cfg.seed), None)
    assert memo.get(key) is not None  # the key invert_keypoints stored under
    code = first.code.clone()
    code[0] = float("nan")
    memo.put(key, first.copy(code=code))
    with pytest.raises(InversionError, match="Nerfel 0 \\(reused from the inversion memo\\) gave a non-finite code"):
        invert_keypoints(model, ref.rgb, ref.depth, cam, xy, z, cfg, memo=memo)
