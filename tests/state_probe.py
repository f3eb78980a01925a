"""Run by ``tests/test_process_state.py`` in a pytest of its own (the name keeps the suite
from collecting it): each test leaks the process state one of ``STATE_PROBE_LEAK``'s names (a comma-separated list) names, through
the code that leaked it, and the test after it must start from the state before."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

LEAKS = {
    # session 18's leak: the old pin_cpu_numerics set its variables after torch had loaded
    "old-pin": lambda: [os.environ.setdefault(k, v) for k, v in __import__("nerfels.numerics").numerics.PINNED.items()],
    "env": lambda: os.environ.__setitem__("MKL_CBWR", "AVX2"),
    "dtype": lambda: __import__("torch").set_default_dtype(__import__("torch").float64),
    "grad": lambda: __import__("torch").set_grad_enabled(False),
    "deterministic": lambda: __import__("torch").use_deterministic_algorithms(True),
    "cv2-threads": lambda: __import__("cv2").setNumThreads(5),
    "numpy-err": lambda: __import__("numpy").seterr(all="raise"),
    "threads": lambda: __import__("nerfels.numerics").numerics.set_threads(2),  # --threads 2: reset, allowed
    # session 20: the old PairEvaluator.evaluate's reseed, made from a line of the library's own
    # code (the check counts the packages' reseeds only), left reseeded
    "library-reseed": lambda: exec(compile("seed_global_rngs(8)", str(ROOT / "nerfels" / "eval" / "pair_solver.py"),
                                           "exec"), {"seed_global_rngs": _numerics().seed_global_rngs}),
    # a test's own seed and draws: its own (no failure, not put back)
    "own-reseed": lambda: _own_reseed(),
}
AFTER_OWN: list = []  # the generators' states the own-reseed case left


def _numerics():
    return __import__("nerfels.numerics").numerics


def _own_reseed() -> None:
    import torch

    _numerics().seed_global_rngs(7)
    torch.rand(3)
    AFTER_OWN.append(_numerics().global_rng_states())


@pytest.mark.parametrize("leak", os.environ.get("STATE_PROBE_LEAK", "").split(","))
def test_leaks(leak):
    import cv2  # noqa: F401  (loaded before the reading, as in the suite)

    LEAKS[leak]()


def test_after():
    import numpy as np
    import torch

    assert "MKL_CBWR" not in os.environ and torch.get_default_dtype() == torch.float32
    assert torch.is_grad_enabled() and not torch.are_deterministic_algorithms_enabled()
    assert torch.get_num_threads() == 1 and np.geterr()["divide"] == "warn"
    if AFTER_OWN:  # a library's reseed after the test's own was put back: the own one's states
        import random

        want = AFTER_OWN[-1]
        assert random.getstate() == want["random"] and torch.equal(torch.random.get_rng_state(), want["torch"])
        assert np.array_equal(np.random.get_state()[1], want["numpy"][1])
