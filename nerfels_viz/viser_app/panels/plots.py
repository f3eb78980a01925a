"""Tab "Plots": the refinement's loss terms and pose error, the inversions' losses (uPlot).

The refinement is the run's ``Timeline.pose_stage()``: ``refine``, or the pose stage of a
method without one (``dense``, ``direct``, ``inerf``).

GUI names (``app.gui``): ``loss`` (refine loss terms, log axis), ``pose_error`` (cm and
degrees against the ground truth), ``inversion_loss`` (one series per Nerfel, log axis).
Each marks the selected step (``markers``: a vertical line at its iteration).
"""

from __future__ import annotations

import time

import viser

from nerfels_viz.viser_app.panels.base import Panel
from nerfels_viz.viser_app.panels.markers import MarkedPlot, stage_marker
from nerfels_viz.viser_app.state import INVERSION, REFINE

PALETTE = ["#e4572e", "#17bebb", "#ffc914", "#76b041", "#2e86ab", "#a23b72", "#f18f01", "#6c757d"]
LIVE_REFRESH_S = 1.0  # at most one redraw a second while a solve adds steps


class PlotsPanel(Panel):
    """The "Plots" tab (module docstring)."""

    def __init__(self, app):
        super().__init__(app)
        self.tab = app.dock.add_tab("Plots", viser.Icon.CHART_LINE)
        self._last = 0.0
        self.plots = {key: MarkedPlot(app, self.tab, key, title, log) for key, title, log in (
            ("loss", "refine loss (log)", True), ("pose_error", "query error: cm, deg", False),
            ("inversion_loss", "inversion loss per Nerfel (log)", True))}
        self._stage = {"loss": REFINE, "pose_error": REFINE, "inversion_loss": INVERSION}

    def _uplot(self, key: str, data: tuple, labels: list[str]) -> None:
        """Show curves ``data = (x, *ys)`` in chart ``key``, one per label."""
        self.plots[key].set(data[0], data[1:], labels, [PALETTE[j % len(PALETTE)] for j in range(len(labels))])

    def on_timeline(self, tl, live: bool = False) -> None:
        if live and time.monotonic() - self._last < LIVE_REFRESH_S:
            return
        self._last = time.monotonic()
        pose = tl.pose_stage()  # refine, or the stage of a method without one (dense, direct, inerf)
        self._stage["loss"] = self._stage["pose_error"] = pose
        x, _ = tl.series(pose, "total")
        if len(x) >= 2:
            terms = [t for t in ("total", "reprojection", "photometric") if t in tl.steps[-1].event.losses
                     or any(s.stage == pose and t in s.event.losses for s in tl.steps)]
            self._uplot("loss", (x, *[tl.series(pose, t)[1] for t in terms]), terms)
            err = tl.pose_errors(pose)
            if err is not None:
                xe, t, r = err
                self._uplot("pose_error", (xe, 100 * t, r), ["t_err cm", "r_err deg"])
        inv = sorted({s.nerfel for s in tl.steps if s.stage == INVERSION and s.nerfel is not None})
        series = [(xi, yi) for xi, yi in (tl.series(INVERSION, "total", i) for i in inv) if len(xi) >= 2]
        if series:
            n = min(len(xi) for xi, _ in series)  # the Nerfels' inversions share their iterations
            self._uplot("inversion_loss", (series[0][0][:n], *[yi[:n] for _, yi in series]),
                        [f"Nerfel {i}" for i in inv[:len(series)]])
        if len(tl) == 0:
            for plot in self.plots.values():
                plot.hide()

    def on_step(self, tl, k: int) -> None:
        for key, plot in self.plots.items():
            plot.mark(stage_marker(tl, k, self._stage[key]))


__all__ = ["PlotsPanel"]
