"""What ``tests/conftest.py``'s ``_process_state_kept`` costs: pytest run in this process on
the given test paths, with ``tests.helpers.process_state``, ``state_changes`` and
``restore_process_state`` timed (``time.process_time``: CPU seconds, as the load on a shared
machine makes wall time noise) at every call the fixture makes.

    python scripts/state_check_cost.py tests/cli [more pytest args]

Prints one line: the tests run, pytest's exit status, the fixture's CPU seconds in all and per
test, and the whole run's CPU seconds (this process's; the tests' own child processes are not
in either).
"""

from __future__ import annotations

import sys
import time


class _Timer:
    """A pytest plugin that wraps the fixture's helpers with CPU timers."""

    def __init__(self) -> None:
        self.cpu = 0.0
        self.calls = 0
        self.tests = 0

    def pytest_configure(self, config) -> None:
        import tests.helpers as helpers

        for name in ("process_state", "state_changes", "restore_process_state"):
            fn = getattr(helpers, name)

            def timed(*a, _fn=fn, **kw):
                t0 = time.process_time()
                try:
                    return _fn(*a, **kw)
                finally:
                    self.cpu += time.process_time() - t0
                    self.calls += 1

            setattr(helpers, name, timed)

    def pytest_runtest_logreport(self, report) -> None:
        if report.when == "call":
            self.tests += 1


def main(argv: list[str]) -> int:
    import pytest

    timer = _Timer()
    t0 = time.process_time()
    status = pytest.main(["-q", "-p", "no:cacheprovider", *argv], plugins=[timer])
    total = time.process_time() - t0
    per = timer.cpu / max(timer.tests, 1)
    print(f"state check: {timer.tests} tests (exit {int(status)}), {timer.calls} helper calls, "
          f"{timer.cpu:.3f} CPU s in the check ({1e6 * per:.0f} us a test) of {total:.1f} CPU s in this process")
    return int(status)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
