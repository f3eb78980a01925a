"""A textured model trained on at a finer texture (``AutoDecoder.resample_textures``, ``nerfels
train --resume --texture-res R``) and the textures' roughness term (``TrainConfig.texture_smooth``):
the render kept exactly where the grids nest, the side read from the file by everything that
loads a model (checkpoint, inversion, bake), the term's weight in the loss."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from nerfels.train import AutoDecoder, RaySet, fit, load_checkpoint, load_model, resume_trainer, save_checkpoint
from nerfels.train.autodecoder import render_crops, textures_from_crops

from .conftest import tiny_config

R = 6


def _textured(**over):
    base = tiny_config()
    return base.replace(decoder=base.decoder.replace(texture_res=R), **over)


@pytest.fixture(scope="module")
def trained(tiny_mined):
    tr = AutoDecoder(_textured(iters=40), tiny_mined.n_nerfels)
    tr.init_textures(textures_from_crops(tiny_mined, R))
    fit(tr, RaySet.from_mined(tiny_mined), progress=False)
    return tr


def _renders(decoder, latents, mined, cfg):
    rows = np.arange(len(mined.rgb))
    return render_crops(decoder, latents, mined.K_crop[rows], mined.T_nerfel_cam[rows], mined.nerfel_index[rows],
                        mined.crop_size, cfg.render)


def _copy(trainer, mined, tmp_path):
    path = save_checkpoint(tmp_path / "m.pt", trainer, mined.T_world_nerfel, mined.radius)
    return resume_trainer(load_checkpoint(path)), path


def test_resampled_trainer_renders_every_crop_as_before_and_trains_on(trained, tiny_mined, tmp_path):
    """6 -> 11 (10 a multiple of 5): every crop's colour, alpha and depth as before to float
    rounding; the config says 11; the textures' Adam moments restart, the others go on."""
    tr, _ = _copy(trained, tiny_mined, tmp_path)
    before = _renders(tr.decoder, tr.latents().detach(), tiny_mined, tr.config)
    moments = {id(p): tr.optimizer.state[p]["exp_avg"].clone() for p in tr.decoder.parameters()}
    tr.resample_textures(11)
    assert tr.config.decoder.texture_res == 11 and tr.textures.shape == (tiny_mined.n_nerfels, 11, 11, 3)
    assert tr.decoder.config.texture_res == 11
    after = _renders(tr.decoder, tr.latents().detach(), tiny_mined, tr.config)
    for a, b in zip(before, after):
        torch.testing.assert_close(b, a, rtol=0, atol=2e-6)
    assert tr.textures not in tr.optimizer.state
    assert all(torch.equal(tr.optimizer.state[p]["exp_avg"], moments[id(p)]) for p in tr.decoder.parameters())
    assert any(p is tr.textures for g in tr.optimizer.param_groups for p in g["params"])
    start = tr.textures.detach().clone()
    fit(tr, RaySet.from_mined(tiny_mined), max_iters=tr.iteration + 3, progress=False)
    assert not torch.equal(tr.textures.detach(), start)  # the new textures are the ones trained


def test_resampled_model_saves_loads_as_data_and_resumes_at_its_side(trained, tiny_mined, tmp_path):
    from nerfels.train.checkpoint import safe_torch_load

    tr, _ = _copy(trained, tiny_mined, tmp_path)
    tr.resample_textures(11)
    fit(tr, RaySet.from_mined(tiny_mined), max_iters=tr.iteration + 2, progress=False)
    path = save_checkpoint(tmp_path / "m11.pt", tr, tiny_mined.T_world_nerfel, tiny_mined.radius)
    blob = safe_torch_load(path)  # torch's weights-only reader: no code in the file runs
    assert blob["config"]["decoder"]["texture_res"] == 11 and tuple(blob["textures"].shape)[1:] == (11, 11, 3)
    model = load_model(path)
    assert model.config.decoder.texture_res == 11 and model.decoder.config.texture_res == 11
    torch.testing.assert_close(model.latents, tr.latents().detach(), rtol=0, atol=0)
    again = resume_trainer(load_checkpoint(path))
    rays = RaySet.from_mined(tiny_mined)
    fit(again, rays, max_iters=again.iteration + 3, progress=False)
    fit(tr, rays, max_iters=tr.iteration + 3, progress=False)
    torch.testing.assert_close(again.textures.detach(), tr.textures.detach(), rtol=0, atol=0)


