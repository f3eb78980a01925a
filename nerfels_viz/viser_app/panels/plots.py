"""Tab "Plots": the refinement's loss terms and pose error, the inversions' losses (uPlot).

GUI names (``app.gui``): ``loss`` (refine loss terms, log axis), ``pose_error`` (cm and
degrees against the ground truth), ``inversion_loss`` (one series per Nerfel, log axis).
"""

from __future__ import annotations

import time

import numpy as np
import viser

from nerfels_viz.viser_app.panels.base import Panel
from nerfels_viz.viser_app.state import INVERSION, REFINE

PALETTE = ["#e4572e", "#17bebb", "#ffc914", "#76b041", "#2e86ab", "#a23b72", "#f18f01", "#6c757d"]
LIVE_REFRESH_S = 1.0  # at most one redraw a second while a solve adds steps


class PlotsPanel(Panel):
    """The "Plots" tab (module docstring)."""

    def __init__(self, app):
        super().__init__(app)
        self.tab = app.dock.add_tab("Plots", viser.Icon.CHART_LINE)
        self._last = 0.0

    def _uplot(self, key: str, title: str, data: tuple, labels: list[str], log: bool) -> None:
        """Create or update uPlot ``key`` (one x array, one series per label)."""
        gui = self.app.gui
        h = gui.get(key)
        if h is not None and len(h.series) == len(data):
            h.data = data
            h.visible = True
            return
        if h is not None:
            h.remove()
        series = (viser.uplot.Series(label="step"),) + tuple(
            viser.uplot.Series(label=lab, stroke=PALETTE[j % len(PALETTE)], width=2) for j, lab in enumerate(labels))
        scales = {"x": {"time": False, "auto": True}, "y": {"distr": 3 if log else 1}}
        with self.tab:
            gui[key] = self.app.server.gui.add_uplot(data, series, title=title, scales=scales, aspect=1.6)

    def on_timeline(self, tl, live: bool = False) -> None:
        if live and time.monotonic() - self._last < LIVE_REFRESH_S:
            return
        self._last = time.monotonic()
        x, _ = tl.series(REFINE, "total")
        if len(x) >= 2:
            terms = [t for t in ("total", "reprojection", "photometric") if t in tl.steps[-1].event.losses
                     or any(s.stage == REFINE and t in s.event.losses for s in tl.steps)]
            ys = [np.where(y > 0, y, np.nan) for y in (tl.series(REFINE, t)[1] for t in terms)]  # log axis: no 0
            self._uplot("loss", "refine loss (log)", (x, *ys), terms, log=True)
            err = tl.pose_errors(REFINE)
            if err is not None:
                xe, t, r = err
                self._uplot("pose_error", "query error: cm, deg", (xe, 100 * t, r), ["t_err cm", "r_err deg"],
                            log=False)
        inv = sorted({s.nerfel for s in tl.steps if s.stage == INVERSION and s.nerfel is not None})
        series = [(xi, yi) for xi, yi in (tl.series(INVERSION, "total", i) for i in inv) if len(xi) >= 2]
        if series:
            n = min(len(xi) for xi, _ in series)  # the Nerfels' inversions share their iterations
            self._uplot("inversion_loss", "inversion loss per Nerfel (log)",
                        (series[0][0][:n], *[np.where(yi[:n] > 0, yi[:n], np.nan) for _, yi in series]),
                        [f"Nerfel {i}" for i in inv[:len(series)]], log=True)
        for key in ("loss", "pose_error", "inversion_loss"):
            if key in self.app.gui and len(tl) == 0:
                self.app.gui[key].visible = False


__all__ = ["PlotsPanel"]
