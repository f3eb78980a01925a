"""The ``colour`` and ``planar`` methods: through the evaluation harness on a tiny
synthetic scene, PnP failures as failed pairs, option parsing, observers."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.data.pairs import PairRecord, write_pairs_csv
from nerfels.errors import ConfigError
from nerfels.eval.harness import run_evaluation
from nerfels.features.base import Keypoints, PairMatches
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.methods import MethodContext, available_methods, get_method
from nerfels.methods.stages import GivenMatcher
from nerfels.solve.events import Recorder, StageEnd, StageStart

from ..solve.conftest import make_wall_pair
from ._selection import assert_grid_selection


class WallMatches:
    """Test double of a feature pipeline: seeded keypoints of the wall pair with their
    noisy true query positions (``n`` of them; fewer than 4 make PnP fail)."""

    name = "wall"

    def __init__(self, pair, n: int = 12, noise_px: float = 4.0):
        self.pair, self.n, self.noise_px = pair, n, noise_px

    def extract(self, frame):
        raise NotImplementedError  # match_pair is all the methods use

    def match_pair(self, ref, query, rng):
        xy, _, xq, scores = self.pair.matches(self.n, self.noise_px, int(rng.integers(1000)))

        def kp(p):
            return Keypoints(xy=p, scores=scores.astype(np.float32), descriptors=np.zeros((len(p), 0), np.float32))

        idx = np.arange(len(xy))
        return PairMatches(kp(xy), kp(xq), idx, idx, np.ones(len(xy), np.float32))


@pytest.fixture(scope="module")
def wall():
    return make_wall_pair()


def test_registered():
    assert {"pnp", "colour", "planar"} <= set(available_methods())


@pytest.mark.parametrize("name", ["colour", "planar"])
def test_the_default_refinement_is_lm_fast_and_lowers_the_cost(wall, name):
    """No ``preset`` option: the ``fast`` preset (issue 21, docs/results.md §3.22) -- LM on
    the noise model that stops when converged, well under its 50-iteration cap, at a cost
    below the start's."""
    on_wall = GivenMatcher(WallMatches(wall))
    method = get_method(name, MethodContext(features="gt", options={"ransac_px": 12}, matcher=on_wall))
    res = method.estimate(wall.ref, wall.query)
    assert res.status == "ok", res.reason
    ex = res.extras
    assert ex["joint_config"]["solver"] == "lm" and ex["joint_config"]["lm_gain_tol"] == 1e-5
    assert ex["refine"]["converged"] and 1 <= ex["iterations"] < 50
    assert ex["loss_final"]["total"] < ex["loss_initial"]["total"]


@pytest.mark.parametrize("name", ["colour", "planar"])
def test_method_refines_from_the_pnp_pose_and_reports_stages(wall, name):
    on_wall = GivenMatcher(WallMatches(wall))  # the same PnP stage, on the wall's matches
    method = get_method(name, MethodContext(features="gt", options={"preset": "paper", "iters": 60, "ransac_px": 12}, matcher=on_wall))
    rec = Recorder()
    res = method.estimate(wall.ref, wall.query, observers=[rec])
    assert res.status == "ok", res.reason
    pnp = get_method("pnp", MethodContext(features="gt", options={"ransac_px": 12}, matcher=on_wall))
    base = pnp.estimate(wall.ref, wall.query)
    np.testing.assert_array_equal(res.T_query_ref_init, base.T_query_ref)  # same seed, same PnP
    assert not np.array_equal(res.T_query_ref, res.T_query_ref_init)
    assert set(res.seconds) == {"features", "pnp", "select", "refine"}
    ex = res.extras
    assert ex["n_selected"] == 6 and ex["iterations"] == 60 and ex["refine"]["status"] == "ok"
    # one patch per cell of the 8 x 6 grid over the 320 x 240 reference, as the reference selects
    st = method.pnp.solve(wall.ref, wall.query)
    assert_grid_selection(ex["selected"], st.matches.xy_ref, st.matches.kp_ref.scores[st.matches.idx_ref],
                          st.inliers, wall.ref.width, wall.ref.height)
    assert ex["loss_final"]["total"] < ex["loss_initial"]["total"]
    assert ex["pair_seed"] == base.extras["pair_seed"]
    assert isinstance(rec.events[0], StageStart) and isinstance(rec.events[-1], StageEnd)
    assert rec.events[0].info["n_patches"] == 6 and len(rec.steps("refine")) == 61
    np.testing.assert_array_equal(rec.events[-1].T_query_ref, res.T_query_ref)


