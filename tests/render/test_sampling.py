"""Ray-sphere intersection (analytic cases), stratified samples, intervals, inverse-CDF sampling."""

import math

import pytest
import torch

from nerfels.render.sampling import bin_edges, intersect_sphere, sample_intervals, sample_pdf, stratified_samples

f64 = torch.float64


def _t(*v):
    return torch.tensor(v, dtype=f64)


def test_intersect_sphere_analytic_cases():
    r = 0.3
    o = torch.stack([_t(0, 0, -1), _t(0.1, 0, -1), _t(0, 0, -1), _t(0, 0.1, 0), _t(0, 0, 1), _t(0.3, 0, -1),
                     _t(0.5, 0, -1), _t(0, 0, -100)])
    d = torch.stack([_t(0, 0, 1), _t(0, 0, 1), _t(0, 0, 2), _t(0, 0, 1), _t(0, 0, 1), _t(0, 0, 1),
                     _t(0, 0, 1), _t(0, 0, 1)])
    near, far, hit = intersect_sphere(o, d, r)
    h = math.sqrt(r * r - 0.1 * 0.1)
    expected_near = [0.7, 1 - h, 0.35, 0.0, 0.0, 0.0, 0.0, 99.7]
    expected_far = [1.3, 1 + h, 0.65, h, 0.0, 0.0, 0.0, 100.3]
    # through centre | offset chord | |d| = 2 halves t | origin inside (near clamped to 0)
    # | sphere behind | tangent | clear miss | far-away origin (no cancellation)
    assert hit.tolist() == [True, True, True, True, False, False, False, True]
    torch.testing.assert_close(near, torch.tensor(expected_near, dtype=f64), rtol=0, atol=1e-12)
    torch.testing.assert_close(far, torch.tensor(expected_far, dtype=f64), rtol=0, atol=1e-12)


def test_intersect_sphere_gradients_are_finite_on_misses():
    o = torch.tensor([[0.0, 0, -1], [2.0, 0, -1]], dtype=f64, requires_grad=True)
    d = torch.tensor([[0.0, 0, 1], [0.0, 0, 1]], dtype=f64)
    near, far, hit = intersect_sphere(o, d, 0.3)
    (near + far).sum().backward()
    assert torch.isfinite(o.grad).all()
    assert o.grad[1].abs().max() == 0  # a missed ray does not depend on its origin
    # d(near + far)/d o_z = -2 for the ray through the centre.
    assert o.grad[0].tolist() == pytest.approx([0.0, 0.0, -2.0])


def test_stratified_samples_stay_in_their_bins_and_are_seeded():
    near, far = _t(0.0, 0.5, 2.0), _t(1.0, 0.6, 2.0)
    n = 16
    g = torch.Generator().manual_seed(3)
    t = stratified_samples(near, far, n, jitter=True, generator=g)
    assert t.shape == (3, n)
    assert bool((t >= near[:, None]).all() and (t <= far[:, None]).all())
    assert bool((t[:, 1:] >= t[:, :-1]).all())
    edges = bin_edges(near, far, n)
    bins = ((t - near[:, None]) / (far - near).clamp(min=1e-12)[:, None] * n).floor()
    assert torch.equal(bins[:2], torch.arange(n, dtype=f64).expand(2, n))  # one sample per bin
    assert bool((t[:2] >= edges[:2, :-1]).all() and (t[:2] <= edges[:2, 1:]).all())
    again = stratified_samples(near, far, n, jitter=True, generator=torch.Generator().manual_seed(3))
    other = stratified_samples(near, far, n, jitter=True, generator=torch.Generator().manual_seed(4))
    assert torch.equal(t, again) and not torch.equal(t[:2], other[:2])
    centres = stratified_samples(near, far, 4, jitter=False)
    torch.testing.assert_close(centres[0], _t(0.125, 0.375, 0.625, 0.875))
    torch.testing.assert_close(centres[2], _t(2, 2, 2, 2))  # zero-length (missed) ray


def test_sample_intervals_are_midpoint_cells_summing_to_the_chord():
    t = _t(0.2, 0.4, 1.0)
    delta = sample_intervals(t, torch.tensor(0.0, dtype=f64), torch.tensor(1.5, dtype=f64))
    torch.testing.assert_close(delta, _t(0.3, 0.4, 0.8))
    g = torch.Generator().manual_seed(0)
    near, far = torch.rand(5, generator=g, dtype=f64), 1 + torch.rand(5, generator=g, dtype=f64)
    t = torch.sort(near[:, None] + (far - near)[:, None] * torch.rand(5, 9, generator=g, dtype=f64), -1).values
    torch.testing.assert_close(sample_intervals(t, near, far).sum(-1), far - near)


def test_sample_pdf_histogram_matches_piecewise_constant_pdf():
    edges = _t(0.0, 0.1, 0.4, 0.5, 1.0)
    weights = _t(1.0, 3.0, 0.0, 6.0)  # bin masses 0.1, 0.3, ~0, 0.6
    n = 200_000
    g = torch.Generator().manual_seed(5)
    s = sample_pdf(edges, weights, n, deterministic=False, generator=g)
    assert bool((s[1:] >= s[:-1]).all())
    assert float(s.min()) >= 0 and float(s.max()) <= 1
    # Histogram on finer cells: density inside each bin is uniform.
    cells = torch.linspace(0, 1, 21, dtype=f64)
    counts = torch.histogram(s, cells).hist / n
    w = (weights + 1e-5) / (weights + 1e-5).sum()
    bin_of_cell = torch.bucketize((cells[:-1] + cells[1:]) / 2, edges[1:-1])
    expected = (w / (edges[1:] - edges[:-1]))[bin_of_cell] * 0.05
    torch.testing.assert_close(counts, expected, rtol=0, atol=3e-3)


def test_sample_pdf_deterministic_inverts_the_cdf_exactly():
    edges = _t(1.0, 2.0, 4.0)
    s = sample_pdf(edges, _t(1.0, 1.0) - 1e-5, 5, deterministic=True)  # masses 1/2, 1/2
    torch.testing.assert_close(s, _t(1.0, 1.5, 2.0, 3.0, 4.0))
    # Uniform weights on equal bins: samples are equally spaced over [near, far].
    s = sample_pdf(bin_edges(torch.tensor(0.5, dtype=f64), torch.tensor(1.5, dtype=f64), 8), torch.ones(8, dtype=f64), 5, deterministic=True)
    torch.testing.assert_close(s, torch.linspace(0.5, 1.5, 5, dtype=f64))
    # All-zero weights fall back to equal mass per bin (uniform in t on equal bins).
    s = sample_pdf(edges, torch.zeros(2, dtype=f64), 3, deterministic=True)
    torch.testing.assert_close(s, _t(1.0, 2.0, 4.0), rtol=0, atol=1e-12)


def test_sample_pdf_follows_bins_but_not_weights():
    edges = _t(0.0, 1.0, 3.0).requires_grad_()
    weights = _t(1.0, 2.0).requires_grad_()
    s = sample_pdf(edges, weights, 4, deterministic=True)
    assert s.grad_fn is not None
    s.sum().backward()
    assert weights.grad is None
    assert torch.isfinite(edges.grad).all() and float(edges.grad.abs().sum()) > 0
    with pytest.raises(ValueError, match="one more entry"):
        sample_pdf(_t(0.0, 1.0), _t(1.0, 2.0), 3, deterministic=True)
