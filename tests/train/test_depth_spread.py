"""The depth-spread term (``TrainConfig.depth_spread_weight``, ``weight_spread``) and the
density measure (``nerfels.train.validate``): closed forms on hand-made rays, the gradient
by float64 finite differences, weight 0 bit-identical to the loss without the term, the
model digest of a model trained without the field unchanged, a fine-tune that lowers
the measured spread, and ``nerfels train --depth-spread-weight`` (also on ``--resume``)."""

from __future__ import annotations

import copy
import hashlib
import json
import math

import numpy as np
import pytest
import torch

from nerfels.render.volume import RenderOutput, composite
from nerfels.train import AutoDecoder, RaySet, TrainConfig
from nerfels.train.autodecoder import Batch, pass_loss, weight_spread
from nerfels.train.validate import density_report, ray_moments
from tests.train.conftest import tiny_config


def _output(weights, t, ray_index, n_rays) -> RenderOutput:
    """A RenderOutput of hand-made weights ``[P, S]`` at samples ``t [P, S]`` (pairs ``ray_index``)."""
    w = torch.as_tensor(weights, dtype=torch.float64)
    ts = torch.as_tensor(t, dtype=torch.float64)
    ri = torch.as_tensor(ray_index, dtype=torch.long)
    alpha = torch.zeros(n_rays, dtype=torch.float64).index_add(0, ri, w.sum(-1))
    tpm = torch.zeros(n_rays, dtype=torch.float64).index_add(0, ri, (w * ts).sum(-1))
    return RenderOutput(rgb=torch.zeros(n_rays, 3, dtype=torch.float64), alpha=alpha, t=tpm, mask=alpha > 0.5,
                        weights=w, t_samples=ts, ray_index=ri, nerfel_index=ri)


def test_two_humps_pay_the_spread_and_nothing_in_the_depth_term():
    # weights 1/2 at z* -/+ a: the depth term |t_pm - alpha z*| is 0, the spread term alpha a
    a, z = 0.1, 1.1
    out = _output([[0.5, 0.0, 0.5]], [[z - a, z, z + a]], [0], 1)
    depth = torch.tensor([z], dtype=torch.float64)
    assert float((out.t - out.alpha * depth).abs()) == pytest.approx(0.0, abs=1e-15)
    assert float(weight_spread(out, depth)[0]) == pytest.approx(1.0 * a, abs=1e-15)
    # all the weight at z*: a surface pays nothing
    at = _output([[0.0, 0.9, 0.0]], [[z - a, z, z + a]], [0], 1)
    assert float(weight_spread(at, depth)[0]) == 0.0
    # one-sided weights: the term equals the depth term (the triangle inequality's equality case)
    one = _output([[0.3, 0.6, 0.0]], [[1.0, 1.05, 1.2]], [0], 1)
    dz = torch.tensor([1.2], dtype=torch.float64)
    assert float(weight_spread(one, dz)[0]) == pytest.approx(float((one.t - one.alpha * dz).abs()[0]), abs=1e-14)
    assert float(weight_spread(one, dz)[0]) == pytest.approx(0.3 * 0.2 + 0.6 * 0.15, abs=1e-14)


def test_spread_through_the_compositing_closed_form():
    # three samples of optical depth ln 2 each: alpha_i = 1/2, T = 1, 1/2, 1/4, w = 1/2, 1/4, 1/8
    tau = torch.full((1, 3), math.log(2.0), dtype=torch.float64)
    t = torch.tensor([[1.0, 2.0, 3.0]], dtype=torch.float64)
    rgb = torch.zeros(1, 3, 3, dtype=torch.float64)
    _, alpha, tpm, w = composite(tau, rgb, t, torch.tensor([0]), 1)
    assert w.tolist() == [[0.5, 0.25, 0.125]]
    out = RenderOutput(rgb=torch.zeros(1, 3), alpha=alpha, t=tpm, mask=alpha > 0.5, weights=w, t_samples=t,
                       ray_index=torch.tensor([0]), nerfel_index=torch.tensor([0]))
    z = torch.tensor([2.0], dtype=torch.float64)
    assert float(weight_spread(out, z)[0]) == pytest.approx(0.5 * 1 + 0.25 * 0 + 0.125 * 1, abs=1e-15)  # 0.625
    assert float((tpm - alpha * z).abs()[0]) == pytest.approx(abs(0.5 + 0.5 + 0.375 - 0.875 * 2), abs=1e-15)  # 0.375
    m = ray_moments(out, z)
    assert float(m.t2[0]) == pytest.approx(0.5 * 1 + 0.25 * 4 + 0.125 * 9, abs=1e-15)


