"""The viewer's truth line (``panels.truth``) on a synthetic room: a pair a ``--truth``
file holds shows that file's verdict in ``nerfels truth``'s words at once; a pair it lacks
is checked on demand from its matches (the exact room: consistent, with the chi2 the
library computes for the same matches), once per pair, preset and keypoint noise (the
controls' field: showing it again recomputes nothing; another preset or noise checks again); a bad file is refused before anything is served.  No sleeps: the
panel's ``wait_shown`` event is awaited, with a bound."""

from __future__ import annotations

import json

import pytest

from nerfels.errors import ConfigError
from nerfels_viz.viser_app import ViewerApp
from nerfels_viz.viser_app.panels.truth import TruthPanel

SHOWN_S = 120.0  # a bound on one on-demand check (matching and two fits: ~0.3 CPU s), not an expected time


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("viser-truth") / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=48, width=160, height=120), progress=False)
    return root


def _record(ref, query, verdict, chi2, r_deg):
    e = {"verdict": verdict, "reason": None, "n": 120, "median_px_truth": 0.5, "median_px_optimum": 0.23,
         "scale_px": 0.3, "chi2": chi2, "dof": 5, "p": 0.01, "lr": chi2, "chi2_scale": 1.0, "r_deg": r_deg, "sigma_r_deg": 0.1,
         "t_dir_deg": 1.0, "t_cm": None}
    return {"ref": ref, "query": query, "verdict": verdict, "n_matches": 150, "n_inliers": 120, "epipolar": e,
            "reprojection": None}


@pytest.fixture(scope="module")
def truth_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("viser-truth-file") / "truth.json"
    path.write_text(json.dumps({"pairs": [_record("frame-000000", "frame-000003", "disputed", 184.0, 0.432),
                                          _record("frame-000003", "frame-000006", "consistent", 3.14, 0.1)]}))
    return path


def _panel(app) -> TruthPanel:
    return next(p for p in app.panels if isinstance(p, TruthPanel))


def test_the_file_s_verdict_is_shown_for_its_pairs(seq_path, truth_file):
    with ViewerApp(seq_path, method="pnp", features="gt", keypoint_noise_px=0.5, port=0, truth=truth_file,
                   ref="frame-000000", query="frame-000003") as app:
        panel = _panel(app)
        assert panel.wait_shown("frame-000000", "frame-000003", SHOWN_S)
        assert app.gui["truth"].content == ("**truth** (from truth.json): truth disputed by the matches (chi2 184, "
                                            "0.43° from their optimum)")
        app.set_pair("frame-000003", "frame-000006")
        assert app.gui["truth"].content == ("**truth** (from truth.json): truth consistent with the matches (chi2 "
                                            "3.1 on 5 dof)")
        assert panel.computed == 0  # nothing recomputed for a pair the file holds


def test_a_pair_the_file_lacks_is_checked_on_demand_once(seq_path, truth_file):
    from nerfels.data.readers import open_sequence
    from nerfels.eval.truth import check_pairs, verdict_text

    ref, query = "frame-000009", "frame-000012"
    with ViewerApp(seq_path, method="pnp", features="gt", keypoint_noise_px=0.5, port=0, truth=truth_file) as app:
        panel = _panel(app)
        app.set_pair(ref, query)
        assert panel.wait_shown(ref, query, SHOWN_S)
        text = app.gui["truth"].content
        # the library's verdict on the same matches (the gt preset, the same seed and noise)
        rec = next(iter(check_pairs(open_sequence(seq_path), [(ref, query)], features="gt",
                                    keypoint_noise_px=0.5))).to_dict()
        assert text == f"**truth** (gt matches): {verdict_text(rec)}"
        assert text.startswith("**truth** (gt matches): truth consistent with the matches (chi2 ")
        assert panel.computed == 1
        app.set_pair("frame-000000", "frame-000003")  # from the file
        app.set_pair(ref, query)  # back: from the panel's cache, at once
        assert app.gui["truth"].content == text and panel.computed == 1
        # another preset is another check (its own matches), cached beside the first
        app.gui["features"].value = "sift"
        panel._event(ref, query).clear()
        app.set_pair("frame-000000", "frame-000003")
        app.set_pair(ref, query)
        assert panel.wait_shown(ref, query, SHOWN_S)
        assert app.gui["truth"].content.startswith("**truth** (sift matches): truth ")
        assert panel.computed == 2


def test_the_keypoint_noise_field_is_the_check_s_noise(seq_path, truth_file):
    from nerfels.data.readers import open_sequence
    from nerfels.eval.truth import check_pairs, verdict_text

    ref, query = "frame-000009", "frame-000012"
    with ViewerApp(seq_path, method="pnp", features="gt", keypoint_noise_px=0.5, port=0, truth=truth_file) as app:
        panel = _panel(app)
        app.gui["noise"].value = 2.0  # what a Run would match with now
        app.set_pair(ref, query)
        assert panel.wait_shown(ref, query, SHOWN_S)
        rec = next(iter(check_pairs(open_sequence(seq_path), [(ref, query)], features="gt",
                                    keypoint_noise_px=2.0))).to_dict()
        assert app.gui["truth"].content == f"**truth** (gt matches): {verdict_text(rec)}"
        at_half = next(iter(check_pairs(open_sequence(seq_path), [(ref, query)], features="gt",
                                        keypoint_noise_px=0.5))).to_dict()
        assert verdict_text(at_half) != verdict_text(rec)  # the noise changes the matches, so the figures
        assert panel.computed == 1


def test_a_bad_truth_file_is_refused_before_serving(seq_path, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"summary": {}}')
    with pytest.raises(ConfigError, match=r"bad.json: no 'pairs' list"):
        ViewerApp(seq_path, method="pnp", port=0, truth=bad)
    with pytest.raises(ConfigError, match="file not found"):
        ViewerApp(seq_path, method="pnp", port=0, truth=tmp_path / "missing.json")
