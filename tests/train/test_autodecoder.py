"""Auto-decoder: unit-norm codes, LR schedule, pixel classes, and a short run that learns."""

import math

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.render.crops import FREE, INSIDE, MISS, NO_DEPTH, OCCLUDED, classify_pixels
from nerfels.render.decoder import init_codes
from nerfels.train import (AutoDecoder, RaySet, TrainConfig, crop_rays, fit, learning_rate, mean_colour_psnr,
                           render_crops, validate)

from .conftest import tiny_config


def test_init_codes_unit_norm_and_scale():
    c = init_codes(4096, 64, torch.Generator().manual_seed(0))
    assert torch.allclose(c.norm(dim=-1), torch.ones(4096), atol=1e-6)
    # N(0, 1/d) direction: each coordinate has variance ~1/d
    assert abs(float(c.var()) - 1 / 64) < 1e-3


def test_learning_rate_schedule():
    cfg = TrainConfig(lr=5e-4, lr_final_factor=0.1)
    assert learning_rate(cfg, 0.0) == pytest.approx(5e-4)
    assert learning_rate(cfg, 0.5) == pytest.approx(5e-4 * math.sqrt(0.1))
    assert learning_rate(cfg, 1.0) == pytest.approx(5e-5)
    assert learning_rate(cfg, 7.0) == pytest.approx(5e-5)


def test_presets_and_config_round_trip():
    paper = TrainConfig.preset("paper")
    assert (paper.render.n_coarse, paper.render.n_fine, paper.render.density_noise_std) == (64, 128, 0.2)
    assert (paper.batch_rays, paper.lr, paper.lr_final_factor) == (1024, 5e-4, 0.1)
    assert TrainConfig.from_dict(paper.to_dict()) == paper
    cpu = TrainConfig.preset("cpu")
    assert cpu == TrainConfig() and cpu.batch_rays == 512 and cpu.render.n_fine == 0 and cpu.decoder.width == 64
    assert TrainConfig.preset("cpu", batch_rays=64).batch_rays == 64
    with pytest.raises(ConfigError, match="preset"):
        TrainConfig.preset("gpu")
    with pytest.raises(ConfigError, match="batch_rays"):
        TrainConfig(batch_rays=0)


def test_classify_pixels_against_analytic_sphere():
    # Camera at z = -1 looking along +z at the sphere of radius 0.3 at the origin.
    o = torch.tensor([[0.0, 0.0, -1.0]]).expand(6, 3)
    d = torch.tensor([[0.0, 0.0, 1.0]] * 5 + [[0.5, 0.0, 1.0]])  # last ray passes 0.5 m off the centre
    depth = torch.tensor([1.0, 2.0, 0.5, 0.0, 1.1, 1.0])
    mask = torch.tensor([True, False, False, False, False, False])
    cls = classify_pixels(o, d, depth, mask, 0.3)
    # entry at t = 0.7, exit at t = 1.3: 2.0 is behind (free), 0.5 in front (occluded)
    # 1.1 lies inside the sphere but the mask says no: the mask is authoritative, the pixel is not drawn
    assert cls.tolist() == [INSIDE, FREE, OCCLUDED, NO_DEPTH, MISS, MISS]


