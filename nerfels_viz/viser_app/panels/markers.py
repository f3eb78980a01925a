"""uPlot charts with the selected step marked: a vertical line at the slider's step.

viser's uPlot takes data and options only (no JavaScript hooks or plugins), so the
marker is data: two points at ``x = at`` inserted into the shared x array, where each
curve repeats its own value there (so its line is unchanged) and a last series on its
own fixed ``[0, 1]`` scale goes from 0 to 1 -- a line across the plot's height.

The data reaches the browser as ``Float64Array``s, where a gap cannot be ``null``: a
NaN in a curve of a linear chart makes uPlot's auto range NaN and the chart blank, so
callers give linear charts finite curves (log charts skip values <= 0 and NaN).
``MarkedPlot`` keeps the curves and redraws with the marker wherever it is moved;
``marker_x`` / ``curve_data`` read a chart's data back (tests, screenshots).

``stage_marker`` says where a plot of one stage marks global step ``k`` of a
``state.Timeline``: at the step's iteration when ``k`` is in that stage, at the
stage's first iteration before it, at its last after it.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import viser

MARKER_SCALE = "marker"
MARKER_LABEL = "step"
MARKER_STROKE = "#222222"


def with_marker(x: np.ndarray,  # [n] ascending
                ys: Sequence[np.ndarray],  # each [n]
                at: float | None) -> tuple[np.ndarray, ...]:
    """``(x', *ys', marker)``: the curves with a vertical marker at ``x = at`` (module
    docstring); ``[n + 2]`` arrays, or ``[n]`` with an all-NaN marker when ``at`` is None."""
    x = np.asarray(x, np.float64)
    ys = [np.asarray(y, np.float64) for y in ys]
    if at is None or not np.isfinite(at):
        return (x, *ys, np.full(len(x), np.nan))
    i = int(np.searchsorted(x, at, side="right"))  # after the curve's own point at ``at``
    x2 = np.insert(x, i, [at, at])
    ys2 = [np.insert(y, i, [v, v]) for y, v in ((y, _value_at(x, y, i, at)) for y in ys)]
    m = np.full(len(x2), np.nan)
    m[i], m[i + 1] = 0.0, 1.0
    return (x2, *ys2, m)


def _value_at(x: np.ndarray, y: np.ndarray, i: int, at: float) -> float:
    """The curve ``y(x)`` at ``at``, ``x[i - 1] <= at < x[i]``: its own point there, else
    the line between its neighbours (NaN outside the curve or across a gap)."""
    if i > 0 and x[i - 1] == at:
        return float(y[i - 1])
    if 0 < i < len(x):
        f = (at - x[i - 1]) / (x[i] - x[i - 1])
        return float((1 - f) * y[i - 1] + f * y[i])
    return float("nan")


def marker_x(data: Sequence[np.ndarray]) -> float | None:
    """The x of a chart's marker (its last series), None when it has none shown."""
    m = np.asarray(data[-1], np.float64)
    at = np.asarray(data[0], np.float64)[np.isfinite(m)]
    return float(at[0]) if len(at) else None


def curve_data(data: Sequence[np.ndarray]) -> tuple[np.ndarray, ...]:
    """A marked chart's data without the marker: ``(x, *ys)`` as they were given."""
    keep = ~np.isfinite(np.asarray(data[-1], np.float64))
    return tuple(np.asarray(d)[keep] for d in data[:-1])


def axis_size(ys: Sequence[np.ndarray], log: bool = False) -> int:
    """CSS pixels for a y axis wide enough for its widest tick label: uPlot prints
    ``10,000`` (log axes: the decade above the largest value, and the one below the
    smallest) about 8 px a character plus the tick, at least 56 (a ``10,000`` top tick
    was cut at the chart's left edge at 56)."""
    v = np.concatenate([np.abs(np.asarray(y, np.float64)).ravel() for y in ys]) if len(ys) else np.zeros(0)
    v = v[np.isfinite(v) & (v > 0)]
    if not len(v):
        return 56
    hi, lo = float(v.max()), float(v.min())
    if log:
        hi, lo = 10.0 ** np.ceil(np.log10(hi)), 10.0 ** np.floor(np.log10(lo))
    chars = max(len(f"{hi:,.0f}"), len(f"{lo:.2g}") if log or hi < 1 else 0)
    return int(max(56, 14 + 8 * chars))


