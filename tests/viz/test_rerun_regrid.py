"""A recording of a solve with regrid rounds (``--option regrid=K``): each round is a further
``refine`` stage (``StageStart.info["regrid_round"]``), and ``RerunSink`` takes them as it
takes the warm-start stages: the recording verifies, and the returned pose is the end of
the last round kept."""

from __future__ import annotations

import numpy as np

from nerfels.methods import MethodContext, get_method
from nerfels.solve.events import Recorder, StageEnd, StageStart
from nerfels_viz.rerun_sink import RerunSink

from .test_rerun_sink import read_rrd, seq_path, verify  # noqa: F401  (seq_path: the module's fixture)


def test_a_regrid_solve_records(seq_path, tmp_path):
    from nerfels.data.readers import open_sequence

    seq = open_sequence(seq_path)
    ref, query = seq[0], seq[1]
    opts = {"preset": "noise", "reprojection": False, "iters": 6, "regrid": 2, "n_select": 4, "patch_size": 12}
    method = get_method("simulated", MethodContext(features="gt", keypoint_noise_px=2.0, options=opts))
    rec = Recorder()
    out = tmp_path / "regrid.rrd"
    with RerunSink(out) as sink:
        res = method.estimate(ref, query, observers=[rec, sink])
    assert res.status == "ok", res.reason
    rg = res.extras["regrid"]
    starts = [e for e in rec.events if isinstance(e, StageStart) and e.stage == "refine"]
    assert len(starts) == 1 + rg["n_rounds"] >= 2
    verify(out)
    _, rows = read_rrd(out)
    assert rows[("/world/query_est", "refine_step")]
    # the returned pose is the end of the last round kept (a round that raised its cost is not)
    ends = [e.T_query_ref for e in rec.events if isinstance(e, StageEnd) and e.stage == "refine"]
    kept = len(ends) - (2 if rg["stop"] in ("cost rose", "fallback") else 1)
    np.testing.assert_array_equal(ends[kept], res.T_query_ref)
