"""``nerfels.methods.memo.PnPMemo`` (``MethodContext.pnp_memo``), the one way matches
and PnP are reused: a method built again with other refinement options (solver, lambda,
iterations) reuses the matches and PnP of the first build -- the feature pipeline and
RANSAC run once -- and returns exactly the pose a fresh build with those options
returns; another feature setting, keypoint noise or frame content computes afresh; a
given start moves the reused PnP pose; the detectors' matches are keyed on the image
alone (other intrinsics or depth reuse them, PnP recomputes); the matches round-trip
through the folder (``root``) bit for bit, first-layout files included; on a real
HoloLens pair with SIFT the reused matches and poses are a fresh run's."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from nerfels.methods import MethodContext, get_method
from nerfels.methods.memo import PnPMemo


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from nerfels.data import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("memo")
    return open_sequence(write_synthetic_sequence(root / "seq", SynthConfig(frames=3, width=160, height=120),
                                                  progress=False))


@pytest.fixture(autouse=True)
def _one_thread():
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny problems: two threads fighting over shared cores are 3x slower
    yield
    torch.set_num_threads(before)


def _context(memo=None, noise=1.0, **options) -> MethodContext:
    return MethodContext(features="gt", keypoint_noise_px=noise, options={"iters": 6, **options}, pnp_memo=memo)


def _same_result(a, b) -> None:
    assert a.status == b.status == "ok"
    np.testing.assert_array_equal(a.T_query_ref, b.T_query_ref)
    np.testing.assert_array_equal(a.T_query_ref_init, b.T_query_ref_init)
    assert (a.n_matches, a.n_inliers) == (b.n_matches, b.n_inliers)


def test_a_changed_solver_reuses_matches_and_pnp_and_equals_a_fresh_run(seq, pnp_calls):
    memo = PnPMemo()
    ref, query = seq[0], seq[1]
    adam = get_method("planar", _context(memo, solver="adam")).estimate(ref, query)
    assert pnp_calls == {"match": 1, "pnp": 1} and (memo.hits, memo.misses) == (0, 1)
    lm = get_method("planar", _context(memo, solver="lm", weighting="noise", lambda_photo=10.0)).estimate(ref, query)
    assert pnp_calls == {"match": 1, "pnp": 1} and (memo.hits, memo.misses) == (1, 1)
    assert lm.seconds["features"] == 0.0 and lm.seconds["pnp"] == 0.0 and lm.seconds["refine"] > 0
    colour = get_method("colour", _context(memo, solver="lm")).estimate(ref, query)  # another method, same PnP
    assert pnp_calls == {"match": 1, "pnp": 1} and memo.hits == 2

    fresh = {k: get_method(m, _context(**o)).estimate(ref, query) for k, (m, o) in {
        "adam": ("planar", {"solver": "adam"}),
        "lm": ("planar", {"solver": "lm", "weighting": "noise", "lambda_photo": 10.0}),
        "colour": ("colour", {"solver": "lm"})}.items()}
    assert pnp_calls == {"match": 4, "pnp": 4}  # the fresh runs match and solve PnP each time
    _same_result(adam, fresh["adam"])
    _same_result(lm, fresh["lm"])
    _same_result(colour, fresh["colour"])
    assert not np.array_equal(adam.T_query_ref, lm.T_query_ref)  # the option did change the refinement


def test_features_noise_and_pnp_options_miss_and_compute_afresh(seq, pnp_calls):
    memo = PnPMemo()
    ref, query = seq[0], seq[1]
    get_method("planar", _context(memo)).estimate(ref, query)
    noisy = get_method("planar", _context(memo, noise=3.0)).estimate(ref, query)
    assert pnp_calls == {"match": 2, "pnp": 2} and memo.misses == 2
    _same_result(noisy, get_method("planar", _context(noise=3.0)).estimate(ref, query))
    get_method("planar", _context(memo, ransac_px=7.5)).estimate(ref, query)  # PnP's own option
    assert pnp_calls["pnp"] == 4 and memo.misses == 3
    get_method("planar", _context(memo)).estimate(ref, seq[2])  # another pair
    assert memo.misses == 4
    get_method("planar", _context(memo, iters=3)).estimate(ref, query)  # a refinement option: a hit
    assert memo.hits == 1 and memo.misses == 4
    # the same name with other pixels (a reopened, changed sequence) is not the same pair
    changed = dataclasses.replace(query, rgb=np.ascontiguousarray(query.rgb[:, ::-1]))
    get_method("planar", _context(memo)).estimate(ref, changed)
    assert memo.misses == 5 and memo.hits == 1


def test_the_key_holds_every_input_of_the_pnp_stage(seq, pnp_calls):
    """Stale-key class: the base seed (the pair's RANSAC and keypoint-noise draws derive
    from it), a lift option and a confidence option each miss, and each answer equals a
    fresh build's."""
    memo = PnPMemo()
    ref, query = seq[0], seq[1]
    get_method("planar", _context(memo)).estimate(ref, query)
    variants = [dataclasses.replace(_context(memo), seed=5), _context(memo, lift_interpolation="nearest"),
                _context(memo, lift_max_relative_range=0.01), _context(memo, accept_min_cells=1)]
    for i, ctx in enumerate(variants, start=2):
        got = get_method("planar", ctx).estimate(ref, query)
        assert memo.misses == i and memo.hits == 0, ctx
        _same_result(got, get_method("planar", dataclasses.replace(ctx, pnp_memo=None)).estimate(ref, query))


