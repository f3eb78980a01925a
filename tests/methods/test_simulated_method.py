"""The ``simulated`` method (PnP + simulated Nerfels): registered, options parsed and
checked, refines from the PnP pose, and runs through ``run_evaluation`` on ``gt``
matches with 4 px keypoint noise (see that test for what it does to the error)."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.data.pairs import PairRecord, write_pairs_csv
from nerfels.errors import ConfigError
from nerfels.eval.harness import run_evaluation
from nerfels.methods import MethodContext, available_methods, get_method
from nerfels.methods.stages import GivenMatcher

from ..solve.conftest import make_wall_pair
from .test_refine_methods import WallMatches


def test_registered_and_options():
    assert "simulated" in available_methods()
    m = get_method("simulated", MethodContext(features="gt", options={
        "preset": "paper-synthetic", "iters": "30", "radius": "0.25", "patch_size": "12", "tau": "0.05",
        "sigma_scale": "0.4", "neighbours": "16", "n_select": "4"}))
    assert (m.joint.lambda_photo, m.joint.iters, m.selection.n_select) == (1e4, 30, 4)
    assert m.patch_options["radius"] == 0.25 and m.patch_options["patch_size"] == 12
    assert m.patch_options["neighbours"] == 16 and m.patch_options["tau"] == 0.05
    with pytest.raises(ConfigError, match="SplatConfig.tau"):
        get_method("simulated", MethodContext(features="gt", options={"tau": 0}))
    with pytest.raises(ConfigError, match="simulated option 'radius'"):
        get_method("simulated", MethodContext(features="gt", options={"radius": "big"}))


def test_refines_the_wall_from_the_pnp_pose():
    wall = make_wall_pair(160, 120)
    # The confidence test's ambiguity off: the wall's 12 matches with 4 px noise at 160 x 120
    # do not determine the rotation (predicted std 10.4 deg; PnP's pose is 8.5 deg off the
    # truth), so a far pose explaining them 89% as well rightly fails the pose at the
    # default 0.87 (docs/results.md §7.5).  This test is about refining from that pose.
    method = get_method("simulated", MethodContext(features="gt", options={"preset": "paper", "iters": 20, "ransac_px": 12,
                                                                           "accept_ambiguity_trials": 0},
                                                   matcher=GivenMatcher(WallMatches(wall))))
    res = method.estimate(wall.ref, wall.query)
    assert res.status == "ok", res.reason
    assert set(res.seconds) == {"features", "pnp", "select", "refine"}
    ex = res.extras
    assert ex["n_selected"] == 6 and ex["iterations"] == 20 and ex["refine"]["status"] == "ok"
    assert ex["loss_final"]["total"] < ex["loss_initial"]["total"]
    assert ex["patch_options"]["radius"] == 0.3


def test_simulated_through_the_harness_beats_pnp_at_4px_noise(tmp_path):
    """Tiny synthetic room (160 x 120), 4 consecutive pairs, ``gt`` matches with 4 px noise
    (a lot at this size; 7-26 PnP inliers), 100 iterations at the paper's synthetic
    lambda (10000).

    Measured (seed 5), rotation deg / translation m per pair, PnP -> simulated:
    3.55/0.324 -> 2.99/0.297, 8.61/0.423 -> 7.50/0.353, 57.4/3.75 -> 57.7/3.76 (a PnP
    failure the photometric term cannot rescue), 10.0/0.715 -> 8.53/0.641; medians
    9.31 -> 8.02 deg and 0.569 -> 0.497 m.  (Under the paper preset, Adam; with its lambda 1000 the pose
    barely moves: medians 9.31 -> 9.36 deg, 0.569 -> 0.574 m.)  About 1.5 s per pair.  Asserted: every pair
    ok and finite, refined from the PnP pose (Adam at lr 1e-2 and this lambda need not end
    below its initial loss: one pair ends at 1094 from 970), both medians lower than PnP's, no pair
    more than 1.5x worse."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    seq = write_synthetic_sequence(tmp_path / "seq", SynthConfig(frames=5, width=160, height=120), progress=False)
    names = [f"frame-{i:06d}" for i in range(5)]
    pairs = tmp_path / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord(names[i], names[i + 1], 0.5, 10.0, 0.3) for i in range(4)])
    # the confidence test's ambiguity off: at 4 px noise a far pose explains one pair's 13 inliers as
    # well as its RANSAC pose (108%), and this test is about the refinement of PnP's pose, not its verdict
    ctx = dict(features="gt", keypoint_noise_px=4.0, seed=5)
    ctx_pnp = dict(ctx, options={"accept_ambiguity_trials": 0})
    pnp = run_evaluation(seq, pairs, "pnp", MethodContext(**ctx_pnp), tmp_path / "pnp", progress=False)
    sim = MethodContext(**ctx, options={"preset": "paper", "iters": 100, "lambda_photo": 1e4,
                                        "accept_ambiguity_trials": 0})
    out = run_evaluation(seq, pairs, "simulated", sim, tmp_path / "sim", progress=False)
    assert out["summary"]["n_failed"] == 0
    r = np.array([[p["r_err_deg"], p["t_err_m"]] for p in out["pairs"]])
    r0 = np.array([[p["r_err_deg"], p["t_err_m"]] for p in pnp["pairs"]])
    assert np.isfinite(r).all()
    for rec, base in zip(out["pairs"], pnp["pairs"]):
        assert rec["r_err_init_deg"] == pytest.approx(base["r_err_deg"], abs=1e-12)
        assert rec["extras"]["iterations"] == 100 and rec["extras"]["refine"]["status"] == "ok"
    assert np.median(r[:, 0]) < np.median(r0[:, 0]) and np.median(r[:, 1]) < np.median(r0[:, 1])
    assert (r <= 1.5 * r0).all()
