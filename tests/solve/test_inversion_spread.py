"""The inversion's spread term (``InversionConfig.depth_spread_weight``, docs/results.md
§3.81): on a hand-made crop and rendering against the closed form of two humps of weight
about the depth, its gradient through the render by float64 central differences, weight 0
bit-identical to the loss without the term (never computed, the memo key of the stored
results kept), the batched solve equal to one Nerfel at a time with it on, the ``nerfels``
method's options reaching the config, and on the exact synthetic room that the heavier
depth and spread terms bring the inverted surface nearer the exact depth."""

from pathlib import Path

import numpy as np
import pytest
import torch

from nerfels.render import RenderConfig, RenderOutput
from nerfels.render.crops import INSIDE
from nerfels.render.decoder import DecoderConfig, NerfelDecoder
from nerfels.solve import inversion as inversion_module
from nerfels.solve.inversion import (InversionConfig, NerfelInversion, crop_from_arrays, inversion_key, invert_nerfel,
                                     invert_nerfels)

from .test_inversion import PlaneField, PlaneScene
from .test_inversion_lean import key_as_stored_then

pytestmark = pytest.mark.usefixtures("one_torch_thread")
f64 = torch.float64


@pytest.fixture(scope="module")
def plane():
    return PlaneScene()


@pytest.fixture(scope="module")
def decoder():
    """A textured decoder with seeded initial weights (the identities hold for any weights),
    dense enough that its weights lie on both sides of the crop's depth."""
    torch.manual_seed(3)
    dec = NerfelDecoder(DecoderConfig.preset("cpu").replace(code_dim=16, texture_res=8))
    with torch.no_grad():
        dec.coarse.density_head.bias.fill_(2.0)
    return dec.eval()


def _render(crop):
    return RenderConfig(radius=crop.radius, n_coarse=16, n_fine=0)


# ---------------------------------------------------------------- a hand-made crop


def _hand_crop():
    """A 4 x 4 crop of the sphere of radius 0.3 at 1 m: the left half a surface at depths
    0.95 / 1.0 / 1.05 m (inside), the right half a wall at 3 m (free)."""
    S = 4
    depth = np.full((S, S), 3.0, np.float32)
    depth[:, :2] = np.array([0.95, 1.0, 1.05, 1.0], np.float32)[:, None]
    mask = np.zeros((S, S), bool)
    mask[:, :2] = True
    K = np.array([8.0, 8.0, 1.5, 1.5])  # the 4 pixels span +-0.19 at z = 1: every ray meets the sphere
    return crop_from_arrays(np.zeros((S, S, 3), np.uint8), depth, mask, K, np.array([0.0, 0.0, 1.0]), 0.3)


def _inversion(crop, cfg, H=2):
    T0 = torch.eye(4, dtype=f64).expand(H, 4, 4).clone()
    T0[:, :3, 3] = crop.center_cam
    code0 = torch.nn.functional.normalize(torch.ones(H, 3, dtype=f64), dim=-1)
    return NerfelInversion(PlaneField(), crop, cfg, RenderConfig(radius=crop.radius, n_coarse=8, n_fine=0), T0,
                           torch.zeros(H, 6, dtype=f64), code0)


