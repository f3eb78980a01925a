"""A tiny synthetic room with a tiny trained Nerfel model, for the ``nerfels`` method and
``nerfels solve`` tests (made once per session: ~2 s mining + ~7 s training)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest


@dataclass(frozen=True)
class NerfelsScene:
    seq: Path  # the 12-frame 160 x 120 synthetic sequence
    model: Path  # model.pt: 3 x 64 decoder, d_c = 16, trained 400 steps on 12 x 12 crops
    mined: Path  # the mined set (.npz) the model was trained on


def make_nerfels_scene(base: Path) -> NerfelsScene:
    """Make (or reuse, when a previous call in this session made it) the scene under ``base``."""
    import torch

    from nerfels.render import DecoderConfig, RenderConfig
    from nerfels.train import AutoDecoder, RaySet, TrainConfig, fit, save_checkpoint
    from tests.helpers import tiny_room

    scene = NerfelsScene(base / "tiny_room" / "seq", base / "nerfels_scene" / "model.pt",
                         base / "tiny_room" / "mined.npz")
    if scene.model.exists():
        return scene
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny networks: one thread beats two fighting over shared cores
    try:
        _, mined = tiny_room(base)  # the room tests/train's tiny_mined uses too (made once)
        scene.model.parent.mkdir(parents=True, exist_ok=True)
        cfg = TrainConfig(decoder=DecoderConfig(width=64, depth=3, skips=(0,), view_width=32, n_freqs_xyz=4,
                                                n_freqs_dir=2, code_dim=16),
                          render=RenderConfig(n_coarse=8, n_fine=0), batch_rays=256, lr=1e-2, iters=400)
        trainer = AutoDecoder(cfg, mined.n_nerfels)
        fit(trainer, RaySet.from_mined(mined), progress=False)
        save_checkpoint(scene.model, trainer, mined.T_world_nerfel, mined.radius, mined_path=str(scene.mined))
    finally:
        torch.set_num_threads(before)
    return scene


@pytest.fixture(scope="session")
def nerfels_scene(tmp_path_factory) -> NerfelsScene:
    return make_nerfels_scene(tmp_path_factory.getbasetemp())