def test_a_ray_through_two_nerfels_sums_both_pairs():
    # ray 0 meets two spheres (pairs 0 and 1), ray 1 one, ray 2 none
    out = _output([[0.2, 0.1], [0.3, 0.0], [0.4, 0.4]], [[1.0, 1.5], [2.0, 2.5], [0.5, 0.7]], [0, 0, 1], 3)
    z = torch.tensor([1.5, 0.6, 9.0], dtype=torch.float64)
    got = weight_spread(out, z)
    assert got.tolist() == pytest.approx([0.2 * 0.5 + 0.1 * 0 + 0.3 * 0.5, 0.4 * 0.1 + 0.4 * 0.1, 0.0], abs=1e-15)


def test_gradient_against_float64_finite_differences():
    # through the compositing: d/d tau of sum_i w_i(tau) |t_i - z*|, two rays, one with two pairs
    g = torch.Generator().manual_seed(3)
    tau = (torch.rand(3, 5, generator=g, dtype=torch.float64) * 0.8).requires_grad_(True)
    t = torch.sort(torch.rand(3, 5, generator=g, dtype=torch.float64) + torch.tensor([[0.0], [1.0], [0.3]],
                                                                                     dtype=torch.float64), -1).values
    ri = torch.tensor([0, 0, 1])
    z = torch.tensor([0.9, 0.55], dtype=torch.float64)
    rgb = torch.zeros(3, 5, 3, dtype=torch.float64)

    def term(tau_):
        _, alpha, tpm, w = composite(tau_, rgb, t, ri, 2)
        out = RenderOutput(rgb=torch.zeros(2, 3), alpha=alpha, t=tpm, mask=alpha > 0.5, weights=w, t_samples=t,
                           ray_index=ri, nerfel_index=ri)
        return weight_spread(out, z)

    assert torch.autograd.gradcheck(term, (tau,), eps=1e-6, atol=1e-8, rtol=1e-6)
    # and one derivative written out: the analytic gradient of the total against central differences
    total = lambda x: float(term(x).sum())  # noqa: E731
    grad = torch.autograd.grad(term(tau).sum(), tau)[0]
    h = 1e-6
    for idx in [(0, 0), (1, 2), (2, 4)]:
        e = torch.zeros_like(tau)
        e[idx] = h
        fd = (total(tau.detach() + e) - total(tau.detach() - e)) / (2 * h)
        assert float(grad[idx]) == pytest.approx(fd, abs=1e-8)


def _old_pass_loss(out, batch, config):
    """The loss before the spread term (copied from the parent commit): the reference."""
    inside = batch.inside.to(out.alpha.dtype)
    bg = config.background
    target = torch.where(batch.inside[:, None], batch.rgb, torch.full_like(batch.rgb, bg))
    pred = out.rgb + (1 - out.alpha[:, None]) * bg
    mse = ((pred - target) ** 2).mean()
    alpha = ((out.alpha - inside) ** 2).mean()
    n_in = inside.sum().clamp_min(1.0)
    depth = ((out.t - out.alpha * batch.depth).abs() * inside).sum() / n_in
    return config.rgb_weight * mse + config.alpha_weight * alpha + config.depth_weight * depth


def _trained(mined, config, steps, state=None):
    tr = AutoDecoder(config, mined.n_nerfels)
    if state is not None:
        tr.load_state_dict(copy.deepcopy(state))
        tr.config = config
    rays = RaySet.from_mined(mined)
    for _ in range(steps):
        stats = tr.step(rays)
    return tr, stats