@pytest.mark.parametrize("name", ["colour", "planar"])
def test_failed_pnp_is_a_failed_pair(wall, name):
    method = get_method(name, MethodContext(features="gt", matcher=GivenMatcher(WallMatches(wall, n=3))))
    res = method.estimate(wall.ref, wall.query)
    assert res.status == "failed" and "too few matches" in res.reason and res.T_query_ref is None
    assert res.n_matches == 3 and "refine" not in res.seconds


def test_options_are_parsed_and_checked():
    m = get_method("planar", MethodContext(features="gt", options={
        "preset": "paper-synthetic", "lambda_photo": "50", "iters": "20", "grid": "4x3", "n_select": "3",
        "patch_size": "16", "robust": "huber", "robust_scale_px": "2.5", "ransac_px": "6", "lift_interpolation": "nearest",
    }))
    assert (m.joint.lambda_photo, m.joint.iters, m.joint.robust, m.joint.robust_scale_px) == (50.0, 20, "huber", 2.5)
    assert m.selection.grid == (4, 3) and m.selection.n_select == 3 and m.patch_options == {"patch_size": 16, "plane": "fronto"}
    assert m.pnp.pnp_config.ransac_px == 6.0 and m.pnp.lift_config.interpolation == "nearest"
    assert get_method("planar", MethodContext(features="gt", options={"preset": "paper-synthetic"})).joint.lambda_photo == 1e4
    assert get_method("colour", MethodContext(features="gt")).patch_options == {"footprint_radius": 1}
    with pytest.raises(ConfigError, match="patch_size"):  # a planar option, not a colour one
        get_method("colour", MethodContext(features="gt", options={"patch_size": 16}))
    with pytest.raises(ConfigError, match="grid"):
        get_method("planar", MethodContext(features="gt", options={"grid": "8by6"}))
    with pytest.raises(ConfigError, match="planar option 'iters'"):
        get_method("planar", MethodContext(features="gt", options={"iters": "many"}))
    with pytest.raises(ConfigError, match="lambda_photo"):
        get_method("planar", MethodContext(features="gt", options={"lambda_photo": -1}))
    with pytest.raises(ConfigError, match="unknown joint-optimisation preset"):
        get_method("colour", MethodContext(features="gt", options={"preset": "quick"}))


def test_colour_and_planar_through_the_harness(tmp_path):
    """``run_evaluation`` end to end on ``gt`` matches of a tiny synthetic room: every pair
    ok, the initial errors are the ``pnp`` method's errors, and the record has the stages."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    seq = write_synthetic_sequence(tmp_path / "seq", SynthConfig(frames=6, width=160, height=120), progress=False)
    names = [f"frame-{i:06d}" for i in range(6)]
    pairs = tmp_path / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord(names[i], names[i + 1], 0.5, 10.0, 0.3) for i in range(3)])
    ctx = dict(features="gt", keypoint_noise_px=1.0, seed=5)
    pnp = run_evaluation(seq, pairs, "pnp", MethodContext(**ctx), tmp_path / "pnp", progress=False)
    for name, extra in (("colour", {}), ("planar", {"patch_size": 16})):
        out = run_evaluation(seq, pairs, name, MethodContext(**ctx, options={"preset": "paper", "iters": 40, **extra}), tmp_path / name,
                             progress=False)
        assert out["summary"]["n_failed"] == 0
        assert (tmp_path / name / "results.json").exists() and (tmp_path / name / "table.md").exists()
        for rec, base in zip(out["pairs"], pnp["pairs"]):
            assert rec["status"] == "ok" and np.isfinite(rec["r_err_deg"])
            assert rec["r_err_init_deg"] == pytest.approx(base["r_err_deg"], abs=1e-12)
            assert rec["t_err_init_m"] == pytest.approx(base["t_err_m"], abs=1e-12)
            assert {"features", "pnp", "select", "refine"} <= set(rec["seconds"])
            assert rec["extras"]["iterations"] == 40 and rec["extras"]["n_selected"] >= 1
            T = np.array(rec["T_query_ref"])
            assert T.shape == (4, 4) and np.isfinite(T).all()
            # a small refinement from a good start: it stays close to the PnP pose
            assert pose_errors_np(T, np.array(base["T_query_ref"]))[1] < 2.0
