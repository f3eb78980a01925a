"""Positional encoding against the formula written out element by element."""

import math

import pytest
import torch

from nerfels.render.encoding import encoding_dim, positional_encoding


def test_dims_of_the_paper_encodings():
    assert encoding_dim(3, 10) == 63  # L_x = 10 with the raw input
    assert encoding_dim(3, 4) == 27  # L_phi = 4
    assert encoding_dim(3, 10, include_input=False) == 60
    assert positional_encoding(torch.zeros(5, 7, 3), 10).shape == (5, 7, 63)
    assert positional_encoding(torch.zeros(3), 4, include_input=False).shape == (24,)


def test_values_match_the_formula():
    g = torch.Generator().manual_seed(0)
    p = torch.rand(4, 3, generator=g, dtype=torch.float64) * 2 - 1
    L = 5
    enc = positional_encoding(p, L)
    for n in range(4):
        expected = list(p[n])
        expected += [math.sin(2 ** k * math.pi * float(p[n, i])) for k in range(L) for i in range(3)]
        expected += [math.cos(2 ** k * math.pi * float(p[n, i])) for k in range(L) for i in range(3)]
        torch.testing.assert_close(enc[n], torch.tensor(expected, dtype=torch.float64), rtol=0, atol=1e-12)


def test_zero_frequencies_is_identity_and_negative_is_an_error():
    p = torch.randn(6, 3)
    assert torch.equal(positional_encoding(p, 0), p)
    with pytest.raises(ValueError, match="n_freqs"):
        positional_encoding(p, -1)


def test_unit_interval_points_have_distinct_encodings():
    # With the pi factor, the lowest frequency is injective on [-1, 1): the reason
    # Nerfel points are divided by the sphere radius before encoding.
    x = torch.linspace(-1, 1, 201, dtype=torch.float64)[:-1, None]
    enc = positional_encoding(x, 1, include_input=False)  # [sin(pi x), cos(pi x)]
    dist = torch.cdist(enc, enc) + torch.eye(len(x), dtype=torch.float64)
    assert float(dist.min()) > 1e-3
