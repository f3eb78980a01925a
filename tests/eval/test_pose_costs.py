"""``nerfels.eval.pose_costs`` and ``scripts/cost_at_poses.py``: a solve's objective rebuilt
from its start, checked against the solves themselves (docs/results.md §3.69).

Two real runs of ``planar`` (photometric only, brightness per patch; the default kernel,
so the colour scale is the one estimated at the start and a recorded cost is reproduced
exactly) on a small synthetic room with noisy keypoints (so PnP is not the truth), one from
the truth and one from PnP, on the same pairs and seed:

- each ``StartObjective``'s problem starts where its run started (the truth projected onto
  SE(3); PnP's own pose) -- not one start for both;
- ``costs_at`` at a run's start and end, under the start's scale, is the run's recorded first
  and final cost, and under another scale ``pose_cost``'s at that scale (the scales named as given);
- ``solve_from`` the objective's own start for the run's iterations ends where the run
  ended; for 0 iterations from another pose it returns that pose;
- ``cost_at_poses.evaluate``: the truth's errors are 0, each run's recorded cost is
  reproduced, and each objective is restarted from the other start only.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
import pytest

from nerfels.data.pairs import PairRecord, write_pairs_csv
from nerfels.data.readers import open_sequence
from nerfels.eval.harness import run_evaluation
from nerfels.eval.pose_costs import StartObjective, costs_at
from nerfels.geometry.numpy_ops import nearest_rigid, pose_errors_np, relative_pose
from nerfels.methods import MethodContext
from nerfels.solve.information import pose_cost
from tests.helpers import load_script

OPTIONS = {"preset": "noise", "reprojection": "false", "brightness": "patch", "iters": "8"}
PAIRS = [("frame-000000", "frame-000001"), ("frame-000001", "frame-000002")]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """``(sequence, pairs.csv, context, {start: {pair: record}}, {start: run folder})``."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("pose_costs")
    seq = write_synthetic_sequence(root / "seq", SynthConfig(frames=12, width=160, height=120), progress=False)
    pairs = root / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord(r, q, 0.5, 10.0, 0.3) for r, q in PAIRS])
    ctx = MethodContext(features="gt", keypoint_noise_px=1.5, seed=4, options=dict(OPTIONS))
    recs, dirs = {}, {}
    for start in ("gt", "pnp"):
        dirs[start] = root / start
        run_evaluation(seq, pairs, "planar", dataclasses.replace(ctx, start=start), dirs[start], progress=False)
        doc = json.loads((dirs[start] / "results.json").read_text())
        recs[start] = {(p["ref"], p["query"]): p for p in doc["pairs"]}
        assert all(p["status"] == "ok" for p in doc["pairs"]), doc["pairs"]
    return seq, pairs, ctx, recs, dirs


def _truth(seq, ref, query):
    s = open_sequence(seq)
    return nearest_rigid(relative_pose(s[ref].T_world_cam, s[query].T_world_cam))


