"""``nerfels.pipeline``: one pair opened, its method built once and solved, on a tiny
synthetic sequence with exact poses.  The pair's ground truth is the frames' poses
composed; a pair solved through the pipeline is bit-identical to the method run by
hand; matched once, the method solves with exactly those matches (same seed, same
noisy keypoints, same pose); a given initial pose is where the refinement starts;
methods prepared for a compare share one set of matches and one start; and bad input
is a ConfigError naming the frame, the method or the pose."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.geometry.numpy_ops import invert_pose, nearest_rigid, pose_errors_np
from nerfels.methods import MethodContext, get_method
from nerfels.pipeline import MethodSpec, Pair, open_pair, prepare_compare, prepare_pair
from nerfels.solve.events import Recorder, StageStart

W, H = 96, 72


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory) -> Path:
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("pipeline") / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=3, width=W, height=H), progress=False)
    return root


def _pose_file(root: Path, name: str) -> np.ndarray:  # [4, 4] T_world_cam as written by the generator
    return np.loadtxt(root / f"{name}.pose.txt")


def test_open_pair_names_indices_and_ground_truth(seq_path):
    from nerfels.data.readers import open_sequence

    seq = open_sequence(seq_path)
    by_name = open_pair(seq_path, "frame-000000", "frame-000002")
    by_index = open_pair(seq, "0", "-1")  # a sequence or its folder; indices as --ref / --query take them
    assert (by_name.ref.name, by_name.query.name) == (by_index.ref.name, by_index.query.name) == (
        "frame-000000", "frame-000002")
    # T_query_ref = inv(T_world_query) @ T_world_ref, from the pose files on disk
    T = np.linalg.inv(_pose_file(seq_path, "frame-000002")) @ _pose_file(seq_path, "frame-000000")
    np.testing.assert_allclose(by_name.T_query_ref_gt, T, atol=1e-9)
    np.testing.assert_array_equal(by_name.T_query_ref_gt, by_index.T_query_ref_gt)
    # errors against it: zero at the truth, the offset's norm and angle off it
    assert by_name.errors(T) == pytest.approx((0.0, 0.0), abs=1e-6)
    off = T.copy()
    off[:3, 3] += [0.03, 0.0, -0.04]
    assert by_name.errors(off) == pytest.approx((0.05, 0.0), abs=1e-6)
    assert by_name.errors(None) is None
    assert Pair(by_name.ref, by_name.query).errors(T) is None  # no ground truth: no errors
    nan_query = type(by_name.query)(**{**by_name.query.__dict__, "T_world_cam": np.full((4, 4), np.nan)})
    assert Pair.of(by_name.ref, nan_query).T_query_ref_gt is None  # never a NaN ground truth


def test_find_frame_errors_name_the_frame_and_the_folder(seq_path):
    from nerfels.data.readers import open_sequence

    seq = open_sequence(seq_path)
    assert seq.find_frame("frame-000001").name == "frame-000001"
    assert seq.find_frame("2").name == seq.find_frame("-1").name == "frame-000002"
    for bad in ("nope", "3", "-4", "1.0", ""):
        with pytest.raises(ConfigError, match=rf"frame {bad!r} is not in {seq_path} \(3 frames, e\.g\. "
                                              r"frame-000000, frame-000001, frame-000002\)"):
            seq.find_frame(bad)
    with pytest.raises(ConfigError, match="'nope'"):
        open_pair(seq_path, "0", "nope")


def test_a_pair_solved_through_the_pipeline_is_the_method_run_by_hand(seq_path):
    context = MethodContext(features="gt", keypoint_noise_px=1.5, seed=3)
    pair = open_pair(seq_path, "0", "1")
    run = prepare_pair(pair, MethodSpec("pnp", context))
    got = run.estimate()
    want = get_method("pnp", context).estimate(pair.ref, pair.query)
    assert got.status == want.status == "ok" and run.matches is None and run.nerfel_radius is None
    np.testing.assert_array_equal(got.T_query_ref, want.T_query_ref)
    assert got.n_inliers == want.n_inliers and got.n_matches == want.n_matches
    t, r = pose_errors_np(got.T_query_ref, pair.T_query_ref_gt)
    assert pair.errors(got.T_query_ref) == (float(t), float(r)) and t > 0  # noise moved it off the truth


def test_matched_once_the_method_solves_with_those_matches(seq_path):
    """With keypoint noise the matches depend on the pair's seed: matched once, the
    refinement solves with the same noisy keypoints and ends at the same pose."""
    context = MethodContext(features="gt", keypoint_noise_px=2.0, options={"iters": 3})
    pair = open_pair(seq_path, "0", "1")
    fresh = prepare_pair(pair, MethodSpec("planar", context)).estimate()
    run = prepare_pair(pair, MethodSpec("planar", context), match_once=True)
    assert run.matches is not None and len(run.matches) >= 10
    once = run.estimate()
    assert once.status == fresh.status == "ok" and once.n_matches == len(run.matches)
    np.testing.assert_array_equal(once.T_query_ref_init, fresh.T_query_ref_init)
    np.testing.assert_array_equal(once.T_query_ref, fresh.T_query_ref)
    # the noisy query keypoints are off the exact ones (the noise was drawn), by about 2 px
    exact = prepare_pair(pair, MethodSpec("planar", MethodContext(features="gt")), match_once=True).matches
    assert len(exact) == len(run.matches)
    d = np.linalg.norm(run.matches.xy_query - exact.xy_query, axis=1)
    assert 1.0 < float(np.median(d)) < 4.0


def test_a_given_initial_pose_is_where_the_refinement_starts(seq_path):
    pair = open_pair(seq_path, "0", "1")
    T0 = pair.T_query_ref_gt.copy()
    T0[:3, 3] += [0.04, -0.02, 0.01]
    rec = Recorder()
    spec = MethodSpec("planar", MethodContext(features="gt", options={"iters": 2}), T_query_ref_init=T0)
    res = prepare_pair(pair, spec).estimate([rec])
    assert res.status == "ok"
    # the given pose projected onto SE(3) (the text pose files are rigid to ~1e-9 only)
    np.testing.assert_array_equal(res.T_query_ref_init, nearest_rigid(T0))
    np.testing.assert_allclose(res.T_query_ref_init, T0, atol=1e-8)
    start = [e for e in rec.events if isinstance(e, StageStart) and e.stage == "refine"]
    assert len(start) == 1
    np.testing.assert_array_equal(start[0].T_query_ref, nearest_rigid(T0))
    with pytest.raises(ConfigError, match="method 'pnp' has no PnP stage"):
        prepare_pair(pair, MethodSpec("pnp", MethodContext(features="gt"), T_query_ref_init=T0))
    bad = invert_pose(T0)
    bad[0, 0] = np.nan
    with pytest.raises(ConfigError, match=r"finite \[4, 4\]"):
        prepare_pair(pair, MethodSpec("planar", MethodContext(features="gt"), T_query_ref_init=bad))
    with pytest.raises(ConfigError, match="unknown method 'nope'"):
        prepare_pair(pair, MethodSpec("nope"))


def test_compare_runs_share_the_matches_and_the_start(seq_path):
    """``prepare_compare``: one ``PnPMemo`` for every run (the same matches object, the
    noisy keypoints drawn once), every refining run starting at the first one's PnP pose
    (a ``pnp`` run is that pose), each run equal to its method run by hand from that
    start; a given start replaces PnP's; bad method lists are refused."""
    context = MethodContext(features="gt", keypoint_noise_px=2.0, options={"iters": 3})
    pair = open_pair(seq_path, "0", "1")
    context = MethodContext(features="gt", keypoint_noise_px=2.0, options={"iters": 3, "ransac_px": 6})
    runs = prepare_compare(pair, MethodSpec("planar", context), ["pnp", "planar", "colour"])
    assert runs["pnp"].spec.context.options == {"ransac_px": 6}  # the PnP settings of the shared options
    assert list(runs) == ["pnp", "planar", "colour"] and [r.spec.name for r in runs.values()] == list(runs)
    assert runs["pnp"].matches is not None and all(r.matches is runs["pnp"].matches for r in runs.values())
    results = {m: r.estimate() for m, r in runs.items()}
    assert all(r.status == "ok" for r in results.values())
    T_start = results["pnp"].T_query_ref
    for m in ("planar", "colour"):
        np.testing.assert_array_equal(results[m].T_query_ref_init, T_start)
        by_hand = get_method(m, MethodContext(features="gt", keypoint_noise_px=2.0, options=context.options,
                                              initial_pose=T_start)).estimate(pair.ref, pair.query)
        np.testing.assert_array_equal(results[m].T_query_ref, by_hand.T_query_ref)
    T0 = pair.T_query_ref_gt.copy()
    T0[:3, 3] += [0.04, -0.02, 0.01]
    given = prepare_compare(pair, MethodSpec("planar", context, T_query_ref_init=T0), ["planar", "pnp"])
    np.testing.assert_array_equal(given["planar"].estimate().T_query_ref_init, nearest_rigid(T0))  # on SE(3)
    np.testing.assert_array_equal(given["pnp"].estimate().T_query_ref, T_start)  # PnP itself
    for bad, match in ((["planar", "planar"], "each method once"), ([], "each method once"),
                       (["pnp"], "a refining method besides pnp")):
        with pytest.raises(ConfigError, match=match):
            prepare_compare(pair, MethodSpec("planar", context), bad)
    with pytest.raises(ConfigError, match="options for dense, which is not compared"):
        prepare_compare(pair, MethodSpec("planar", context), ["planar", "colour"], options={"dense": {}})
    with pytest.raises(ConfigError, match="unknown pnp option 'iters'"):  # a method's own options are its own
        prepare_compare(pair, MethodSpec("planar", context), ["planar", "pnp"], options={"pnp": {"iters": 3}})
