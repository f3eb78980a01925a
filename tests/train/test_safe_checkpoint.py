"""Checkpoints are read with torch's weights-only reader: files written before
``T_world_nerfel`` became a tensor (numpy arrays, RNG states) still load and resume
exactly, new files need no allow-listed global at all, and anything beyond tensors,
plain values and numeric arrays is refused with one line naming the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from nerfels.errors import DatasetError
from nerfels.render import DecoderConfig
from nerfels.train import (AutoDecoder, RaySet, TrainConfig, fit, load_checkpoint, load_model, resume_trainer,
                           save_checkpoint)
from nerfels.train.checkpoint import safe_torch_load

from .conftest import tiny_config

DEMO_MODEL = Path(__file__).resolve().parents[2] / "assets" / "demo" / "model.pt"
OLD_DEMO_MODEL = DEMO_MODEL.with_name("model-cpu-mlp.pt")  # the demo's cpu-mlp decoder, saved in the old layout


@pytest.fixture(scope="module")
def trained(tiny_mined):
    """A tiny trainer after 3 steps (so Adam moments and RNG states have moved)."""
    trainer = AutoDecoder(tiny_config(), tiny_mined.n_nerfels)
    fit(trainer, RaySet.from_mined(tiny_mined), max_iters=3, progress=False)
    return trainer


def test_new_files_need_no_allow_listed_global(trained, tiny_mined, tmp_path):
    path = save_checkpoint(tmp_path / "model.pt", trained, tiny_mined.T_world_nerfel, tiny_mined.radius)
    assert torch.serialization.get_unsafe_globals_in_checkpoint(path) == []
    blob = torch.load(path, weights_only=True)  # torch's reader alone, nothing allow-listed
    assert blob["T_world_nerfel"].dtype == torch.float64
    assert np.array_equal(load_checkpoint(path).T_world_nerfel, tiny_mined.T_world_nerfel)


def test_scene_checkpoints_need_no_allow_listed_global(tmp_path):
    from nerfels.render import RenderConfig
    from nerfels.render.scene_nerf import SceneBounds, SceneNerfConfig
    from nerfels.train.scene import SceneTrainConfig, SceneTrainer, load_scene_checkpoint, save_scene_checkpoint

    model = SceneNerfConfig(decoder=DecoderConfig(code_dim=1, width=16, depth=2, skips=(), view_width=8),
                            render=RenderConfig(n_coarse=8, n_fine=0))
    bounds = SceneBounds(T_scene_world=tuple(map(tuple, np.eye(4))), half_extent=(1.0, 1.0, 1.0), near=0.1, far=3.0)
    trainer = SceneTrainer(SceneTrainConfig(model=model, batch_rays=16, iters=10), bounds)
    trainer.generator.manual_seed(5)
    path = save_scene_checkpoint(tmp_path / "scene_nerf.pt", trainer, history=[(1, 0.5, 12.0)])
    assert torch.serialization.get_unsafe_globals_in_checkpoint(path) == []
    again = load_scene_checkpoint(path).trainer()
    assert torch.equal(again.generator.get_state(), trainer.generator.get_state())
    for p, q in zip(again.model.parameters(), trainer.model.parameters()):
        assert torch.equal(p, q)


def test_files_with_numpy_arrays_still_load_and_resume_exactly(trained, tiny_mined, tmp_path):
    """What save_checkpoint wrote before: T_world_nerfel as an ndarray beside the RNG states."""
    path = save_checkpoint(tmp_path / "model.pt", trained, tiny_mined.T_world_nerfel, tiny_mined.radius)
    blob = torch.load(path, weights_only=True)
    blob["T_world_nerfel"] = np.asarray(tiny_mined.T_world_nerfel, np.float64)
    torch.save(blob, path)
    assert "numpy._core.multiarray._reconstruct" in torch.serialization.get_unsafe_globals_in_checkpoint(path)
    before = list(torch.serialization.get_safe_globals())
    ckpt = load_checkpoint(path)
    # the allow-list does not outlive the load: nothing numpy is left on it (torch itself
    # may register its own classes, e.g. torch.distributed's, the first time it loads)
    added = [g for g in torch.serialization.get_safe_globals() if g not in before]
    assert not [g for g in added if "numpy" in str(getattr(g, "__module__", g))], added
    assert np.array_equal(ckpt.T_world_nerfel, tiny_mined.T_world_nerfel)
    resumed = resume_trainer(ckpt)
    assert resumed.iteration == trained.iteration == 3
    assert torch.equal(resumed.generator.get_state(), trained.generator.get_state())
    assert torch.equal(resumed.render_generator.get_state(), trained.render_generator.get_state())
    assert torch.equal(resumed.codes, trained.codes)
    moments = [s["exp_avg"] for s in resumed.optimizer.state_dict()["state"].values()]
    assert all(torch.equal(a, s["exp_avg"]) for a, s in zip(moments, trained.optimizer.state_dict()["state"].values()))


@pytest.mark.parametrize("path", [OLD_DEMO_MODEL, DEMO_MODEL], ids=["old-layout", "textured"])
def test_the_shipped_demo_models_load(path):
    unsafe = torch.serialization.get_unsafe_globals_in_checkpoint(path)
    # the old layout stored T_world_nerfel as an ndarray (an allow-listed global); new files need none
    assert unsafe == [] if path == DEMO_MODEL else "numpy.ndarray" in unsafe
    model = load_model(path)
    T = model.T_world_nerfel.numpy()
    assert model.n_nerfels == 256 and T.shape == (256, 4, 4) and T.dtype == np.float64
    R = T[:, :3, :3]
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_array_equal(T[:, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (256, 4)))
    assert (model.textures is None) == (path == OLD_DEMO_MODEL)


def _one_line_error(path, match: str, load=load_model) -> str:
    with pytest.raises(DatasetError, match=match) as info:
        load(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg, msg
    return msg


def test_object_arrays_and_foreign_classes_are_refused(tmp_path):
    obj = tmp_path / "object.pt"
    torch.save({"format": "nerfels-model", "version": 1, "T_world_nerfel": np.array([{"a": 1}, 2], dtype=object)}, obj)
    _one_line_error(obj, "refused by the weights-only reader")
    odict = tmp_path / "class.pt"
    torch.save({"format": "nerfels-model", "version": 1, "meta": np.random.default_rng(0)}, odict)
    msg = _one_line_error(odict, "refused by the weights-only reader")
    assert "numpy.random" in msg  # names the global it asked for


def test_safe_but_malformed_files_name_the_file(trained, tiny_mined, tmp_path):
    path = save_checkpoint(tmp_path / "model.pt", trained, tiny_mined.T_world_nerfel, tiny_mined.radius)
    good = torch.load(path, weights_only=True)
    bad = tmp_path / "bad.pt"
    torch.save({**good, "codes": "not a tensor"}, bad)
    _one_line_error(bad, "incomplete or malformed .*codes")
    torch.save({**good, "T_world_nerfel": torch.zeros(2, 4, 4, dtype=torch.float64)}, bad)
    _one_line_error(bad, r"incomplete or malformed .*T_world_nerfel \[N, 4, 4\]")
    torch.save({k: v for k, v in good.items() if k != "radius"}, bad)
    _one_line_error(bad, "incomplete or malformed .*radius")
    other = TrainConfig(decoder=DecoderConfig(width=16, depth=2, skips=(), view_width=8, code_dim=16))
    torch.save({**good, "config": other.to_dict()}, bad)
    _one_line_error(bad, "weights do not match the stored config")
    torch.save({**good, "trainer": {**good["trainer"], "optimizer": {"state": {}}}}, bad)
    _one_line_error(bad, "trainer state cannot be restored", load=lambda p: resume_trainer(load_checkpoint(p)))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x80\x02not a pickle at all")
    _one_line_error(junk, "refused by the weights-only reader|could not be read", load=safe_torch_load)