def test_a_given_start_moves_the_reused_pnp_pose(seq, pnp_calls):
    from nerfels.solve.joint import perturb_pose

    memo = PnPMemo()
    ref, query = seq[0], seq[1]
    first = get_method("planar", _context(memo)).estimate(ref, query)
    start = perturb_pose(first.T_query_ref_init, 0.05, 2.0, 3)
    ctx = dataclasses.replace(_context(memo), initial_pose=start)
    moved = get_method("planar", ctx).estimate(ref, query)
    assert memo.hits == 1 and pnp_calls["pnp"] == 1
    np.testing.assert_array_equal(moved.T_query_ref_init, start)
    _same_result(moved, get_method("planar", dataclasses.replace(ctx, pnp_memo=None)).estimate(ref, query))
    # the memo's size bounds what it keeps
    small = PnPMemo(size=1)
    for q in (seq[1], seq[2]):
        get_method("planar", _context(small)).estimate(ref, q)
    assert len(small) == 1
    with pytest.raises(ValueError, match="size"):
        PnPMemo(size=-1)
    none_kept = PnPMemo(size=0)  # keeps nothing: every solve computes
    for _ in range(2):
        get_method("planar", _context(none_kept)).estimate(ref, seq[1])
    assert (none_kept.hits, none_kept.misses, len(none_kept)) == (0, 2, 0)


def _replace(frame, **fields):
    return dataclasses.replace(frame, **fields)


