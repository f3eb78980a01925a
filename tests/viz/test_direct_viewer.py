"""The ``direct`` method in the viewer's Compare tab, through the registry alone: the runs of
``pipeline.prepare_compare`` solved by ``CompareWorker`` (as the tab does), their events in
``Timeline``s stepped by ``Lockstep``; ``direct``'s steps carry its pose and its residual map
beside ``planar``'s patches."""

from __future__ import annotations

import numpy as np

from nerfels.methods import MethodContext
from nerfels.pipeline import MethodSpec, open_pair, prepare_compare


def test_direct_beside_planar_in_a_compare(tmp_path):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence
    from nerfels_viz.viser_app import Timeline
    from nerfels_viz.viser_app.compare import RUN_COLOURS, CompareWorker, Lockstep, RunState

    seq = tmp_path / "seq"
    write_synthetic_sequence(seq, SynthConfig(frames=3, width=160, height=120), progress=False)
    pair = open_pair(seq, "0", "1")
    context = MethodContext(features="gt", keypoint_noise_px=1.0)
    runs = prepare_compare(pair, MethodSpec("planar", context), ["planar", "direct"],
                           options={"planar": {"iters": 3}, "direct": {"iters": 10, "direct_pixels": 500}})
    worker = CompareWorker(runs).start()
    assert worker.join(120)
    states = [RunState(m, RUN_COLOURS[j], Timeline(w.events(), pair.T_query_ref_gt), w.result)
              for j, (m, w) in enumerate(worker.workers.items())]
    assert all(s.result is not None and s.result.status == "ok" for s in states)
    direct = states[1].result
    np.testing.assert_array_equal(direct.T_query_ref_init, states[0].result.T_query_ref_init)  # one start
    ls = Lockstep(states, direct.T_query_ref_init, pair.T_query_ref_gt)
    assert len(ls.iterations("direct")) == direct.extras["iterations"] + 1
    np.testing.assert_array_equal(ls.pose_at("direct", ls.last), direct.T_query_ref)
    views = ls.patches_at("direct", ls.last)
    assert list(views) == [0]  # one residual map of the pixel set
    view = views[0]
    assert view.mask.shape == (120, 160) and 300 < view.mask.sum() <= 500  # stride 1 at 160 px wide
    assert len(ls.patches_at("planar", ls.last)) >= 1
    # the Plots tab draws a run's pose stage: direct's own, planar's refine
    assert states[1].timeline.pose_stage() == "direct" and states[0].timeline.pose_stage() == "refine"
    x, total = states[1].timeline.series("direct", "total")
    assert len(x) == direct.extras["iterations"] + 1 and np.isfinite(total).all()
    t, _ = pair.errors(direct.T_query_ref)
    t0, _ = pair.errors(direct.T_query_ref_init)
    assert t < t0  # the noisy keypoints' PnP pose, improved
