"""The ``depth-lean`` inversion (issue 21, docs/results.md section 3.25): the texture fitted
on the final evaluation's samples (``fit_texture_weights``) against the texture fitted
with a render per step (``fit_texture``, the reference), the code and pose untouched; the
mean-code start; the memo keys of the presets before."""

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from nerfels.render import RenderConfig
from nerfels.render.decoder import DecoderConfig, NerfelDecoder
from nerfels.solve.inversion import (MEMO_VERSION, InversionConfig, feed_digest, fit_texture, fit_texture_weights,
                                     frozen_samples, inversion_key, invert_nerfel, invert_nerfels, mean_code)

from .test_inversion import PlaneScene

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TEX = 8


@pytest.fixture(scope="module")
def plane():
    return PlaneScene()


@pytest.fixture(scope="module")
def decoder():
    """A textured decoder with its initial (seeded) weights: the identities tested hold for
    any weights; its density is high enough that the texture changes the crop's colour."""
    torch.manual_seed(3)
    dec = NerfelDecoder(DecoderConfig.preset("cpu").replace(code_dim=16, texture_res=TEX))
    with torch.no_grad():
        dec.coarse.density_head.bias.fill_(2.0)
    return dec.eval()


def _code(seed=0, d=16):
    return torch.nn.functional.normalize(torch.randn(d, generator=torch.Generator().manual_seed(seed)), dim=0)



def key_as_stored_then(model: str, crop, config: dict) -> str:
    """``inversion_key``'s digest written out by hand for a stored ``config`` dict (the fields
    of an older ``InversionConfig``), so that a key computed today can be checked against
    the one an older inversion cache holds."""
    h = hashlib.sha256()
    h.update(json.dumps({"version": MEMO_VERSION, "model": model, "config": config, "radius": float(crop.radius)},
                        sort_keys=True).encode())
    for name in ("rgb", "depth", "mask", "classes", "rays_d", "center_cam", "K_crop"):
        feed_digest(h, name, getattr(crop, name))
    feed_digest(h, "up_cam", None)
    return h.hexdigest()

def test_weights_fit_equals_the_render_fit(plane, decoder):
    """Same closed-form start, objective and Adam steps: the two fits agree to float32
    rounding, and both lower the crop's error by more than a third."""
    crop = plane.crop()
    render = RenderConfig(radius=crop.radius, n_coarse=16, n_fine=0, density_noise_std=0.0)
    code, T = _code(), plane.T_gt
    ref_tex, ref_before, ref_after = fit_texture(decoder, crop, code, T, TEX, render, iters=10, background=0.0)
    samples = frozen_samples(decoder, crop, code, T, render)
    assert samples.x.shape[:2] == samples.weights.shape == samples.logit.shape[:2]
    assert samples.rgb.shape == (crop.loss_pixels.numel(), 3)
    tex, before, after = fit_texture_weights(crop, samples, T, TEX, iters=10, background=0.0)
    assert before == pytest.approx(ref_before, rel=1e-6)
    assert after == pytest.approx(ref_after, rel=1e-4)
    assert torch.allclose(tex, ref_tex, atol=2e-4)
    assert after < 0.66 * before
    # a grey background enters both the same way
    ref_g = fit_texture(decoder, crop, code, T, TEX, render, iters=4, background=0.5)
    got_g = fit_texture_weights(crop, samples, T, TEX, iters=4, background=0.5)
    assert got_g[1] == pytest.approx(ref_g[1], rel=1e-6) and got_g[2] == pytest.approx(ref_g[2], rel=1e-4)


def _render(crop):
    return RenderConfig(radius=crop.radius, n_coarse=16, n_fine=0)


@pytest.mark.parametrize("seed", [0, 1])
def test_lean_preset_is_depth_fast_with_the_weights_fit(plane, decoder, seed):
    """The code and pose are depth-fast's bit for bit (the final evaluation only keeps its
    samples); the texture and the reported errors agree to rounding."""
    lean, fast = InversionConfig.preset("depth-lean", seed=seed), InversionConfig.preset("depth-fast", seed=seed)
    assert lean.replace(texture_solver="render") == fast and lean.texture_solver == "weights"
    crop = plane.crop()
    a = invert_nerfel(decoder, crop, lean, _render(crop), up_cam=plane.up)
    b = invert_nerfel(decoder, crop, fast, _render(crop), up_cam=plane.up)
    assert torch.equal(a.code, b.code) and torch.equal(a.T_cam_nerfel, b.T_cam_nerfel)
    assert np.array_equal(a.loss_history, b.loss_history) and a.loss_final == b.loss_final
    assert a.photometric_error_base == pytest.approx(b.photometric_error_base, rel=1e-5)
    assert a.photometric_error == pytest.approx(b.photometric_error, rel=1e-4)
    assert torch.allclose(a.texture, b.texture, atol=2e-4)
    assert a.photometric_error < 0.8 * a.photometric_error_base


def test_weights_fit_picks_the_best_of_several_hypotheses(plane, decoder):
    """With several survivors the samples of the returned hypothesis are fitted (the
    texture equals the render fit at that hypothesis's code and pose); the batched solve
    keeps the same samples."""
    crop = plane.crop()
    cfg = InversionConfig.preset("cpu", n_hypotheses=4, iters=3, prune_every=0, ray_budget=256, texture_iters=5,
                                 texture_res=TEX, texture_solver="weights")
    a = invert_nerfel(decoder, crop, cfg, _render(crop), up_cam=plane.up)
    b = invert_nerfel(decoder, crop, cfg.replace(texture_solver="render"), _render(crop), up_cam=plane.up)
    assert torch.equal(a.T_cam_nerfel, b.T_cam_nerfel) and a.hypothesis == b.hypothesis
    assert torch.allclose(a.texture, b.texture, atol=2e-4)
    assert a.photometric_error == pytest.approx(b.photometric_error, rel=1e-4)
    batch = invert_nerfels(decoder, [crop, plane.crop()], [cfg, cfg.replace(seed=1)], _render(crop), up_cam=plane.up)
    assert torch.allclose(batch[0].texture, a.texture, atol=1e-3)
    assert batch[0].photometric_error == pytest.approx(a.photometric_error, rel=1e-3)