def test_weight_zero_trains_bit_identically_to_the_loss_without_the_term(tiny_mined, monkeypatch):
    import nerfels.train.autodecoder as ad

    cfg = tiny_config(iters=40)
    assert cfg.depth_spread_weight == 0.0
    a, sa = _trained(tiny_mined, cfg, 12)
    with monkeypatch.context() as mp:  # the parent commit's loss, in the same trainer
        mp.setattr(ad, "pass_loss", lambda out, batch, config: ad.LossTerms(
            total=_old_pass_loss(out, batch, config), rgb=torch.tensor(0.0), alpha=torch.tensor(0.0),
            depth=torch.tensor(0.0), psnr=0.0))
        b, sb = _trained(tiny_mined, cfg, 12)
    assert sa.loss == sb.loss and math.isnan(sa.depth_spread)
    for (n, p), (_, q) in zip(a.decoder.state_dict().items(), b.decoder.state_dict().items()):
        assert torch.equal(p, q), n
    assert torch.equal(a.codes, b.codes)
    # and at a weight > 0 the loss is the old one plus W times the term
    rays = RaySet.from_mined(tiny_mined)
    from nerfels.render import render_rays
    from nerfels.train.autodecoder import draw_batch

    batch = draw_batch(rays, 64, torch.Generator().manual_seed(0))
    out = render_rays(a.decoder, a.codes[batch.nerfel], batch.o, batch.d, cfg.render).final
    w = 0.7
    terms = pass_loss(out, batch, cfg.replace(depth_spread_weight=w))
    inside = batch.inside.float()
    expect = _old_pass_loss(out, batch, cfg) + w * (weight_spread(out, batch.depth) * inside).sum() / inside.sum()
    assert float(terms.total.detach()) == pytest.approx(float(expect.detach()), rel=1e-6)
    assert float(terms.spread) > 0


def test_a_shipped_models_digest_is_the_one_from_its_stored_config():
    # the field is left out of model_digest at its default, so every inversion cache of a
    # model trained before it (its stored config has no such key) stays valid
    from nerfels.methods.memo import model_digest
    from nerfels.solve.inversion import feed_digest
    from nerfels.train import load_model
    from nerfels.train.checkpoint import safe_torch_load

    path = "assets/demo/model.pt"
    stored = dict(safe_torch_load(path)["config"])  # the dict as written when it was trained
    assert "depth_spread_weight" not in stored  # trained before the field
    model = load_model(path)
    h = hashlib.sha256()
    h.update(json.dumps({"radius": float(model.radius), "config": stored}, sort_keys=True, default=repr).encode())
    for name, value in sorted(model.decoder.state_dict().items()):
        feed_digest(h, f"decoder.{name}", value)
    feed_digest(h, "codes", model.codes)
    feed_digest(h, "textures", model.textures)
    assert model_digest(model) == h.hexdigest()
    # a model trained with the term is another model
    other = dataclass_replace_config(model, depth_spread_weight=0.5)
    assert model_digest(other) != model_digest(model)


def dataclass_replace_config(model, **changes):
    import dataclasses

    return dataclasses.replace(model, config=model.config.replace(**changes))


@torch.no_grad()
def _slow_report(model_decoder, codes, mined, render_config, rows):
    """Per ray, one ray at a time, in numpy: (alpha, sd, |E t - z*|, E|t - z*|) of the inside rays."""
    from nerfels.render import render_rays

    rays = RaySet.from_mined(mined, rows)
    res = []
    for i in range(rays.n_rays):
        if not bool(rays.inside[i]):
            continue
        out = render_rays(model_decoder, codes, rays.o[rays.crop[i]][None], rays.d[i][None], render_config,
                          code_index=rays.nerfel[i][None]).final
        w = out.weights.double().numpy().ravel()
        t = out.t_samples.double().numpy().ravel()
        z = float(rays.depth[i])
        a = w.sum()
        p = w / a
        m = (p * t).sum()
        res.append((a, math.sqrt(max((p * t * t).sum() - m * m, 0.0)), abs(m - z), (p * np.abs(t - z)).sum(),
                    (w * np.abs(t - z)).sum()))
    return np.array(res)


