"""A tiny mined synthetic scene shared by the training tests (about 3 s to make, once a session:
``tests.helpers.tiny_room``, which the ``nerfels``-method tests' model is trained on too)."""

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
    from tests.helpers import tiny_room

    _, mined = tiny_room(tmp_path_factory.getbasetemp())  # shared with tests/methods' nerfels_scene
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
