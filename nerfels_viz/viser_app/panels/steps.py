"""Walking the timeline: the step slider, Play / Pause, speed, follow, the step's label.

GUI names (``app.gui``): ``step`` (the global step index of ``state.Timeline``),
``play``, ``fps``, ``follow`` (a running solve moves the slider to its latest step),
``step_label``.
"""

from __future__ import annotations

import threading

import viser

from nerfels_viz.viser_app.panels.base import Panel


class StepsPanel(Panel):
    """The "Steps" folder (module docstring); ``loop`` plays the timeline."""

    def __init__(self, app):
        super().__init__(app)
        gui, g = app.server.gui, app.gui
        self.playing = False
        with gui.add_folder("Steps"):
            g["step"] = gui.add_slider("Step", min=0, max=0, step=1, initial_value=0)
            g["play"] = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            g["fps"] = gui.add_slider("Steps per second", min=1, max=60, step=1, initial_value=15)
            g["follow"] = gui.add_checkbox("Follow the solve", initial_value=True)
            g["step_label"] = gui.add_markdown("no steps yet")
        g["step"].on_update(lambda e: app.guarded(lambda: app.set_step(int(g["step"].value)), e))

        @g["play"].on_click
        def _(_event) -> None:
            play = not self.playing
            if play and g["step"].value >= len(app.timeline) - 1:
                # play again from the start; before playing, or the loop may see the last
                # step first and stop at once (a click in a browser lost that race)
                g["step"].value = 0
            self._set_playing(play)

    def _set_playing(self, playing: bool) -> None:
        self.playing = playing
        play = self.app.gui["play"]
        play.label = "Pause" if playing else "Play"
        play.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY

    def on_timeline(self, tl, live: bool = False) -> None:
        slider, n = self.app.gui["step"], len(tl)
        if slider.value > max(0, n - 1):
            slider.value = max(0, n - 1)
        slider.max = max(0, n - 1)
        slider.disabled = n == 0
        if n == 0:
            self.app.gui["step_label"].content = "no steps yet"

    def on_step(self, tl, k: int) -> None:
        self.app.gui["step_label"].content = tl.label(k)

    def loop(self, closed: threading.Event) -> None:
        """While playing, one step every 1 / fps seconds; stops at the last step."""
        g = self.app.gui
        while not closed.is_set():
            if closed.wait(1.0 / max(1, int(g["fps"].value))):
                break
            if not self.playing:
                continue
            n, k = len(self.app.timeline), g["step"].value
            if n == 0 or k >= n - 1:
                self._set_playing(False)
                continue
            g["step"].value = k + 1


__all__ = ["StepsPanel"]
