"""``PnPMatches`` / ``Selection`` (``nerfels.methods.evidence``): emitted by the methods
built on PnP, only to observers that want ``"matches"``, equal to what the PnP stage
computed, and round-tripped by the ``Recorder``; on exact ``gt`` matches of a small
synthetic sequence."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.methods import MethodContext, get_method
from nerfels.methods.memo import PnPMemo
from nerfels.methods.stages import GivenMatcher
from nerfels.solve.events import PnPMatches, Recorder, Selection, StageStart


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from nerfels.data import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("evidence")
    return open_sequence(write_synthetic_sequence(root / "seq", SynthConfig(frames=3, width=160, height=120),
                                                  progress=False))


def test_planar_emits_its_matches_and_selection_to_who_asked(seq, tmp_path):
    once = PnPMemo()
    m = get_method("planar", MethodContext(features="gt", keypoint_noise_px=1.0, pnp_memo=once,
                                           options={"iters": 2, "n_select": 4}))
    asked, plain = Recorder(wants={"matches"}), Recorder()
    res = m.estimate(seq[0], seq[1], observers=[asked, plain])
    assert res.status == "ok"
    assert not any(isinstance(e, (PnPMatches, Selection)) for e in plain.events)  # never to who did not ask
    kinds = [type(e) for e in asked.events]
    assert kinds[0] is PnPMatches and kinds[1] is Selection and kinds[2] is StageStart  # before the refinement
    ev, sel = asked.events[0], asked.events[1]
    np.testing.assert_array_equal(ev.xy_ref, once.matches.xy_ref)
    np.testing.assert_array_equal(ev.xy_query, once.matches.xy_query)
    assert ev.result["n_matches"] == res.n_matches and int(ev.inliers.sum()) == res.n_inliers
    np.testing.assert_array_equal(ev.T_query_ref, res.T_query_ref_init)
    np.testing.assert_array_equal(ev.K_query, seq[1].K)
    assert np.isnan(ev.points_ref[~ev.valid]).all() and np.isfinite(ev.points_ref[ev.valid]).all()
    # the lifted points project onto the reference keypoints (z along the ray, pixel centres at integers)
    p = ev.points_ref[ev.valid] @ seq[0].K.T
    np.testing.assert_allclose(p[:, :2] / p[:, 2:], ev.xy_ref[ev.valid], atol=1e-6)
    assert len(sel.selected) == 4 and sel.usable[sel.selected].all() and sel.grid == (8, 6)
    np.testing.assert_array_equal(ev.xy_ref[sel.selected], res.extras["selected"])
    # the Recorder keeps them through save / load
    back = Recorder.load(asked.save(tmp_path / "run.npz"))
    ev2, sel2 = back.events[0], back.events[1]
    assert isinstance(ev2, PnPMatches) and isinstance(sel2, Selection) and sel2.grid == (8, 6)
    np.testing.assert_array_equal(ev2.inliers, ev.inliers)
    np.testing.assert_array_equal(ev2.points_ref, ev.points_ref)
    np.testing.assert_array_equal(sel2.selected, sel.selected)
    assert ev2.result == ev.result


def test_a_failed_pnp_still_tells_its_matches_and_reason(seq):
    from nerfels.features import get_features

    class Few:
        name = "gt"

        def __init__(self):
            self.p = get_features("gt")

        def extract(self, frame):
            return self.p.extract(frame)

        def match_pair(self, ref, query, rng):
            m = self.p.match_pair(ref, query, rng)
            return type(m)(m.kp_ref, m.kp_query, m.idx_ref[:3], m.idx_query[:3], m.scores[:3])

    for name in ("pnp", "planar"):
        rec = Recorder(wants={"matches"})
        res = get_method(name, MethodContext(features="gt", matcher=GivenMatcher(Few()))).estimate(
            seq[0], seq[1], observers=[rec])
        assert res.status == "failed"
        (ev,) = rec.events
        assert ev.result["status"] == "failed" and ev.result["reason"] == res.reason and len(ev.xy_ref) == 3
        assert not ev.inliers.any() and np.isnan(ev.T_query_ref).all()


def test_drop_matches_leaves_those_keypoints_out_of_the_selection(seq):
    from nerfels.errors import ConfigError

    base = Recorder(wants={"matches"})
    get_method("planar", MethodContext(features="gt", options={"iters": 1, "n_select": 4})).estimate(
        seq[0], seq[1], observers=[base])
    sel0 = base.events[1].selected
    rec = Recorder(wants={"matches"})
    res = get_method("planar", MethodContext(features="gt", options={"iters": 1, "n_select": 4,
                                                                     "drop_matches": f"{sel0[0]} {sel0[2]}"})).estimate(
        seq[0], seq[1], observers=[rec])
    sel = rec.events[1]
    assert res.status == "ok" and sel0[0] not in sel.selected and sel0[2] not in sel.selected
    assert not sel.usable[sel0[0]] and set(sel0[[1, 3]]) <= set(sel.selected) and len(sel.selected) == 4
    with pytest.raises(ConfigError, match="drop_matches"):
        get_method("planar", MethodContext(features="gt", options={"drop_matches": "1,x"}))