def test_the_detectors_key_on_the_image_and_gt_on_every_field(seq, monkeypatch):
    """Other intrinsics (``--intrinsics``) or another depth map leave a detector's
    matches to reuse, but not PnP (the lift and the projection read them); ``gt`` reads
    them all, so it misses; other pixels miss for both."""
    from nerfels.features import get_features
    from nerfels.features.sift import SiftPipeline

    calls = {"sift": 0}
    real = SiftPipeline.match_pair

    def counting(self, *a, **kw):
        calls["sift"] += 1
        return real(self, *a, **kw)

    monkeypatch.setattr(SiftPipeline, "match_pair", counting)
    ref, query = seq[0], seq[1]
    K2 = np.array(query.K, np.float64)
    K2[0, 0] *= 1.05
    other_K = _replace(query, K=K2)
    other_depth = _replace(ref, depth=ref.depth * np.float32(1.01))
    memo = PnPMemo()
    ctx = MethodContext(features="sift", pnp_memo=memo)
    stage = get_method("planar", dataclasses.replace(ctx, options={"iters": 1})).pnp
    a = stage.solve(ref, query)
    b = stage.solve(ref, other_K)
    c = stage.solve(other_depth, query)
    assert calls["sift"] == 1 and (memo.match_hits, memo.match_misses) == (2, 1)
    assert b.matches is a.matches and c.matches is a.matches
    assert (memo.hits, memo.misses) == (0, 3)  # PnP depends on K and depth: computed each time
    fresh = get_method("planar", MethodContext(features="sift", options={"iters": 1})).pnp
    for got, (r, q) in ((b, (ref, other_K)), (c, (other_depth, query))):
        want = fresh.solve(r, q)
        np.testing.assert_array_equal(got.pnp.T_query_ref, want.pnp.T_query_ref)
        np.testing.assert_array_equal(got.inliers, want.inliers)
    assert not np.array_equal(b.pnp.T_query_ref, a.pnp.T_query_ref)  # the intrinsics did change PnP
    stage.solve(ref, _replace(query, rgb=np.ascontiguousarray(query.rgb[::-1])))  # other pixels
    assert calls["sift"] == 4 and memo.match_misses == 2  # (2 fresh solves above counted too)

    gt = get_features("gt")
    gmemo = PnPMemo()
    face = gmemo.wrap(gt)
    face.match_pair(ref, query, np.random.default_rng(1))
    face.match_pair(ref, other_K, np.random.default_rng(1))
    face.match_pair(other_depth, query, np.random.default_rng(1))
    assert (gmemo.match_hits, gmemo.match_misses) == (0, 3)


def test_matches_round_trip_through_the_folder(seq, tmp_path):
    """Written by one memo, read by another (another process's view): the same arrays
    and dtypes, the generator left where the computation leaves it; a first-layout file
    (keyed on every frame field) answers a detector and is re-stored under its key; a
    torn file is a miss and is rewritten."""
    from nerfels.features import get_features
    from nerfels.features.base import FRAME_FIELDS
    from nerfels.methods.memo import _rng_state, match_key

    ref, query = seq[0], seq[1]
    for name in ("gt", "sift"):
        pipe = get_features(name, **({"keypoint_noise_px": 1.5} if name == "gt" else {}))
        rng_real = np.random.default_rng(7)
        real = pipe.match_pair(ref, query, rng_real)
        root = tmp_path / name
        writer, reader = PnPMemo(root=root), PnPMemo(root=root)
        rngs = [np.random.default_rng(7), np.random.default_rng(7)]
        w = writer.wrap(pipe).match_pair(ref, query, rngs[0])
        r = reader.wrap(pipe).match_pair(ref, query, rngs[1])
        assert (writer.match_misses, reader.match_misses, reader.disk_hits) == (1, 0, 1)
        assert len(list(root.glob("*.npz"))) == 1 and not list(root.glob("*.tmp"))
        for m in (w, r):
            for field in ("xy_ref", "xy_query", "scores", "idx_ref", "idx_query"):
                np.testing.assert_array_equal(getattr(m, field), getattr(real, field))
                assert getattr(m, field).dtype == getattr(real, field).dtype
            np.testing.assert_array_equal(m.kp_query.descriptors, real.kp_query.descriptors)
        draws = [g.random(4) for g in (rng_real, *rngs)]
        np.testing.assert_array_equal(draws[0], draws[1])
        np.testing.assert_array_equal(draws[0], draws[2])

    # the first layout: sift's matches filed under the every-field key
    pipe = get_features("sift")
    root = tmp_path / "legacy"
    old = PnPMemo(root=root)
    legacy = match_key(pipe, ref, query, np.random.default_rng(3), reads=FRAME_FIELDS)
    rng = np.random.default_rng(3)
    old.store(legacy, pipe.match_pair(ref, query, rng), _rng_state(rng))
    new = PnPMemo(root=root)
    got = new.wrap(pipe).match_pair(ref, query, np.random.default_rng(3))
    assert (new.disk_hits, new.match_misses) == (1, 0)
    np.testing.assert_array_equal(got.xy_query, pipe.match_pair(ref, query, None).xy_query)
    key = match_key(pipe, ref, query, np.random.default_rng(3))
    assert key != legacy and (root / f"{key}.npz").is_file()
    (root / f"{key}.npz").write_bytes(b"torn")
    (root / f"{legacy}.npz").unlink()
    again = PnPMemo(root=root)
    again.wrap(pipe).match_pair(ref, query, np.random.default_rng(3))
    assert (again.disk_hits, again.match_misses) == (0, 1) and again.load(key) is not None


