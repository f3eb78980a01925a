"""Tab "Plots": the refinement's loss terms and pose error, the inversions' losses (uPlot).

The refinement is the run's ``Timeline.pose_stage()``: ``refine``, or the pose stage of a
method without one (``dense``, ``direct``, ``inerf``).

GUI names (``app.gui``): ``loss`` (refine loss terms, log axis), ``pose_error`` (the
query's translation error against the ground truth, cm), ``rotation_error`` (its rotation
error, degrees), ``inversion_loss`` (one series per Nerfel, log axis).  One unit per
plot; the error plots draw PnP's own error as a flat "PnP" reference line (magenta, the
PnP camera's colour) when the run carries its matches (``PnPMatches``), else the refine
stage's start.  Each marks the selected step (``markers``: a vertical line at its iteration).
"""

from __future__ import annotations

import time

import numpy as np
import viser

from nerfels.geometry.numpy_ops import pose_errors_np

from nerfels_viz.viser_app.panels.base import Panel
from nerfels_viz.viser_app.panels.markers import MarkedPlot, stage_marker
from nerfels_viz.viser_app.state import INVERSION, REFINE

ESTIMATE, PNP = "#ff8c00", "#c83cc8"  # the estimate's and PnP's cameras (scene.COLOURS)
PALETTE = ["#e4572e", "#17bebb", "#ffc914", "#76b041", "#2e86ab", "#a23b72", "#f18f01", "#6c757d"]
LIVE_REFRESH_S = 1.0  # at most one redraw a second while a solve adds steps


def pnp_reference(tl) -> tuple[float, float] | None:
    """(cm, deg): PnP's own error against the ground truth (its ``PnPMatches`` pose, else
    the refine stage's start); None without a ground truth or a finite pose."""
    m = getattr(tl, "matches", None)
    T = m.T_query_ref if m is not None else tl.T_query_ref_init
    if T is None or tl.T_query_ref_gt is None or not np.isfinite(T).all():
        return None
    t, r = pose_errors_np(np.asarray(T, np.float64), tl.T_query_ref_gt)
    return 100.0 * float(t), float(r)


class PlotsPanel(Panel):
    """The "Plots" tab (module docstring)."""

    def __init__(self, app):
        super().__init__(app)
        self.tab = app.dock.add_tab("Plots", viser.Icon.CHART_LINE)
        self._last = 0.0
        # a fixed order: a loaded history and a live run (whose inversions come first) list them alike
        self.plots = {key: MarkedPlot(app, self.tab, key, title, log, order=float(j), unit=unit)
                      for j, (key, title, log, unit) in enumerate((
            ("loss", "refine loss (log)", True, None),
            ("pose_error", "query translation error (cm)", False, "cm"),
            ("rotation_error", "query rotation error (deg)", False, "deg"),
            ("inversion_loss", "inversion loss per Nerfel (log)", True, None)))}
        self._stage = {"loss": REFINE, "pose_error": REFINE, "rotation_error": REFINE, "inversion_loss": INVERSION}

    def _uplot(self, key: str, data: tuple, labels: list[str], colours: list[str] | None = None) -> None:
        """Show curves ``data = (x, *ys)`` in chart ``key``, one per label."""
        colours = colours or [PALETTE[j % len(PALETTE)] for j in range(len(labels))]
        self.plots[key].set(data[0], data[1:], labels, colours)

    def on_timeline(self, tl, live: bool = False) -> None:
        if live and time.monotonic() - self._last < LIVE_REFRESH_S:
            return
        self._last = time.monotonic()
        pose = tl.pose_stage()  # refine, or the stage of a method without one (dense, direct, inerf)
        self._stage["loss"] = self._stage["pose_error"] = self._stage["rotation_error"] = pose
        x, _ = tl.series(pose, "total")
        if len(x) >= 2:
            terms = [t for t in ("total", "reprojection", "photometric") if t in tl.steps[-1].event.losses
                     or any(s.stage == pose and t in s.event.losses for s in tl.steps)]
            self._uplot("loss", (x, *[tl.series(pose, t)[1] for t in terms]), terms)
            err = tl.pose_errors(pose)
            if err is not None:
                xe, t, r = err
                ref = pnp_reference(tl)
                for key, y, unit, j in (("pose_error", 100 * t, "cm", 0), ("rotation_error", r, "deg", 1)):
                    if ref is None:
                        self._uplot(key, (xe, y), [f"estimate ({unit})"], [ESTIMATE])
                    else:
                        self._uplot(key, (xe, y, np.full(len(xe), ref[j])), [f"estimate ({unit})", f"PnP ({unit})"],
                                    [ESTIMATE, PNP])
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


__all__ = ["PlotsPanel", "pnp_reference"]
