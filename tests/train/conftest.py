"""A tiny mined synthetic scene shared by the training tests (about 5 s to make)."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _one_thread():
    """Tiny networks: one intra-op thread is faster than two fighting over shared cores."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def tiny_mined(tmp_path_factory):
    """8 or so Nerfels with ~40 crops of 12x12 from a 160x120, 12-frame synthetic room."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence
    from nerfels.mining import MiningConfig, mine_dataset

    root = tmp_path_factory.mktemp("train_synth")
    write_synthetic_sequence(root / "seq", SynthConfig(frames=12, width=160, height=120), progress=False)
    mined, _ = mine_dataset(root / "seq", root / "mined", MiningConfig(crop_size=12, max_nerfels=16, min_spacing=0.3),
                            progress=False)
    assert mined.n_nerfels >= 3 and mined.is_val.any()
    return mined


def tiny_config(**overrides):
    """A decoder and sampler small enough for CPU tests (one step ~20 ms)."""
    from nerfels.render import DecoderConfig, RenderConfig
    from nerfels.train import TrainConfig

    base = dict(decoder=DecoderConfig(width=64, depth=3, skips=(0,), view_width=32, n_freqs_xyz=4, n_freqs_dir=2,
                                      code_dim=16),
                render=RenderConfig(n_coarse=8, n_fine=0), batch_rays=256, lr=1e-2, iters=300)
    base.update(overrides)
    return TrainConfig(**base)
