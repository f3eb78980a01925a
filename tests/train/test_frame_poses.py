"""Per-frame pose corrections trained with the Nerfels (``nerfels.train.frame_poses``):
the corrected rays against a camera moved by the twist, their gradient against float64
finite differences, the gauge, lr 0 bit for bit as the option absent, the stored format,
and (slow) planted per-frame errors of the demo room recovered by a fine-tune of the demo model."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry.se3 import se3_exp
from nerfels.render import render_rays
from nerfels.train import AutoDecoder, RaySet
from nerfels.train.autodecoder import batch_at, draw_indices, pass_loss
from nerfels.train.frame_poses import FramePoses, correct_poses, corrected_rays, for_mined, sizes

from .conftest import tiny_config


def _train_rows(m):
    return np.flatnonzero(~np.asarray(m.is_val))


def _bound(m, rays, lr=1e-3, **kw):
    rows = _train_rows(m)
    return FramePoses(len(m.frame_names), lr=lr, frame_names=m.frame_names, **kw).bind(
        rays, m.frame_index[rows], m.T_nerfel_cam[rows])


def _twists(n, seed, rot_deg=0.5, trans_m=0.01):
    g = np.random.default_rng(seed)
    xi = np.zeros((n, 6))
    xi[:, :3] = np.radians(rot_deg) * g.standard_normal((n, 3))
    xi[:, 3:] = trans_m * g.standard_normal((n, 3))
    return xi


def test_corrected_rays_are_the_rays_of_the_moved_camera(tiny_mined):
    """Each corrected ray, mapped into the camera ``T_nerfel_cam Exp(xi)``, passes through the
    pixel it passed through in the file's camera, with its parameter still the camera z-depth
    (an independent computation: the inverse pose and the pinhole projection)."""
    m = tiny_mined
    rays = RaySet.from_mined(m)
    fp = _bound(m, rays)
    with torch.no_grad():
        fp.twist.copy_(torch.as_tensor(_twists(fp.n_frames, 0, rot_deg=2.0, trans_m=0.05)))
    i = torch.arange(0, rays.n_rays, 7)
    b0, b1 = batch_at(rays, i), fp.batch(rays, i, batch_at)
    rows = _train_rows(m)
    crop = rays.crop[i].numpy()
    T0 = np.asarray(m.T_nerfel_cam[rows], np.float64)[crop]  # [B, 4, 4]
    T1 = correct_poses(T0, np.asarray(m.frame_index[rows])[crop], fp.twist.detach())
    K = np.asarray(m.K_crop[rows], np.float64)[crop]

    def pixel(T, o, d, z=2.0):
        p = o.detach().double().numpy() + z * d.detach().double().numpy()
        T_cn = np.linalg.inv(T)
        pc = np.einsum("bij,bj->bi", T_cn[:, :3, :3], p) + T_cn[:, :3, 3]
        return np.stack([K[:, 0] * pc[:, 0] / pc[:, 2] + K[:, 2], K[:, 1] * pc[:, 1] / pc[:, 2] + K[:, 3]], -1), pc[:, 2]

    uv0, z0 = pixel(T0, b0.o, b0.d)
    uv1, z1 = pixel(T1, b1.o, b1.d)
    assert np.abs(uv1 - uv0).max() < 2e-3 and np.abs(z1 - 2.0).max() < 1e-5 and np.abs(z0 - 2.0).max() < 1e-5
    # and the correction did move them (by far more than the tolerance)
    assert float((b1.o - b0.o).detach().norm(dim=-1).min()) > 1e-3
    # the target colours, depths and classes are the batch's own
    assert torch.equal(b1.rgb, b0.rgb) and torch.equal(b1.depth, b0.depth) and torch.equal(b1.inside, b0.inside)


def test_zero_correction_gives_the_file_rays(tiny_mined):
    rays = RaySet.from_mined(tiny_mined)
    fp = _bound(tiny_mined, rays)
    i = torch.arange(rays.n_rays)
    b0, b1 = batch_at(rays, i), fp.batch(rays, i, batch_at)
    assert torch.allclose(b1.o, b0.o, atol=1e-6) and torch.allclose(b1.d, b0.d, atol=1e-6)


def test_corrected_rays_gradcheck_float64():
    g = torch.Generator().manual_seed(3)
    xi = (0.05 * torch.randn(5, 6, generator=g, dtype=torch.float64)).requires_grad_()
    R = se3_exp(0.5 * torch.randn(5, 6, generator=g, dtype=torch.float64))[..., :3, :3]
    t = torch.randn(5, 3, generator=g, dtype=torch.float64)
    d = torch.cat([torch.randn(5, 2, generator=g, dtype=torch.float64), torch.ones(5, 1, dtype=torch.float64)], -1)
    assert torch.autograd.gradcheck(lambda x: corrected_rays(x, R, t, d), (xi,), eps=1e-6, atol=1e-8)
    # and at xi = 0 (the Taylor branch of the exponential, where training starts)
    assert torch.autograd.gradcheck(lambda x: corrected_rays(x, R, t, d), (torch.zeros(5, 6, dtype=torch.float64,
                                                                                        requires_grad=True),))


def test_training_loss_gradient_in_the_corrections_matches_finite_differences(tiny_mined):
    """d loss / d xi through the rays, the renderer and the loss (float64 throughout, the
    renderer deterministic) against central differences of the same loss."""
    m = tiny_mined
    cfg = tiny_config()
    trainer = AutoDecoder(cfg, m.n_nerfels)
    dec = trainer.decoder.double()
    codes = trainer.codes.detach().double()
    r = RaySet.from_mined(m)
    rays = dataclasses.replace(r, o=r.o.double(), d=r.d.double(), depth=r.depth.double())
    fp = _bound(m, rays)
    with torch.no_grad():
        fp.twist.copy_(torch.as_tensor(_twists(fp.n_frames, 1, rot_deg=0.3, trans_m=0.005)))
    i = draw_indices(rays, 96, torch.Generator().manual_seed(5))

    def loss_of(twist):
        with torch.no_grad():
            fp.twist.copy_(twist)
        b = fp.batch(rays, i, batch_at)
        b = dataclasses.replace(b, rgb=b.rgb.double())
        out = render_rays(dec, codes[b.nerfel], b.o, b.d, cfg.render, train=False).final
        return pass_loss(out, b, cfg).total

    x0 = fp.twist.detach().clone()
    fp.zero_grad()
    loss_of(x0).backward()
    grad = fp.twist.grad.clone()
    frames = torch.unique(torch.as_tensor(m.frame_index[_train_rows(m)])[rays.crop[i]])
    assert len(frames) >= 2
    # The decoder's ReLUs make the loss piecewise smooth: a step of 1e-6 crosses a kink on a few
    # entries (errors up to 9e-4 of the scale there, 1e-9 elsewhere), 1e-8 on none here
    # (float64's rounding is ~1e-10 of these derivatives at that step).
    h = 1e-8
    rel = []
    for f in frames.tolist():
        for k in range(6):
            e = torch.zeros_like(x0)
            e[f, k] = h
            fd = (float(loss_of(x0 + e).detach()) - float(loss_of(x0 - e).detach())) / (2 * h)
            rel.append(abs(float(grad[f, k]) - fd))
    rel = np.sort(rel) / float(grad[frames].abs().max())  # against the gradient's scale
    assert rel[-1] < 1e-6, rel[-3:]
    assert float(grad[frames].abs().max()) > 1e-4  # a gradient that is there
    # a frame without a ray in the batch gets no gradient
    others = torch.ones(fp.n_frames, dtype=torch.bool)
    others[frames] = False
    assert bool((grad[others] == 0).all())


def test_the_gauge_removes_the_mean_and_holds_unobserved_frames(tiny_mined):
    m = tiny_mined
    rays = RaySet.from_mined(m)
    fp = _bound(m, rays, lr=0.01)
    trainer = AutoDecoder(tiny_config(), m.n_nerfels)
    trainer.attach_frame_poses(fp)
    for _ in range(5):
        trainer.step(rays)
    tw = fp.twist.detach()
    assert float(tw[fp.observed].abs().max()) > 1e-4  # they moved
    assert float(tw[fp.observed].mean(0).abs().max()) < 1e-12
    assert bool((tw[~fp.observed] == 0).all())
    assert fp.steps == 5


def test_rate_ramps_then_follows_the_decoders_decay():
    fp = FramePoses(3, lr=1e-3, warmup=4)
    assert fp.current_lr() == pytest.approx(2.5e-4)  # step 1 of 4
    fp.steps = 10
    assert fp.current_lr(0.0, 0.1) == pytest.approx(1e-3)
    assert fp.current_lr(0.5, 0.1) == pytest.approx(1e-3 * 0.1 ** 0.5)
    assert fp.current_lr(1.0, 0.1) == pytest.approx(1e-4)  # a schedule already spent (the shipped models)
    with pytest.raises(ConfigError, match="lr"):
        FramePoses(3, lr=-1.0)


def test_sizes_are_degrees_and_centimetres():
    xi = np.zeros((2, 6))
    xi[0, 1] = np.radians(0.25)
    xi[1, 3:] = [0.003, 0.0, 0.004]
    rot, trans = sizes(xi)
    assert rot == pytest.approx([0.25, 0.0]) and trans == pytest.approx([0.0, 0.5])


def _train(args):
    from nerfels.cli import main

    assert main(["train", "unused-dataset", "--batch-rays", "64", "--no-footprint", "--no-tsne", "--quiet",
                 "--strip", "0", "--cross-view", "0", "--threads", "1", *args]) == 0


def _weights(path):
    from nerfels.train.checkpoint import safe_torch_load

    blob = safe_torch_load(path)
    return blob["decoder"], blob["codes"], blob.get("textures"), blob


def test_lr_zero_trains_bit_for_bit_as_the_option_absent(tiny_mined, tmp_path):
    mined = tmp_path / "m"
    tiny_mined.save(mined)
    base = ["--mined", str(mined) + ".npz", "--iters", "6", "--preset", "textured"]
    _train(["--out", str(tmp_path / "a.pt"), *base])
    _train(["--out", str(tmp_path / "b.pt"), *base, "--frame-pose-lr", "0"])
    _train(["--out", str(tmp_path / "c.pt"), *base, "--frame-pose-lr", "1e-3"])
    (da, ca, ta, blob_a), (db, cb, tb, blob_b), (dc, cc, tc, blob_c) = (_weights(tmp_path / f"{n}.pt") for n in "abc")
    assert all(torch.equal(da[k], db[k]) for k in da) and torch.equal(ca, cb) and torch.equal(ta, tb)
    assert "frame_poses" not in blob_a and "frame_poses" not in blob_b
    # the corrections change the training (they move the rays), and are stored as data
    assert not torch.equal(ca, cc)
    fp = blob_c["frame_poses"]
    assert tuple(fp["twist"].shape) == (len(tiny_mined.frame_names), 6) and fp["frame_names"] == list(tiny_mined.frame_names)
    report = json.loads((tmp_path / "c.json").read_text())
    fr = report["frame_poses"]
    assert fr["n_frames"] == len(tiny_mined.frame_names) and len(fr["per_frame"]) == fr["n_frames"]
    rot, trans = sizes(fp["twist"].numpy())
    obs = fp["observed"].numpy()
    assert fr["rotation_deg"]["median"] == pytest.approx(float(np.median(rot[obs])))
    assert fr["translation_cm"]["max"] == pytest.approx(float(trans[obs].max()))
    assert np.isfinite(report["val_psnr_corrected"])
    assert "frame_poses" not in json.loads((tmp_path / "a.json").read_text())


def test_resume_starts_and_continues_the_corrections(tiny_mined, tmp_path):
    from nerfels.train.frame_poses import read_frame_poses

    mined = tmp_path / "m"
    tiny_mined.save(mined)
    out = tmp_path / "model.pt"
    _train(["--out", str(out), "--mined", str(mined) + ".npz", "--iters", "3", "--preset", "textured"])
    assert read_frame_poses(out) is None
    _train(["--out", str(out), "--mined", str(mined) + ".npz", "--iters", "6", "--resume", "--frame-pose-lr", "1e-3"])
    first = read_frame_poses(out)
    assert first is not None and float(np.abs(first.twist).max()) > 0
    _train(["--out", str(out), "--mined", str(mined) + ".npz", "--iters", "8", "--resume"])
    blob = _weights(out)[3]
    assert blob["trainer"]["frame_poses"]["steps"] == 5 and blob["config"]["frame_pose_lr"] == 1e-3
    name = first.frame_names[int(np.flatnonzero(first.observed)[0])]
    assert np.allclose(first.T(name), se3_exp(torch.as_tensor(first.of(name))).numpy())


@pytest.mark.slow
def test_planted_frame_errors_of_the_demo_room_are_recovered(demo_scene_copy, tmp_path):
    """The demo room (exact poses), mined as the demo model was; rotations of 0.55-0.64 deg and
    2 cm translations along the optical axis planted into four of twelve frames' crops (zero
    mean, the gauge's); a 400-step fine-tune of ``assets/demo/model.pt`` with the corrections
    (``lr`` 1e-3; the demo model's schedule is spent, so they train at a tenth of it, 1e-4, and
    the decoder at 5e-5) recovers each planted rotation's direction (within 25 deg) and
    most of its size (the experiment: 68-77%), each planted z translation within 6 mm (1.66 and
    1.76 of 2 cm), and leaves the unplanted frames under 0.2 deg and 3 mm (0.12 deg, 1.3 mm).
    A lateral translation is not asserted: at the room's 2-3 m a centimetre sideways moves a
    32-pixel crop about as a 0.2 deg rotation does, and the fine-tune trades one for the other
    (up to 7 mm beside the planted rotations)."""
    from nerfels.cli import main
    from nerfels.mining import MinedSet
    from nerfels.resources import model_file
    from nerfels.train import load_checkpoint, resume_trainer

    scene = demo_scene_copy(tmp_path / "scene")
    # mined as scripts/make_textured_models.sh mined the demo model's set: `nerfels mine` with its defaults
    assert main(["mine", str(scene), "--out", str(tmp_path / "demo.mined"), "--quiet"]) == 0
    m = MinedSet.load(tmp_path / "demo.mined.npz")
    ckpt = load_checkpoint(model_file("demo"))
    assert np.abs(m.T_world_nerfel - ckpt.T_world_nerfel).max() < 1e-9  # the demo model's own Nerfels
    frames = np.arange(0, 60, 5)
    planted = {frames[2]: [0.6, 0, 0, 0, 0, 0], frames[5]: [0, -0.6, 0, 0, 0, 0],
               frames[8]: [0, 0, 0, 0, 0, 0.02], frames[10]: [-0.4, 0.4, 0, 0, 0, -0.02]}
    eps = np.zeros((len(m.frame_names), 6))
    for f, v in planted.items():
        eps[f, :3], eps[f, 3:] = np.radians(v[:3]), v[3:]
    keys = list(planted)
    eps[keys] -= eps[keys].mean(0)
    rows = np.flatnonzero(~m.is_val & np.isin(m.frame_index, frames))
    T_file = correct_poses(m.T_nerfel_cam[rows], m.frame_index[rows], -eps)  # the file pose = truth Exp(-eps)
    rays = RaySet.from_crops(m.rgb[rows], m.depth[rows], m.mask[rows], m.K_crop[rows], T_file, m.nerfel_index[rows],
                             m.radius)
    trainer = resume_trainer(ckpt)
    steps = 400
    assert trainer.progress() == 1.0  # its 25-minute limit spent: every rate at its final tenth
    fp = FramePoses(len(m.frame_names), lr=1e-3, warmup=20).bind(rays, m.frame_index[rows], T_file)
    trainer.attach_frame_poses(fp)
    for _ in range(steps):
        trainer.step(rays)
    tw = fp.twist.detach().numpy()
    for f in keys:
        w, w0 = tw[f, :3], eps[f, :3]
        if np.degrees(np.linalg.norm(w0)) > 0.2:
            cos = float(w @ w0) / (np.linalg.norm(w) * np.linalg.norm(w0))
            ratio = np.linalg.norm(w) / np.linalg.norm(w0)
            assert cos > math.cos(math.radians(25)) and 0.5 < ratio < 1.3, (f, np.degrees(w), np.degrees(w0))
        if abs(eps[f, 5]) > 0.01:
            assert abs(tw[f, 5] - eps[f, 5]) < 0.006, (f, tw[f, 5], eps[f, 5])
    rot, trans = sizes(tw[[f for f in frames if f not in planted]])
    assert rot.max() < 0.2 and trans.max() < 0.3, (rot, trans)


@pytest.mark.parametrize("flag,value,field", [("--frame-pose-lr", "-1", "frame_pose_lr"),
                                              ("--frame-pose-lr", "nan", "frame_pose_lr"),
                                              ("--frame-pose-warmup", "-3", "frame_pose_warmup"),
                                              ("--frame-pose-prior", "-0.5", "frame_pose_prior")])
def test_a_bad_frame_pose_setting_is_one_line_before_any_work(tmp_path, capsys, flag, value, field):
    from nerfels.cli import main

    out = tmp_path / "model.pt"
    assert main(["train", str(tmp_path / "no-such-dataset"), "--out", str(out), flag, value]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err and not out.exists()


def test_the_options_at_their_defaults_leave_a_models_digest_as_before(tiny_mined):
    """The inversion caches' key (``model_digest``) of a model trained without the corrections is
    the digest of the code before the fields; a rate, once set, changes it."""
    from dataclasses import replace

    from nerfels.methods.memo import model_digest
    from nerfels.train import NerfelModel, TrainConfig

    trainer = AutoDecoder(tiny_config(), tiny_mined.n_nerfels)
    m0 = NerfelModel.from_trainer(trainer, tiny_mined.T_world_nerfel, tiny_mined.radius)
    now = model_digest(m0)
    added = ("frame_pose_lr", "frame_pose_warmup", "frame_pose_prior")
    assert set(added) <= set(TrainConfig.DIGEST_OMITS_AT_DEFAULT)
    stored = m0.config.to_dict()
    assert all(k in stored for k in added)
    for k, v in (("frame_pose_lr", 3e-4), ("frame_pose_warmup", 50), ("frame_pose_prior", 0.1)):
        assert model_digest(replace(m0, config=m0.config.replace(**{k: v}))) != now


def test_rate_clamps_the_progress_to_the_schedule():
    # a trainer's progress past its end (a resumed run beyond its --iters) or before its start
    # reads as the schedule's end or start
    fp = FramePoses(3, lr=1e-3, warmup=0)
    assert fp.current_lr(1.5, 0.1) == pytest.approx(1e-4)
    assert fp.current_lr(-0.5, 0.1) == pytest.approx(1e-3)


def test_the_prior_is_its_weight_times_the_mean_over_the_observed_frames_of_the_squared_twist():
    fp = FramePoses(4, lr=1e-3, prior=0.3)
    fp.observed = torch.tensor([True, True, False, True])
    xi = np.array([[0.01, 0, 0, 0.02, 0, 0], [0, -0.03, 0, 0, 0, 0.04], [0] * 6, [0.0, 0, 0.005, 0, -0.01, 0]])
    with torch.no_grad():
        fp.twist.copy_(torch.as_tensor(xi))
    want = 0.3 * np.mean([(xi[f] ** 2).sum() for f in (0, 1, 3)])
    assert float(fp.prior_loss()) == pytest.approx(want, rel=1e-12)


def test_the_reports_statistics_are_over_the_observed_frames():
    from nerfels.train.frame_poses import report

    fp = FramePoses(5, lr=1e-3)
    fp.observed = torch.tensor([True, True, False, True, False])
    xi = np.zeros((5, 6))
    xi[[0, 1, 3], 2] = np.radians([0.5, 1.0, 2.0])  # rotations about z; frames 2 and 4 held at 0
    with torch.no_grad():
        fp.twist.copy_(torch.as_tensor(xi))
    rep = report(fp)
    assert rep["n_observed"] == 3
    assert rep["rotation_deg"]["median"] == pytest.approx(1.0)
    assert rep["rotation_deg"]["p90"] == pytest.approx(float(np.percentile([0.5, 1.0, 2.0], 90)))


def test_the_bound_rays_camera_directions_are_exactly_z_1(tiny_mined):
    # the float32 directions are mapped back into the camera in float64 and renormalised:
    # the ray parameter stays the camera z-depth, the depth targets' unit
    rays = RaySet.from_mined(tiny_mined)
    fr = _bound(tiny_mined, rays)._rays_of(rays)
    assert fr.d_cam.dtype == torch.float64 and bool((fr.d_cam[:, 2] == 1.0).all())


def test_the_gauge_with_an_unobserved_frame_in_closed_form():
    # frames 0, 1, 3 have crops, frame 2 none: after the projection frame 2 is 0, the observed
    # frames' mean is 0 and their differences are kept (xi_f - mean of the observed three)
    fp = FramePoses(4, lr=1e-3)
    fp.observed = torch.tensor([True, True, False, True])
    xi = _twists(4, 5)
    with torch.no_grad():
        fp.twist.copy_(torch.as_tensor(xi))
    fp.project_()
    tw = fp.twist.detach().numpy()
    want = xi[[0, 1, 3]] - xi[[0, 1, 3]].mean(0)
    assert np.allclose(tw[[0, 1, 3]], want, rtol=0, atol=1e-15) and (tw[2] == 0).all()


def test_the_warm_up_ramps_by_a_quarter_each_of_its_four_steps():
    fp = FramePoses(3, lr=1e-3, warmup=4)
    got = []
    for steps in range(6):
        fp.steps = steps
        got.append(fp.current_lr())
    assert got == pytest.approx([2.5e-4, 5e-4, 7.5e-4, 1e-3, 1e-3, 1e-3], rel=1e-12)


def test_sizes_of_a_screw_motion_are_its_angle_and_the_exponentials_shift():
    # with a rotation the camera centre moves by Exp's t = V v, not by v: the matrix
    # exponential of the twist's 4 x 4 generator, computed independently (scipy's expm)
    from scipy.linalg import expm

    xi = np.array([[0.0, 0.0, 0.6, 0.05, 0.0, 0.02], [0.1, -0.2, 0.05, 0.0, 0.03, -0.01]])
    rot, trans = sizes(xi)
    for k in range(2):
        w, v = xi[k, :3], xi[k, 3:]
        A = np.zeros((4, 4))
        A[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
        A[:3, 3] = v
        E = expm(A)
        assert rot[k] == pytest.approx(np.degrees(np.linalg.norm(w)), rel=1e-12)
        assert trans[k] == pytest.approx(100.0 * np.linalg.norm(E[:3, 3]), rel=1e-9)
        assert abs(trans[k] - 100.0 * np.linalg.norm(v)) > 1e-3  # the two readings differ here