def test_real_pair_sift_reused_equals_fresh(shared_data):
    """HoloLens 00011 -> 00015 with SIFT: the pose and inliers through the memo (computed,
    then reused by another method's build) are a fresh run's, bit for bit."""
    from nerfels.data import open_sequence

    seq = open_sequence(shared_data / "hololens-000")
    ref, query = seq["00011"], seq["00015"]
    memo = PnPMemo()
    fresh = get_method("pnp", MethodContext(features="sift")).solve(ref, query)
    first = get_method("planar", MethodContext(features="sift", pnp_memo=memo, options={"iters": 1})).pnp
    second = get_method("colour", MethodContext(features="sift", pnp_memo=memo, options={"iters": 1})).pnp
    a, b = first.solve(ref, query), second.solve(ref, query)
    assert (memo.hits, memo.misses, memo.match_misses) == (1, 1, 1) and b.matches is a.matches
    assert a.pnp.ok and a.pnp.n_inliers > 50
    for got in (a, b):
        np.testing.assert_array_equal(got.matches.xy_ref, fresh.matches.xy_ref)
        np.testing.assert_array_equal(got.matches.xy_query, fresh.matches.xy_query)
        np.testing.assert_array_equal(got.pnp.T_query_ref, fresh.pnp.T_query_ref)
        np.testing.assert_array_equal(got.inliers, fresh.inliers)
    assert b.seconds == {"features": 0.0, "pnp": 0.0}


class _HeldStage:
    """A PnP stage whose ``solve`` waits at an event the test releases (no timing): the
    first caller is inside the computation while a second asks for the same key."""

    def __init__(self, stage, fail_first: bool = False):
        import threading

        self.stage, self.fail_first = stage, fail_first
        self.pipeline, self.seed, self.pnp_config = stage.pipeline, stage.seed, stage.pnp_config
        self.name = getattr(stage, "name", "pnp")
        self.entered, self.release = threading.Event(), threading.Event()
        self.calls = 0

    def solve(self, ref, query):
        self.calls += 1
        first = self.calls == 1
        if first:
            self.entered.set()
            assert self.release.wait(60)
            if self.fail_first:
                raise RuntimeError("planted failure of the first computation")
        return self.stage.solve(ref, query)

    def __getattr__(self, name):  # the key reads the wrapped stage's settings
        return getattr(self.stage, name)


@pytest.mark.parametrize("fail_first", [False, True])
def test_a_key_being_computed_is_waited_for_not_computed_twice(seq, pnp_calls, fail_first):
    import threading

    memo = PnPMemo()
    ref, query = seq[0], seq[1]
    held = _HeldStage(get_method("pnp", MethodContext(features="gt", keypoint_noise_px=1.0)), fail_first=fail_first)
    out, errors = {}, []

    def ask(name):
        try:
            out[name] = memo.solve(held, ref, query)
        except RuntimeError as exc:
            errors.append((name, str(exc)))

    first = threading.Thread(target=ask, args=("first",))
    first.start()
    assert held.entered.wait(60)  # the first caller is computing the key now
    second = threading.Thread(target=ask, args=("second",))
    second.start()
    second.join(0.5)
    assert second.is_alive()  # it waits for the first's result (it would have computed and ended otherwise)
    held.release.set()
    first.join(60), second.join(60)
    if not fail_first:
        assert held.calls == 1 and pnp_calls["pnp"] == 1 and (memo.misses, memo.hits) == (1, 1)
        np.testing.assert_array_equal(out["first"].pnp.T_query_ref, out["second"].pnp.T_query_ref)
        assert out["second"].seconds["pnp"] == 0.0
    else:  # the first raised: the waiter computed it itself, once
        assert errors == [("first", "planted failure of the first computation")]
        assert held.calls == 2 and pnp_calls["pnp"] == 1 and (memo.misses, memo.hits) == (1, 0)
        assert out["second"].pnp.ok
    assert memo._pending == {}
