"""Textured Nerfels end to end on the tiny synthetic scene: texture initialisation from the
crops, training against the plain MLP, checkpoints, inversion with a texture fit, the
depth-initialised pose, and the cross-view PSNR's comparators."""

import math

import numpy as np
import pytest
import torch

from nerfels.render import DecoderConfig
from nerfels.train import AutoDecoder, RaySet, fit, load_checkpoint, resume_trainer, save_checkpoint
from nerfels.train.autodecoder import render_crops, textures_from_crops
from nerfels.train.validate import psnr_from_mse

from .conftest import tiny_config

R = 6


def _textured(**over):
    base = tiny_config()
    return base.replace(decoder=base.decoder.replace(texture_res=R), **over)


def _train_psnr(decoder, latents, mined):
    rows = np.flatnonzero(~mined.is_val)
    rgb, alpha, _ = render_crops(decoder, latents, mined.K_crop[rows], mined.T_nerfel_cam[rows],
                                 mined.nerfel_index[rows], mined.crop_size, decoder_render(decoder))
    m = mined.mask[rows]
    return psnr_from_mse(float(((rgb.numpy() - mined.rgb[rows] / 255.0) ** 2)[m].mean()))


def decoder_render(decoder):
    return tiny_config().render


def test_textures_from_crops_hold_each_nerfels_colour_residual(tiny_mined):
    """With the MLP at its mean colour, the initial texture alone reproduces the training
    crops far better than the mean: the back-projection lands pixels on their texels."""
    from nerfels.render.texture import TextureLookup, logit

    tex = textures_from_crops(tiny_mined, 12)
    assert tex.shape == (tiny_mined.n_nerfels, 12, 12, 3) and torch.isfinite(tex).all()
    rows = np.flatnonzero(~tiny_mined.is_val)
    S, r = tiny_mined.crop_size, tiny_mined.radius
    v, u = np.meshgrid(np.arange(S, dtype=np.float64), np.arange(S, dtype=np.float64), indexing="ij")
    err_tex, err_mean = [], []
    for row in rows:
        m = tiny_mined.mask[row] & (tiny_mined.depth[row] > 0)
        k = int(tiny_mined.nerfel_index[row])
        mk = np.concatenate([tiny_mined.rgb[j][tiny_mined.mask[j]] for j in rows if tiny_mined.nerfel_index[j] == k])
        mean = torch.as_tensor(mk.mean(0) / 255.0)
        fx, fy, cx, cy = tiny_mined.K_crop[row]
        z = tiny_mined.depth[row][m].astype(np.float64)
        p = np.stack([(u[m] - cx) / fx * z, (v[m] - cy) / fy * z, z], -1)
        T = tiny_mined.T_nerfel_cam[row]
        p_n = torch.as_tensor(p @ T[:3, :3].T + T[:3, 3]) / r
        res = TextureLookup(tex[k:k + 1].double(), torch.zeros(1, dtype=torch.long)).sample(p_n)
        pred = torch.sigmoid(logit(mean) + res)
        target = torch.as_tensor(tiny_mined.rgb[row][m] / 255.0)
        err_tex.append(float(((pred - target) ** 2).mean()))
        err_mean.append(float(((mean - target) ** 2).mean()))
    assert psnr_from_mse(np.mean(err_tex)) > psnr_from_mse(np.mean(err_mean)) + 3.0


def test_textured_training_beats_the_mlp_alone_at_equal_steps(tiny_mined):
    rays = RaySet.from_mined(tiny_mined)
    plain = AutoDecoder(tiny_config(iters=150), tiny_mined.n_nerfels)
    fit(plain, rays, progress=False)
    tex = AutoDecoder(_textured(iters=150), tiny_mined.n_nerfels)
    tex.init_textures(textures_from_crops(tiny_mined, R))
    fit(tex, rays, progress=False)
    p_plain = _train_psnr(plain.decoder.eval(), plain.latents().detach(), tiny_mined)
    p_tex = _train_psnr(tex.decoder.eval(), tex.latents().detach(), tiny_mined)
    assert tex.latents().shape == (tiny_mined.n_nerfels, 16 + 3 * R * R)
    assert p_tex > p_plain + 1.0, (p_tex, p_plain)