class MarkedPlot:
    """One uPlot chart in a GUI container with a step marker (module docstring).

    Args:
        app: the controller (``app.server.gui`` adds the chart, ``app.gui[key]`` holds it).
        container: the tab or folder the chart lives in (a context manager).
        key: its name in ``app.gui``.
        title: the chart's title.
        log: a logarithmic y axis (values <= 0 are not drawn).
        order: its place in the container (viser's ``order``; default: where it is first shown).
        unit: the y axis' label (its one unit, e.g. ``"cm"``); None: no label.

    Every chart's legend shows its series' names (not the values under the cursor, which
    read "--" until hovered) and leaves room above the top tick.
    """

    def __init__(self, app, container, key: str, title: str, log: bool = False, order: float | None = None,
                 unit: str | None = None):
        self.app, self.container, self.key, self.title, self.log = app, container, key, title, log
        self.order, self.unit = order, unit
        self.x = np.zeros(0)
        self.ys: list[np.ndarray] = []
        self.labels: list[str] = []
        self.at: float | None = None

    @property
    def handle(self):
        return self.app.gui.get(self.key)

    def set(self, x: np.ndarray, ys: Sequence[np.ndarray], labels: Sequence[str], colours: Sequence[str]) -> None:
        """Show curves ``ys`` (``[n]`` each, over ``x [n]``) with these labels and CSS colours."""
        self.x = np.asarray(x, np.float64)
        ys = [np.asarray(y, np.float64) for y in ys]
        self.ys = [np.where(y > 0, y, np.nan) for y in ys] if self.log else ys
        data = with_marker(self.x, self.ys, self.at)
        h = self.handle
        size = axis_size(self.ys, self.log)
        if (h is not None and list(self.labels) == list(labels) and len(h.series) == len(data)
                and getattr(self, "_size", None) == size):
            h.data = data
            h.visible = True
            return
        if h is not None:
            h.remove()
        self.labels = list(labels)
        series = (viser.uplot.Series(label="iteration"),) + tuple(
            viser.uplot.Series(label=lab, stroke=c, width=2, spanGaps=True) for lab, c in zip(labels, colours)) + (
            viser.uplot.Series(label=MARKER_LABEL, stroke=MARKER_STROKE, width=1.5, dash=(4.0, 3.0),
                               scale=MARKER_SCALE, spanGaps=False),)
        scales: dict[str, Any] = {"x": {"time": False, "auto": True}, "y": {"distr": 3 if self.log else 1},
                                  MARKER_SCALE: {"auto": False, "range": (0.0, 1.0)}}
        # a y axis wide enough for "1,000" (a log axis' top tick was cut at the left), its unit as its label
        self._size = size
        y_axis: dict[str, Any] = {"size": size}
        if self.unit is not None:
            y_axis.update(label=self.unit, labelSize=16)
        axes = ({}, y_axis)
        with self.container:
            self.app.gui[self.key] = self.app.server.gui.add_uplot(data, series, title=self.title, scales=scales,
                                                                   aspect=1.6, order=self.order, axes=axes,
                                                                   legend={"live": False},
                                                                   padding=(14, 12, 0, 0))

    def mark(self, at: float | None) -> None:
        """Move the marker to ``x = at`` (None: no marker)."""
        self.at = None if at is None else float(at)
        h = self.handle
        if h is not None and len(self.x):
            h.data = with_marker(self.x, self.ys, self.at)

    def hide(self) -> None:
        h = self.handle
        if h is not None:
            h.visible = False


def stage_marker(tl, k: int, stage: str, nerfel: int | None = None) -> float | None:
    """Where a plot of ``stage`` (and Nerfel) marks global step ``k`` of ``tl`` (module
    docstring); None when the stage has no steps."""
    own = [s for s in tl.steps if s.stage == stage and (nerfel is None or s.nerfel == nerfel)]
    if not own or not 0 <= k < len(tl):
        return None
    s = tl.steps[k]
    if s.stage == stage and (nerfel is None or s.nerfel == nerfel):
        return float(s.step)
    return float(own[0].step) if k < own[0].index else float(own[-1].step)


__all__ = ["MarkedPlot", "axis_size", "with_marker", "marker_x", "curve_data", "stage_marker", "MARKER_SCALE"]