def test_density_report_against_a_ray_by_ray_reference(tiny_mined):
    tr, _ = _trained(tiny_mined, tiny_config(), 60)
    rows = np.flatnonzero(tiny_mined.is_val)[:3]
    cfg = tr.config.render
    rep = density_report(tr.decoder, tr.codes.detach(), tiny_mined, cfg, rows, chunk=37)  # chunks cut rays
    ref = _slow_report(tr.decoder, tr.codes.detach(), tiny_mined, cfg, rows)
    opaque = ref[:, 0] > cfg.mask_alpha_threshold
    assert rep.n_inside == len(ref) and rep.n_opaque == int(opaque.sum()) > 0
    assert rep.alpha_inside_mean == pytest.approx(ref[:, 0].mean(), rel=1e-5)
    assert rep.sd_mean == pytest.approx(ref[opaque, 1].mean(), rel=1e-4)
    assert rep.depth_error_mean == pytest.approx(ref[opaque, 2].mean(), rel=1e-4)
    assert rep.w1_mean == pytest.approx(ref[opaque, 3].mean(), rel=1e-4)
    assert rep.spread_term_mean == pytest.approx(ref[:, 4].mean(), rel=1e-5)
    assert rep.w1_mean >= rep.depth_error_mean  # Jensen, per ray and so on average


def test_fine_tune_with_the_term_lowers_the_measured_spread(tiny_mined):
    # the same trained state fine-tuned twice, with and without the term, on the same ray draws
    base, _ = _trained(tiny_mined, tiny_config(iters=400), 250)
    state = base.state_dict()
    rows = np.flatnonzero(tiny_mined.is_val)
    reports = {}
    for w in (0.0, 2.0):
        tr, stats = _trained(tiny_mined, tiny_config(iters=400, depth_spread_weight=w), 150, state)
        assert (stats.depth_spread > 0) if w else math.isnan(stats.depth_spread)
        reports[w] = density_report(tr.decoder, tr.codes.detach(), tiny_mined, tr.config.render, rows)
    ctrl, treat = reports[0.0], reports[2.0]
    assert treat.w1_median < 0.8 * ctrl.w1_median
    assert treat.sd_median < 0.8 * ctrl.sd_median
    assert treat.weight_within > ctrl.weight_within


def test_cli_flag_new_run_resume_and_refusal(tiny_mined, tmp_path, capsys):
    from nerfels.cli import main

    mined_path = tmp_path / "m"
    tiny_mined.save(mined_path)
    out = tmp_path / "model.pt"
    common = ["train", "unused-dataset", "--out", str(out), "--mined", str(mined_path) + ".npz", "--batch-rays", "64",
              "--no-footprint", "--no-tsne", "--quiet", "--strip", "0", "--cross-view", "0", "--threads", "1"]
    assert main(common + ["--iters", "2"]) == 0
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["config"]["depth_spread_weight"] == 0.0
    d = report["density"]
    assert d["n_inside"] > 0 and d["spread_term_mean"] > 0 and d["n_crops"] == report["validation"]["nerfel"]["n_crops"]
    # resumed with the term: the checkpoint's config takes the new weight
    assert main(common + ["--iters", "4", "--resume", "--depth-spread-weight", "0.5"]) == 0
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["config"]["depth_spread_weight"] == 0.5 and report["iters"] == 4
    before = out.read_bytes()
    for bad in ("-1", "nan", "inf"):
        capsys.readouterr()
        assert main(common + ["--iters", "5", "--resume", "--depth-spread-weight", bad]) != 0
        assert "--depth-spread-weight must be a finite number >= 0" in capsys.readouterr().err
    assert out.read_bytes() == before  # refused before anything was read or written


