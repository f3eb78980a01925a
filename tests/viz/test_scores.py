"""``nerfels_viz.scores``: PSNR against its formula, each flag on a constructed Nerfel,
the clustering warnings on constructed selections, and the scores read off a timeline."""

from __future__ import annotations

import numpy as np

from nerfels.solve.events import PatchImages, PnPMatches, Selection, StageEnd, StageStart, StepState
from nerfels_viz.scores import coplanar_count, flags_line, psnr, score_nerfel, selection_warnings, timeline_scores
from nerfels_viz.viser_app.state import Timeline


def test_psnr_is_its_formula():
    obs = np.full((4, 4, 3), 0.5)
    ren = obs + 0.1  # mse 0.01: 20 dB
    assert abs(psnr(ren, obs) - 20.0) < 1e-9
    mask = np.zeros((4, 4), bool)
    mask[0, 0] = True
    ren2 = obs.copy()
    ren2[1:, :] = 0.0  # outside the mask: not counted
    assert psnr(ren2, obs, mask) == float("inf") and psnr(ren, obs, np.zeros((4, 4), bool)) is None


def test_each_flag_on_a_constructed_nerfel():
    good = score_nerfel(0, loss=0.01, coverage=0.8, code_l2=0.3, psnr_db=25.0, brightness=0.4, observed_brightness=0.4,
                        others_losses=[0.01, 0.012, 0.011])
    assert not good.bad and good.flags == ()
    # the demo's Nerfel 1: nearly black, an almost empty mask
    bad = score_nerfel(1, loss=0.2, coverage=0.04, code_l2=1.5, psnr_db=9.0, brightness=0.02,
                       observed_brightness=0.5, others_losses=[0.01, 0.2, 0.012, 0.011])
    text = " | ".join(bad.flags)
    for words in ("almost empty mask (4% of its patch)", "renders nearly black", "renders far from its crop (9.0 dB)",
                  "far from every training code (L2 1.50)", "inversion loss high"):
        assert words in text, words
    # a dark crop rendered dark is no fault
    assert not score_nerfel(2, brightness=0.03, observed_brightness=0.05).bad
    assert flags_line([good, bad], []).startswith("**flagged:** Nerfel 1: almost empty mask")
    assert flags_line([good], []) is None


def test_selection_warnings_on_constructed_selections():
    W, H = 640, 480
    # spread over the image, at different depths: no warning
    xy = np.array([[40, 40], [600, 40], [40, 440], [600, 440], [320, 240], [160, 360]], np.float64)
    pts = np.array([[-1, -1, 2.0], [1, -1, 3.1], [-1, 1, 2.6], [1, 1, 4.3], [0, 0, 1.4], [-0.4, 0.7, 3.7]])
    assert selection_warnings(xy, pts, W, H) == []
    # 5 of 6 on one plane z = 2 (a poster)
    flat = pts.copy()
    flat[:5, 2] = 2.0
    (w,) = selection_warnings(xy, flat, W, H)
    assert w.startswith("5 of 6 selected Nerfels lie on one plane")
    assert coplanar_count(flat, 0.01) == 5 and coplanar_count(pts, 0.01) == 3
    # all in one corner: one 3x3 block of cells and a small area
    corner = np.array([[10, 10], [90, 20], [50, 150], [70, 60]], np.float64)
    ws = selection_warnings(corner, None, W, H)
    assert any("one 3x3 block of the 8x6 grid" in x for x in ws) and any("span" in x and "% of the image" in x for x in ws)
    assert selection_warnings(corner[:2], None, W, H) == []  # two keypoints say nothing


def test_scores_of_a_timeline():
    S = 4
    obs = np.full((2, S, S, 3), 0.5)
    ren = obs.copy()
    ren[1] = 0.0  # hypothesis 1 renders black, but hypothesis 0 is the best one
    mask = np.ones((2, S, S), bool)
    uv = np.zeros((2, S, S, 2))
    inv = PatchImages(uv=uv, rendered=ren, observed=obs, residual=ren - obs, mask=mask)
    refine_mask = np.zeros((1, S, S), bool)
    refine_mask[0, 0, :2] = True  # 2 of 16 samples: 12.5% coverage
    ref_p = PatchImages(uv=uv[:1], rendered=obs[:1], observed=obs[:1], residual=0 * obs[:1], mask=refine_mask)
    K = np.array([[100.0, 0, 79.5], [0, 100.0, 59.5], [0, 0, 1]])
    xy = np.array([[10.0, 10.0], [20.0, 12.0], [15.0, 20.0]])
    X = np.array([[-0.7, -0.5, 1.0], [-0.6, -0.48, 1.0], [-0.65, -0.4, 1.0]])
    events = [
        PnPMatches(kp_ref=xy, kp_query=xy, xy_ref=xy, xy_query=xy, valid=np.ones(3, bool), inliers=np.ones(3, bool),
                   points_ref=X, K_query=K, T_query_ref=np.eye(4), result={"status": "ok"}),
        Selection(selected=np.array([0, 1, 2]), usable=np.ones(3, bool), grid=(8, 6), n_select=6),
        StageStart(stage="inversion", nerfel=0, config={}, T_query_ref=np.tile(np.eye(4), (2, 1, 1))),
        StepState(stage="inversion", nerfel=0, step=0, T_query_ref=np.tile(np.eye(4), (2, 1, 1)),
                  losses={"total": 0.1}, lr=0.1, patch_losses=np.array([0.01, 0.5]), patches=inv),
        StageEnd(stage="inversion", nerfel=0, result={"status": "ok", "loss_final": 0.01, "nearest_l2": 0.4},
                 T_query_ref=np.eye(4), seconds=1.0),
        StageStart(stage="refine", config={}, T_query_ref=np.eye(4), info={"image_size": [160, 120]}),
        StepState(stage="refine", step=0, T_query_ref=np.eye(4), losses={"total": 1.0}, lr=0.1,
                  patch_losses=np.array([0.01]), patches=ref_p),
    ]
    scores, warnings = timeline_scores(Timeline(events))
    (s,) = scores
    assert s.nerfel == 0 and s.loss == 0.01 and s.code_l2 == 0.4 and s.psnr_db == float("inf")
    # coverage and colour from the refinement's patch, the PSNR from the inversion's best hypothesis
    assert s.coverage == 0.125 and s.brightness == 0.5 and s.flags == ("almost empty mask (12% of its patch)",)
    # one Nerfel kept of the three selected: too few to cluster
    assert warnings == []
