"""The global generators an evaluation reseeds (session 20): ``random``'s, numpy's and
torch's default generator are the pair's inside each pair's solve
(``nerfels.numerics.global_rngs_seeded``, so a method that draws from them without asking
gives the same answer whatever the process did before) and the caller's again after it, also
when the solve raises or is interrupted.  Before, ``PairEvaluator.evaluate`` and
``truth.solve_with_truth`` left them reseeded: a caller's next draw (a user's script after
``nerfels.evaluate``, the next test) was the pair's seed's, whatever it had drawn before."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from nerfels.numerics import seed_global_rngs


def global_rng_states() -> dict:
    """The three generators' states, read here (not with the code under test)."""
    return {"random": random.getstate(), "numpy": np.random.get_state(), "torch": torch.random.get_rng_state()}


def restore_global_rngs(states: dict) -> None:
    random.setstate(states["random"])
    np.random.set_state(states["numpy"])
    torch.random.set_rng_state(states["torch"])


def _draws() -> tuple[float, float, float]:
    return random.random(), float(np.random.random()), float(torch.rand(()))


def _seeded_draws(seed: int) -> tuple[float, float, float]:
    seed_global_rngs(seed)
    return _draws()


def test_inside_the_block_the_draws_are_the_seeds_and_after_it_the_callers():
    random.seed(5), np.random.seed(6), torch.manual_seed(7)
    _draws()  # the caller has drawn: its generators are mid-stream
    states = global_rng_states()
    expected_after = _draws()  # what the caller would draw next without the block
    from nerfels.numerics import global_rngs_seeded

    restore_global_rngs(states)
    want = _seeded_draws(1234)
    restore_global_rngs(states)
    with global_rngs_seeded(1234):
        assert _draws() == want
        _draws()  # the pair draws more: no matter
    assert _draws() == expected_after


@pytest.mark.parametrize("stop", [ValueError, KeyboardInterrupt])
def test_an_exception_or_ctrl_c_inside_puts_them_back_too(stop):
    random.seed(1), np.random.seed(2), torch.manual_seed(3)
    states = global_rng_states()
    expected_after = _draws()
    from nerfels.numerics import global_rngs_seeded

    restore_global_rngs(states)
    with pytest.raises(stop):
        with global_rngs_seeded(99):
            _draws()
            raise stop()
    assert _draws() == expected_after


class DrawsGlobally:
    """A method that draws its answer's translation from the global generators (as a
    third-party method may): the pose is the identity moved by ``random``'s, numpy's and
    torch's next draws."""

    def __init__(self, context):
        self.context = context

    def estimate(self, ref, query, observers=()):
        from nerfels.methods import PoseResult

        T = np.eye(4)
        T[:3, 3] = _draws()
        return PoseResult(status="ok", T_query_ref=T, n_matches=0, n_inliers=0)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    return write_synthetic_sequence(tmp_path_factory.mktemp("rngs") / "S", SynthConfig(frames=4, width=40, height=30),
                                    progress=False)


def test_an_evaluated_pair_draws_its_own_seed_and_leaves_the_callers_generators(room, monkeypatch):
    from nerfels.data import open_sequence
    from nerfels.data.pairs import pair_seed
    from nerfels.eval.pair_solver import PairEvaluator
    from nerfels import methods
    from nerfels.methods import MethodContext

    monkeypatch.setitem(methods._FACTORIES, "draws-globally", DrawsGlobally)
    seq = open_sequence(room)
    ev = PairEvaluator(seq, "draws-globally", MethodContext(features="gt", seed=3))
    names = (seq[0].name, seq[1].name)
    want = _seeded_draws(pair_seed(3, *names))  # the pair's draw, whatever came before
    for first in (11, 12):  # two callers in different states
        random.seed(first), np.random.seed(first), torch.manual_seed(first)
        _draws()
        states = global_rng_states()
        rec = ev.evaluate(*names)
        assert tuple(np.asarray(rec["T_query_ref"])[:3, 3]) == pytest.approx(want, abs=0.0)
        after = global_rng_states()  # the caller's, as it left them (before session 20: the pair's)
        assert after["random"] == states["random"]
        assert np.array_equal(after["numpy"][1], states["numpy"][1]) and after["numpy"][2] == states["numpy"][2]
        assert torch.equal(after["torch"], states["torch"])


def test_the_truth_check_solve_leaves_the_callers_generators(room):
    from nerfels.data import open_sequence
    from nerfels.eval.truth import pnp_stage, solve_with_truth

    seq = open_sequence(room)
    stage = pnp_stage(features="gt")
    torch.manual_seed(21), np.random.seed(21), random.seed(21)
    states = global_rng_states()
    expected_after = _draws()
    restore_global_rngs(states)
    solve_with_truth(stage, seq[0], seq[1], seed=4)
    assert _draws() == expected_after
