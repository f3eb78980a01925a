"""model.pt: save/load round trip (identical renders) and resume (iteration, LR schedule, exact continuation)."""

import numpy as np
import pytest
import torch

from nerfels.errors import DatasetError
from nerfels.train import (AutoDecoder, RaySet, fit, load_checkpoint, load_model, render_crops, resume_trainer,
                           save_checkpoint)

from .conftest import tiny_config


def test_save_load_round_trip_renders_identically(tiny_mined, tmp_path):
    m = tiny_mined
    trainer = AutoDecoder(tiny_config(render=tiny_config().render.replace(n_fine=4)), m.n_nerfels)
    fit(trainer, RaySet.from_mined(m), max_iters=3, progress=False)
    path = save_checkpoint(tmp_path / "model.pt", trainer, m.T_world_nerfel, m.radius, mined_path="x.npz",
                           history=[(3, 1.0, 12.0)])
    assert not list(tmp_path.glob(".*tmp*"))  # the temporary file was replaced
    model = load_model(path)
    assert model.n_nerfels == m.n_nerfels and model.iteration == 3 and model.mined_path == "x.npz"
    assert np.array_equal(model.T_world_nerfel.numpy(), m.T_world_nerfel)
    assert model.config == trainer.config and model.radius == m.radius
    rows = np.arange(4)
    args = (m.K_crop[rows], m.T_nerfel_cam[rows], m.nerfel_index[rows], m.crop_size)
    a = render_crops(trainer.decoder, trainer.codes.detach(), *args, trainer.config.render)
    b = model.render_crops(*args)
    for x, y in zip(a, b):
        assert torch.equal(x, y)
    assert not any(p.requires_grad for p in model.decoder.parameters())


def test_resume_continues_iterations_schedule_and_trajectory(tiny_mined, tmp_path):
    m = tiny_mined
    rays = RaySet.from_mined(m)
    cfg = tiny_config(iters=10)
    straight = AutoDecoder(cfg, m.n_nerfels)
    fit(straight, rays, max_iters=7, progress=False)

    first = AutoDecoder(cfg, m.n_nerfels)
    fit(first, rays, max_iters=4, progress=False)
    save_checkpoint(tmp_path / "model.pt", first, m.T_world_nerfel, m.radius)
    resumed = resume_trainer(load_checkpoint(tmp_path / "model.pt"))
    assert resumed.iteration == 4
    assert resumed.current_lr() == pytest.approx(cfg.lr * cfg.lr_final_factor ** 0.4)
    stats = []
    fit(resumed, rays, max_iters=7, observers=[lambda tr, s: stats.append(s)], progress=False)
    assert [s.iteration for s in stats] == [5, 6, 7]
    assert [s.lr for s in stats] == pytest.approx([cfg.lr * cfg.lr_final_factor ** (i / 10) for i in (4, 5, 6)])
    # same Adam moments, ray draws and sample jitter: the same result as an uninterrupted run
    assert torch.allclose(resumed.codes, straight.codes, atol=1e-6)
    for p, q in zip(resumed.decoder.parameters(), straight.decoder.parameters()):
        assert torch.allclose(p, q, atol=1e-6)


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(DatasetError, match="missing"):
        load_model(tmp_path / "none.pt")
    bad = tmp_path / "bad.pt"
    torch.save({"format": "other"}, bad)
    with pytest.raises(DatasetError, match="not a nerfels model"):
        load_model(bad)