def test_the_term_on_a_hand_made_crop_is_the_closed_form():
    """Hypothesis 0 puts weight 1/2 at ``z - a`` and ``z + a`` on every ray (the depth term
    pays 0, the spread term ``a``); hypothesis 1 weight 0.8 at ``z + b`` (one-sided: both pay
    ``0.8 b``).  Free rays carry weight too and pay nothing in either term; the mean is over
    the crop's inside pixels; the total gains exactly ``w`` times the term."""
    crop = _hand_crop()
    assert int((crop.classes == INSIDE).sum()) == 8 and crop.loss_pixels.numel() == 16
    a, b, w, dw = 0.04, 0.03, 1.5, 0.5
    inv = _inversion(crop, InversionConfig(depth_weight=dw, depth_spread_weight=w))
    pix = crop.loss_pixels
    A, n = 2, pix.numel()
    z = inv.depth_all[pix].double()  # [n] the crop's depth (3 m on the free rays)
    t = torch.stack([torch.stack([z - a, z + a, z + b], -1), torch.stack([z - a, z + a, z + b], -1)])  # [A, n, 3]
    wts = torch.zeros(A, n, 3, dtype=f64)
    wts[0, :, 0] = wts[0, :, 1] = 0.5
    wts[1, :, 2] = 0.8
    out = RenderOutput(rgb=torch.zeros(A * n, 3, dtype=f64), alpha=wts.sum(-1).reshape(-1),
                       t=(wts * t).sum(-1).reshape(-1), mask=torch.ones(A * n, dtype=torch.bool),
                       weights=wts.reshape(A * n, 3), t_samples=t.reshape(A * n, 3),
                       ray_index=torch.arange(A * n), nerfel_index=torch.arange(A * n))
    spread = inv.spread_of(out, A, pix)
    assert spread.shape == (A, n)
    assert torch.allclose(spread[0], torch.full((n,), a, dtype=f64), atol=1e-12)  # free rays too, before the mask
    assert torch.allclose(spread[1], torch.full((n,), 0.8 * b, dtype=f64), atol=1e-12)
    terms, _ = inv.terms_of(out.rgb.reshape(A, n, 3), out.alpha.reshape(A, n), out.t.reshape(A, n), pix, spread)
    assert terms.spread.tolist() == pytest.approx([a, 0.8 * b], abs=1e-12)
    assert terms.depth.tolist() == pytest.approx([0.0, 0.8 * b], abs=1e-12)
    plain = 1.0 * terms.photometric + 0.5 * terms.alpha + dw * terms.depth
    assert torch.allclose(terms.total - plain, torch.tensor([w * a, w * 0.8 * b], dtype=f64), atol=1e-12)
    # the inside mean: moving the free rays' weight changes the alpha term only
    wts2 = wts.clone()
    free = ~inv.inside_all[pix]
    wts2[0, free, 0] = 0.9
    out2 = RenderOutput(rgb=out.rgb, alpha=wts2.sum(-1).reshape(-1), t=(wts2 * t).sum(-1).reshape(-1),
                        mask=out.mask, weights=wts2.reshape(A * n, 3), t_samples=out.t_samples,
                        ray_index=out.ray_index, nerfel_index=out.nerfel_index)
    terms2, _ = inv.terms_of(out2.rgb.reshape(A, n, 3), out2.alpha.reshape(A, n), out2.t.reshape(A, n), pix,
                             inv.spread_of(out2, A, pix))
    assert torch.equal(terms2.spread, terms.spread) and not torch.equal(terms2.alpha, terms.alpha)


def test_the_terms_gradient_by_central_differences(plane):
    """d(spread)/d(pose) through the renderer (sphere entry and exit, samples, compositing)
    in float64 against central differences in every twist component; the total's gradient
    gains exactly ``w`` times it."""
    crop = plane.crop()
    T0 = plane.T_gt.clone()[None]
    T0[0, :3, 3] += torch.tensor([0.01, -0.01, 0.02], dtype=f64)  # off the plane: the weight on one side
    code0 = plane.code[None].clone()
    render = RenderConfig(radius=crop.radius, n_coarse=24, n_fine=0, density_noise_std=0.0)
    xi0 = torch.tensor([[0.02, -0.01, 0.03, 0.0, 0.0, 0.0]], dtype=f64)
    w = 2.0

    def make(weight):
        return NerfelInversion(PlaneField(), crop, InversionConfig(depth_spread_weight=weight, depth_weight=0.5),
                               render, T0, xi0, code0)

    inv = make(w)
    pix = crop.loss_pixels[::3]
    terms, _ = inv.render_terms(inv.alive, pix)
    g_omega, g_v = torch.autograd.grad(terms.spread.sum(), [inv.omega, inv.v])
    grad = torch.cat([g_omega, g_v], -1)[0]
    assert float(grad.abs().max()) > 1e-3  # the term depends on the pose here
    eps = 1e-6
    fd = torch.zeros(6, dtype=f64)
    for k in range(6):
        vals = []
        for s in (eps, -eps):
            with torch.no_grad():
                (inv.omega if k < 3 else inv.v)[0, k % 3] += s
            with torch.no_grad():
                vals.append(float(inv.render_terms(inv.alive, pix)[0].spread.sum()))
                (inv.omega if k < 3 else inv.v)[0, k % 3] -= s
        fd[k] = (vals[0] - vals[1]) / (2 * eps)
    assert torch.allclose(grad, fd, rtol=1e-5, atol=1e-8), (grad, fd)
    # the total's gradient: the weight-0 total's plus w times the term's
    on, off = make(w), make(0.0)
    g_on = torch.autograd.grad(on.render_terms(on.alive, pix)[0].total.sum(), [on.omega, on.v])
    g_off = torch.autograd.grad(off.render_terms(off.alive, pix)[0].total.sum(), [off.omega, off.v])
    assert torch.allclose(torch.cat(g_on, -1) - torch.cat(g_off, -1), w * grad[None], rtol=1e-9, atol=1e-12)


