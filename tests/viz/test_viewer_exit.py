"""The viewer leaves no thread of its own at work once it is closed, so the interpreter
exits cleanly after it (session 17).

A viewer test run alone used to pass and then end the process in "terminate called
without an active exception" (exit status 134), about one run in three here.  After a
solve the "Pull" tab measures the final step in its own daemon thread; its first Jacobian
is the process's first ``torch.func`` transform, which imports ``torch._dynamo`` (sympy and
all: seconds on a loaded machine) from inside torch's C++ frames.  The app's close waited 2
s for that thread and returned; the test process then exited with the thread still there,
and Python's finalisation ends such a thread by ``pthread_exit``, whose unwinding cannot
pass those frames.  In a whole file or the suite the import had happened earlier, or a
later test gave the thread time.  Now the close waits for its threads
(``controller.CLOSE_WAIT_S``) and a measurement stops at its next evaluation once the app
closes (``panels.information._UntilClosed``), so the wait is one evaluation.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import pytest

from tests.viz.helpers import HOLD_S, REPO, tiny_sequence

PANEL_THREAD = "nerfels-view-InformationPanel"  # the Pull tab's thread (``Controller``'s panel loops)
LONG_EVALUATION_S = 3.0  # an evaluation in flight at the close lasts this long at least (> the old 2 s wait)


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory):
    return tiny_sequence(tmp_path_factory, "exit", frames=3)


def test_a_measurement_in_progress_stops_at_its_next_evaluation_when_the_app_closes(seq_path, monkeypatch):
    """The Pull tab's first evaluation after a solve is held until the app closes and then
    lasts ``LONG_EVALUATION_S`` more (as the first ``torch._dynamo`` import did): when the
    close returns that thread has ended (the old close returned after 2 s with it at work),
    and it began no evaluation after the close (without the stop it went on through its cost
    slices, 66 evaluations)."""
    from nerfels.solve.joint import JointOptimizer
    from nerfels_viz.viser_app import ViewerApp

    real = JointOptimizer.term_blocks
    entered, after_close = threading.Event(), []
    app_closed: list[threading.Event] = []

    def spy(self, *args, **kwargs):
        if threading.current_thread().name == PANEL_THREAD:
            if not entered.is_set():
                entered.set()
                app_closed[0].wait(HOLD_S)  # the evaluation in flight when the app closes
                time.sleep(LONG_EVALUATION_S)
            elif app_closed[0].is_set():
                after_close.append(kwargs.get("jacobian"))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(JointOptimizer, "term_blocks", spy)
    app = ViewerApp(seq_path, ref="0", query="1", method="planar", features="gt", port=0)
    try:
        app_closed.append(app._closed)
        w = app.run(method="planar", options={"iters": "4"})
        assert w.join(HOLD_S) and w.error is None, w.error
        assert entered.wait(HOLD_S), "the Pull tab never measured the finished solve"
        panel = next(t for t in threading.enumerate() if t.name == PANEL_THREAD)
    finally:
        app.close()
    alive = panel.is_alive()
    panel.join(HOLD_S)
    assert not alive  # the close waited for it
    assert after_close == []  # not one evaluation begun after the close


def test_one_viewer_test_run_alone_exits_with_status_0():
    """The test the abort was first seen on, alone in a fresh interpreter: it passes and
    the process exits 0 (134 before, about one run in three here)."""
    test = "tests/viz/test_viewer_misuse.py::test_two_clients_pressing_run_together_start_one_solve"
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", test], cwd=REPO,
                       capture_output=True, text=True, timeout=600, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert "terminate called" not in r.stderr + r.stdout
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]

