"""Process hygiene of the ``nerfels`` console script: SIGTERM and SIGHUP take the path
Ctrl-C takes, and a closed stdout ends a command quietly (not a subcommand: the
leading underscore keeps it out of discovery).

Long work already handles Ctrl-C: training catches ``KeyboardInterrupt``, writes a
checkpoint and re-raises; the evaluation harness saves every finished pair and stops
its workers; the viewer closes its server.  A supervisor's SIGTERM (``kill``, systemd,
a batch scheduler) or a closed terminal's SIGHUP must save the same work, so
:func:`interrupt_on_signals` turns them into :class:`Terminated`, a
``KeyboardInterrupt`` that remembers its signal: every existing Ctrl-C handler catches
it unchanged, and ``main`` exits with the shell's convention, 128 + the signal number.

Ctrl-C is watched too (``ctrl_c=True``, as ``main`` asks): SIGINT still raises a
``KeyboardInterrupt`` every time it arrives, as Python's own handler does, but it is also
recorded, so that a command that catches it and returns normally (the viewer's server,
which closes on Ctrl-C) still ends with 130 and not 0 (issue: ``nerfels demo`` interrupted
while serving exited 0, and a script or ``make`` went on as if it had finished).

A reader that goes away (``nerfels solve ... | head -1``) makes the next write to
stdout raise ``BrokenPipeError``; :func:`stdout_closed` tells that case from a broken
pipe elsewhere and :func:`silence_stdout` points the stream at ``/dev/null`` so that
the interpreter's final flush does not raise again (the recipe of the Python docs,
``signal`` module, "Note on SIGPIPE").
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import sys
import threading
from typing import Iterator

# The signals that end a run the way Ctrl-C does (SIGHUP does not exist on Windows).
TERMINATING: tuple[int, ...] = tuple(
    s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)) if s is not None
)


class Terminated(KeyboardInterrupt):
    """Raised in the main thread when a :data:`TERMINATING` signal (or a watched SIGINT)
    arrives.

    A ``KeyboardInterrupt``, so that code saving its work on Ctrl-C does so here too;
    ``signum`` says which signal ended the run.
    """

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


def signal_name(signum: int) -> str:
    """``"SIGTERM"`` for ``signal.SIGTERM``; the number for a signal Python does not name."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        return str(signum)


def interrupted(signum: int) -> str:
    """"interrupted" (Ctrl-C) or "interrupted by SIGTERM": how an ended run's line says it."""
    return "interrupted" if signum == signal.SIGINT else f"interrupted by {signal_name(signum)}"


@contextlib.contextmanager
def interrupt_on_signals(signals: tuple[int, ...] = TERMINATING, *, ctrl_c: bool = False) -> Iterator[list[int]]:
    """``with interrupt_on_signals() as received: ...`` raises :class:`Terminated` in the
    main thread when one of ``signals`` arrives inside the block.

    Only the first signal raises: later ones are recorded and otherwise ignored, so the
    cleanup the first one started (a checkpoint, the last save of results) is not cut
    short; a stuck process still ends with SIGKILL, and Ctrl-C keeps Python's own
    handler.  A signal ignored on entry stays ignored (``nohup`` ignores SIGHUP so that
    the run survives the terminal).  ``received`` lists the signals that arrived, in
    order, so a caller can report one that some code caught and handled by stopping
    early.  ``ctrl_c``: SIGINT is recorded as well, and raises a :class:`Terminated` (a
    ``KeyboardInterrupt``) each time it arrives inside the block, as Python's own handler
    does (a second Ctrl-C still breaks a slow cleanup).  The previous handlers are
    restored on exit.  Outside the main thread, where Python cannot set handlers, nothing
    is installed.
    """
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return
    raising = [True]  # False once the block is left: a late signal must not escape the caller

    def handler(signum: int, frame) -> None:
        received.append(signum)
        if raising[0] and (len(received) == 1 or signum == signal.SIGINT):
            raise Terminated(signum)

    previous: dict[int, object] = {}
    try:
        for signum in (*signals, signal.SIGINT) if ctrl_c and signal.SIGINT not in signals else signals:
            old = signal.getsignal(signum)
            if old == signal.SIG_IGN:
                continue
            previous[signum] = old
            signal.signal(signum, handler)
        yield received
    finally:
        raising[0] = False
        for signum, old in previous.items():
            # None: a handler set outside Python; the default is the closest we can restore.
            signal.signal(signum, signal.SIG_DFL if old is None else old)


def stdout_closed() -> bool:
    """True when stdout is a pipe or socket whose reading end has gone away.

    ``poll`` reports POLLERR (pipe) or POLLHUP (socket) on such a descriptor; a
    replaced ``sys.stdout`` without a descriptor (pytest's capture) is never closed.
    """
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        return False
    poller = select.poll()
    poller.register(fd, select.POLLOUT)
    return any(events & (select.POLLERR | select.POLLHUP) for _, events in poller.poll(0))


def silence_stdout() -> None:
    """Point stdout's descriptor at ``/dev/null``: the interpreter flushes stdout at exit,
    and what is still buffered would raise ``BrokenPipeError`` once more."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, sys.stdout.fileno())
    finally:
        os.close(devnull)


def note_written(args: object, what: object) -> None:
    """Add ``what`` (a path, or a phrase such as "the checkpoint at iteration 12 in r.pt")
    to what the running command has written whole (``args._written``, which ``main``
    creates): the one line of an interrupted run names it (``nerfels.cli.kept_text``).  A
    namespace without the list (a test calling a command's parts directly) is left as it is."""
    written = getattr(args, "_written", None)
    if isinstance(written, list):
        written.append(what)


def kept_records(path: object, key: str, what: str, then: str = "") -> str | None:
    """``"kept 7 finished pairs in OUT/results.json; rerun ..."`` for the JSON file ``path``
    whose list ``key`` holds a run's finished ``what`` (saved as it goes), None when there is
    no such readable file (nothing was saved)."""
    import json
    from pathlib import Path

    try:
        n = len(json.loads(Path(path).read_text(encoding="utf-8"))[key])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return f"kept {n} finished {what} in {path}{then}"
