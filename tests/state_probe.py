"""Run by ``tests/test_process_state.py`` in a pytest of its own (the name keeps the suite
from collecting it): each test leaks the process state one of ``STATE_PROBE_LEAK``'s names (a comma-separated list) names, through
the code that leaked it, and the test after it must start from the state before."""

from __future__ import annotations

import os

import pytest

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
}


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