@pytest.mark.parametrize("start", ["gt", "pnp"])
def test_the_objective_of_each_start_is_its_runs_own(runs, start):
    seq, _, ctx, recs, _ = runs
    obj = StartObjective(open_sequence(seq), "planar", ctx, start)
    for ref, query in PAIRS:
        rec = recs[start][(ref, query)]
        problem, st = obj.problem(ref, query)
        T0 = np.asarray(problem.T_init, np.float64)
        want = _truth(seq, ref, query) if start == "gt" else np.asarray(st.pnp_pose, np.float64)
        np.testing.assert_allclose(T0, want, rtol=0, atol=1e-12)
        t0, r0 = pose_errors_np(T0, _truth(seq, ref, query))  # the run's own start, as eval measured it
        assert t0 == pytest.approx(rec["t_err_init_m"], abs=1e-12) and r0 == pytest.approx(rec["r_err_init_deg"], abs=1e-9)
        # PnP is not the truth here, so the two starts are two objectives
        assert np.abs(np.asarray(st.pnp_pose) - _truth(seq, ref, query)).max() > 1e-4
        refine = rec["extras"]["refine"]
        assert refine.get("sigma_photo_updates", 0) == 0 and refine["sigma_photo"] == problem.sigma_photo
        end = np.asarray(rec["T_query_ref"], np.float64)
        other = 2.5 * problem.sigma_photo
        out = costs_at(problem, {"end": end, "start": T0}, {"start": None, "other": other})
        assert out["sigmas"] == {"start": problem.sigma_photo, "other": other}
        assert out["cost"]["start"]["start"] == pytest.approx(refine["loss_initial"]["total"], rel=1e-12)
        assert out["cost"]["start"]["end"] == pytest.approx(refine["loss_final"]["total"], rel=1e-12)
        for name, T in (("end", end), ("start", T0)):
            assert out["cost"]["other"][name] == pytest.approx(pose_cost(problem, T, other).total, rel=1e-12)
        assert out["cost"]["other"]["end"] != pytest.approx(out["cost"]["start"]["end"], rel=1e-3)  # two scales


def test_a_restart_from_the_own_start_is_the_run_and_from_another_pose_starts_there(runs):
    seq, _, ctx, recs, _ = runs
    obj = StartObjective(open_sequence(seq), "planar", ctx, "pnp")
    ref, query = PAIRS[0]
    rec = recs["pnp"][(ref, query)]
    problem, st = obj.problem(ref, query)
    own = obj.solve_from(np.asarray(problem.T_init), int(OPTIONS["iters"]))
    np.testing.assert_allclose(own.T_query_ref, rec["T_query_ref"], rtol=0, atol=1e-9)
    truth = _truth(seq, ref, query)
    there = obj.solve_from(truth, 0)
    np.testing.assert_allclose(there.T_query_ref, truth, rtol=0, atol=1e-12)
    moved = obj.solve_from(truth, int(OPTIONS["iters"]))
    assert moved.iterations >= 1 and np.abs(moved.T_query_ref - truth).max() > 0


def test_cost_at_poses_evaluate_on_the_two_runs(runs):
    seq, pairs, ctx, recs, dirs = runs
    cp = load_script("cost_at_poses")
    args = argparse.Namespace(
        dataset=str(seq), pairs=str(pairs), method="planar", model=None, features="gt", seed=ctx.seed,
        option=[f"{k}={v}" for k, v in OPTIONS.items()], run=[f"gt={dirs['gt']}", f"pnp={dirs['pnp']}"], pnp=None,
        anchor=["gt", "pnp"], restart=["truth", "pnp"], every=1, match_cache=None, inversion_cache=None, threads=1,
        keypoint_noise_px=ctx.keypoint_noise_px)
    doc = cp.evaluate(args)
    assert [(p["ref"], p["query"]) for p in doc["pairs"]] == PAIRS
    for p in doc["pairs"]:
        for a in ("gt", "pnp"):
            e = p["errors"][a]
            assert e["truth"]["t_err_m"] < 1e-12 and e["truth"]["r_err_deg"] < 1e-6
            for name, start in (("end:gt", "gt"), ("end:pnp", "pnp")):  # the runs' own errors, as eval wrote them
                rec = recs[start][(p["ref"], p["query"])]
                assert e[name]["r_err_deg"] == pytest.approx(rec["r_err_deg"], abs=1e-9)
                assert e[name]["t_err_m"] == pytest.approx(rec["t_err_m"], abs=1e-12)
        # each objective restarted from the other start, never from its own
        assert set(p["restart"]["gt"]) == {"pnp"} and set(p["restart"]["pnp"]) == {"truth"}
    chk = cp.recorded_check(doc)
    assert chk["gt"]["n"] == chk["pnp"]["n"] == len(PAIRS) and chk["gt"]["max"] < 1e-12 and chk["pnp"]["max"] < 1e-12
