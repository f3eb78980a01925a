"""The viewer tests' own holds (``tests/viz/helpers.py``), checked by themselves: the tests
that rely on them pass on a slow machine even when a hold holds nothing (a solve there is
still running when the test looks), so a broken hold would only show on a fast one (CI).

Events are fed to a real ``LiveRecorder`` from threads named as the viewer's solve thread,
so no solve runs and no machine speed decides anything: a held event is not kept until the
release, whatever the wait; a paced solve of N steps lasts at least N times its pause (a
floor: a sleep); a thread of another name is not gated.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from nerfels.solve.events import StageStart, StepState
from nerfels_viz.viser_app.worker import LiveRecorder
from tests.viz.helpers import SOLVE_THREAD, held_solves, paced_solves

HELD_FOR_S = 2.0  # how long the test watches a held event stay unkept


def _step(k: int) -> StepState:
    return StepState(stage="refine", step=k, T_query_ref=np.eye(4), losses={"total": 1.0}, lr=0.0)


def _feed(rec: LiveRecorder, events, name: str = SOLVE_THREAD) -> threading.Thread:
    t = threading.Thread(target=lambda: [rec.on_event(e) for e in events], name=name, daemon=True)
    t.start()
    return t


def test_held_solves_keep_no_event_until_the_release():
    rec = LiveRecorder()
    with held_solves() as release:
        t = _feed(rec, [StageStart(stage="refine", config={}, T_query_ref=np.eye(4)), _step(0), _step(1)])
        t.join(HELD_FOR_S)
        assert t.is_alive() and len(rec.snapshot()) == 0  # held at its first event
        release.set()
        t.join(60)
    assert not t.is_alive() and len(rec.snapshot()) == 3  # then at full speed


def test_only_the_solve_thread_is_held():
    rec = LiveRecorder()
    with held_solves():
        t = _feed(rec, [_step(0)], name="nerfels-basin")  # e.g. a basin's starts
        t.join(60)
        assert not t.is_alive() and len(rec.snapshot()) == 1


def test_paced_solves_last_at_least_their_steps_times_the_pause():
    rec, n, pause = LiveRecorder(), 20, 0.05
    with paced_solves(pause):
        t0 = time.monotonic()
        t = _feed(rec, [StageStart(stage="refine", config={}, T_query_ref=np.eye(4))] + [_step(k) for k in range(n)])
        t.join(60)
        took = time.monotonic() - t0
    assert len(rec.snapshot()) == n + 1
    assert took >= n * pause  # only the steps are paced: a floor, whatever the machine
