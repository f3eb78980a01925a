"""The ablation options of the refining methods: ``reprojection=false`` reaches the
joint optimisation, ``init_perturb_m`` / ``init_perturb_deg`` move the PnP pose by
exactly the asked sizes (deterministic per pair and seed) and the harness's initial
errors measure the moved pose; without them the methods are unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.data.pairs import PairRecord, write_pairs_csv
from nerfels.errors import ConfigError
from nerfels.eval.harness import run_evaluation
from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose
from nerfels.methods import MethodContext, get_method
from nerfels.methods.pnp import PnPMethod
from nerfels.methods.refine import PerturbedPnP
from nerfels.methods.stages import GivenMatcher

from ..solve.conftest import make_wall_pair
from .test_refine_methods import WallMatches


@pytest.fixture(scope="module")
def wall():
    return make_wall_pair()


def _method(wall, name="planar", **options):
    return get_method(name, MethodContext(features="gt", options={"ransac_px": 12, **options},
                                          matcher=GivenMatcher(WallMatches(wall))))


@pytest.mark.parametrize("name", ["colour", "planar", "simulated"])
def test_defaults_are_unchanged(wall, name):
    m = get_method(name, MethodContext(features="gt"))
    assert type(m.pnp) is PnPMethod and m.joint.reprojection is True
    a = _method(wall, name, iters=5).estimate(wall.ref, wall.query)
    b = _method(wall, name, iters=5, reprojection="true", init_perturb_m="0", init_perturb_deg="0")
    assert type(b.pnp) is PnPMethod
    b = b.estimate(wall.ref, wall.query)
    np.testing.assert_array_equal(a.T_query_ref, b.T_query_ref)
    assert "init_perturbation" not in a.extras and a.extras["joint_config"]["reprojection"] is True


def test_reprojection_option_reaches_the_optimiser(wall):
    m = _method(wall, preset="paper-real", iters=10, reprojection="false", lambda_photo="100")  # the paper weighting
    assert m.joint.reprojection is False
    res = m.estimate(wall.ref, wall.query)
    assert res.status == "ok" and res.extras["joint_config"]["reprojection"] is False
    li = res.extras["loss_initial"]
    assert li["total"] == pytest.approx(100.0 * li["photometric"], rel=1e-12) and li["reprojection"] > 1.0
    with pytest.raises(ConfigError, match="reprojection"):
        _method(wall, reprojection="maybe")


@pytest.mark.parametrize("t_m, r_deg", [(0.6, 5.0), (0.15, 0.0), (0.0, 3.0)])
def test_perturbation_moves_the_initial_pose_by_the_asked_sizes(wall, t_m, r_deg):
    m = _method(wall, iters=0, init_perturb_m=str(t_m), init_perturb_deg=r_deg)
    assert isinstance(m.pnp, PerturbedPnP)
    res = m.estimate(wall.ref, wall.query)
    base = _method(wall, iters=0).estimate(wall.ref, wall.query)
    info = res.extras["init_perturbation"]
    assert (info["translation_m"], info["rotation_deg"]) == (t_m, r_deg)
    np.testing.assert_array_equal(np.asarray(info["T_query_ref_pnp"]), base.T_query_ref_init)
    t, r = pose_errors_np(res.T_query_ref_init, base.T_query_ref_init)
    assert abs(t - t_m) < 1e-12 and abs(r - r_deg) < 1e-6
    np.testing.assert_array_equal(res.T_query_ref, res.T_query_ref_init)  # 0 iterations: the init itself
    again = _method(wall, iters=0, init_perturb_m=t_m, init_perturb_deg=r_deg).estimate(wall.ref, wall.query)
    np.testing.assert_array_equal(again.T_query_ref_init, res.T_query_ref_init)  # deterministic


def test_perturbation_draw_depends_on_the_pair_seed(wall):
    def init(seed):
        m = get_method("colour", MethodContext(features="gt", seed=seed, matcher=GivenMatcher(WallMatches(wall)),
                                               options={"ransac_px": 12, "iters": 0, "init_perturb_m": 0.5}))
        return m.estimate(wall.ref, wall.query).T_query_ref_init

    assert pose_errors_np(init(0), init(1))[0] > 1e-3


def test_perturbation_options_are_checked():
    with pytest.raises(ConfigError, match="translation"):
        get_method("planar", MethodContext(features="gt", options={"init_perturb_m": -1}))
    with pytest.raises(ConfigError, match="rotation"):
        get_method("planar", MethodContext(features="gt", options={"init_perturb_deg": 200}))
    with pytest.raises(ConfigError, match="init_perturb_m"):
        get_method("planar", MethodContext(features="gt", options={"init_perturb_m": "far"}))
    with pytest.raises(ConfigError, match="init_perturb_deg"):  # listed among the method's own options
        get_method("planar", MethodContext(features="gt", options={"bogus": 1}))


def test_harness_initial_errors_measure_the_perturbed_pose(nerfels_scene, tmp_path):
    from nerfels.data.readers import open_sequence

    seq = open_sequence(nerfels_scene.seq)
    pairs = tmp_path / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord(seq.names[0], seq.names[1], 0.6, 5.0, 0.1)])
    opts = {"iters": 0, "init_perturb_m": 0.6, "init_perturb_deg": 5.0}
    ctx = MethodContext(features="gt", keypoint_noise_px=0.5, seed=2, options=opts)
    rec = run_evaluation(nerfels_scene.seq, pairs, "colour", ctx, tmp_path / "run", progress=False)["pairs"][0]
    assert rec["status"] == "ok"
    T_gt = relative_pose(seq[0].T_world_cam, seq[1].T_world_cam)
    T_pnp = np.asarray(rec["extras"]["init_perturbation"]["T_query_ref_pnp"])
    T_init = np.asarray(rec["T_query_ref"])  # 0 iterations: the refined pose is the initial one
    t0, r0 = pose_errors_np(T_init, T_gt)
    assert rec["t_err_init_m"] == pytest.approx(t0, abs=1e-12) and rec["r_err_init_deg"] == pytest.approx(r0, abs=1e-9)
    t, r = pose_errors_np(T_init, T_pnp)
    assert t == pytest.approx(0.6, abs=1e-9) and r == pytest.approx(5.0, abs=1e-6)
    # PnP itself is accurate here, so the initial error is close to the perturbation.
    assert abs(rec["t_err_init_m"] - 0.6) < 0.05


def test_no_reprojection_flag_of_eval_and_solve(nerfels_scene):
    import argparse

    from nerfels.cli import eval as eval_cli
    from nerfels.cli import solve as solve_cli
    from nerfels.cli._args import option_dict

    def parse(module, *argv):
        parser = argparse.ArgumentParser()
        module.add_arguments(parser)
        return parser.parse_args(list(argv))

    ev = ["DATASET", "--pairs", "p.csv", "--out", "o"]
    assert option_dict(parse(eval_cli, *ev, "--no-reprojection", "--option", "iters=3")) == {
        "iters": "3", "reprojection": "false"}
    assert option_dict(parse(eval_cli, *ev, "--option", "iters=3")) == {"iters": "3"}  # off: options untouched
    assert option_dict(parse(eval_cli, *ev, "--no-reprojection", "--option", "reprojection=off")) == {
        "reprojection": "false"}
    with pytest.raises(ConfigError, match="contradicts"):
        option_dict(parse(eval_cli, *ev, "--no-reprojection", "--option", "reprojection=true"))
    args = parse(solve_cli, str(nerfels_scene.seq), "--ref", "0", "--query", "1", "--method", "colour", "--features",
                 "gt", "--no-reprojection", "--option", "preset=paper-real", "--option", "iters=3", "--json")
    rep = solve_cli.solve_pair(args)
    assert rep["status"] == "ok" and rep["extras"]["joint_config"]["reprojection"] is False
    assert rep["loss_initial"]["total"] == pytest.approx(1000.0 * rep["loss_initial"]["photometric"], rel=1e-12)
