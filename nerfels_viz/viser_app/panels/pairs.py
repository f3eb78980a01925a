"""The pair list and the trajectory to pick a pair from (the "Pick a pair" folder).

The app opens on the sequence's trajectory (``trajectory.Trajectory``: every camera a
small frustum, the point cloud of a few frames).  A click on one camera picks the
reference (drawn blue), a click on another the query: that pair is shown
(``Controller.set_pair``); a second click on the picked camera drops it.

The **Pair** dropdown lists the pairs CSV's rows (``--pairs``) or, without one, the
pairs ``nerfels pairs`` would choose with its defaults (``nerfels.data.pairs.search_pairs``:
every 10th frame, overlap in [0.4, 0.8]), searched in the panel's thread (``loop``)
so the page answers at once; choosing one shows it.  The list follows the shown pair
whichever way it was chosen (dropdown, frame names, a click, a replayed basin start):
a pair the list lacks is added at its head.

GUI names (``app.gui``): ``pair``, ``pairs_status``, ``show_trajectory``.
``PairsPanel.found``: the searched ``PairRecord``s (None before the search ends, or
with a CSV).
"""

from __future__ import annotations

import threading
import time

import numpy as np

from nerfels_viz.viser_app.panels.base import Panel

SEARCHING = "(searching pairs by overlap ...)"
NO_PAIR = "(no pair shown)"


def pair_label(ref: str, query: str, overlap: float | None = None) -> str:
    """``frame-000010 -> frame-000018 (62%)``; without an overlap, the names alone."""
    return f"{ref} -> {query}" + ("" if overlap is None else f" ({100 * overlap:.0f}%)")


class PairsPanel(Panel):
    """The "Pick a pair" folder and the trajectory (module docstring)."""

    def __init__(self, app):
        from nerfels_viz.viser_app.trajectory import Trajectory

        super().__init__(app)
        gui, g = app.server.gui, app.gui
        self.found = None
        self._search = not app.pairs  # no CSV: offer the pairs nerfels pairs would choose
        self._records = list(app.pairs)
        self._labels: dict[str, tuple[str, str]] = {}
        self._shown: tuple[str, str] | None = None
        self._lock = threading.RLock()
        self._syncing = False
        with gui.add_folder("Pick a pair"):
            g["pair"] = gui.add_dropdown("Pair", (NO_PAIR,))
            g["pairs_status"] = gui.add_markdown("click two cameras of the trajectory to make a pair: the "
                                                 "reference, then the query")
            g["show_trajectory"] = gui.add_checkbox("Show trajectory", initial_value=True)
        self.trajectory = Trajectory(app.server, app.seq, on_click=lambda i: app.guarded(lambda: self.click(i)))
        self._relist()
        g["pair"].on_update(lambda e: app.guarded(self._chosen, e))
        g["show_trajectory"].on_update(lambda e: self.trajectory.set_visible(g["show_trajectory"].value))

    # -- the list -------------------------------------------------------------------

    def _relist(self) -> None:
        """Rebuild the dropdown: the shown pair selected (at the head when the records
        lack it; "no pair shown" before one is), then the records."""
        with self._lock:
            labels = {pair_label(p.ref, p.query, p.overlap): (p.ref, p.query) for p in self._records}
            if self._shown is None:
                head = [NO_PAIR]
            elif self._shown in labels.values():
                head = []
            else:
                head = [pair_label(*self._shown)]
                labels = {head[0]: self._shown, **labels}
            tail = [SEARCHING] if self._search and self.found is None else []
            self._labels = labels
            current = NO_PAIR if self._shown is None else next(k for k, v in labels.items() if v == self._shown)
            h = self.app.gui["pair"]
            self._syncing = True  # assigning options / value fires the dropdown's callback at once
            try:
                h.options = tuple(head + [k for k in labels if k not in head] + tail)
                h.value = current
            finally:
                self._syncing = False

    def _chosen(self) -> None:
        """The user chose an entry: show that pair unless it is the one shown."""
        if self._syncing:
            return
        pick = self._labels.get(self.app.gui["pair"].value)
        if pick is not None and pick != self._shown:
            self.app.set_pair(*pick)

    def on_timeline(self, tl, live: bool = False) -> None:
        # set_pair ends by showing an empty timeline: the moment to follow a new pair
        pair = self.app.pair
        shown = None if pair is None else (pair.ref.name, pair.query.name)
        if shown == self._shown:
            return
        self._shown = shown
        T = None if pair is None else pair.ref.T_world_cam
        if T is not None and np.isfinite(T).all():
            self.trajectory.anchor(T)
        # without the reference's pose the trajectory cannot be placed beside the pair
        self.trajectory.set_visible(T is not None and np.isfinite(T).all() and self.app.gui["show_trajectory"].value)
        self.trajectory.pick(None)
        self._relist()

    # -- clicks ---------------------------------------------------------------------

    def click(self, i: int) -> None:
        """Camera ``i`` of the trajectory was clicked: the reference, then the query."""
        names = self.app.seq.names
        picked = self.trajectory.picked
        if picked is None:
            self.trajectory.pick(i)
            self.app.gui["pairs_status"].content = f"reference **{names[i]}**: now click the query camera"
        elif picked == i:
            self.trajectory.pick(None)
            self.app.gui["pairs_status"].content = "reference dropped: click two cameras to make a pair"
        else:
            self.trajectory.pick(None)
            self.app.set_pair(names[picked], names[i])
            self.app.gui["pairs_status"].content = f"shown: **{names[picked]} -> {names[i]}** (clicked)"

    # -- the search -----------------------------------------------------------------

    def loop(self, closed: threading.Event) -> None:
        """Search the pairs once (no CSV), then idle until the app closes."""
        if self._search:
            from nerfels.data.pairs import search_pairs

            t0 = time.perf_counter()
            try:
                result = search_pairs(self.app.seq, progress=False)
            except Exception as exc:  # shown, never a dead thread
                self.app.gui["pairs_status"].content = f"**pair search failed:** {exc}"
            else:
                with self._lock:
                    self.found = list(result.pairs)
                    self._records = self.found
                self._relist()
                self.app.gui["pairs_status"].content = (
                    f"{len(result.pairs)} pairs with overlap in [0.4, 0.8] among {len(result.frames)} frames "
                    f"(`nerfels pairs` defaults, {time.perf_counter() - t0:.1f} s); or click two cameras")
        closed.wait()


__all__ = ["PairsPanel", "pair_label"]
