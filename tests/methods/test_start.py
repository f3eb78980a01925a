"""``MethodContext.start`` / ``--start pnp|gt`` and the projection of a given start onto
SE(3) (issue 20, item 1), on exact ``gt`` matches of a small synthetic sequence whose
pose files are written with few digits (a rotation orthonormal to ~5e-6 only, as
HoloLens' float32 ``poses.txt``: the solver refused such a ground-truth start).

Checked: ``nearest_rigid`` is the polar factor (nearest rotation, identity on a rigid
input, refuses a matrix that is no rigid transform); a ground-truth start is the
projected truth (zero initial error, a zero-iteration refinement returns it); a
perturbation under ``start="gt"`` moves the truth by exactly its size; ``pnp`` and an
unknown start are refused; a frame without a pose fails the pair with the reason; the
harness writes the start into the run's config (and only when it is not PnP's); and
``nerfels solve --start gt`` reports zero initial error."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.eval.basin import basin_centre
from nerfels.geometry.numpy_ops import is_rigid, nearest_rigid, pose_errors_np, relative_pose
from nerfels.methods import MethodContext, get_method
from nerfels.methods.pnp import GroundTruthStart

W, H = 120, 90


def _skewed(T: np.ndarray, eps: float, seed: int) -> np.ndarray:
    """``T`` with its rotation multiplied by ``I + eps S`` (``S`` symmetric, entries ~1): a
    pose read from a file of limited precision (max |R^T R - I| ~ 2 eps)."""
    S = np.random.default_rng(seed).normal(size=(3, 3))
    out = np.asarray(T, np.float64).copy()
    out[:3, :3] = out[:3, :3] @ (np.eye(3) + eps * (S + S.T) / 2)
    return out


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """Two frames of a synthetic sequence with their poses skewed by 5e-6."""
    from nerfels.data import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("start")
    seq = open_sequence(write_synthetic_sequence(root / "seq", SynthConfig(frames=2, width=W, height=H),
                                                 progress=False))
    ref, query = seq[0], seq[1]
    exact = relative_pose(ref.T_world_cam, query.T_world_cam)
    ref = dataclasses.replace(ref, T_world_cam=_skewed(ref.T_world_cam, 5e-6, 1))
    query = dataclasses.replace(query, T_world_cam=_skewed(query.T_world_cam, 5e-6, 2))
    return ref, query, exact


def test_nearest_rigid_is_the_nearest_rotation():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=3).as_matrix()
    T[:3, 3] = [0.3, -1.2, 2.0]
    np.testing.assert_array_equal(nearest_rigid(T), T)  # a rigid input is kept, bit for bit
    skew = _skewed(T, 5e-6, 4)
    assert not is_rigid(skew, tol=1e-6)[0]
    P = nearest_rigid(skew)
    assert is_rigid(P, tol=1e-12)[0] and P.dtype == np.float64
    np.testing.assert_array_equal(P[:3, 3], skew[:3, 3])
    # nearest in the Frobenius norm: no rotation near it is nearer to the skewed matrix
    d = np.linalg.norm(P[:3, :3] - skew[:3, :3])
    for _ in range(50):
        R = Rotation.from_rotvec(rng.normal(size=3) * 1e-5).as_matrix() @ P[:3, :3]
        assert np.linalg.norm(R - skew[:3, :3]) >= d
    # float32 file values
    P32 = nearest_rigid(T.astype(np.float32))
    assert is_rigid(P32, tol=1e-12)[0] and np.abs(P32 - T).max() < 1e-6
    for bad, why in ((np.diag([1.01, 1, 1, 1]), "not orthonormal"), (np.diag([-1.0, 1, 1, 1]), "determinant"),
                     (np.full((4, 4), np.nan), "nan"), (np.eye(3), "shape")):
        with pytest.raises(ValueError, match=why):
            nearest_rigid(bad)


def test_the_solver_refused_the_skewed_truth_and_a_gt_start_takes_it(frames):
    ref, query, exact = frames
    T_gt = relative_pose(ref.T_world_cam, query.T_world_cam)
    assert not is_rigid(T_gt, tol=1e-6)[0]  # what refine_pose refused before (issue 20)
    m = get_method("planar", MethodContext(features="gt", start="gt", options={"iters": 0, "patch_size": 8}))
    assert isinstance(m.pnp, GroundTruthStart)
    res = m.estimate(ref, query)
    assert res.status == "ok", res.reason
    np.testing.assert_allclose(res.T_query_ref_init, nearest_rigid(T_gt), atol=1e-15)
    assert is_rigid(res.T_query_ref_init, tol=1e-12)[0]
    t, r = pose_errors_np(res.T_query_ref_init, T_gt)
    assert t < 1e-12 and r < 1e-3  # the projection moves the rotation by ~1e-5 deg only
    np.testing.assert_array_equal(res.T_query_ref, res.T_query_ref_init)  # no iteration: the start
    assert res.extras["start"] == "gt"
    # the given-pose path projects too (the viewer's gizmo, MethodSpec.T_query_ref_init)
    fixed = get_method("planar", MethodContext(features="gt", initial_pose=T_gt, options={"iters": 0}))
    np.testing.assert_allclose(fixed.estimate(ref, query).T_query_ref_init, nearest_rigid(T_gt), atol=1e-15)
    with pytest.raises(ConfigError, match="initial pose is not a rigid transform: rotation part is not orthonormal"):
        get_method("planar", MethodContext(features="gt", initial_pose=np.diag([1.1, 1, 1, 1])))


def test_a_refinement_from_the_truth_stays_there_on_exact_data(frames):
    """Exact matches, exact depth: the reprojection term's minimum is the (exact) truth,
    so an LM run of that term alone from the gt start ends within float noise of it."""
    ref, query, exact = frames
    m = get_method("planar", MethodContext(features="gt", start="gt",
                                           options={"preset": "noise", "lambda_photo": 0, "patch_size": 8,
                                                    "iters": 5}))
    res = m.estimate(ref, query)
    assert res.status == "ok"
    t, r = pose_errors_np(res.T_query_ref, exact)
    assert t < 1e-4 and r < 1e-2


def test_perturbation_moves_the_truth_and_bad_starts_are_refused(frames):
    ref, query, exact = frames
    m = get_method("planar", MethodContext(features="gt", start="gt",
                                           options={"iters": 0, "init_perturb_m": 0.02, "init_perturb_deg": 1.5}))
    res = m.estimate(ref, query)
    t, r = pose_errors_np(res.T_query_ref_init, nearest_rigid(relative_pose(ref.T_world_cam, query.T_world_cam)))
    assert t == pytest.approx(0.02, abs=1e-12) and r == pytest.approx(1.5, abs=1e-9)
    with pytest.raises(ConfigError, match="method 'pnp' has no PnP stage"):
        get_method("pnp", MethodContext(features="gt", start="gt"))
    with pytest.raises(ConfigError, match=r"--start truth: no such file \(a start is pnp, gt or a pose file\)"):
        get_method("planar", MethodContext(features="gt", start="truth"))
    # a query without a pose (the gt features need one: they match on the posed frame)
    pnp = get_method("pnp", MethodContext(features="gt"))

    class PosedMatches:
        def solve(self, ref_, query_):
            return pnp.solve(ref_, query)

    no_pose = dataclasses.replace(query, T_world_cam=np.full((4, 4), np.nan))
    st = GroundTruthStart(PosedMatches()).solve(ref, no_pose)
    assert not st.pnp.ok and st.pnp.reason == f"--start gt: frame {query.name} has no ground-truth pose"


def test_the_run_config_records_the_start():
    from nerfels.eval.harness import _context_from_config, run_config

    plain = run_config("planar", MethodContext(), None)
    assert "start" not in plain  # files written before --start stay resumable
    gt = run_config("planar", MethodContext(start="gt"), None)
    assert gt["start"] == "gt" and {k: v for k, v in gt.items() if k != "start"} == plain
    assert _context_from_config(gt).start == "gt" and _context_from_config(plain).start == "pnp"
    assert MethodContext(start="gt") != MethodContext()  # another run, not equal


def test_cli_solve_and_eval_start_at_the_truth(tmp_path, capsys):
    from nerfels.cli import main
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    seq = write_synthetic_sequence(tmp_path / "seq", SynthConfig(frames=2, width=W, height=H), progress=False)
    args = ["solve", str(seq), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt",
            "--keypoint-noise", "2", "--option", "iters=0", "--json"]
    assert main(args + ["--start", "gt"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["errors"]["initial"]["t_err_m"] < 1e-9 and rep["errors"]["final"]["r_err_deg"] < 1e-4
    assert rep["start"] == "gt"
    assert main(args) == 0  # PnP's start on noisy keypoints: an error
    assert json.loads(capsys.readouterr().out)["errors"]["initial"]["t_err_m"] > 1e-4
    (tmp_path / "pairs.csv").write_text("ref,query,overlap,rot_deg,trans_m\nframe-000000,frame-000001,0.5,1,0.1\n")
    out = tmp_path / "run"
    assert main(["eval", str(seq), "--pairs", str(tmp_path / "pairs.csv"), "--method", "planar", "--features", "gt",
                 "--keypoint-noise", "2", "--option", "iters=0", "--start", "gt", "--out", str(out),
                 "--no-progress"]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["config"]["start"] == "gt"
    (rec,) = doc["pairs"]
    assert rec["t_err_m"] < 1e-9 and rec["r_err_deg"] < 1e-4  # the drift from the truth, none here


def test_cli_basin_maps_the_basin_around_the_truth(tmp_path, capsys):
    """``nerfels basin --start gt``: the grid is centred on the (projected) truth, so the
    zero-size cell's start is the truth even under keypoint noise, and basin.json says so."""
    from nerfels.cli import main
    from nerfels.data.readers import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    seq = write_synthetic_sequence(tmp_path / "seq", SynthConfig(frames=2, width=W, height=H), progress=False)
    out = tmp_path / "basin"
    assert main(["basin", str(seq), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt",
                 "--keypoint-noise", "2", "--option", "iters=1", "--grid", "2", "--per-cell", "1", "--max-t", "0.05",
                 "--max-r", "2", "--start", "gt", "--no-progress", "--out", str(out)]) == 0
    doc = json.loads((out / "basin.json").read_text())
    s = open_sequence(seq)
    T_gt = nearest_rigid(relative_pose(s[0].T_world_cam, s[1].T_world_cam))
    assert doc["start"] == "gt"
    # the grid's centre, under the key that names it for what it is (not PnP's pose)
    np.testing.assert_allclose(doc["T_query_ref_start"], T_gt, atol=1e-12)
    assert "T_query_ref_pnp" not in doc and "pnp_errors" not in doc
    T_c, err = basin_centre(doc)
    np.testing.assert_allclose(T_c, T_gt, atol=1e-12)
    assert err["t_err_m"] < 1e-9 and err["r_err_deg"] < 1e-4
    (zero,) = [r for r in doc["runs"] if r["t_init_m"] == 0 and r["r_init_deg"] == 0]
    np.testing.assert_allclose(zero["T_query_ref_init"], T_gt, atol=1e-12)
    far = [r for r in doc["runs"] if r["t_init_m"] > 0]
    assert all(pose_errors_np(np.array(r["T_query_ref_init"]), T_gt)[0] == pytest.approx(0.05, abs=1e-9)
               for r in far)


def test_a_compare_from_the_truth_keeps_pnp_its_own(tmp_path):
    """``nerfels record --method planar --method pnp --start gt`` (``prepare_compare``): the
    refining run starts at the truth, the pnp run is PnP itself."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence
    from nerfels.pipeline import MethodSpec, open_pair, prepare_compare

    seq = write_synthetic_sequence(tmp_path / "seq", SynthConfig(frames=2, width=W, height=H), progress=False)
    pair = open_pair(seq, "0", "1")
    ctx = MethodContext(features="gt", keypoint_noise_px=2.0, start="gt", options={"iters": 0})
    runs = prepare_compare(pair, MethodSpec("planar", ctx), ["planar", "pnp"])
    res = {m: r.estimate() for m, r in runs.items()}
    np.testing.assert_allclose(res["planar"].T_query_ref_init, nearest_rigid(pair.T_query_ref_gt), atol=1e-15)
    assert pair.errors(res["pnp"].T_query_ref)[0] > 1e-4  # noisy keypoints: PnP is off the truth