def test_pass_loss_adds_the_weighted_mean_spread_of_the_inside_rays():
    # three rays: two inside (spreads 0.1 and 0.09), one free with weight away from its depth
    # (it would pay 0.2): the term is w (0.1 + 0.09) / 2, on top of the old loss
    out = _output([[0.5, 0.0, 0.5], [0.3, 0.6, 0.0], [0.5, 0.0, 0.5]],
                  [[1.0, 1.1, 1.2], [1.0, 1.05, 1.2], [0.8, 1.0, 1.2]], [0, 1, 2], 3)
    batch = Batch(o=torch.zeros(3, 3, dtype=torch.float64), d=torch.zeros(3, 3, dtype=torch.float64),
                  nerfel=torch.zeros(3, dtype=torch.long), rgb=torch.full((3, 3), 0.25, dtype=torch.float64),
                  depth=torch.tensor([1.1, 1.2, 1.0], dtype=torch.float64), inside=torch.tensor([True, True, False]))
    assert weight_spread(out, batch.depth).tolist() == pytest.approx([0.1, 0.06 + 0.09, 0.2], abs=1e-15)
    config = tiny_config(depth_spread_weight=0.7)
    got = pass_loss(out, batch, config)
    want_spread = (0.1 + 0.15) / 2
    assert float(got.spread) == pytest.approx(want_spread, abs=1e-15)
    assert float(got.total) == pytest.approx(float(_old_pass_loss(out, batch, config)) + 0.7 * want_spread, abs=1e-14)


def test_ray_set_density_of_hand_made_weights_in_closed_form(monkeypatch):
    # the render replaced by hand-made weights: an opaque inside ray (alpha 0.875, two pairs),
    # a transparent inside one (alpha 0.3: not opaque) and a free one; every figure written out,
    # two samples exactly on the 0.25 m band's edges (counted), and the decoder's mode kept
    import types

    import nerfels.render
    from nerfels.train.validate import ray_set_density

    out = _output([[0.25, 0.5], [0.125, 0.0], [0.2, 0.1], [0.05, 0.0]],
                  [[0.75, 1.0], [1.25, 1.5], [2.0, 2.5], [3.0, 3.5]], [0, 0, 1, 2], 3)
    monkeypatch.setattr(nerfels.render, "render_rays", lambda *a, **kw: types.SimpleNamespace(final=out))
    rays = types.SimpleNamespace(n_rays=3, o=torch.zeros(1, 3), crop=torch.zeros(3, dtype=torch.long),
                                 d=torch.zeros(3, 3), depth=torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64),
                                 nerfel=torch.zeros(3, dtype=torch.long), inside=torch.tensor([True, True, False]))
    decoder = torch.nn.Linear(1, 1).train()
    rep = ray_set_density(decoder, torch.zeros(1, 4), rays, types.SimpleNamespace(mask_alpha_threshold=0.5),
                          n_crops=1, within_m=0.25)
    assert decoder.training
    w, t, z = np.array([0.25, 0.5, 0.125, 0.0]), np.array([0.75, 1.0, 1.25, 1.5]), 1.0  # ray 0's samples
    a = w.sum()
    mean = (w * t).sum() / a
    sd = math.sqrt((w * t * t).sum() / a - mean ** 2)
    assert (rep.n_inside, rep.n_free, rep.n_opaque) == (2, 1, 1)
    assert rep.alpha_inside_mean == pytest.approx((0.875 + 0.3) / 2, abs=1e-15)
    assert rep.alpha_free_mean == pytest.approx(0.05, abs=1e-15)
    assert rep.depth_error_median == pytest.approx(abs(mean - z), abs=1e-15)
    assert rep.sd_median == pytest.approx(sd, abs=1e-15)
    assert rep.w1_median == pytest.approx((w * np.abs(t - z)).sum() / a, abs=1e-15)
    assert rep.spread_term_mean == pytest.approx(((w * np.abs(t - z)).sum() + 0.2 * 0 + 0.1 * 0.5) / 2, abs=1e-15)
    assert rep.weight_within == pytest.approx(1.0, abs=1e-15)  # 0.75 and 1.25 lie on the band's edges