# ---------------------------------------------------------------- weight 0 is the loss before


def test_weight_zero_never_computes_the_term_and_keeps_the_loss(plane, decoder, monkeypatch):
    """At 0 (every preset) ``weight_spread`` is never called, every step's total is the
    loss without the term (its three weighted parts, bit for bit), the events' losses are
    the keys they were, and the result equals the explicit ``depth_spread_weight=0.0``'s."""
    crop = plane.crop()
    cfg = InversionConfig.preset("depth-lean")
    assert cfg.depth_spread_weight == 0.0
    assert all(InversionConfig.preset(p).depth_spread_weight == 0.0 for p in inversion_module.PRESETS)
    ref = invert_nerfel(decoder, crop, cfg, _render(crop), up_cam=plane.up)

    def refuse(*a, **k):
        raise AssertionError("weight_spread computed at weight 0")

    monkeypatch.setattr(inversion_module, "weight_spread", refuse)
    seen = []
    original = NerfelInversion.terms_of

    def spy(self, rgb, alpha, t, pix, spread=None):
        terms, pred = original(self, rgb, alpha, t, pix, spread)
        c = self.config
        old = c.rgb_weight * terms.photometric + c.alpha_weight * terms.alpha + c.depth_weight * terms.depth
        seen.append(torch.equal(terms.total, old) and terms.spread is None)
        return terms, pred

    monkeypatch.setattr(NerfelInversion, "terms_of", spy)
    from nerfels.solve.events import Recorder, StepState

    rec = Recorder()
    got = invert_nerfel(decoder, crop, cfg.replace(depth_spread_weight=0.0), _render(crop), up_cam=plane.up,
                        observers=[rec])
    assert seen and all(seen)
    assert torch.equal(got.code, ref.code) and torch.equal(got.T_cam_nerfel, ref.T_cam_nerfel)
    assert torch.equal(got.texture, ref.texture) and np.array_equal(got.loss_history, ref.loss_history)
    steps = [e for e in rec.events if isinstance(e, StepState)]
    assert steps and all(set(e.losses) == {"total", "photometric", "alpha", "depth", "mean_total", "alive"}
                         for e in steps)
    batch = invert_nerfels(decoder, [crop], [cfg], _render(crop), up_cam=plane.up)  # the batch path: no term either
    assert torch.allclose(batch[0].code, ref.code, atol=1e-5)


def test_the_memo_key_names_the_term_only_when_on(plane):
    """A key at weight 0 is the key of a config without the field (every stored inversion
    is still found); any other weight changes it."""
    crop = plane.crop()
    cfg = InversionConfig.preset("depth-lean")
    # the config as stored before the term (and before the other later fields at their defaults;
    # depth-lean's texture_solver is not its default, so it is in the key)
    old = {k: v for k, v in cfg.to_dict().items() if k not in ("step_coarse", "code_init", "depth_spread_weight")}
    stored = key_as_stored_then("m", crop, old)
    assert inversion_key("m", crop, cfg) == stored
    assert inversion_key("m", crop, cfg.replace(depth_spread_weight=0.0)) == stored
    assert inversion_key("m", crop, cfg.replace(depth_spread_weight=1.0)) != stored
    assert inversion_key("m", crop, cfg.replace(depth_weight=2.0)) != stored


