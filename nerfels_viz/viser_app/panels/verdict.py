"""The verdict, at the top of the right panel (visible without scrolling).

GUI names (``app.gui``): ``verdict`` (markdown: ``nerfels_viz.verdict.timeline_verdict``
of the shown timeline, with the run's ``PoseResult`` once the solve in this app has
finished: start error -> final error in cm and degrees with the change, "better than
PnP" / "worse than PnP", matches, inliers, the inliers' median residual, stage times, a
failed pair's reason), ``verdict_flags`` (the flagged Nerfels and the selection's
clustering warnings, ``nerfels_viz.scores``; hidden when there are none), ``camera_key``
(the colour of each camera in the 3D view).
"""

from __future__ import annotations

import time

from nerfels_viz.scores import flags_line, timeline_scores
from nerfels_viz.verdict import timeline_verdict
from nerfels_viz.viser_app.panels.base import Panel

LIVE_REFRESH_S = 1.0
CAMERA_KEY = {"reference": "ref", "ground truth": "query_gt", "PnP": "query_init", "estimate": "query_est",
              "gizmo": "drag"}
"""The camera key's entries: label -> ``scene.COLOURS`` key."""

NO_RUN = "**verdict:** press **Run** (or load a history) to judge a pose"


def camera_key_html() -> str:
    """The colour key of the 3D view's cameras (``scene.COLOURS``) as one line of HTML."""
    from nerfels_viz.viser_app.scene import COLOURS

    items = []
    for label, key in CAMERA_KEY.items():
        r, g, b = COLOURS[key]
        items.append(f'<span style="color:rgb({r},{g},{b});font-weight:bold">&#9632; {label}</span>')
    return "cameras: " + " &nbsp;".join(items)


class VerdictPanel(Panel):
    """The verdict lines at the top of the right panel (module docstring)."""

    def __init__(self, app):
        super().__init__(app)
        gui, g = app.server.gui, app.gui
        self._last = 0.0
        g["verdict"] = gui.add_markdown(NO_RUN)
        g["verdict_flags"] = gui.add_markdown("", visible=False)
        g["camera_key"] = gui.add_html(camera_key_html())

    def text(self, tl, live: bool = False) -> tuple[str, str | None]:
        """(the verdict's markdown, the flags line or None) of timeline ``tl``."""
        w = self.app.worker
        result = error = None
        if w is not None and not live and not w.running:
            result = w.result
            error = None if w.error is None else w.error.strip().splitlines()[-1]
        v = timeline_verdict(tl, result=result, error=error, done=not live)
        scores, warnings = timeline_scores(tl)
        return v.markdown, flags_line(scores, warnings)

    def on_timeline(self, tl, live: bool = False) -> None:
        g = self.app.gui
        if len(tl) == 0 and getattr(tl, "matches", None) is None:
            g["verdict"].content = NO_RUN if not live else "**verdict:** solving ..."
            g["verdict_flags"].visible = False
            return
        if live and time.monotonic() - self._last < LIVE_REFRESH_S:
            return
        self._last = time.monotonic()
        text, flags = self.text(tl, live)
        g["verdict"].content = text
        g["verdict_flags"].content = flags or ""
        g["verdict_flags"].visible = flags is not None


__all__ = ["VerdictPanel", "camera_key_html", "CAMERA_KEY"]
