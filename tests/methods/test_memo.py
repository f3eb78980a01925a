"""``nerfels.methods.memo.PnPMemo`` (``MethodContext.pnp_memo``): a method built again
with other refinement options (solver, lambda, iterations) reuses the matches and PnP
of the first build -- the feature pipeline and RANSAC run once -- and returns exactly
the pose a fresh build with those options returns; another feature setting, keypoint
noise or frame content computes afresh; a given start moves the reused PnP pose."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from nerfels.methods import MethodContext, get_method
from nerfels.methods.memo import PnPMemo


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from nerfels.data import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("memo")
    return open_sequence(write_synthetic_sequence(root / "seq", SynthConfig(frames=3, width=160, height=120),
                                                  progress=False))


@pytest.fixture(autouse=True)
def _one_thread():
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny problems: two threads fighting over shared cores are 3x slower
    yield
    torch.set_num_threads(before)


def _context(memo=None, noise=1.0, **options) -> MethodContext:
    return MethodContext(features="gt", keypoint_noise_px=noise, options={"iters": 6, **options}, pnp_memo=memo)


def _same_result(a, b) -> None:
    assert a.status == b.status == "ok"
    np.testing.assert_array_equal(a.T_query_ref, b.T_query_ref)
    np.testing.assert_array_equal(a.T_query_ref_init, b.T_query_ref_init)
    assert (a.n_matches, a.n_inliers) == (b.n_matches, b.n_inliers)


def test_a_changed_solver_reuses_matches_and_pnp_and_equals_a_fresh_run(seq, pnp_calls):
    memo = PnPMemo()
    ref, query = seq[0], seq[1]
    adam = get_method("planar", _context(memo, solver="adam")).estimate(ref, query)
    assert pnp_calls == {"match": 1, "pnp": 1} and (memo.hits, memo.misses) == (0, 1)
    lm = get_method("planar", _context(memo, solver="lm", weighting="noise", lambda_photo=10.0)).estimate(ref, query)
    assert pnp_calls == {"match": 1, "pnp": 1} and (memo.hits, memo.misses) == (1, 1)
    assert lm.seconds["features"] == 0.0 and lm.seconds["pnp"] == 0.0 and lm.seconds["refine"] > 0
    colour = get_method("colour", _context(memo, solver="lm")).estimate(ref, query)  # another method, same PnP
    assert pnp_calls == {"match": 1, "pnp": 1} and memo.hits == 2

    fresh = {k: get_method(m, _context(**o)).estimate(ref, query) for k, (m, o) in {
        "adam": ("planar", {"solver": "adam"}),
        "lm": ("planar", {"solver": "lm", "weighting": "noise", "lambda_photo": 10.0}),
        "colour": ("colour", {"solver": "lm"})}.items()}
    assert pnp_calls == {"match": 4, "pnp": 4}  # the fresh runs match and solve PnP each time
    _same_result(adam, fresh["adam"])
    _same_result(lm, fresh["lm"])
    _same_result(colour, fresh["colour"])
    assert not np.array_equal(adam.T_query_ref, lm.T_query_ref)  # the option did change the refinement


def test_features_noise_and_pnp_options_miss_and_compute_afresh(seq, pnp_calls):
    memo = PnPMemo()
    ref, query = seq[0], seq[1]
    get_method("planar", _context(memo)).estimate(ref, query)
    noisy = get_method("planar", _context(memo, noise=3.0)).estimate(ref, query)
    assert pnp_calls == {"match": 2, "pnp": 2} and memo.misses == 2
    _same_result(noisy, get_method("planar", _context(noise=3.0)).estimate(ref, query))
    get_method("planar", _context(memo, ransac_px=7.5)).estimate(ref, query)  # PnP's own option
    assert pnp_calls["pnp"] == 4 and memo.misses == 3
    get_method("planar", _context(memo)).estimate(ref, seq[2])  # another pair
    assert memo.misses == 4
    get_method("planar", _context(memo, iters=3)).estimate(ref, query)  # a refinement option: a hit
    assert memo.hits == 1 and memo.misses == 4
    # the same name with other pixels (a reopened, changed sequence) is not the same pair
    changed = dataclasses.replace(query, rgb=np.ascontiguousarray(query.rgb[:, ::-1]))
    get_method("planar", _context(memo)).estimate(ref, changed)
    assert memo.misses == 5 and memo.hits == 1


def test_the_key_holds_every_input_of_the_pnp_stage(seq, pnp_calls):
    """Stale-key class: the base seed (the pair's RANSAC and keypoint-noise draws derive
    from it), a lift option and a confidence option each miss, and each answer equals a
    fresh build's."""
    memo = PnPMemo()
    ref, query = seq[0], seq[1]
    get_method("planar", _context(memo)).estimate(ref, query)
    variants = [dataclasses.replace(_context(memo), seed=5), _context(memo, lift_interpolation="nearest"),
                _context(memo, lift_max_relative_range=0.01), _context(memo, accept_min_cells=1)]
    for i, ctx in enumerate(variants, start=2):
        got = get_method("planar", ctx).estimate(ref, query)
        assert memo.misses == i and memo.hits == 0, ctx
        _same_result(got, get_method("planar", dataclasses.replace(ctx, pnp_memo=None)).estimate(ref, query))


def test_a_given_start_moves_the_reused_pnp_pose(seq, pnp_calls):
    from nerfels.solve.joint import perturb_pose

    memo = PnPMemo()
    ref, query = seq[0], seq[1]
    first = get_method("planar", _context(memo)).estimate(ref, query)
    start = perturb_pose(first.T_query_ref_init, 0.05, 2.0, 3)
    ctx = dataclasses.replace(_context(memo), initial_pose=start)
    moved = get_method("planar", ctx).estimate(ref, query)
    assert memo.hits == 1 and pnp_calls["pnp"] == 1
    np.testing.assert_array_equal(moved.T_query_ref_init, start)
    _same_result(moved, get_method("planar", dataclasses.replace(ctx, pnp_memo=None)).estimate(ref, query))
    # the memo's size bounds what it keeps
    small = PnPMemo(size=1)
    for q in (seq[1], seq[2]):
        get_method("planar", _context(small)).estimate(ref, q)
    assert len(small) == 1
    with pytest.raises(ValueError, match="size"):
        PnPMemo(size=0)