def test_the_batch_equals_one_by_one_with_the_term(plane, decoder):
    """``invert_nerfels`` (one render call for all Nerfels) gives each Nerfel what
    ``invert_nerfel`` gives it with the spread term on, up to a larger product's rounding;
    and the term changes the inversion."""
    crop = plane.crop()
    cfg = InversionConfig.preset("depth-lean", depth_spread_weight=2.0, iters=8)
    one = [invert_nerfel(decoder, crop, cfg.replace(seed=s), _render(crop), up_cam=plane.up) for s in (0, 1)]
    both = invert_nerfels(decoder, [crop, crop], [cfg, cfg.replace(seed=1)], _render(crop), up_cam=plane.up)
    for a, b in zip(one, both):
        assert torch.allclose(a.code, b.code, atol=1e-5) and torch.allclose(a.T_cam_nerfel, b.T_cam_nerfel, atol=1e-6)
        assert a.loss_final == pytest.approx(b.loss_final, rel=1e-4)
    off = invert_nerfel(decoder, crop, cfg.replace(depth_spread_weight=0.0), _render(crop), up_cam=plane.up)
    assert not torch.equal(off.code, one[0].code)


def test_the_options_reach_the_inversion_config():
    """``inversion_depth_weight``, ``inversion_depth_spread``, ``inversion_lr_code`` and
    ``inversion_code_init`` set their fields; negative (the defaults) and empty keep the
    preset's, so the defaults' config is ``depth-lean``'s as before."""
    from nerfels.methods.nerfels import PATCH_DEFAULTS, inversion_config
    from nerfels.train import load_model

    path = Path(__file__).resolve().parents[2] / "assets" / "models" / "hololens-000" / "model.pt"
    model = load_model(path)
    base = inversion_config(dict(PATCH_DEFAULTS), model)
    assert base == InversionConfig.preset("depth-lean").replace(crop_size=base.crop_size)
    cfg = inversion_config(dict(PATCH_DEFAULTS, inversion_depth_weight=8.0, inversion_depth_spread=1.0,
                                inversion_lr_code=0.2, inversion_code_init="mean"), model)
    assert (cfg.depth_weight, cfg.depth_spread_weight, cfg.lr_code, cfg.code_init) == (8.0, 1.0, 0.2, "mean")
    assert cfg.replace(depth_weight=0.5, depth_spread_weight=0.0, lr_code=0.1, code_init="random") == base
    zero = inversion_config(dict(PATCH_DEFAULTS, inversion_depth_weight=0.0), model)
    assert zero.depth_weight == 0.0  # 0 is a weight, not "the preset's"


def test_a_negative_weight_is_refused():
    from nerfels.errors import ConfigError

    with pytest.raises(ConfigError, match="depth_spread_weight"):
        InversionConfig(depth_spread_weight=-1.0)


# ---------------------------------------------------------------- the exact synthetic room


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """The session's tiny room model (``tests/methods/conftest.py``: 8 Nerfels, 12 x 12
    crops, a 3 x 64 decoder trained 400 steps) and its mined set (exact depth)."""
    from nerfels.train.checkpoint import load_model
    from tests.helpers import tiny_room
    from tests.methods.conftest import make_nerfels_scene

    scene = make_nerfels_scene(tmp_path_factory.getbasetemp())
    _, mined = tiny_room(tmp_path_factory.getbasetemp())
    return mined, load_model(scene.model)


def _inverted_density(model, mined, rows, cfg):
    """The density of each crop of ``rows`` rendered with the Nerfel inverted from it alone:
    ``scripts/invloss19.py``'s measure (table 1 of docs/results.md §3.81)."""
    from tests.helpers import load_script

    script = load_script("invloss19")
    results, keep, _ = script.inverted(model, mined, rows, cfg)
    assert keep == [int(r) for r in rows]  # every crop inverted
    return script.inverted_density(model, mined, results, keep)


def test_heavier_depth_terms_bring_the_inverted_surface_to_the_exact_depth(tiny_model):
    """On the synthetic room (exact depth), every crop inverted alone in 16 steps of 256
    rays (``depth-lean`` at 16 steps): a depth weight of 8 (the preset's 0.5) brings the
    expected depth nearer ``z*`` (median ``|E t - z*|``; measured 0.74 against 0.91 cm on the
    40 crops, 0.81x), and a spread weight of 4 the weight itself (median ``E|t - z*|``, 2.71
    against 3.20 cm, 0.85x; its weights' sd 3.49 against 4.04 cm)."""
    mined, model = tiny_model
    rows = np.arange(len(mined.rgb))
    base = InversionConfig.preset("depth-lean", crop_size=mined.crop_size, iters=16)
    plain = _inverted_density(model, mined, rows, base)
    heavy = _inverted_density(model, mined, rows, base.replace(depth_weight=8.0))
    spread = _inverted_density(model, mined, rows, base.replace(depth_spread_weight=4.0))
    assert heavy.depth_error_median < 0.9 * plain.depth_error_median
    assert spread.w1_median < 0.9 * plain.w1_median
    assert spread.sd_median < 0.9 * plain.sd_median


