"""``nerfels_viz.verdict``: better / worse / mixed / failed / no ground truth / running,
the numbers in the words, and the verdict read off a timeline of real event types."""

from __future__ import annotations

import numpy as np

from nerfels.solve.events import PnPMatches, StageEnd, StageStart, StepState
from nerfels_viz.verdict import timeline_verdict, verdict
from nerfels_viz.viser_app.state import Timeline


def _moved(t_m: float, r_deg: float = 0.0) -> np.ndarray:
    """A pose ``t_m`` metres along x and ``r_deg`` degrees about z from the identity."""
    T = np.eye(4)
    a = np.radians(r_deg)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[0, 3] = t_m
    return T


GT = np.eye(4)


def test_better_and_worse_with_the_change():
    v = verdict(GT, _moved(0.03, 1.2), _moved(0.03, 1.2), _moved(0.01, 0.4), n_matches=25, n_inliers=18,
                residual_px=(1.5, 0.75), seconds={"features": 0.25, "pnp": 0.05, "refine": 2.0})
    assert v.kind == "better"
    assert "better than PnP" in v.headline and "3.00 cm, 1.20 deg \u2192 1.00 cm, 0.40 deg" in v.headline
    assert "\u22122.00 cm" in v.headline and "\u22120.80 deg" in v.headline
    text = v.markdown
    assert "25 matches" in text and "18 inliers" in text and "median inlier residual 1.50 px \u2192 0.75 px" in text
    assert "features 0.2 s" in text and "refine 2.0 s" in text and "total 2.3 s" in text
    np.testing.assert_allclose(v.errors["final"], (1.0, 0.4), atol=1e-9)
    w = verdict(GT, _moved(0.01, 0.4), _moved(0.01, 0.4), _moved(0.05, 0.4))
    assert w.kind == "worse" and "worse than PnP" in w.headline and "+4.00 cm" in w.headline
    m = verdict(GT, _moved(0.03, 0.2), _moved(0.03, 0.2), _moved(0.01, 0.9))
    assert m.kind == "mixed" and "translation better than PnP" in m.headline and "rotation worse than PnP" in m.headline
    s = verdict(GT, _moved(0.02), _moved(0.02), _moved(0.02))
    assert s.kind == "same"


def test_failed_running_and_no_ground_truth():
    f = verdict(GT, None, None, None, status="failed", reason="PnP: too few inliers: 3 of 7", n_matches=25,
                n_inliers=3)
    assert f.kind == "failed" and f.headline == "**failed**: PnP: too few inliers: 3 of 7" and "25 matches" in f.markdown
    r = verdict(GT, _moved(0.02), _moved(0.02), None, done=False)
    assert r.kind == "running"
    n = verdict(None, _moved(0.02), _moved(0.02), _moved(0.01))
    assert n.kind == "no_ground_truth" and "no ground truth" in n.headline and not n.errors
    d = verdict(GT, _moved(0.02), _moved(0.05), _moved(0.01))  # a dragged start: judged against PnP still
    assert d.kind == "better" and "5.00 cm" in d.headline and any("away from PnP" in x for x in d.lines)


def _matches(T_pnp, status="ok", reason=""):
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    X = np.array([[0.1, 0.0, 1.0], [0.0, 0.1, 1.0], [-0.1, 0.0, 1.0]])
    xy = X @ K.T
    xy = xy[:, :2] / xy[:, 2:]
    q = xy + np.array([[1.0, 0.0], [0.0, 2.0], [3.0, 0.0]])  # residuals 1, 2, 3 px at the identity
    return PnPMatches(kp_ref=xy, kp_query=q, xy_ref=xy, xy_query=q, valid=np.ones(3, bool),
                      inliers=np.array([True, True, status == "ok"]), points_ref=X, K_query=K,
                      T_query_ref=T_pnp, result={"status": status, "reason": reason, "n_matches": 3,
                                                 "n_inliers": 3 if status == "ok" else 2, "n_valid_depth": 3,
                                                 "seconds": {"features": 0.5, "pnp": 0.1}})


def test_the_verdict_of_a_timeline():
    T_pnp, T_end = np.eye(4), np.eye(4)
    T_gt = _moved(0.01)
    events = [_matches(T_pnp),
              StageStart(stage="refine", config={}, T_query_ref=T_pnp),
              StepState(stage="refine", step=0, T_query_ref=T_pnp, losses={"total": 1.0}, lr=0.1),
              StepState(stage="refine", step=1, T_query_ref=T_end, losses={"total": 0.5}, lr=0.1),
              StageEnd(stage="refine", result={"status": "ok"}, T_query_ref=_moved(0.004), seconds=3.0)]
    tl = Timeline(events, T_gt)
    assert tl.matches is events[0] and tl.stage_seconds == {"refine": 3.0}
    v = timeline_verdict(tl)
    assert v.kind == "better" and "1.00 cm" in v.headline and "0.60 cm" in v.headline
    assert "median inlier residual 2.00 px" in v.markdown and "features 0.5 s" in v.markdown
    assert "refine 3.0 s" in v.markdown
    failed = Timeline([_matches(np.full((4, 4), np.nan), "failed", "too few inliers: 2 of 3")], T_gt)
    f = timeline_verdict(failed)
    assert f.kind == "failed" and "PnP: too few inliers: 2 of 3" in f.headline


def test_the_verdict_of_a_method_with_its_own_pose_stage():
    """A ``dense`` / ``direct`` history: the stage's first and last steps are its start and end."""
    T_gt = _moved(0.01)
    events = [_matches(np.eye(4)),
              StageStart(stage="direct", config={}, T_query_ref=np.eye(4)),
              StepState(stage="direct", step=0, T_query_ref=np.eye(4), losses={"total": 1.0}, lr=float("nan")),
              StepState(stage="direct", step=5, T_query_ref=_moved(0.008), losses={"total": 0.5}, lr=float("nan")),
              StageEnd(stage="direct", result={"status": "ok"}, T_query_ref=_moved(0.008), seconds=2.0)]
    v = timeline_verdict(Timeline(events, T_gt))
    assert v.kind == "better" and "1.00 cm, 0.00 deg \u2192 0.20 cm" in v.headline and "direct 2.0 s" in v.markdown
    running = timeline_verdict(Timeline(events[:-1], T_gt), done=False)
    assert running.kind == "running"
