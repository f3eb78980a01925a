"""Tab "Images": the pair's images with the evidence of the pose (``nerfels_viz.evidence``).

The reference (top) over the query (bottom) with the PnP stage's keypoints, tentative
matches, inliers (green) and outliers (red; no depth: grey-blue), the selection grid,
the chosen Nerfels (yellow rings) and, at the selected step, each inlier's residual
line from its observed query keypoint to where its lifted point projects at the step's
pose (white end; lengthened by the "residual length x" factor).  Needs the run's
``PnPMatches`` (the app's runs ask for them; a history recorded without ``"matches"``
has none and says so).  Under the image: the per-Nerfel scores and the selection's
warnings (``nerfels_viz.scores``).

"Drop and re-run" runs the pair again with the chosen Nerfel's keypoint left out of
the selection (the refining methods' ``drop_matches`` option, added to the run's
options; the next best keypoint of its grid cell, if any, takes its place), on the same
matches and PnP (the app's ``PnPMemo``).

GUI names (``app.gui``): ``evidence_note``, ``evidence`` (the image), ``layer/<name>``
(one checkbox per ``evidence.Layers`` field), ``residual_gain``, ``scores`` (markdown),
``drop_nerfel`` (the Nerfels of the shown run), ``drop_rerun`` (the button).
"""

from __future__ import annotations

import numpy as np
import viser

from nerfels.errors import ConfigError
from nerfels_viz.evidence import LEGEND, Layers, evidence_image, inlier_residuals
from nerfels_viz.scores import scores_markdown, timeline_scores
from nerfels_viz.viser_app.panels.base import Panel


def parse_options(text: str) -> dict[str, str]:
    from nerfels_viz.viser_app.inputs import parse_options as parse

    return parse(text)

NONE = "(none)"
WIDTH = 340  # pixels: the left dock is 360 wide
NO_MATCHES = "this history carries no matches (recorded without `matches`): run the pair to see them"


