"""The evidence events of the methods built on PnP (``nerfels.solve.events``): the PnP
stage's matches and inliers (``PnPMatches``) and the keypoints a refining method chose
(``Selection``), built only when an observer asked for ``"matches"`` (the arrays are
copied out of what the stage computed anyway; nothing is recomputed).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from nerfels.solve.events import Emitter, PnPMatches, Selection, _frozen_array


def _matching(observers: Sequence[Any]) -> Emitter | None:
    emitter = Emitter(observers)
    return emitter if emitter.wants("matches") else None


def emit_pnp_matches(observers: Sequence[Any], st, query) -> None:
    """Send the ``PnPMatches`` of a PnP stage's output ``st`` (``PnPStages``) on pair
    query frame ``query`` to the observers that want ``"matches"``."""
    emitter = _matching(observers)
    if emitter is None:
        return
    m, lifted = st.matches, st.lifted
    points = np.where(lifted.valid[:, None], np.asarray(lifted.points, np.float64), np.nan)
    T = st.pnp.T_query_ref if st.pnp.ok else np.full((4, 4), np.nan)
    result = {"status": st.pnp.status, "reason": st.pnp.reason, "n_matches": int(len(m)),
              "n_inliers": int(st.pnp.n_inliers), "n_valid_depth": int(np.count_nonzero(lifted.valid)),
              "seconds": {k: float(v) for k, v in st.seconds.items()}}
    emitter.emit(PnPMatches(
        kp_ref=_frozen_array(m.kp_ref.xy, np.float64), kp_query=_frozen_array(m.kp_query.xy, np.float64),
        xy_ref=_frozen_array(m.xy_ref, np.float64), xy_query=_frozen_array(m.xy_query, np.float64),
        valid=_frozen_array(lifted.valid, bool), inliers=_frozen_array(st.inliers, bool),
        points_ref=_frozen_array(points), K_query=_frozen_array(query.K, np.float64),
        T_query_ref=_frozen_array(T, np.float64), result=result))


def emit_selection(observers: Sequence[Any], selected: np.ndarray, usable: np.ndarray, selection,
                   centres: np.ndarray | None = None) -> None:
    """Send the ``Selection`` (``selected`` ``[K]`` indices into the matches, ``usable``
    ``[M]`` bool, ``selection`` a ``SelectionConfig``, ``centres`` ``[C, 2]`` the reference
    pixels of chosen centres that are no match: ``strategy=coverage``) to the observers
    that want ``"matches"``."""
    emitter = _matching(observers)
    if emitter is None:
        return
    emitter.emit(Selection(selected=_frozen_array(selected, np.int64), usable=_frozen_array(usable, bool),
                           grid=tuple(int(g) for g in selection.grid), n_select=int(selection.n_select),
                           centres_ref=None if centres is None else _frozen_array(centres, np.float64)))


__all__ = ["emit_pnp_matches", "emit_selection"]
