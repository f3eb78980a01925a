"""``tests/conftest.py``'s ``_process_state_kept``: a test that leaves the process state the
numerics read changed fails, in one line naming the test and what changed, and the tests after
it start from the state before (``tests.helpers.process_state``).  Session 18's leak (the old
``pin_cpu_numerics`` setting ``MKL_CBWR`` after torch had loaded, which reached the basin's
spawned workers) is the first case."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import process_state, restore_process_state, state_changes

ROOT = Path(__file__).resolve().parents[1]


def _probe(leaks: str) -> list[str]:
    """The lines of ``tests/state_probe.py`` run with ``STATE_PROBE_LEAK=leaks`` in a pytest
    of its own: each failing test's summary line, and each teardown failure's message."""
    env = {k: v for k, v in os.environ.items() if k not in ("MKL_CBWR", "MKL_DYNAMIC", "OMP_DYNAMIC",
                                                            "ATEN_CPU_CAPABILITY")}
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/state_probe.py"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300,
                       env={**env, "STATE_PROBE_LEAK": leaks, "PYTHONPATH": str(ROOT), "COLUMNS": "1000"})
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith(("ERROR", "FAILED"))]
    assert (r.returncode != 0) == bool(lines), r.stdout[-2000:]
    return lines, [ln for ln in r.stdout.splitlines() if " left process state changed: " in ln and
                   not ln.startswith(("ERROR", "FAILED"))]


def test_session_18s_leak_fails_the_test_that_left_it_in_one_line_and_a_reset_thread_count_does_not():
    # the threads an in-process command's --threads leaves are put back (allowed); the old
    # pin_cpu_numerics' variables are not: that test fails, and test_after passes (put back)
    summary, messages = _probe("threads,old-pin")
    assert len(summary) == 1, summary
    assert summary[0].startswith("ERROR tests/state_probe.py::test_leaks[old-pin] - Failed: "
                                 "tests/state_probe.py::test_leaks[old-pin] left process state changed: ")
    assert messages == [summary[0].split(" - Failed: ", 1)[1]]
    changed = messages[0].split(" changed: ", 1)[1].split("; ")
    assert changed == [f"env:{k}: unset -> {v!r}" for k, v in __import__("nerfels.numerics").numerics.PINNED.items()
                       if k != "OPENBLAS_NUM_THREADS"]  # the session's 1 already: no change


def test_the_librarys_reseed_of_the_global_generators_fails_the_test_and_a_tests_own_does_not():
    # session 20: an in-process evaluation left random's, numpy's and torch's generators at its
    # last pair's seed (PairEvaluator.evaluate); the library's reseed not put back fails the test
    # that ran it, naming the three and the line, and is put back; a test's own seed and draws do not
    summary, messages = _probe("own-reseed,library-reseed")
    assert len(summary) == 1, summary
    assert summary[0].startswith("ERROR tests/state_probe.py::test_leaks[library-reseed] - Failed: ")
    changed = messages[0].split(" changed: ", 1)[1]
    assert [c.split(":")[1] for c in changed.split("; ")] == ["random", "numpy", "torch"], changed
    assert changed.endswith(" (reseeded by nerfels/eval/pair_solver.py:1 and not put back)"), changed


@pytest.mark.parametrize("leak, named", [
    ("env", "env:MKL_CBWR: unset -> 'AVX2'"),
    ("dtype", "torch.get_default_dtype: torch.float32 -> torch.float64"),
    ("grad", "torch.is_grad_enabled: True -> False"),
    ("deterministic", "torch.are_deterministic_algorithms_enabled: False -> True"),
    ("cv2-threads", "cv2.getNumThreads: {cv2} -> 5"),
])
def test_each_kind_of_leak_is_named_and_put_back(leak, named, monkeypatch):
    # in this process: the reading, the wording and the restore (the probe above runs them in pytest)
    import cv2
    import torch

    monkeypatch.delenv("MKL_CBWR", raising=False)
    before = process_state()
    named = named.format(cv2=cv2.getNumThreads())
    try:
        if leak == "env":
            os.environ["MKL_CBWR"] = "AVX2"
        elif leak == "dtype":
            torch.set_default_dtype(torch.float64)
        elif leak == "grad":
            torch.set_grad_enabled(False)
        elif leak == "deterministic":
            torch.use_deterministic_algorithms(True)
        else:
            cv2.setNumThreads(5)
        after = process_state()
        assert state_changes(before, after) == named
    finally:
        restore_process_state(before)
    assert state_changes(before, process_state()) == ""


def test_numpy_error_handling_is_state_too():
    import numpy as np

    before = process_state()
    old = np.seterr(divide="raise")
    try:
        assert state_changes(before, process_state()).startswith("numpy.geterr: ")
    finally:
        np.seterr(**old)
    assert state_changes(before, process_state()) == ""


def test_what_scikit_learn_sets_when_it_loads_is_no_change(monkeypatch):
    # its OpenMP guard (KMP_*) appears with the first t-SNE of a session, in whichever test
    # trains first: that test is not at fault; the same variable changed later is a change
    for k in ("KMP_INIT_AT_FORK", "KMP_DUPLICATE_LIB_OK"):
        monkeypatch.delenv(k, raising=False)
    before = process_state()
    monkeypatch.setenv("KMP_INIT_AT_FORK", "FALSE")
    monkeypatch.setenv("KMP_DUPLICATE_LIB_OK", "True")
    loaded = process_state()
    assert state_changes(before, loaded) == ""
    monkeypatch.setenv("KMP_DUPLICATE_LIB_OK", "False")
    assert state_changes(loaded, process_state()) == "env:KMP_DUPLICATE_LIB_OK: 'True' -> 'False'"