class EvidencePanel(Panel):
    """The "Images" tab (module docstring)."""

    def __init__(self, app):
        super().__init__(app)
        gui, g = app.server.gui, app.gui
        self.tab = app.dock.add_tab("Images", viser.Icon.PHOTO_SEARCH)
        self._k: int | None = None
        with self.tab:
            g["evidence_note"] = gui.add_markdown(LEGEND)
            with gui.add_folder("Layers", expand_by_default=False):
                for name in Layers.names():
                    g[f"layer/{name}"] = cb = gui.add_checkbox(name.replace("_", " "),
                                                               initial_value=getattr(Layers(), name))
                    cb.on_update(lambda e: app.guarded(self.redraw, e))
                g["residual_gain"] = gui.add_number("residual length x", initial_value=5.0, min=1.0, max=50.0,
                                                    step=1.0, hint="residual lines drawn this many times longer")
                g["residual_gain"].on_update(lambda e: app.guarded(self.redraw, e))
            g["evidence"] = gui.add_image(np.full((8, WIDTH, 3), 255, np.uint8), label="reference | query",
                                          format="jpeg", jpeg_quality=90, visible=False)
            g["scores"] = gui.add_markdown("")
            g["drop_nerfel"] = gui.add_dropdown("Drop Nerfel", (NONE,), initial_value=NONE,
                                                hint="leave this Nerfel's keypoint out of the selection")
            g["drop_rerun"] = gui.add_button("Drop and re-run", disabled=True)
        g["drop_rerun"].on_click(lambda e: app.guarded(self.drop_and_rerun, e))

    def chosen(self, tl) -> dict[int, int]:
        """``{Nerfel / patch index: match index}`` of the shown run's kept selection."""
        sel = tl.selection
        if sel is None:
            return {}
        idx = np.asarray(sel.selected, np.int64)
        names = tl.inverted if tl.inverted else list(range(len(idx)))
        return {int(i): int(idx[i]) for i in names if i < len(idx)}

    def drop_and_rerun(self):
        """Run the pair again without the chosen Nerfel's keypoint (module docstring)."""
        app, g = self.app, self.app.gui
        choice = g["drop_nerfel"].value
        chosen = self.chosen(app.timeline)
        if choice == NONE or not chosen:
            raise ConfigError("pick a Nerfel to drop (the shown run has a selection)")
        i = int(choice.split()[1])
        if i not in chosen:
            raise ConfigError(f"Nerfel {i} is not in the shown run's selection")
        options = app.gui_options()
        from nerfels.methods.options import config_options, parse_option
        from nerfels.solve.selection import SelectionConfig

        drop = config_options(SelectionConfig)["drop_matches"]
        dropped = set(parse_option(drop, options.get("drop_matches", ""), "viewer"))
        dropped.add(chosen[i])
        options["drop_matches"] = " ".join(str(k) for k in sorted(dropped))
        items = parse_options(g["options"].value)  # kept in the Options text: later runs drop it too
        items["drop_matches"] = options["drop_matches"]
        g["options"].value = ", ".join(f"{k}={v}" for k, v in items.items())
        init = app.gizmo_pose() if g["from_gizmo"].value else None
        return app.run(options=options, T_query_ref_init=init)

    def layers(self) -> Layers:
        g = self.app.gui
        return Layers(**{name: bool(g[f"layer/{name}"].value) for name in Layers.names()})

    def image(self, tl, k: int | None) -> np.ndarray | None:
        """The evidence image of timeline ``tl`` at global step ``k`` (None: PnP's pose)."""
        m, pair = tl.matches, self.app.pair
        if m is None or pair is None:
            return None
        T = tl.pose_at(k) if k is not None and 0 <= k < len(tl) else None
        if T is None or not np.isfinite(T).all():
            T = m.T_query_ref
        idx, proj, _ = inlier_residuals(m.xy_query, m.points_ref, m.inliers, m.K_query, T)
        sel = tl.selection
        selected = None
        if sel is not None:
            selected = np.asarray(sel.selected, np.int64)
            if tl.inverted:  # the Nerfels kept
                selected = selected[[i for i in tl.inverted if i < len(selected)]]
        return evidence_image(pair.ref.rgb, pair.query.rgb, m.xy_ref, m.xy_query, m.inliers, m.valid,
                              kp_ref=m.kp_ref, kp_query=m.kp_query, selected=selected,
                              centres=None if sel is None else sel.centres_ref,
                              grid=None if sel is None else tuple(sel.grid), residuals=(idx, proj),
                              layers=self.layers(), width=WIDTH,
                              residual_gain=float(self.app.gui["residual_gain"].value))

    def redraw(self) -> None:
        with self.app._lock:
            self._show(self.app.timeline, self._k)

    def _show(self, tl, k: int | None) -> None:
        g = self.app.gui
        img = self.image(tl, k)
        if img is None:
            g["evidence"].visible = False
            g["evidence_note"].content = NO_MATCHES if len(tl) else LEGEND
            return
        g["evidence_note"].content = LEGEND
        g["evidence"].image = img
        step = "PnP's pose" if k is None or tl.pose_at(k) is None else f"step {k}/{len(tl) - 1}"
        m = tl.matches
        g["evidence"].label = (f"reference | query: {m.result.get('n_matches')} matches, "
                               f"{int(np.count_nonzero(m.inliers))} inliers; residuals at {step}")
        g["evidence"].visible = True

    def on_timeline(self, tl, live: bool = False) -> None:
        if len(tl) == 0:
            self._k = None
            self._show(tl, None)
        if not live:
            scores, warnings = timeline_scores(tl)
            self.app.gui["scores"].content = scores_markdown(scores, warnings) if (scores or warnings) else ""
            g = self.app.gui
            bad = {s.nerfel for s in scores if s.bad}
            names = [f"Nerfel {i}" + (" (flagged)" if i in bad else "") for i in sorted(self.chosen(tl))]
            g["drop_nerfel"].options = tuple([NONE] + names)
            g["drop_nerfel"].value = next((n for n in names if "flagged" in n), NONE)
            g["drop_rerun"].disabled = not names

    def on_step(self, tl, k: int) -> None:
        self._k = k
        self._show(tl, k)


__all__ = ["EvidencePanel"]