def test_mean_code_start(plane, decoder):
    """``code_init="mean"`` starts at the training codes' normalised mean (a textured
    model's latents: their code part); without training codes, at the random code."""
    g = torch.Generator().manual_seed(5)
    latents = torch.randn(7, 16 + 3 * TEX * TEX, generator=g) + 0.5
    m = mean_code(latents, 16)
    expect = latents[:, :16].double().mean(0)
    assert torch.allclose(m.double(), expect / expect.norm(), atol=1e-6) and abs(float(m.norm()) - 1) < 1e-6
    crop = plane.crop()
    cfg = InversionConfig.preset("depth-lean", iters=0, code_init="mean")
    res = invert_nerfel(decoder, crop, cfg, _render(crop), train_codes=latents, up_cam=plane.up)
    assert torch.allclose(res.code, m, atol=1e-6)
    rand = invert_nerfel(decoder, crop, cfg, _render(crop), up_cam=plane.up)
    plain = invert_nerfel(decoder, crop, cfg.replace(code_init="random"), _render(crop), up_cam=plane.up)
    assert torch.equal(rand.code, plain.code)


def test_memo_keys_of_the_presets_before_are_kept(plane):
    """The fields added for this (``texture_solver``, ``step_coarse``, ``code_init``) enter
    a key only away from their defaults: a ``depth-fast`` inversion stored before them is still found."""
    crop = plane.crop()
    cfg = InversionConfig.preset("depth-fast")
    # the config as stored then: none of the later fields (depth_spread_weight: §3.81's, likewise)
    old = {k: v for k, v in cfg.to_dict().items()
           if k not in ("texture_solver", "step_coarse", "code_init", "depth_spread_weight")}
    stored = key_as_stored_then("m", crop, old)
    assert inversion_key("m", crop, cfg) == stored
    assert inversion_key("m", crop, cfg.replace(texture_solver="weights")) != stored
    assert inversion_key("m", crop, cfg.replace(code_init="mean")) != stored
    assert inversion_key("m", crop, cfg.replace(step_coarse=8)) != stored


def test_the_textured_default_is_depth_lean():
    """The ``nerfels`` method inverts a textured model's Nerfels with ``depth-lean``."""
    from nerfels.methods.nerfels import PATCH_DEFAULTS, inversion_config
    from nerfels.train import load_model

    path = Path(__file__).resolve().parents[2] / "assets" / "models" / "hololens-000" / "model.pt"
    model = load_model(path)
    assert model.config.decoder.texture_res > 0
    cfg = inversion_config(dict(PATCH_DEFAULTS), model)
    assert dataclasses.replace(cfg, crop_size=32) == InversionConfig.preset("depth-lean").replace(crop_size=32)
    assert cfg.texture_solver == "weights"


def test_step_coarse_changes_only_the_steps_samples(plane, decoder):
    """``step_coarse`` renders the optimisation steps with fewer samples per ray; the
    final evaluation, and the samples the texture is fitted on, keep ``n_coarse``;
    ``step_coarse = n_coarse`` is the inversion without it, bit for bit."""
    from nerfels.solve.inversion import _prepare

    crop = plane.crop()
    cfg = InversionConfig.preset("depth-lean")
    same = invert_nerfel(decoder, crop, cfg.replace(step_coarse=cfg.n_coarse), _render(crop), up_cam=plane.up)
    plain = invert_nerfel(decoder, crop, cfg, _render(crop), up_cam=plane.up)
    assert torch.equal(same.code, plain.code) and torch.equal(same.texture, plain.texture)
    inv, _, _ = _prepare(decoder, crop, cfg.replace(step_coarse=4), _render(crop), 0.0, plane.up, None, None, None)
    assert inv.render_steps.n_coarse == 4 and inv.render.n_coarse == 16
    inv.run.run()
    assert inv.kept[2].weights.shape[-1] == 16  # the final evaluation's samples
    assert not np.array_equal(inv.history, plain.loss_history)  # the steps saw other samples
    fewer = invert_nerfel(decoder, crop, cfg.replace(step_coarse=4), _render(crop), up_cam=plane.up)
    assert np.array_equal(fewer.loss_history, inv.history) and fewer.texture.shape == plain.texture.shape


def test_texture_options_reach_the_inversion_config():
    """``inversion_texture_res`` / ``inversion_texture_iters`` set the test-time texture's
    side and steps (-1, the defaults: the preset's); the memo key of the defaults is kept."""
    from nerfels.methods.nerfels import PATCH_DEFAULTS, inversion_config
    from nerfels.train import load_model

    path = Path(__file__).resolve().parents[2] / "assets" / "models" / "hololens-000" / "model.pt"
    model = load_model(path)
    base = inversion_config(dict(PATCH_DEFAULTS), model)
    cfg = inversion_config(dict(PATCH_DEFAULTS, inversion_texture_res=64, inversion_texture_iters=30), model)
    assert (cfg.texture_res, cfg.texture_iters) == (64, 30)
    assert dataclasses.replace(cfg, texture_res=base.texture_res, texture_iters=base.texture_iters) == base
    assert (base.texture_res, base.texture_iters) == (32, 10)