def test_the_cross_view_metric_gives_the_inversion_the_training_codes(tiny_model, monkeypatch):
    """``cross_view_psnr`` hands the model's training codes to the inversion, so a config's
    mean-code start (``code_init="mean"``, table 1's ``*mean`` rows) is the mean code there
    too (before: no codes, and the start fell back to the random code); the random start's
    figures are unchanged by it (the codes only feed the nearest-code report)."""
    from nerfels.eval.crossview import cross_view_psnr

    mined, model = tiny_model
    cfg = InversionConfig.preset("depth-lean", crop_size=mined.crop_size, iters=0)
    rand = cross_view_psnr(model, mined, per_bin=1, inversion=cfg)[0]
    seen = []
    original = inversion_module.invert_nerfel

    def spy(*args, **kw):
        seen.append(kw.get("train_codes"))
        return original(*args, **kw)

    monkeypatch.setattr(inversion_module, "invert_nerfel", spy)
    mean = cross_view_psnr(model, mined, per_bin=1, inversion=cfg.replace(code_init="mean"))[0]
    assert seen and all(c is model.codes for c in seen)
    again = cross_view_psnr(model, mined, per_bin=1, inversion=cfg)[0]
    assert again.nerfel == rand.nerfel and again.pairs == rand.pairs
    assert mean.nerfel != rand.nerfel  # the mean code renders otherwise than the random one


def test_the_batch_gives_each_nerfel_the_spread_about_its_own_crops_depth(plane, decoder):
    """Two Nerfels whose crops differ only in depth (the second's surface 3 cm farther), in one
    ``invert_nerfels`` call: each gets what it gets alone, so each Nerfel's spread term is
    measured about its own crop's depth (the batch's one render holds every Nerfel's rays)."""
    import dataclasses

    near = plane.crop()
    far = dataclasses.replace(near, depth=torch.where(near.depth > 0, near.depth + 0.03, near.depth))
    cfg = InversionConfig.preset("depth-lean", depth_spread_weight=2.0, iters=8)
    one = [invert_nerfel(decoder, c, cfg.replace(seed=s), _render(c), up_cam=plane.up)
           for c, s in ((near, 0), (far, 1))]
    both = invert_nerfels(decoder, [near, far], [cfg, cfg.replace(seed=1)], _render(near), up_cam=plane.up)
    for a, b in zip(one, both):
        assert torch.allclose(a.code, b.code, atol=1e-5) and torch.allclose(a.T_cam_nerfel, b.T_cam_nerfel, atol=1e-6)
        assert a.loss_final == pytest.approx(b.loss_final, rel=1e-4)
    assert not torch.allclose(one[0].code, one[1].code, atol=1e-4)  # the depths make a difference


def test_each_steps_losses_are_the_best_hypothesis_own_terms(plane, decoder):
    """With several hypotheses and the spread on, every step's reported ``total`` is the
    weighted sum of the reported terms, ``spread`` among them: all of one hypothesis, the
    best one (hypothesis 0 is not the best at every step here)."""
    from nerfels.solve.events import Recorder, StepState

    crop = plane.crop()
    cfg = InversionConfig.preset("depth-lean", depth_spread_weight=1.5, iters=6, n_hypotheses=4, init="cone")
    rec = Recorder()
    invert_nerfel(decoder, crop, cfg, _render(crop), up_cam=plane.up, observers=[rec])
    steps = [e for e in rec.events if isinstance(e, StepState)]
    assert steps
    best_not_first = 0
    for e in steps:
        L = e.losses
        parts = (cfg.rgb_weight * L["photometric"] + cfg.alpha_weight * L["alpha"] + cfg.depth_weight * L["depth"]
                 + cfg.depth_spread_weight * L["spread"])
        assert L["total"] == pytest.approx(parts, rel=1e-6, abs=1e-9), e.step
        alive = np.isfinite(e.patch_losses)
        best_not_first += int(np.nanargmin(np.where(alive, e.patch_losses, np.nan)) != 0)
    assert best_not_first > 0
