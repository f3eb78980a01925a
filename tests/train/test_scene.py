"""Scene NeRF training: frame reduction and rays against the conventions, a short run
that beats the mean colour on held-out frames, checkpoints and resume, the CLI, bad
model files."""

import json

import numpy as np
import pytest
import torch

from nerfels.errors import DatasetError
from nerfels.render import DecoderConfig, RenderConfig
from nerfels.render.scene_nerf import SceneNerfConfig
from nerfels.train.autodecoder import fit
from nerfels.train.scene import (FrameSet, SceneTrainConfig, SceneTrainer, downsample_frame, load_scene_checkpoint,
                                 load_scene_nerf, pixel_rays, save_scene_checkpoint, scene_bounds, split_frames,
                                 validate_scene)


def tiny_scene_config(**overrides) -> SceneTrainConfig:
    """A 3 x 64 network with 16 samples per ray: ~25 ms a step of 256 rays."""
    model = SceneNerfConfig(decoder=DecoderConfig(code_dim=1, width=64, depth=3, skips=(0,), view_width=32,
                                                  n_freqs_xyz=6, n_freqs_dir=2),
                            render=RenderConfig(n_coarse=16, n_fine=0))
    base = dict(model=model, batch_rays=256, lr=5e-3, iters=600, downsample=1, val_stride=6, val_downsample=1)
    base.update(overrides)
    return SceneTrainConfig(**base)


