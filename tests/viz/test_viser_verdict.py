"""The viewer's verdict (top of the right panel), its Images tab and its error plots on
real runs of a tiny synthetic sequence: a planar run with noisy ``gt`` matches is judged
against PnP in words that match the recorded errors, the evidence image is drawn from
the run's own matches, the error plots carry one unit each with PnP's error as a flat
line, and a failed PnP says why."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.solve.events import PnPMatches, Selection
from nerfels_viz.viser_app import ViewerApp
from nerfels_viz.viser_app.panels.markers import curve_data
from tests.viz.helpers import wait_shown

W, H = 96, 72


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory) -> Path:
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("verdict") / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=3, width=W, height=H), progress=False)
    return root


@pytest.fixture(scope="module")
def app(seq_path):
    a = ViewerApp(seq_path, ref="0", query="1", method="planar", features="gt", options={"iters": 8},
                  keypoint_noise_px=1.0, port=0)
    yield a
    a.close()


def _settle(app, timeout=60.0):
    assert app.worker.join(timeout) and app.worker.error is None
    assert wait_shown(app)  # the poll thread shows the end


def test_the_verdict_and_the_evidence_of_a_run(app):
    assert app.gui["verdict"].content.startswith("**verdict:** press **Run**")
    app.run()
    _settle(app)
    r = app.worker.result
    assert r.status == "ok"
    e0 = pose_errors_np(r.T_query_ref_init, app.T_gt)
    e1 = pose_errors_np(r.T_query_ref, app.T_gt)
    text = app.gui["verdict"].content
    words = "better than PnP" if (e1[0] <= e0[0] and e1[1] <= e0[1]) else \
        "worse than PnP" if (e1[0] >= e0[0] and e1[1] >= e0[1]) else "than PnP"
    assert words in text
    assert f"{100 * e0[0]:.2f} cm, {e0[1]:.2f} deg \u2192 {100 * e1[0]:.2f} cm, {e1[1]:.2f} deg" in text
    assert f"{r.n_matches} matches" in text and f"{r.n_inliers} inliers" in text and "median inlier residual" in text
    assert "refine" in text and " s" in text  # stage times
    # the panel is the first element of the right panel (above the pair's folders)
    orders = {k: h.order for k, h in app.gui.items() if hasattr(h, "order") and k in ("verdict", "pair", "ref")}
    assert orders["verdict"] < orders["pair"] < orders["ref"]
    # the run's matches, in the timeline and drawn
    tl = app.timeline
    assert isinstance(tl.matches, PnPMatches) and isinstance(tl.selection, Selection)
    assert tl.matches.result["n_inliers"] == r.n_inliers
    img = app.gui["evidence"].image
    assert app.gui["evidence"].visible and img.shape[1] == 340 and img.shape[0] > 2 * 340 * H / W
    inlier = np.array([40, 220, 60])
    assert (np.abs(img.astype(int) - inlier).sum(-1) < 30).sum() >= r.n_inliers  # green marks, at least one each
    # one unit per error plot, PnP's error a flat line at the start's error (the start is PnP's)
    t_curve = curve_data(app.gui["pose_error"].data)
    r_curve = curve_data(app.gui["rotation_error"].data)
    assert app.gui["pose_error"].title.endswith("(cm)") and app.gui["rotation_error"].title.endswith("(deg)")
    np.testing.assert_allclose(t_curve[2], 100 * e0[0], rtol=1e-9)
    np.testing.assert_allclose(r_curve[2], e0[1], rtol=1e-9)
    np.testing.assert_allclose(t_curve[1][-1], 100 * e1[0], rtol=1e-6)


def test_a_failed_pnp_says_why(app):
    app.run(options={"iters": 8, "min_inliers": 10000})
    _settle(app)
    assert app.worker.result.status == "failed"
    text = app.gui["verdict"].content
    assert text.startswith("**failed**: PnP: ") and app.worker.result.reason in text
    assert app.gui["evidence"].visible  # the matches of a failed pair are still drawn


def test_drop_a_nerfel_and_rerun(app):
    app.gui["options"].value = "iters=3"
    app.run(options={"iters": 3})
    _settle(app)
    first = app.timeline.selection
    assert first is not None and len(first.selected) >= 2
    names = list(app.gui["drop_nerfel"].options)
    assert names[0] == "(none)" and len(names) == 1 + len(first.selected)
    app.gui["drop_nerfel"].value = names[2]  # patch 1
    dropped = int(first.selected[1])
    app.panels[[type(p).__name__ for p in app.panels].index("EvidencePanel")].drop_and_rerun()
    _settle(app)
    again = app.timeline.selection
    assert dropped not in again.selected and not again.usable[dropped]
    # the same matches (the memo), the other keypoints kept
    assert set(first.selected) - {dropped} <= set(again.selected)
    assert f"drop_matches={dropped}" in app.gui["options"].value
    app.gui["options"].value = ""
