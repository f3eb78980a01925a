"""``cross_view_psnr``'s accounting on the tiny mined scene: every pair's errors are the
masked means of the images it returns (not sums over the crop, not another crop's
mask), each bin's PSNR pools them by pixel count, and every target is a held-out crop.
An untrained decoder is enough: the numbers checked are bookkeeping, not quality."""

from __future__ import annotations

import numpy as np
import pytest

from .conftest import tiny_config


def test_cross_view_errors_are_masked_means_of_the_returned_images(tiny_mined):
    from nerfels.eval.crossview import BINS, bin_of, cross_view_psnr, splat_prediction
    from nerfels.solve.inversion import InversionConfig
    from nerfels.train import AutoDecoder, NerfelModel
    from nerfels.train.validate import planar_prediction, psnr_from_mse

    model = NerfelModel.from_trainer(AutoDecoder(tiny_config(), tiny_mined.n_nerfels), tiny_mined.T_world_nerfel,
                                     tiny_mined.radius)
    inv = InversionConfig.preset("depth", crop_size=tiny_mined.crop_size, iters=2)
    rep, images = cross_view_psnr(model, tiny_mined, per_bin=3, inversion=inv, keep_images=True)
    assert len(rep.pairs) == len(images) >= 3
    b = float(model.config.background)
    partial = 0
    for row, (ang, target, pred, planar, splat, mask) in zip(rep.pairs, images):
        a, d = row["ref"], row["dst"]
        assert tiny_mined.is_val[a] and tiny_mined.is_val[d] and a != d
        assert ang == pytest.approx(row["angle_deg"], abs=1e-3)
        np.testing.assert_array_equal(mask, tiny_mined.mask[d])
        np.testing.assert_array_equal(target, tiny_mined.rgb[d] / 255.0)
        np.testing.assert_allclose(splat, splat_prediction(tiny_mined, a, d, b), atol=1e-12)
        np.testing.assert_allclose(planar, planar_prediction(tiny_mined, d, a, b)[0], atol=1e-6)
        assert row["n_masked"] == int(mask.sum())
        for name, img in (("nerfel", pred), ("planar", planar), ("splat", splat)):
            assert row[f"{name}_mse"] == pytest.approx(float(((img - target) ** 2)[mask].mean()), rel=1e-9)
        partial += int(not mask.all())
    assert partial > 0  # some masks leave pixels out, so a whole-crop error would differ
    for i in range(len(BINS)):
        rows = [p for p in rep.pairs if bin_of(p["angle_deg"]) == i]
        assert rep.n[i] == len(rows)
        for name in ("nerfel", "planar", "splat"):
            if not rows:
                assert getattr(rep, name)[i] is None
                continue
            mse = sum(p[f"{name}_mse"] * p["n_masked"] for p in rows) / sum(p["n_masked"] for p in rows)
            assert getattr(rep, name)[i] == pytest.approx(psnr_from_mse(mse), rel=1e-9)


def test_the_nerfel_is_rendered_at_the_true_relative_pose_of_the_second_view(tiny_mined, monkeypatch):
    """The inverted Nerfel (its pose in A estimated from A alone) is rendered into B through
    the ground-truth ``T_B_A``: the camera B it is rendered from satisfies
    ``T_B_nerfel = T_B_A T_A_nerfel(estimated)``.  Both real functions run; the test
    only records what they were given and returned."""
    import nerfels.solve.inversion as inversion
    import nerfels.train.autodecoder as autodecoder
    from nerfels.eval.crossview import cross_view_psnr
    from nerfels.solve.inversion import InversionConfig
    from nerfels.train import AutoDecoder, NerfelModel

    seen: dict[str, list] = {"inverted": [], "rendered": []}
    invert, render = inversion.invert_nerfel, autodecoder.render_crops

    def recording_invert(*a, **kw):
        res = invert(*a, **kw)
        seen["inverted"].append(res.T_cam_nerfel.numpy().copy())
        return res

    def recording_render(decoder, latents, K_crop, T_nerfel_cam, *a, **kw):
        seen["rendered"].append(np.asarray(T_nerfel_cam, np.float64)[0].copy())
        return render(decoder, latents, K_crop, T_nerfel_cam, *a, **kw)

    monkeypatch.setattr(inversion, "invert_nerfel", recording_invert)
    monkeypatch.setattr(autodecoder, "render_crops", recording_render)
    model = NerfelModel.from_trainer(AutoDecoder(tiny_config(), tiny_mined.n_nerfels), tiny_mined.T_world_nerfel,
                                     tiny_mined.radius)
    inv = InversionConfig.preset("depth", crop_size=tiny_mined.crop_size, iters=2)
    rep, _ = cross_view_psnr(model, tiny_mined, per_bin=3, inversion=inv)
    assert len(rep.pairs) == len(seen["rendered"]) == len(seen["inverted"]) >= 3
    for row, T_cam_nerfel, T_nerfel_camb in zip(rep.pairs, seen["inverted"], seen["rendered"]):
        T_na, T_nb = (np.asarray(tiny_mined.T_nerfel_cam[k], np.float64) for k in (row["ref"], row["dst"]))
        T_b_a = np.linalg.inv(T_nb) @ T_na
        np.testing.assert_allclose(np.linalg.inv(T_nerfel_camb), T_b_a @ T_cam_nerfel, atol=1e-9)
        assert np.abs(T_b_a - np.eye(4)).max() > 1e-3  # a real second view


def test_crop_of_puts_the_sphere_at_the_nerfel_origin(tiny_mined):
    """``crop_of``'s sphere centre is the Nerfel origin in the crop camera (the crops are
    centred on it: it projects to the crop's centre pixel) at the radius mined with."""
    from nerfels.eval.crossview import crop_of

    S = tiny_mined.crop_size
    for row in np.flatnonzero(tiny_mined.is_val)[:6]:
        crop = crop_of(tiny_mined, int(row))
        c = crop.center_cam.numpy()
        T = np.asarray(tiny_mined.T_nerfel_cam[row], np.float64)
        np.testing.assert_allclose(T[:3, :3] @ c + T[:3, 3], 0.0, atol=1e-9)  # the origin, in the Nerfel frame
        fx, fy, cx, cy = tiny_mined.K_crop[row]
        assert (fx * c[0] / c[2] + cx, fy * c[1] / c[2] + cy) == pytest.approx(((S - 1) / 2, (S - 1) / 2), abs=1e-6)
        assert crop.radius == tiny_mined.radius
