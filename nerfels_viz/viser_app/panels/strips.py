"""Tab "Nerfels": per Nerfel (or patch) a strip observed | rendered | planar | residual.

GUI names (``app.gui``): ``strip_legend``, ``strip/<i>`` (one image per Nerfel or
patch).  The planar column, for the ``nerfels`` method's refinement only, is
``nerfels.render.crops.planar_warp`` at the step's pose; residuals on the fixed colour range of
``rerun_sink.residual_colours``.
"""

from __future__ import annotations

import numpy as np
import viser

from nerfels.render.crops import planar_warp
from nerfels_viz.rerun_sink import residual_colours, to_uint8
from nerfels_viz.viser_app.panels.base import Panel
from nerfels_viz.viser_app.state import REFINE, PatchView

RESIDUAL_RANGE = 0.25  # colours in [0, 1]: the same as RerunSink's default
STRIP_HEIGHT = 64  # pixels of each strip panel in the GUI


def _panel(img: np.ndarray, height: int = STRIP_HEIGHT) -> np.ndarray:
    """``[h, w, 3]`` uint8 enlarged by an integer factor (nearest) to about ``height`` rows."""
    f = max(1, height // max(1, img.shape[0]))
    return np.repeat(np.repeat(img, f, 0), f, 1)


def strip_image(view: PatchView, planar: np.ndarray | None = None,  # [h, w, 3] in [0, 1]
                planar_mask: np.ndarray | None = None) -> np.ndarray:
    """``[H, W, 3]`` uint8: observed | rendered | (planar |) residual, 2 px apart."""
    panels = [to_uint8(view.observed), to_uint8(view.rendered)]
    if planar is not None:
        p = to_uint8(planar)
        if planar_mask is not None:
            p[~planar_mask] = 96
        panels.append(p)
    panels.append(residual_colours(view.residual, view.mask, RESIDUAL_RANGE))
    panels = [_panel(p) for p in panels]
    gap = np.full((panels[0].shape[0], 2, 3), 255, np.uint8)
    out = [panels[0]]
    for p in panels[1:]:
        out += [gap, p]
    return np.concatenate(out, 1)


class StripsPanel(Panel):
    """The "Nerfels" tab (module docstring)."""

    def __init__(self, app):
        super().__init__(app)
        self.tab = app.dock.add_tab("Nerfels", viser.Icon.PHOTO)
        with self.tab:
            app.gui["strip_legend"] = app.server.gui.add_markdown(
                "per Nerfel / patch: observed | rendered | planar | residual "
                f"(residual: blue -{RESIDUAL_RANGE} .. red +{RESIDUAL_RANGE})", order=0)

    def _strips(self):
        return {k: h for k, h in self.app.gui.items() if k.startswith("strip/")}

    def on_timeline(self, tl, live: bool = False) -> None:
        if len(tl) == 0:
            for h in self._strips().values():
                h.visible = False

    def on_step(self, tl, k: int) -> None:
        gui, pair = self.app.gui, self.app.pair
        views = tl.patches_at(k)
        T = tl.pose_at(k)
        nerfel_poses = {i: Tf for i, (_, Tf) in tl.nerfel_final.items()}
        with self.tab:
            for name, view in sorted(views.items()):
                planar = mask = None
                if view.stage == REFINE and name in nerfel_poses and T is not None:
                    # the planar-patch prediction through the Nerfel's centre at this pose
                    z = float(nerfel_poses[name][2, 3])
                    if z > 0:
                        planar, mask = planar_warp(pair.ref.rgb, pair.ref.K, pair.query.K, T, z, view.uv)
                img = strip_image(view, planar, mask)
                what = "observed | rendered | planar | residual" if planar is not None else \
                    "observed | rendered | residual"
                label = f"{'Nerfel' if nerfel_poses else 'patch'} {name} ({view.stage}): {what}"
                key = f"strip/{name}"
                h = gui.get(key)
                if h is None:
                    gui[key] = self.app.server.gui.add_image(img, label=label, format="png", order=float(name) + 10)
                else:
                    h.image, h.label, h.visible = img, label, True
        for key, h in self._strips().items():
            if int(key.split("/")[1]) not in views:
                h.visible = False


__all__ = ["StripsPanel", "strip_image", "RESIDUAL_RANGE"]
