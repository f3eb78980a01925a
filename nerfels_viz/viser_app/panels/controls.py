"""The controls of a run: pair, method, features, noise, options, gizmo start, Run, status.

GUI names (``app.gui``): ``ref``, ``query`` (the pair list is ``pairs.PairsPanel``'s),
``show_pair``, ``method``, ``features``, ``noise``, ``options`` (``KEY=VALUE, ...``), the refinement option fields of ``options.add_option_fields``
(``solver``, ``weighting``, ``lambda``, ``iters``), ``start`` (``pnp`` / ``gt``), ``from_gizmo``, ``reset_gizmo``,
``run``, ``stop`` (the running solve, basin or compare), ``status``.
"""

from __future__ import annotations

import viser

from nerfels_viz.viser_app.panels.base import Panel
from nerfels_viz.viser_app.panels.options import add_option_fields


class ControlsPanel(Panel):
    """The "Pair" folder (module docstring)."""

    def __init__(self, app):
        super().__init__(app)
        gui, g = app.server.gui, app.gui
        d = app.defaults
        with gui.add_folder("Pair"):
            g["ref"] = gui.add_text("Reference", initial_value="")
            g["query"] = gui.add_text("Query", initial_value="")
            g["show_pair"] = gui.add_button("Show pair")
            g["method"] = gui.add_dropdown("Method", app.methods, initial_value=d.name)
            g["features"] = gui.add_dropdown("Features", app.features, initial_value=d.context.features)
            g["noise"] = gui.add_number("Keypoint noise (px)", initial_value=d.context.keypoint_noise_px, min=0.0,
                                        step=0.5, hint="std of the noise on query keypoints (gt features only)")
            g["options"] = gui.add_text("Options",
                                        initial_value=", ".join(f"{k}={v}" for k, v in d.context.options.items()),
                                        hint="method options KEY=VALUE, comma separated (e.g. iters=100)")
            add_option_fields(gui, g)
            g["start"] = gui.add_dropdown("Start", ("pnp", "gt"), initial_value=d.context.start,
                                          hint="where a refining method starts: PnP's pose or the ground truth")
            g["from_gizmo"] = gui.add_checkbox("Start from gizmo", initial_value=False,
                                               hint="start the refinement at the dragged gizmo pose instead of PnP")
            g["reset_gizmo"] = gui.add_button("Reset gizmo")
            g["run"] = gui.add_button("Run", icon=viser.Icon.PLAYER_PLAY)
            g["stop"] = gui.add_button("Stop", icon=viser.Icon.PLAYER_STOP,
                                       hint="stop the running solve (and a basin or compare) at its next step")
            g["status"] = gui.add_markdown("pick a pair and press **Run**")
        g["show_pair"].on_click(lambda e: app.guarded(lambda: app.set_pair(g["ref"].value, g["query"].value), e))
        g["run"].on_click(lambda e: app.guarded(app._run_clicked, e))
        g["stop"].on_click(lambda e: app.guarded(app.stop_solve, e))
        g["reset_gizmo"].on_click(lambda e: app.guarded(app.reset_gizmo, e))


__all__ = ["ControlsPanel"]