def test_textured_checkpoint_round_trip_and_resume(tiny_mined, tmp_path):
    rays = RaySet.from_mined(tiny_mined)
    tr = AutoDecoder(_textured(iters=20), tiny_mined.n_nerfels)
    tr.init_textures(textures_from_crops(tiny_mined, R))
    fit(tr, rays, max_iters=10, progress=False)
    path = save_checkpoint(tmp_path / "m.pt", tr, tiny_mined.T_world_nerfel, tiny_mined.radius)
    ckpt = load_checkpoint(path)
    model = ckpt.model()
    torch.testing.assert_close(model.latents, tr.latents().detach(), rtol=0, atol=0)
    resumed = resume_trainer(ckpt)
    fit(resumed, rays, max_iters=20, progress=False)
    fit(tr, rays, max_iters=20, progress=False)
    torch.testing.assert_close(resumed.textures.detach(), tr.textures.detach(), rtol=0, atol=0)
    torch.testing.assert_close(resumed.codes.detach(), tr.codes.detach(), rtol=0, atol=0)


def test_checkpoint_of_a_textured_decoder_without_textures_is_refused(tiny_mined, tmp_path):
    from nerfels.errors import DatasetError

    tr = AutoDecoder(_textured(iters=5), tiny_mined.n_nerfels)
    path = save_checkpoint(tmp_path / "m.pt", tr, tiny_mined.T_world_nerfel, tiny_mined.radius)
    blob = torch.load(path, weights_only=True)
    del blob["textures"]
    torch.save(blob, path)
    with pytest.raises(DatasetError, match="textures"):
        load_checkpoint(path)


@pytest.fixture(scope="module")
def trained_textured(tiny_mined):
    from nerfels.train import NerfelModel

    tr = AutoDecoder(_textured(iters=200), tiny_mined.n_nerfels)
    tr.init_textures(textures_from_crops(tiny_mined, R))
    fit(tr, RaySet.from_mined(tiny_mined), progress=False)
    return NerfelModel.from_trainer(tr, tiny_mined.T_world_nerfel, tiny_mined.radius)


def test_depth_pose_matches_the_exact_plane_of_a_synthetic_wall():
    """A crop of a fronto-tilted plane: ``depth_pose`` gives the plane's normal and the mean
    of its in-sphere points."""
    from nerfels.geometry import PinholeCamera
    from nerfels.solve.inversion import depth_pose, reference_crop

    W = H = 64
    cam = PinholeCamera(60.0, 60.0, 31.5, 31.5, W, H)
    n = np.array([0.3, -0.2, -1.0])
    n /= np.linalg.norm(n)  # plane n . X = -2 (facing the camera)
    uv = cam.pixel_grid().reshape(-1, 2).numpy()
    rays = np.stack([(uv[:, 0] - 31.5) / 60, (uv[:, 1] - 31.5) / 60, np.ones(len(uv))], -1)
    t = -2.0 / (rays @ n)
    depth = (rays * t[:, None])[:, 2].reshape(H, W).astype(np.float32)
    rgb = np.full((H, W, 3), 128, np.uint8)
    crop = reference_crop(rgb, depth, cam, np.array([31.5, 31.5]), float(depth[31, 31]), 0.3, 24)
    T = depth_pose(crop)
    assert T is not None
    assert math.degrees(math.acos(min(1.0, float(T[:3, 2] @ torch.as_tensor(n))))) < 0.5  # n faces the camera
    # the origin lies on the plane
    assert abs(float(T[:3, 3] @ torch.as_tensor(n)) + 2.0) < 1e-4