@pytest.fixture(scope="module")
def tiny_seq(tmp_path_factory):
    """24 frames of 64 x 48 around the synthetic room (~2 s)."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("scene_seq") / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=24, width=64, height=48), progress=False, workers=1)
    return root


def _frames(path):
    from nerfels.data import open_sequence

    seq = open_sequence(path)
    train, held = split_frames(len(seq), 6)
    return [seq[int(i)] for i in train], [seq[int(i)] for i in held]


def test_downsample_follows_the_pixel_convention():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (8, 12, 3), dtype=np.uint8)
    depth = np.full((8, 12), 2.0, np.float32)
    depth[0, 0] = 0.0  # an invalid pixel invalidates its block
    depth[2:4, 4:6] = [[1.0, 1.0], [1.0, 3.0]]  # a block across an edge has no single depth
    K = np.array([[100.0, 0, 5.5], [0, 90.0, 3.5], [0, 0, 1]])
    r2, d2, K2 = downsample_frame(rgb, depth, K, 2)
    assert r2.shape == (4, 6, 3) and d2.shape == (4, 6)
    np.testing.assert_array_equal(r2[1, 2], np.rint(rgb[2:4, 4:6].reshape(-1, 3).astype(float).mean(0)))
    assert d2[0, 0] == 0 and d2[1, 2] == 0 and d2[3, 5] == 2.0
    # the centre of block (u', v') is original pixel (2u' + 0.5, 2v' + 0.5): same ray
    for u2, v2 in [(0, 0), (5, 3), (2, 1)]:
        ray2 = np.linalg.solve(K2, [u2, v2, 1.0])
        ray = np.linalg.solve(K, [2 * u2 + 0.5, 2 * v2 + 0.5, 1.0])
        np.testing.assert_allclose(ray2, ray, atol=1e-12)


def test_pixel_rays_have_z_depth_parameter():
    g = torch.Generator().manual_seed(0)
    from nerfels.geometry import random_se3

    T = random_se3((5,), generator=g, dtype=torch.float64)
    K = torch.tensor([[300.0, 0, 160], [0, 310.0, 120], [0, 0, 1]], dtype=torch.float64).expand(5, 3, 3)
    u, v = torch.tensor([0.0, 10, 100, 319, 5]), torch.tensor([0.0, 200, 50, 239, 7])
    z = torch.tensor([0.5, 1.0, 2.0, 3.0, 4.0], dtype=torch.float64)
    o, d = pixel_rays(K, T, u, v)
    p_world = o + z[:, None] * d
    R, t = T[:, :3, :3], T[:, :3, 3]
    p_cam = ((p_world - t)[:, None, :] @ R)[:, 0]  # R^T (p - t)
    torch.testing.assert_close(p_cam[:, 2], z)
    torch.testing.assert_close(p_cam[:, 0] / p_cam[:, 2] * 300 + 160, u.double())


def test_split_frames():
    train, held = split_frames(24, 6)
    assert held.tolist() == [3, 9, 15, 21] and len(train) == 20 and not set(train) & set(held)
    assert split_frames(5, 0)[1].size == 0


def test_short_training_beats_mean_colour_and_checkpoints_resume(tiny_seq, tmp_path):
    train, held = _frames(tiny_seq)
    cfg = tiny_scene_config()
    frames, val = FrameSet.from_frames(train), FrameSet.from_frames(held)
    trainer = SceneTrainer(cfg, scene_bounds(train))
    fit(trainer, frames, max_iters=cfg.iters, progress=False)
    rep = validate_scene(trainer.model, val, frames.mean_colour())
    # measured: 19.43 dB against 17.78 dB for the mean colour at 600 steps (~13 CPU s; 19.55 dB
    # at 800, 19.32 at 500, 18.72 at 300: session 13, docs/testing.md), depth L1 0.044 m
    assert rep.psnr > rep.mean_colour_psnr + 1.0, rep.summary()
    assert rep.depth_l1 < 0.15  # metres, in a room ~5 m across
    # checkpoint round trip: the loaded model renders the same image
    path = save_scene_checkpoint(tmp_path / "scene.pt", trainer, history=[(1, 2.0, 3.0)], meta={"dataset": "x"})
    loaded = load_scene_nerf(path)
    K, T = val.K[0].numpy(), val.T_world_cam[0].numpy()
    trainer.model.decoder.eval()
    a = trainer.model.render_image(K, T, 16, 12)[0]
    b = loaded.render_image(K, T, 16, 12)[0]
    np.testing.assert_array_equal(a, b)
    # resume: two more steps from the checkpoint equal two more steps of the original
    resumed = load_scene_checkpoint(path).trainer()
    assert resumed.iteration == trainer.iteration
    s1 = [trainer.step(frames).loss for _ in range(2)]
    s2 = [resumed.step(frames).loss for _ in range(2)]
    assert s1 == pytest.approx(s2, rel=1e-6)


def test_cli_train_scene_writes_model_metrics_and_figure_and_resumes(tiny_seq, tmp_path):
    from nerfels.cli import main

    out = tmp_path / "scene_nerf.pt"
    args = [str(tiny_seq), "--out", str(out), "--downsample", "1", "--val-stride", "6", "--val-downsample", "2",
            "--quiet", "--batch-rays", "64"]
    assert main(["train-scene", *args, "--iters", "5"]) == 0
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["iters"] == 5 and report["n_held_out"] == 4 and report["n_train_frames"] == 20
    for key in ("val_psnr", "mean_colour_psnr", "val_depth_l1_m", "params", "bounds", "history"):
        assert key in report
    assert out.with_suffix(".png").is_file()
    assert main(["train-scene", *args, "--iters", "8", "--resume"]) == 0
    assert json.loads(out.with_suffix(".json").read_text())["iters"] == 8
    assert load_scene_checkpoint(out).iteration == 8


def test_bad_model_files_raise_clear_errors(tmp_path):
    with pytest.raises(DatasetError, match="missing"):
        load_scene_nerf(tmp_path / "nope.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(DatasetError, match="could not be read"):
        load_scene_nerf(junk)
    other = tmp_path / "model.pt"
    torch.save({"format": "nerfels-model", "version": 1}, other)
    with pytest.raises(DatasetError, match="method nerfels"):
        load_scene_nerf(other)
    broken = tmp_path / "broken.pt"
    torch.save({"format": "nerfels-scene-nerf", "version": 1, "config": {}}, broken)
    with pytest.raises(DatasetError, match="malformed"):
        load_scene_nerf(broken)


def test_scene_nerf_and_its_report_are_one_pair_with_one_id(tiny_seq, tmp_path):
    """``train-scene`` writes ``scene_nerf.pt`` and ``scene_nerf.json`` as ``train`` writes
    ``model.pt`` / ``model.json``: one id in both; the loader refuses another run's report in
    one line naming it; a pair from before the ids, and a model without its report, load."""
    import re
    import shutil

    from nerfels.cli import main
    from nerfels.train.checkpoint import REPORT_ID, file_report_mismatch

    a, b = tmp_path / "a" / "scene_nerf.pt", tmp_path / "b" / "scene_nerf.pt"
    for out, seed in ((a, "0"), (b, "1")):
        assert main(["train-scene", str(tiny_seq), "--out", str(out), "--iters", "2", "--batch-rays", "64",
                     "--val-stride", "6", "--final-val-frames", "1", "--figure-frames", "0", "--quiet",
                     "--seed", seed]) == 0
    mark_a, mark_b = (load_scene_checkpoint(p).meta[REPORT_ID] for p in (a, b))
    assert re.fullmatch(r"[0-9a-f]{32}", mark_a) and mark_a != mark_b
    assert json.loads(a.with_suffix(".json").read_text())[REPORT_ID] == mark_a
    assert sorted(p.name for p in a.parent.iterdir()) == ["scene_nerf.json", "scene_nerf.pt"]  # no temporaries
    assert load_scene_nerf(a).bounds.to_dict() == load_scene_checkpoint(a).bounds.to_dict()
    shutil.copy(a.with_suffix(".json"), b.with_suffix(".json"))  # a pair half-renamed, or mixed by hand
    with pytest.raises(DatasetError) as info:
        load_scene_nerf(b)
    want = (f"is not the report of scene_nerf.pt (scene_nerf.pt holds report id {mark_b}, the report {mark_a}; the "
            f"training stopped before, or between, writing the two: finish it with `nerfels train-scene --resume`, "
            f"or remove scene_nerf.json)")
    assert str(info.value) == f"{b.with_suffix('.json')}: {want}"
    assert file_report_mismatch(b) == want  # train-many's check of a finished scene
    # a checkpoint written during training (no id) beside a finished run's report
    ckpt = load_scene_checkpoint(b)
    trainer = ckpt.trainer()
    save_scene_checkpoint(b, trainer, history=list(ckpt.history), meta={})
    with pytest.raises(DatasetError, match="scene_nerf.pt is a checkpoint of a training that did not write its report"):
        load_scene_nerf(b)
    # before the ids: a report without one (and a model without its report) is not judged
    old = json.loads(a.with_suffix(".json").read_text())
    del old[REPORT_ID]
    b.with_suffix(".json").write_text(json.dumps(old))
    assert load_scene_nerf(b).bounds.to_dict() == ckpt.bounds.to_dict()
    b.with_suffix(".json").unlink()
    assert load_scene_nerf(b).bounds.to_dict() == ckpt.bounds.to_dict()
