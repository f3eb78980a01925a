"""The thread state every test starts from (``tests/conftest.py``: ``_one_thread_session``,
``_threads_as_found``): one intra-op torch thread and the thread variables at 1, in a
module's fixtures as in its tests, whatever an earlier test left.  Before session 14 a
module fixture ran at torch's default (all cores) when its file ran alone and at one
thread in the suite, after the first in-process ``nerfels`` command (docs/testing.md,
"Session 14")."""

from __future__ import annotations

import os

import pytest
import torch

from nerfels.numerics import THREAD_VARIABLES


def _state() -> tuple[int, dict[str, str | None]]:
    return torch.get_num_threads(), {k: os.environ.get(k) for k in THREAD_VARIABLES}


ONE = (1, {k: "1" for k in THREAD_VARIABLES})


@pytest.fixture(scope="module")
def module_state():
    return _state()


def test_a_module_fixture_runs_at_the_tests_thread_count(module_state):
    assert module_state == ONE
    assert _state() == ONE


def test_a_test_that_changes_the_threads_and_leaves_them(module_state):
    # the leak the next test must not see: another torch count and variables, as an
    # in-process command with --threads 2 would leave them
    from nerfels.numerics import set_threads

    set_threads(2)
    os.environ["OMP_NUM_THREADS"] = "3"
    assert torch.get_num_threads() == 2


def test_the_next_test_starts_from_one_thread_again(module_state):
    assert _state() == ONE  # pytest runs a file's tests in order: after the leaking one


def test_torch_threads_restores_the_count_also_on_an_error():
    from tests.helpers import torch_threads

    with pytest.raises(RuntimeError, match="inside"):
        with torch_threads(2):
            assert torch.get_num_threads() == 2
            raise RuntimeError("inside")
    assert torch.get_num_threads() == 1