def test_inversion_fits_a_texture_that_lowers_the_reference_error(trained_textured, tiny_mined):
    from nerfels.solve.inversion import InversionConfig, invert_nerfel
    from nerfels.eval.crossview import crop_of

    row = int(np.flatnonzero(tiny_mined.is_val)[0])
    crop = crop_of(tiny_mined, row)
    cfg = InversionConfig.preset("depth", crop_size=tiny_mined.crop_size, texture_res=8, iters=10)
    res = invert_nerfel(trained_textured.decoder, crop, cfg, trained_textured.render_config,
                        train_codes=trained_textured.latents)
    assert res.texture.shape == (8, 8, 3) and res.latent.shape == (16 + 3 * 64,)
    assert res.photometric_error < 0.7 * res.photometric_error_base
    assert res.nearest_code is not None  # against the codes part of the latents
    off = invert_nerfel(trained_textured.decoder, crop, cfg.replace(texture_res=0), trained_textured.render_config)
    assert off.texture is None and off.photometric_error == pytest.approx(res.photometric_error_base, rel=1e-6)


def test_cross_view_comparators_are_exact_on_the_reference_view(tiny_mined):
    """A crop predicted from itself: the planar warp is the identity and the splat
    reproduces it (synthetic depth is exact)."""
    from nerfels.eval.crossview import splat_prediction
    from nerfels.train.validate import planar_prediction

    row = int(np.flatnonzero(tiny_mined.is_val)[0])
    target = tiny_mined.rgb[row] / 255.0
    m = tiny_mined.mask[row]
    planar = planar_prediction(tiny_mined, row, row, 0.0)[0]
    np.testing.assert_allclose(planar[m], target[m], atol=1e-5)
    assert psnr_from_mse(float(((splat_prediction(tiny_mined, row, row, 0.0) - target) ** 2)[m].mean())) > 24.0


def test_cross_view_report_bins_and_pairs(trained_textured, tiny_mined):
    from nerfels.solve.inversion import InversionConfig
    from nerfels.eval.crossview import BINS, bin_of, cross_view_psnr, held_out_pairs

    pairs = held_out_pairs(tiny_mined, per_bin=2)
    assert pairs and all(a != b and tiny_mined.nerfel_index[a] == tiny_mined.nerfel_index[b] for a, b, _ in pairs)
    counts = np.bincount([bin_of(p[2]) for p in pairs], minlength=len(BINS))
    assert counts.max() <= 2
    inv = InversionConfig.preset("depth", crop_size=tiny_mined.crop_size, iters=4, texture_iters=2)
    rep, images = cross_view_psnr(trained_textured, tiny_mined, per_bin=2, inversion=inv, keep_images=True)
    d = rep.to_dict()
    assert d["bins"] == list(BINS) and sum(d["n"]) == len(d["pairs"]) == len(images)
    for i, k in enumerate(d["n"]):
        for name in ("nerfel", "planar", "splat"):
            assert (d[name][i] is None) == (k == 0)
    # pooled PSNR of a bin = -10 log10 of its pixel-weighted mean squared error
    i = int(np.argmax(d["n"]))
    rows = [p for p in d["pairs"] if bin_of(p["angle_deg"]) == i]
    mse = sum(p["planar_mse"] * p["n_masked"] for p in rows) / sum(p["n_masked"] for p in rows)
    assert d["planar"][i] == pytest.approx(psnr_from_mse(mse), rel=1e-9)


def test_cross_view_pairs_with_any_target_reach_training_views(tiny_mined):
    from nerfels.eval.crossview import BINS, bin_of, held_out_pairs

    held = held_out_pairs(tiny_mined, per_bin=1000)
    anyp = held_out_pairs(tiny_mined, per_bin=1000, targets="any")
    assert set(held) <= set(anyp)
    assert all(tiny_mined.is_val[a] and tiny_mined.nerfel_index[a] == tiny_mined.nerfel_index[b] for a, b, _ in anyp)
    assert any(not tiny_mined.is_val[b] for _, b, _ in anyp)
    few = held_out_pairs(tiny_mined, per_bin=2, targets="any")
    assert np.bincount([bin_of(p[2]) for p in few], minlength=len(BINS)).max() <= 2
    with pytest.raises(ValueError, match="targets"):
        held_out_pairs(tiny_mined, per_bin=2, targets="train")