def test_crop_rays_have_camera_z_depth_parameter(tiny_mined):
    m = tiny_mined
    o, d = crop_rays(m.K_crop[:2], m.T_nerfel_cam[:2], m.crop_size)
    # o + z d, mapped back to the camera, has z-coordinate z (t is the camera z-depth)
    T_cam_nerfel = torch.linalg.inv(torch.as_tensor(m.T_nerfel_cam[:2]).float())
    p = o + 2.5 * d
    p_cam = p @ T_cam_nerfel[:, :3, :3].transpose(-1, -2) + T_cam_nerfel[:, None, :3, 3]
    assert torch.allclose(p_cam[..., 2], torch.full_like(p_cam[..., 2], 2.5), atol=1e-4)
    # the crop centre's ray points at the Nerfel origin
    S = m.crop_size
    if S % 2 == 1:
        centre = d[:, (S // 2) * S + S // 2]
        assert torch.allclose(torch.cross(centre, -o[:, 0], dim=-1), torch.zeros(2, 3), atol=1e-4)


def test_codes_stay_unit_norm_after_steps(tiny_mined):
    trainer = AutoDecoder(tiny_config(lr=0.1), tiny_mined.n_nerfels)  # a large rate moves codes far off the sphere
    rays = RaySet.from_mined(tiny_mined)
    before = trainer.codes.detach().clone()
    for _ in range(3):
        trainer.step(rays)
    assert torch.allclose(trainer.codes.norm(dim=-1), torch.ones(tiny_mined.n_nerfels), atol=1e-6)
    assert not torch.allclose(trainer.codes, before)  # they were optimised


def test_ray_set_draws_only_informative_pixels(tiny_mined):
    rays = RaySet.from_mined(tiny_mined)
    train = ~tiny_mined.is_val
    assert int(rays.inside.sum()) <= int(tiny_mined.mask[train].sum())
    assert int(rays.inside.sum()) >= 0.95 * int(tiny_mined.mask[train].sum())
    assert (rays.depth[rays.inside] > 0).all()


@pytest.fixture(scope="module")
def trained(tiny_mined):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # module-scoped: runs before the per-test thread fixture
    trainer = AutoDecoder(tiny_config(), tiny_mined.n_nerfels)
    rays = RaySet.from_mined(tiny_mined)
    losses = []
    fit(trainer, rays, observers=[lambda tr, s: losses.append(s.loss)], progress=False)
    torch.set_num_threads(threads)
    return trainer, losses


def test_short_training_lowers_loss_and_beats_mean_colour(trained, tiny_mined):
    trainer, losses = trained
    assert trainer.iteration == 300
    assert np.mean(losses[-30:]) < 0.5 * np.mean(losses[:10])
    report = validate(trainer.decoder, trainer.codes.detach(), tiny_mined, trainer.config.render)
    floor = mean_colour_psnr(tiny_mined, np.asarray(report.per_crop["row"]))
    assert report.val_psnr > floor + 3.0, (report.summary(), floor)


def test_validation_psnr_matches_direct_computation(trained, tiny_mined):
    trainer, _ = trained
    m = tiny_mined
    rows = np.flatnonzero(m.is_val)
    report = validate(trainer.decoder, trainer.codes.detach(), m, trainer.config.render, rows=rows)
    rgb, alpha, _ = render_crops(trainer.decoder, trainer.codes.detach(), m.K_crop[rows], m.T_nerfel_cam[rows],
                                 m.nerfel_index[rows], m.crop_size, trainer.config.render)
    pred = rgb.numpy().astype(np.float64)  # background 0: composited colour = premultiplied colour
    target = m.rgb[rows] / 255.0
    mse = ((pred - target) ** 2)[m.mask[rows]].mean()
    assert report.nerfel.psnr_masked == pytest.approx(-10 * np.log10(mse), abs=1e-4)
    assert report.nerfel.n_crops == len(rows)


def test_validation_reports_baseline_distribution_and_bins(trained, tiny_mined):
    from nerfels.train.validate import BASELINE_BINS_DEG

    trainer, _ = trained
    m = tiny_mined
    report = validate(trainer.decoder, trainer.codes.detach(), m, trainer.config.render)
    angle = np.asarray(report.per_crop["angle_deg"])
    assert report.baseline_percentiles_deg["p50"] == pytest.approx(np.median(angle))
    assert report.baseline_percentiles_deg["p100"] == pytest.approx(angle.max())
    bins = report.by_baseline
    assert [b["lo_deg"] for b in bins] == list(BASELINE_BINS_DEG[:-1])
    assert sum(b["n_crops"] for b in bins) == len(angle)  # every crop in exactly one bin
    # a bin's PSNR is the pooled masked MSE of its crops
    per = np.asarray(report.per_crop["nerfel_masked_mse"]) * np.asarray(report.per_crop["n_masked"])
    n = np.asarray(report.per_crop["n_masked"])
    for b in bins:
        sel = (angle > b["lo_deg"]) & (angle <= b["hi_deg"]) | ((b["lo_deg"] == 0) & (angle == 0))
        if sel.any():
            assert b["nerfel_psnr_masked"] == pytest.approx(-10 * np.log10(per[sel].sum() / n[sel].sum()), abs=1e-6)
    wide = angle > report.wide_deg
    assert report.nerfel_wide.n_crops == int(wide.sum())
    assert "| baseline (deg) |" in report.baseline_table() and "baselines p25/p50/p75" in report.summary()


def test_comparison_strip_shows_observed_nerfel_and_planar(trained, tiny_mined):
    from nerfels.train.validate import comparison_strip

    trainer, _ = trained
    m = tiny_mined
    rows = np.flatnonzero(m.is_val)[:2]
    img = comparison_strip(trainer.decoder, trainer.codes.detach(), m, trainer.config.render, rows, scale=2)
    S, cell = m.crop_size, m.crop_size * 2 + 2
    assert img.shape == (2 * cell, 3 * cell, 3) and img.dtype == np.uint8
    r = rows[0]
    observed = img[1:1 + 2 * S:2, 1:1 + 2 * S:2].astype(float) / 255
    dim = np.where(m.mask[r][..., None], 1.0, 0.25)
    np.testing.assert_allclose(observed, m.rgb[r] / 255.0 * dim, atol=0.6 / 255 + 1e-6)
    rgb, alpha, _ = render_crops(trainer.decoder, trainer.codes.detach(), m.K_crop[[r]], m.T_nerfel_cam[[r]],
                                 m.nerfel_index[[r]], S, trainer.config.render)
    nerfel = img[1:1 + 2 * S:2, cell + 1:cell + 1 + 2 * S:2].astype(float) / 255
    np.testing.assert_allclose(nerfel, np.clip(rgb[0].numpy() * dim, 0, 1), atol=0.6 / 255 + 1e-6)
