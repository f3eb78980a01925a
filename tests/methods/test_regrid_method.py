"""The refining methods' ``regrid`` option (``nerfels.solve.regrid``): the patches' query
pixels and the noise scales re-chosen where a solve ended, and the solve run again.

On the exact textured wall (``tests/solve/conftest.make_wall_pair``, 320 x 240, exact depth,
no noise; the oracle ``simulated``, 6 patches of 16 x 16, photometric only, least squares),
started at the truth and 0.5 deg / 2 cm off it (``perturb_pose``, seed 7).  Measured (this
commit): without regridding the from-truth solve ends 0.042 deg from the truth and the
from-offset one 0.240 deg (the offset start's pixels hold it), 0.257 deg apart; with
``regrid=3`` both converge (within 2-3 rounds), 0.026 and 0.019 deg from the truth and
0.026 deg apart.  Asserted with margins:

- (a) ``regrid=3`` ends at least as near the truth as ``regrid=0`` from either start, and the
  two starts' ends lie nearer each other (a quarter of the distance or less);
- (b) the fixed point: after the loop, the pixels chosen at its end and one more solve move the
  pose by less than the tolerance (through the public pieces, not the loop);
- (c) ``regrid=0`` is the option left out, bit for bit (no ``extras["regrid"]``);
- the rounds reach observers as further ``refine`` stages tagged ``regrid_round``, and a
  ``Recorder`` saves and loads them; ``iterations`` counts every round's;
- (d) bad values are one-line errors naming the option and the value, before any pair runs;
  ``direct`` (whose samples follow the pose) does not take the option.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import nearest_rigid, pose_errors_np
from nerfels.methods import MethodContext, get_method
from nerfels.methods.stages import GivenMatcher, RefinementCapture
from nerfels.solve.joint import perturb_pose

from ..solve.conftest import make_wall_pair
from .test_refine_methods import WallMatches

OPTIONS = {"preset": "noise", "reprojection": False, "n_select": 6, "patch_size": 16, "ransac_px": 12,
           "accept_ambiguity_trials": 0}


@pytest.fixture(scope="module")
def wall():
    return make_wall_pair(320, 240)


def _estimate(wall, T0, observers=(), capture=None, **options):
    m = get_method("simulated", MethodContext(features="gt", initial_pose=T0, matcher=GivenMatcher(WallMatches(wall)),
                                              refinement_capture=capture, options={**OPTIONS, **options}))
    res = m.estimate(wall.ref, wall.query, observers)
    assert res.status == "ok", res.reason
    return res, m


@pytest.fixture(scope="module")
def runs(wall):
    """The four solves; the regridded one from the offset with a ``Recorder`` and a
    ``RefinementCapture`` attached (``observed``: (recorder, capture, method))."""
    from nerfels.solve.events import Recorder

    T_gt = nearest_rigid(wall.T_gt)
    T_off = perturb_pose(T_gt, 0.02, 0.5, 7)
    out = {}
    for k in (0, 3):
        for name, T0 in (("gt", T_gt), ("off", T_off)):
            if (k, name) != (3, "off"):
                out[k, name] = _estimate(wall, T0, regrid=k)[0]
    rec, cap = Recorder(), RefinementCapture()
    out[3, "off"], m = _estimate(wall, T_off, observers=[rec], capture=cap, regrid=3)
    return T_gt, T_off, out, (rec, cap, m)


def _err_deg(T, T_gt):
    return pose_errors_np(T, T_gt)[1]


def test_regridding_removes_the_start_dependence_on_exact_data(runs):
    T_gt, T_off, out, observed = runs
    e = {key: _err_deg(r.T_query_ref, T_gt) for key, r in out.items()}
    apart = {k: _err_deg(out[k, "gt"].T_query_ref, out[k, "off"].T_query_ref) for k in (0, 3)}
    # the measured figures (module docstring), with margins
    assert e[0, "off"] > 0.15 and apart[0] > 0.15  # without regridding the offset start holds its end
    assert e[3, "gt"] <= e[0, "gt"] + 0.005 and e[3, "off"] <= 0.5 * e[0, "off"]
    assert e[3, "gt"] < 0.05 and e[3, "off"] < 0.05
    assert apart[3] <= 0.25 * apart[0] and apart[3] < 0.05
    for name in ("gt", "off"):
        rg = out[3, name].extras["regrid"]
        assert rg["stop"] == "converged" and 1 <= rg["n_rounds"] <= 3
        last = rg["rounds"][-1]
        assert last["moved_deg"] < rg["regrid_tol_deg"] and last["moved_m"] < rg["regrid_tol_m"]
        assert all(r["rechosen"] and r["cost_end"] <= r["cost_start"] * (1 + 1e-9) for r in rg["rounds"])
        # iterations: the first solve's and every round's
        assert out[3, name].extras["iterations"] == rg["first"]["iterations"] + sum(r["iterations"]
                                                                                     for r in rg["rounds"])
        np.testing.assert_array_equal(out[3, name].T_query_ref, np.asarray(last["T_query_ref"]))
        assert out[3, name].extras["refine"]["iterations"] == last["iterations"]  # the kept round's summary
        # the first solve is the regrid=0 solve from the same start: its iterations and its
        # starting loss are the run's, bit for bit; the final loss is the kept round's (session 18)
        assert rg["first"]["iterations"] == out[0, name].extras["iterations"]
        assert out[3, name].extras["loss_initial"] == out[0, name].extras["loss_initial"]
        assert out[3, name].extras["loss_final"] == out[3, name].extras["refine"]["loss_final"]


def test_the_end_is_a_fixed_point(wall, runs):
    """One more regrid and solve from the loop's end, by hand: the pose moves by less than the
    tolerance (the pixels chosen at the end are the objective the end is the minimum of)."""
    from nerfels.methods.refine import JointRefinement
    from nerfels.solve.regrid import RegridConfig, choose_pixels_at, pose_moved

    T_gt, T_off, out, (_, cap, m) = runs
    T_end = out[3, "off"].T_query_ref
    assert choose_pixels_at(cap.patch_model, T_end)
    st = dataclasses.replace(cap.st, pnp=dataclasses.replace(cap.st.pnp, T_query_ref=T_end))
    again, _ = JointRefinement(m.joint).solve(st, cap.query, cap.patch_model)
    dr, dt = pose_moved(T_end, again.T_query_ref)
    tol = RegridConfig()
    assert dr < tol.regrid_tol_deg and dt < tol.regrid_tol_m, (dr, dt)


def test_regrid_0_is_the_option_left_out(wall, runs):
    T_gt, T_off, out, observed = runs
    plain, _ = _estimate(wall, T_off)
    np.testing.assert_array_equal(plain.T_query_ref, out[0, "off"].T_query_ref)
    assert plain.extras["iterations"] == out[0, "off"].extras["iterations"]
    assert "regrid" not in plain.extras and "regrid" not in out[0, "off"].extras
    assert plain.extras["loss_final"] == out[0, "off"].extras["loss_final"]


def test_observers_see_every_round(wall, runs, tmp_path):
    from nerfels.solve.events import Recorder, StageEnd, StageStart

    T_gt, T_off, out, observed = runs
    rec, _, _ = observed
    res = out[3, "off"]
    plain, _ = _estimate(wall, T_off, regrid=3)
    np.testing.assert_array_equal(plain.T_query_ref, res.T_query_ref)  # observers change nothing
    rg = res.extras["regrid"]
    starts = [e for e in rec.events if isinstance(e, StageStart) and e.stage == "refine"]
    ends = [e for e in rec.events if isinstance(e, StageEnd) and e.stage == "refine"]
    assert len(starts) == len(ends) == 1 + rg["n_rounds"]
    assert "regrid_round" not in starts[0].info and [s.info["regrid_round"] for s in starts[1:]] == \
        list(range(1, rg["n_rounds"] + 1))
    assert [e.result["regrid_round"] for e in ends[1:]] == list(range(1, rg["n_rounds"] + 1))
    np.testing.assert_array_equal(ends[-1].T_query_ref, res.T_query_ref)
    # each solve's steps: its iterations + 1 evaluations
    assert len(rec.steps("refine")) == res.extras["iterations"] + 1 + rg["n_rounds"]
    again = Recorder.load(rec.save(tmp_path / "run.npz"))
    assert [e.info.get("regrid_round") for e in again.events if isinstance(e, StageStart)] == \
        [s.info.get("regrid_round") for s in starts]


@pytest.mark.parametrize("value, words", [(-1, "RegridConfig.regrid must be an integer in [0, 20], got -1"),
                                          (21, "must be at most 20"), ("2.5", "expected an integer, got '2.5'"),
                                          ("many", "expected an integer, got 'many'")])
def test_bad_values_are_refused_when_the_method_is_built(value, words):
    for method in ("simulated", "planar"):
        with pytest.raises(ConfigError) as e:
            get_method(method, MethodContext(features="gt", options={"regrid": value}))
        msg = str(e.value)
        assert msg.startswith(f"{method} option 'regrid': ") and words in msg and "\n" not in msg
    with pytest.raises(ConfigError, match="simulated option 'regrid_tol_deg': .*got 0.0"):
        get_method("simulated", MethodContext(features="gt", options={"regrid_tol_deg": 0}))
    with pytest.raises(ConfigError, match="regrid"):
        get_method("direct", MethodContext(features="gt", options={"regrid": 2}))


def test_rounds_from_pnp_solve_the_finest_level_with_the_keypoint_scale_of_pnps_pose(wall):
    """Under ``blur_sigmas`` the first solve runs coarse to fine and each round the finest level
    alone (a round has no blurred level inputs: a blurred one would be refused); with the
    keypoints on, every solve's ``sigma_px`` is measured at PnP's own pose, as at any start, not
    at the round's start (a run from PnP, where nothing else keeps PnP's pose; session 18)."""
    from nerfels.solve.events import Recorder, StageEnd, StageStart

    rec = Recorder()
    res, _ = _estimate(wall, None, observers=[rec], regrid=2, reprojection=True, blur_sigmas="2,0")
    rg = res.extras["regrid"]
    assert rg["n_rounds"] >= 1 and rg["rounds"][0]["moved_deg"] > 0
    starts = [e for e in rec.events if isinstance(e, StageStart) and e.stage == "refine"]
    ends = [e for e in rec.events if isinstance(e, StageEnd) and e.stage == "refine"]
    rounds = [e for e in ends if "regrid_round" in e.result]
    assert len(rounds) == rg["n_rounds"] and len(ends) > len(rounds)
    round_starts = [s for s in starts if "regrid_round" in s.info]
    assert len(round_starts) == rg["n_rounds"] and len(starts) > len(round_starts)
    assert all(s.config["joint"]["blur_sigmas"] == [] for s in round_starts)
    assert starts[0].config["joint"]["blur_sigmas"] == [2.0, 0.0]
    first = ends[0].result["sigma_px"]
    assert first > 0 and all(e.result["sigma_px"] == first for e in rounds)