def test_inversion_and_bake_take_the_side_from_the_model(trained, tiny_mined, tmp_path):
    """A model at 11: the inversion's ``texture_res=None`` gives its Nerfel an 11 x 11
    texture, and the bake of a training latent at 11 is the bake at 6 (the grid kept)."""
    from nerfels.eval.crossview import crop_of
    from nerfels.render.baked import BakeConfig, bake
    from nerfels.solve.inversion import InversionConfig, invert_nerfel

    tr, _ = _copy(trained, tiny_mined, tmp_path)
    tr.resample_textures(11)
    path = save_checkpoint(tmp_path / "m11.pt", tr, tiny_mined.T_world_nerfel, tiny_mined.radius)
    model = load_model(path)
    row = int(np.flatnonzero(tiny_mined.is_val)[0])
    cfg = InversionConfig.preset("depth", crop_size=tiny_mined.crop_size, texture_res=None, iters=4)
    res = invert_nerfel(model.decoder, crop_of(tiny_mined, row), cfg, model.render_config, train_codes=model.latents)
    assert res.texture.shape == (11, 11, 3) and res.latent.shape == (16 + 3 * 121,)
    assert res.photometric_error < res.photometric_error_base
    # a training Nerfel's latent baked: the grid's colour at its vertices is the decoder's
    k = int(tiny_mined.nerfel_index[row])
    bcfg = BakeConfig(resolution=9, radius=float(model.radius))
    grid = bake(model.decoder, model.latents[k], bcfg)
    old = load_model(save_checkpoint(tmp_path / "m6.pt", trained, tiny_mined.T_world_nerfel, tiny_mined.radius))
    grid6 = bake(old.decoder, old.latents[k], bcfg)
    assert grid.grid.shape == grid6.grid.shape
    torch.testing.assert_close(grid.grid, grid6.grid, rtol=0, atol=2e-5)


def test_roughness_term_enters_the_loss_with_its_weight(trained, tiny_mined, tmp_path):
    """One step at weight w against one at 0 from the same state: the textures' Adam
    gradient differs by exactly w * d rough / d T (the rest of the step is the same draw)."""
    from nerfels.render.texture import texture_roughness

    rays = RaySet.from_mined(tiny_mined)
    grads = {}
    for w in (0.0, 0.3):
        tr, _ = _copy(trained, tiny_mined, tmp_path)
        tr.config = tr.config.replace(texture_smooth=w)
        start = tr.textures.detach().clone()
        seen = {}
        tr.textures.register_hook(lambda g: seen.setdefault("g", g.clone()))
        tr.step(rays)
        grads[w] = seen["g"]
    t = start.clone().requires_grad_(True)
    (want,) = torch.autograd.grad(0.3 * texture_roughness(t), t)
    torch.testing.assert_close(grads[0.3] - grads[0.0], want, rtol=1e-4, atol=1e-7)


