"""Tab "Codes": the model's code t-SNE (``MODEL.tsne.npy``, written by ``nerfels
train``) with the recovered Nerfels' nearest training codes marked.

GUI names (``app.gui``): ``tsne_note``, ``tsne`` (the plot, once there is a t-SNE).
"""

from __future__ import annotations

import numpy as np
import viser

from nerfels_viz.viser_app.panels.base import Panel


def tsne_image(xy: np.ndarray,  # [N, 2] t-SNE of the training codes
               nearest: dict[int, int]) -> np.ndarray:
    """``[H, W, 3]`` uint8 plot of the codes' t-SNE, recovered Nerfels' nearest codes marked."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # no global backend switch
    from matplotlib.figure import Figure

    fig = Figure(figsize=(3.2, 3.0), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.02, 0.96, 0.9))
    ax.scatter(xy[:, 0], xy[:, 1], s=4, c="#999999")
    for i, c in sorted(nearest.items()):
        ax.scatter([xy[c, 0]], [xy[c, 1]], s=40, c="#ffc800", edgecolors="k", linewidths=0.8)
        ax.annotate(str(i), xy[c], textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_title("codes (t-SNE); marked: Nerfels' nearest", fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


class CodesPanel(Panel):
    """The "Codes" tab (module docstring); redrawn when a timeline is shown or a solve ends."""

    def __init__(self, app):
        super().__init__(app)
        self.tab = app.dock.add_tab("Codes", viser.Icon.CHART_DOTS)
        with self.tab:
            app.gui["tsne_note"] = app.server.gui.add_markdown(
                "no t-SNE (needs MODEL.tsne.npy beside --model)" if app.tsne is None else "")

    def on_timeline(self, tl, live: bool = False) -> None:
        xy = self.app.tsne
        if xy is None or live:  # the nearest codes are known once the inversions have ended
            return
        img = tsne_image(xy, {i: c for i, c in tl.nearest_code.items() if 0 <= c < len(xy)})
        h = self.app.gui.get("tsne")
        if h is None:
            with self.tab:
                self.app.gui["tsne"] = self.app.server.gui.add_image(img, label="code t-SNE", format="png")
        else:
            h.image = img


__all__ = ["CodesPanel", "tsne_image"]
