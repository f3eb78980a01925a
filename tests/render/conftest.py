"""Shared checks of the render tests: a fast renderer against its slow per-ray reference."""

from __future__ import annotations

import pytest
import torch


def projection_loss(rgb, alpha, t, seed: int = 7):
    """A fixed random linear functional of every output, so one backward pass checks
    the gradients of all of them."""
    g = torch.Generator().manual_seed(seed)
    w = torch.randn(rgb.numel() + alpha.numel() + t.numel(), generator=g, dtype=rgb.dtype)
    return torch.cat([rgb.reshape(-1), alpha.reshape(-1), t.reshape(-1)]) @ w


def _compare_passes(fast, ref: dict, wrt: list, grad_atol: float) -> dict:
    """Assert that each pass of ``fast`` (``.coarse``, ``.fine``: rgb, alpha, t) equals
    the reference's (``ref["coarse"]``, ``ref["fine"]``: the same triple) to 1e-12 and
    that their gradients with respect to ``wrt`` agree (rtol 1e-9, atol ``grad_atol``;
    a gradient absent on one side must be absent or zero on the other).  A pass that
    is None must be None on both sides.  Returns the fast gradients per pass name."""
    grads = {}
    for name in ("coarse", "fine"):
        f, r = getattr(fast, name), ref[name]
        if f is None or r is None:
            assert f is None and r is None, name
            continue
        for a, b in zip((f.rgb, f.alpha, f.t), r):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
        g_fast = torch.autograd.grad(projection_loss(f.rgb, f.alpha, f.t), wrt, allow_unused=True, retain_graph=True)
        g_ref = torch.autograd.grad(projection_loss(*r), wrt, allow_unused=True, retain_graph=True)
        for i, (a, b) in enumerate(zip(g_fast, g_ref)):
            if a is None or b is None:  # e.g. the fine network in the coarse pass
                assert (a is None or float(a.abs().max()) == 0) and (b is None or float(b.abs().max()) == 0), i
                continue
            torch.testing.assert_close(a, b, rtol=1e-9, atol=grad_atol, msg=f"{name} gradient {i}")
        grads[name] = g_fast
    return grads


@pytest.fixture
def compare_passes():
    """``compare_passes(fast, ref, wrt, grad_atol) -> {pass: gradients}`` (``_compare_passes``)."""
    return _compare_passes
