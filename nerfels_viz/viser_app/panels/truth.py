"""Is the shown pair's ground truth consistent with its matches?  One line under the pair
list ("Pick a pair"), as ``nerfels truth`` judges it (``nerfels.eval.truth``):

    truth consistent with the matches (chi2 3.1 on 5 dof)
    truth disputed by the matches (chi2 184, 0.43° from their optimum)

read from ``nerfels view --truth FILE`` (a ``truth.json`` of ``nerfels truth``) when the
file holds the pair, else computed on demand in the panel's thread (``loop``) from the
pair's matches with the GUI's feature preset and the PnP stage's share of its options,
through the app's ``PnPMemo`` (so a Run after it reuses the matches), and kept per pair
and settings: showing a pair again costs nothing.  The page keeps answering meanwhile ("checking the truth ...").

GUI names (``app.gui``): ``truth`` (markdown).  ``TruthPanel.computed``: the checks run
so far (tests); ``TruthPanel.wait_shown(ref, query, timeout)``: whether that pair's line
was shown within ``timeout`` s (a bound, not an expected time).
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

from nerfels_viz.viser_app.panels.base import Panel

NONE_SHOWN = "**truth:** pick a pair to check its ground truth against its matches"
CHECKING = "**truth:** checking the ground truth against the matches ..."


def read_truth_file(path: str | Path) -> dict[tuple[str, str], dict]:
    """A ``truth.json``'s per-pair records by ``(ref, query)``; ConfigError naming the file
    and what is wrong (not JSON, no ``pairs`` list, a record without ``ref`` / ``query`` /
    ``epipolar``)."""
    from nerfels.errors import ConfigError

    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"--truth {path}: file not found (a truth.json of nerfels truth)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"--truth {path}: not a truth.json ({exc})") from None
    pairs = doc.get("pairs") if isinstance(doc, dict) else None
    if not isinstance(pairs, list):
        raise ConfigError(f"--truth {path}: no 'pairs' list (a truth.json of nerfels truth)")
    out = {}
    for k, rec in enumerate(pairs):
        if not (isinstance(rec, dict) and isinstance(rec.get("epipolar"), dict) and "ref" in rec and "query" in rec
                and "verdict" in rec["epipolar"]):
            raise ConfigError(f"--truth {path}: pairs[{k}] lacks ref, query or epipolar.verdict")
        out[(str(rec["ref"]), str(rec["query"]))] = rec
    return out


class TruthPanel(Panel):
    """The truth line under the pair list (module docstring)."""

    def __init__(self, app):
        super().__init__(app)
        self.file = dict(getattr(app, "truth_records", None) or {})
        self.file_name = getattr(app, "truth_file", None)
        self.computed = 0
        self._cache: dict[tuple, str] = {}
        self._wanted: tuple | None = None
        self._shown_events: dict[tuple[str, str], threading.Event] = {}
        self._cv = threading.Condition()
        app.gui["truth"] = app.server.gui.add_markdown(NONE_SHOWN)

    def _event(self, ref: str, query: str) -> threading.Event:
        with self._cv:
            return self._shown_events.setdefault((ref, query), threading.Event())

    def wait_shown(self, ref: str, query: str, timeout: float = 60.0) -> bool:
        """Whether the pair's truth line was shown within ``timeout`` seconds."""
        return self._event(ref, query).wait(timeout)

    def _show(self, ref: str, query: str, text: str) -> None:
        self.app.gui["truth"].content = text
        self._event(ref, query).set()

    def on_timeline(self, tl, live: bool = False) -> None:
        pair = self.app.pair
        if pair is None:
            self.app.gui["truth"].content = NONE_SHOWN
            return
        from nerfels.eval.truth import verdict_text

        ref, query = pair.ref.name, pair.query.name
        rec = self.file.get((ref, query))
        if rec is not None:
            self._show(ref, query, f"**truth** (from {Path(self.file_name).name}): {verdict_text(rec)}")
            return
        key = self._key(ref, query)
        text = self._cache.get(key)
        if text is not None:
            self._show(ref, query, text)
            return
        with self._cv:
            if self._wanted == key:
                return
            self._wanted = key
            self._cv.notify_all()
        self.app.gui["truth"].content = CHECKING

    def _features(self) -> str:
        h = self.app.gui.get("features")
        return str(h.value) if h is not None else self.app.defaults.context.features

    def _noise(self, features: str) -> float:
        """The keypoint noise a Run would match with (the controls' field; the ``gt`` preset
        only: the detectors take none); the app's default where the field does not parse."""
        if features != "gt":
            return 0.0
        from nerfels_viz.viser_app.inputs import check_keypoint_noise

        h = self.app.gui.get("noise")
        try:
            return float(check_keypoint_noise(h.value)) if h is not None else self.app.defaults.context.keypoint_noise_px
        except Exception:  # a value being typed: its Run would refuse it
            return float(self.app.defaults.context.keypoint_noise_px)

    def _key(self, ref: str, query: str) -> tuple:
        """What a check depends on: the pair, the preset, its keypoint noise and the PnP
        stage's options."""
        features = self._features()
        return (ref, query, features, self._noise(features),
                tuple(sorted((str(k), str(v)) for k, v in self._options().items())))

    def _options(self) -> dict:
        """The PnP stage's share of the GUI's options (features_*, PnP's, lift_*), as a Run
        would match with them; the defaults' where the fields do not parse now."""
        from nerfels.methods.pnp import pnp_options

        try:
            options = self.app.gui_options()
        except Exception:  # a field being typed: its Run would refuse it; the defaults match alike
            options = dict(self.app.defaults.context.options)
        return pnp_options(options)

    def _check(self, ref: str, query: str, features: str, noise: float, options: tuple) -> str:
        from nerfels.eval.truth import check_pairs, verdict_text

        ctx = self.app.defaults.context
        try:
            rec = next(iter(check_pairs(self.app.seq, [(ref, query)], features=features, seed=ctx.seed,
                                        options=dict(options), keypoint_noise_px=noise,
                                        pnp_memo=self.app.memo)))
        except Exception as exc:  # shown, never a dead thread
            return f"**truth:** could not check ({type(exc).__name__}: {exc})"
        self.computed += 1
        d = rec.to_dict()
        if d["n_matches"] == 0:
            return f"**truth:** unknown: no feature matches ({features})"
        return f"**truth** ({features} matches): {verdict_text(d)}"

    def loop(self, closed: threading.Event) -> None:
        """Check the latest wanted pair, one at a time, until the app closes."""
        while not closed.is_set():
            with self._cv:
                if self._wanted is None:
                    self._cv.wait(0.25)
                    continue
                key = self._wanted
            text = self._check(*key)
            with self._cv:
                self._cache[key] = text
                if self._wanted == key:
                    self._wanted = None
            pair = self.app.pair
            if pair is not None and self._key(pair.ref.name, pair.query.name) == key:
                self._show(key[0], key[1], text)

    def stop_work(self) -> None:
        with self._cv:
            self._cv.notify_all()


__all__ = ["TruthPanel", "read_truth_file", "CHECKING", "NONE_SHOWN"]
