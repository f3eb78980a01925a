"""Progress of a long loop: a tqdm bar on a terminal, a few plain lines in a log.

Every loop of the project that shows progress (synthetic scenes, pairs, mining,
training, evaluation, the basin, benchmarks) asks :func:`progress` for its bar::

    bar = progress(total=len(keys), desc="eval", unit="pair", disable=not show)
    for k in keys:
        ...
        bar.update(1)
        bar.set_postfix(failed=n_failed, refresh=False)
    bar.close()

When stderr is a terminal that is tqdm's bar, redrawn in place.  Anywhere else (a log
file, a pipe, ``2>&1 | tee``) a redrawn bar is a carriage return per update, hundreds
of them in one line of the file; there :func:`progress` returns a :class:`LineProgress`
instead, which writes whole lines only (never a ``\\r``): one at the start, one each
time another tenth of the total is done, one at the end (for a loop of unknown length,
one at each doubling of the count, or after a minute without one).  A Jupyter kernel
(stderr is no terminal there either) gets ``tqdm.auto``'s widget.

``NERFELS_PROGRESS=lines`` or ``=bar`` forces either.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any, Iterable, Iterator, TextIO

ENV = "NERFELS_PROGRESS"
"""Environment variable forcing the kind of progress: ``bar`` (tqdm) or ``lines``."""

STEP = 0.1
"""A plain progress line each time this share of the total is done (every 10%)."""

QUIET_S = 60.0
"""For a loop of unknown length: a line at least this often (seconds) besides the doublings."""


def _is_terminal(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def _in_notebook(stream: Any) -> bool:
    return type(stream).__module__.split(".")[0] == "ipykernel"


def wants_bar(stream: Any = None) -> bool:
    """Whether progress on ``stream`` (default ``sys.stderr``) is drawn as a redrawn
    bar: a terminal or a notebook, unless ``NERFELS_PROGRESS`` says otherwise."""
    forced = os.environ.get(ENV, "").strip().lower()
    if forced in ("bar", "lines"):
        return forced == "bar"
    stream = sys.stderr if stream is None else stream
    return _is_terminal(stream) or _in_notebook(stream)


class LineProgress:
    """The part of tqdm's interface the project uses (iteration, ``update``,
    ``set_postfix``, ``close``, context manager, ``n``, ``total``), written as whole lines
    to ``file`` (default stderr): start, each further tenth of ``total``, end."""

    def __init__(self, iterable: Iterable | None = None, total: float | None = None, initial: float = 0,
                 desc: str | None = None, unit: str = "it", disable: bool = False, file: TextIO | None = None,
                 **_ignored: Any) -> None:
        if total is None and iterable is not None:
            try:
                total = len(iterable)  # type: ignore[arg-type]
            except TypeError:
                total = None
        self.iterable = iterable
        self.total = total
        self.n = initial
        self.desc = desc or ""
        self.unit = unit
        self.disable = disable
        self.file = file
        self.postfix = ""
        self.closed = False
        self._t0 = time.monotonic()
        self._last_line = self._t0
        self._next = self._first_mark(initial)
        self._write(f"{initial:g}/{total:g} {unit}" if total else f"start ({unit})")

    def _first_mark(self, n: float) -> float:
        if self.total:
            return (int(n / self.total / STEP + 1e-9) + 1) * STEP * self.total
        return max(1.0, 2.0 * n)

    def _write(self, text: str) -> None:
        if self.disable:
            return
        stream = self.file if self.file is not None else sys.stderr
        head = f"{self.desc}: " if self.desc else ""
        tail = f", {self.postfix}" if self.postfix else ""
        try:
            stream.write(f"{head}{text}{tail}\n")
            stream.flush()
        except (OSError, ValueError):  # a closed log must not end the work
            pass
        self._last_line = time.monotonic()

    def _elapsed(self) -> str:
        return f"{time.monotonic() - self._t0:.1f} s"

    def update(self, n: float = 1) -> None:
        self.n += n
        if self.closed:
            return
        if self.n + 1e-9 >= self._next and not (self.total and self.n >= self.total):
            if self.total:
                self._write(f"{self.n:g}/{self.total:g} {self.unit} ({100 * self.n / self.total:.0f}%), "
                            f"{self._elapsed()}")
            else:
                self._write(f"{self.n:g} {self.unit}, {self._elapsed()}")
            self._next = self._first_mark(self.n)
        elif not self.total and time.monotonic() - self._last_line >= QUIET_S:
            self._write(f"{self.n:g} {self.unit}, {self._elapsed()}")

    def set_postfix(self, ordered_dict: dict | None = None, refresh: bool = True, **kwargs: Any) -> None:
        items = {**(ordered_dict or {}), **kwargs}
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_description(self, desc: str | None = None, refresh: bool = True) -> None:
        self.desc = desc or ""

    def refresh(self) -> None:
        pass

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        of = f"/{self.total:g}" if self.total else ""
        self._write(f"done, {self.n:g}{of} {self.unit} in {self._elapsed()}")

    def __iter__(self) -> Iterator:
        try:
            for item in self.iterable:  # type: ignore[union-attr]
                yield item
                self.update(1)
        finally:
            self.close()

    def __enter__(self) -> "LineProgress":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __len__(self) -> int:
        return int(self.total or 0)


def progress(iterable: Iterable | None = None, **kwargs: Any):
    """A progress bar over ``iterable`` (or ``total=``) with tqdm's keywords: tqdm's own
    on a terminal (``tqdm.auto`` in a notebook), else a :class:`LineProgress`."""
    stream = kwargs.get("file") or sys.stderr
    if wants_bar(stream):
        if _in_notebook(stream):
            from tqdm.auto import tqdm
        else:
            from tqdm import tqdm
        return tqdm(iterable, **kwargs)
    return LineProgress(iterable, **kwargs)


__all__ = ["progress", "LineProgress", "wants_bar", "ENV", "STEP"]
