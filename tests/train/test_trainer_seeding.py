"""The trainers draw their initial weights from their config's seed without touching
torch's global generator (``numerics.seeded_torch``; ``numerics.py``: process state is set
by entry points only): the same weights as seeding the global generator would give, and
the global generator's state unchanged."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfels.numerics import seeded_torch
from nerfels.render import DecoderConfig, NerfelDecoder
from nerfels.train import AutoDecoder, TrainConfig

SMALL = DecoderConfig(width=16, depth=2, skips=(), view_width=8, n_freqs_xyz=2, n_freqs_dir=1, code_dim=4)


def _weights(module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def test_autodecoder_weights_are_the_seed_s_and_the_global_generator_is_left_alone():
    torch.manual_seed(12345)
    before = torch.random.get_rng_state()
    trainer = AutoDecoder(TrainConfig(decoder=SMALL, seed=7), 3)
    assert torch.equal(torch.random.get_rng_state(), before)  # the caller's generator untouched
    torch.manual_seed(7)
    want = NerfelDecoder(SMALL)  # what seeding the global generator gives: the old weights
    for got, ref in zip(_weights(trainer.decoder), _weights(want)):
        assert torch.equal(got, ref)
    other = AutoDecoder(TrainConfig(decoder=SMALL, seed=8), 3)
    assert not all(torch.equal(a, b) for a, b in zip(_weights(other.decoder), _weights(want)))


def test_seeded_torch_restores_the_state_also_after_an_error():
    torch.manual_seed(1)
    before = torch.random.get_rng_state()
    with pytest.raises(RuntimeError, match="inside"), seeded_torch(5):
        a = torch.rand(3)
        raise RuntimeError("inside")
    assert torch.equal(torch.random.get_rng_state(), before)
    with seeded_torch(5):
        np.testing.assert_array_equal(torch.rand(3).numpy(), a.numpy())
