"""The panel contract of the viser app (``nerfels_viz.viser_app.panels``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from nerfels_viz.viser_app.controller import Controller
    from nerfels_viz.viser_app.state import Timeline


class Panel:
    """One part of the app's GUI.

    ``__init__(app)`` adds the panel's elements to ``app.server.gui`` (inside ``app.dock``
    for a tab of the left panel), keeps their handles in ``app.gui`` under documented
    names, and wires their callbacks to the controller ``app`` (through
    ``app.guarded``, so a bad value becomes the status line, not a dead callback).
    """

    loop = None
    """Optional ``loop(closed: threading.Event)``: run in its own thread until ``closed`` is set."""

    def __init__(self, app: "Controller"):
        self.app = app

    def on_timeline(self, tl: "Timeline", live: bool = False) -> None:
        """The shown timeline was replaced or grew (under the app's lock); ``live``: a
        solve is still adding steps (an expensive refresh may wait for the end)."""

    def on_step(self, tl: "Timeline", k: int) -> None:
        """Global step ``k`` of ``tl`` is selected (inside ``server.atomic()``, under the lock)."""

    def stop_work(self) -> None:
        """Stop the panel's own long loop (its solves) within a step of their solver;
        returns at once (the controls' Stop, and the app's close)."""

    def busy(self) -> str | None:
        """Why the controller must not start a solve or change the pair now (the panel's
        own solves are running), else None."""
        return None


__all__ = ["Panel"]
