"""Trained models on a device: ``model_on`` (decoder there, codes on the CPU), the device
checked before a model file is read, a checkpoint resumed on another device type, and
(with CUDA only) training and rendering on the GPU against the CPU."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.render.device import DeviceField
from nerfels.train import AutoDecoder, NerfelModel, RaySet, fit, load_model, model_on, save_checkpoint
from nerfels.train.autodecoder import render_crops

from .conftest import tiny_config

needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device in this torch / machine")


@pytest.fixture
def no_gpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


def _model(mined, iters: int = 0, device: str = "cpu") -> NerfelModel:
    tr = AutoDecoder(tiny_config(iters=max(iters, 1)), mined.n_nerfels, device=device)
    if iters:
        fit(tr, RaySet.from_mined(mined), progress=False)
    return NerfelModel.from_trainer(tr, mined.T_world_nerfel, mined.radius)


def test_model_on_the_cpu_is_the_model_itself(tiny_mined):
    model = _model(tiny_mined)
    assert model_on(model, "cpu") is model
    wrapped = replace(model, decoder=DeviceField(model.decoder))
    back = model_on(wrapped, "cpu")
    assert back.decoder is model.decoder and back.codes is model.codes


def test_the_device_is_checked_before_the_model_file_is_read(tmp_path, no_gpu):
    from nerfels.train.scene import load_scene_nerf

    missing = tmp_path / "none.pt"
    for load in (load_model, load_scene_nerf):
        with pytest.raises(ConfigError, match=r"^device 'cuda': this torch .* cannot use CUDA"):
            load(missing, device="cuda")
    assert not missing.exists()


def test_a_checkpoint_resumes_on_another_device_type(tiny_mined, tmp_path):
    """A CUDA run's render generator state (16 bytes, not a CPU generator's 5056) does not
    stop a resume on the CPU: counters, Adam state and the ray-draw generator come back,
    the jitter stream starts again from its seed."""
    from nerfels.train import load_checkpoint, resume_trainer

    tr = AutoDecoder(tiny_config(iters=5), tiny_mined.n_nerfels)
    fit(tr, RaySet.from_mined(tiny_mined), progress=False)
    path = save_checkpoint(tmp_path / "m.pt", tr, tiny_mined.T_world_nerfel, tiny_mined.radius)
    blob = torch.load(path, weights_only=True)
    blob["trainer"]["render_generator"] = torch.zeros(16, dtype=torch.uint8)  # what a CUDA generator saves
    torch.save(blob, path)
    resumed = resume_trainer(load_checkpoint(path))
    assert resumed.iteration == 5
    assert torch.equal(resumed.generator.get_state(), tr.generator.get_state())
    fresh = torch.Generator().manual_seed(tiny_config().seed + 2)
    assert torch.equal(resumed.render_generator.get_state(), fresh.get_state())
    assert resumed.step(RaySet.from_mined(tiny_mined)).iteration == 6


@needs_cuda
def test_cuda_model_renders_what_the_cpu_model_renders(tiny_mined):
    """The same trained model on the CPU and, through ``model_on``, on the GPU (codes on
    the CPU): held-out crops agree to float32 rounding, and come back on the CPU."""
    model = _model(tiny_mined, iters=30)
    gpu = model_on(replace(model, decoder=copy.deepcopy(model.decoder)), "cuda")  # model_on moves it in place
    assert isinstance(gpu.decoder, DeviceField) and gpu.codes.device.type == "cpu"
    rows = np.flatnonzero(tiny_mined.is_val)[:6]
    args = (tiny_mined.K_crop[rows], tiny_mined.T_nerfel_cam[rows], tiny_mined.nerfel_index[rows], tiny_mined.crop_size,
            model.render_config)
    for a, b in zip(render_crops(model.decoder, model.latents, *args), render_crops(gpu.decoder, gpu.latents, *args)):
        assert b.device.type == "cpu"
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


@needs_cuda
def test_cuda_training_learns_and_its_checkpoint_loads_on_the_cpu(tiny_mined, tmp_path):
    from nerfels.train import validate

    tr = AutoDecoder(tiny_config(iters=200), tiny_mined.n_nerfels, device="cuda")
    before = validate(tr.decoder, tr.latents().detach(), tiny_mined, tr.config.render).val_psnr
    fit(tr, RaySet.from_mined(tiny_mined), progress=False)
    after = validate(tr.decoder, tr.latents().detach(), tiny_mined, tr.config.render).val_psnr
    assert after > before + 1.0, (before, after)
    path = save_checkpoint(tmp_path / "m.pt", tr, tiny_mined.T_world_nerfel, tiny_mined.radius)
    cpu = load_model(path)
    assert next(cpu.decoder.parameters()).device.type == "cpu"
    again = validate(cpu.decoder, cpu.latents, tiny_mined, cpu.render_config).val_psnr
    assert again == pytest.approx(after, abs=1e-3)


@needs_cuda
def test_cuda_scene_nerf_trains_renders_and_resumes_on_the_cpu(tmp_path):
    from nerfels.data import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence
    from nerfels.render import DecoderConfig, RenderConfig
    from nerfels.render.scene_nerf import SceneNerfConfig
    from nerfels.train.scene import (FrameSet, SceneTrainConfig, SceneTrainer, load_scene_checkpoint,
                                     load_scene_nerf, save_scene_checkpoint, scene_bounds)

    write_synthetic_sequence(tmp_path / "seq", SynthConfig(frames=8, width=64, height=48), progress=False, workers=1)
    seq = open_sequence(tmp_path / "seq")
    frames = [seq[i] for i in range(len(seq))]
    model = SceneNerfConfig(decoder=DecoderConfig(code_dim=1, width=64, depth=3, skips=(0,), view_width=32,
                                                  n_freqs_xyz=6, n_freqs_dir=2), render=RenderConfig(n_coarse=16))
    cfg = SceneTrainConfig(model=model, batch_rays=256, lr=5e-3, iters=100, downsample=1)
    fs = FrameSet.from_frames(frames)
    tr = SceneTrainer(cfg, scene_bounds(frames), device="cuda")
    first = tr.step(fs).loss
    fit(tr, fs, progress=False)
    assert tr.step(fs).loss < first
    path = save_scene_checkpoint(tmp_path / "s.pt", tr)
    K, T = fs.K[0].numpy(), fs.T_world_cam[0].numpy()
    tr.model.decoder.eval()
    on_gpu = tr.model.render_image(K, T, 16, 12)[0]
    on_cpu = load_scene_nerf(path).render_image(K, T, 16, 12)[0]
    np.testing.assert_allclose(on_gpu, on_cpu, atol=1e-4)
    resumed = load_scene_checkpoint(path).trainer(device="cpu")
    assert resumed.iteration == tr.iteration and resumed.step(fs).iteration == tr.iteration + 1