def test_a_smoothed_fine_tune_is_smoother_and_the_weight_at_0_changes_nothing(trained, tiny_mined, tmp_path,
                                                                              monkeypatch):
    from nerfels.methods.memo import model_digest
    from nerfels.render.texture import texture_roughness
    from nerfels.train import NerfelModel

    rays = RaySet.from_mined(tiny_mined)
    out = {}
    for w in (None, 0.0, 0.05):
        tr, _ = _copy(trained, tiny_mined, tmp_path)
        if w is not None:
            tr.config = tr.config.replace(texture_smooth=w)
        fit(tr, rays, max_iters=tr.iteration + 20, progress=False)
        out[w] = tr
    assert torch.equal(out[0.0].textures, out[None].textures) and torch.equal(out[0.0].codes, out[None].codes)
    rough = {w: float(texture_roughness(tr.textures.detach())) for w, tr in out.items()}
    assert rough[0.05] < 0.9 * rough[0.0], rough
    # a model's digest (the inversion caches' key) leaves the weight out at its default, so
    # it is the digest of the code before the field (a config dict without it), and only there
    from dataclasses import replace

    from nerfels.train import TrainConfig

    m0 = NerfelModel.from_trainer(out[0.0], tiny_mined.T_world_nerfel, tiny_mined.radius)
    now = model_digest(m0)
    to_dict, added = TrainConfig.to_dict, TrainConfig.DIGEST_OMITS_AT_DEFAULT  # texture_smooth, frame_pose_*
    monkeypatch.setattr(TrainConfig, "to_dict", lambda self: {k: v for k, v in to_dict(self).items()
                                                               if k not in added})
    monkeypatch.setattr(TrainConfig, "DIGEST_OMITS_AT_DEFAULT", ())
    assert model_digest(m0) == now
    monkeypatch.undo()
    assert model_digest(replace(m0, config=m0.config.replace(texture_smooth=1e-3))) != now


def test_cli_resume_at_a_finer_texture_keeps_the_render_and_the_side(tiny_mined, tmp_path, capsys):
    from nerfels.cli import main

    fast = ["--batch-rays", "64", "--no-footprint", "--no-tsne", "--quiet", "--strip", "0", "--cross-view", "0",
            "--threads", "1", "--final-val-crops", "8", "--val-crops", "8"]
    mined = tmp_path / "m"
    tiny_mined.save(mined)
    out = tmp_path / "model.pt"
    assert main(["train", "unused", "--out", str(out), "--mined", f"{mined}.npz", "--iters", "2", *fast]) == 0
    m16 = load_model(out)
    assert m16.config.decoder.texture_res == 16
    # --iters 2 again: no step, only the resampling and the reports
    assert main(["train", "unused", "--out", str(out), "--mined", f"{mined}.npz", "--iters", "2", "--resume",
                 "--texture-res", "31", *fast]) == 0
    assert "16 x 16 -> 31 x 31 (the render unchanged)" in capsys.readouterr().out
    m31 = load_model(out)
    assert m31.config.decoder.texture_res == 31 and m31.textures.shape[1:] == (31, 31, 3)
    assert json.loads(out.with_suffix(".json").read_text())["config"]["decoder"]["texture_res"] == 31
    for a, b in zip(_renders(m16.decoder, m16.latents, tiny_mined, m16.config),
                    _renders(m31.decoder, m31.latents, tiny_mined, m31.config)):
        torch.testing.assert_close(b, a, rtol=0, atol=2e-6)
    assert main(["train", "unused", "--out", str(out), "--mined", f"{mined}.npz", "--iters", "3", "--resume",
                 "--texture-smooth", "0.01", *fast]) == 0
    m = load_model(out)
    assert m.config.texture_smooth == 0.01 and m.config.decoder.texture_res == 31 and m.iteration == 3
    for flag, value, words in (("--texture-res", "1", ">= 2"), ("--texture-smooth", "nan", "finite number >= 0")):
        assert main(["train", "unused", "--out", str(out), "--mined", f"{mined}.npz", "--resume", flag, value,
                     *fast]) == 1
        assert words in capsys.readouterr().err
    plain = tmp_path / "plain.pt"
    assert main(["train", "unused", "--out", str(plain), "--mined", f"{mined}.npz", "--iters", "1", "--preset", "cpu",
                 "--texture-res", "8", *fast]) == 1
    assert "has no texture" in capsys.readouterr().err
