"""``nerfels.methods.memo.InversionMemo`` (``MethodContext.inversion_memo``): a ``nerfels``
method built again with another refinement option or start reuses the Nerfels (and the
bake) of the first build -- ``invert_nerfel`` does not run again -- and returns exactly
the pose a fresh build returns; the reused Nerfels are bit-identical to fresh ones; the
key sees the model's weights, the inversion config and the reference content; observers
get a reused ``StageStart`` / ``StageEnd`` per Nerfel and no inversion steps."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from nerfels.methods import MethodContext, get_method
from nerfels.methods.memo import InversionMemo, model_digest
from nerfels.solve.events import Recorder, StageEnd, StageStart, StepState


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from tests.methods.conftest import make_nerfels_scene

    return make_nerfels_scene(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="module")
def pair(scene):
    from nerfels.data import open_sequence

    seq = open_sequence(scene.seq)
    return seq[2], seq[4]


@pytest.fixture
def inversions(monkeypatch):
    """How often ``invert_nerfel`` really ran."""
    import nerfels.solve.inversion as inv

    calls = {"n": 0}
    real = inv.invert_nerfel

    def counted(*a, **kw):
        calls["n"] += 1
        return real(*a, **kw)

    monkeypatch.setattr(inv, "invert_nerfel", counted)
    return calls


# Small but real: 2 hypotheses, 6 steps, 8 refinement iterations.
BASE = {"iters": 8, "inversion_iters": 6, "inversion_hypotheses": 2, "inversion_rays": 128}


def _method(scene, memo=None, initial_pose=None, **options):
    return get_method("nerfels", MethodContext(features="gt", model_path=scene.model, options={**BASE, **options},
                                               inversion_memo=memo, initial_pose=initial_pose))


def test_a_changed_option_reuses_the_nerfels_and_equals_a_fresh_run(scene, pair, inversions):
    ref, query = pair
    memo = InversionMemo()
    first = _method(scene, memo).estimate(ref, query)
    n = first.extras["n_selected"]
    assert first.status == "ok" and n >= 2 and inversions["n"] == n
    assert first.extras["inversion_reused"] == 0 and first.extras["bake_reused"] is False
    assert (memo.hits, memo.misses, memo.bake_hits, memo.bake_misses) == (0, n, 0, 1)

    rec = Recorder()
    again = _method(scene, memo, solver="lm", lambda_photo=300.0).estimate(ref, query, observers=[rec])
    assert inversions["n"] == n  # nothing inverted again
    assert again.extras["inversion_reused"] == n and again.extras["bake_reused"] is True
    assert (memo.hits, memo.misses, memo.bake_hits) == (n, n, 1)
    assert again.seconds["invert"] < first.seconds["invert"]

    fresh = _method(scene, None, solver="lm", lambda_photo=300.0).estimate(ref, query)
    assert inversions["n"] == 2 * n
    np.testing.assert_array_equal(again.T_query_ref, fresh.T_query_ref)
    assert again.extras["iterations"] == fresh.extras["iterations"]
    for a, b in zip(again.extras["inversion"], fresh.extras["inversion"]):
        assert {k: v for k, v in a.items() if k != "seconds"} == {k: v for k, v in b.items() if k != "seconds"}
    assert not np.array_equal(first.T_query_ref, again.T_query_ref)  # the option did change the refinement

    # the observers: per Nerfel a StageStart and a StageEnd flagged reused, no step
    inv = [e for e in rec.events if e.stage == "inversion"]
    assert [type(e) for e in inv] == [StageStart, StageEnd] * n
    assert all(e.info["reused"] for e in inv if isinstance(e, StageStart))
    assert all(e.result["reused"] for e in inv if isinstance(e, StageEnd))
    assert [e.nerfel for e in inv] == [i for i in range(n) for _ in range(2)]
    assert any(isinstance(e, StepState) and e.stage == "refine" for e in rec.events)


def test_a_new_start_reuses_them_and_the_result_is_a_fresh_runs(scene, pair, inversions):
    """A basin cell or the viewer's gizmo: the start moves, the Nerfels do not."""
    ref, query = pair
    memo = InversionMemo()
    pnp = _method(scene, memo).estimate(ref, query)
    n = inversions["n"]
    from nerfels.solve.joint import perturb_pose

    T0 = perturb_pose(pnp.T_query_ref_init, 0.03, 2.0, 7)
    moved = _method(scene, memo, initial_pose=T0).estimate(ref, query)
    assert inversions["n"] == n and moved.extras["inversion_reused"] == pnp.extras["n_selected"]
    np.testing.assert_array_equal(moved.T_query_ref_init, T0)
    fresh = _method(scene, None, initial_pose=T0).estimate(ref, query)
    np.testing.assert_array_equal(moved.T_query_ref, fresh.T_query_ref)


def test_reused_nerfels_are_bit_identical_to_fresh_ones(scene, pair):
    from nerfels.geometry.camera import PinholeCamera
    from nerfels.solve.inversion import InversionConfig, invert_keypoints
    from nerfels.train import load_model

    ref, _ = pair
    model = load_model(scene.model)
    cam = PinholeCamera.from_K(ref.K, ref.width, ref.height)
    xy = np.array([[60.0, 50.0], [100.0, 70.0]])
    z = ref.depth[xy[:, 1].astype(int), xy[:, 0].astype(int)].astype(np.float64)
    cfg = InversionConfig.preset("cpu", n_hypotheses=2, iters=5, ray_budget=128, crop_size=12)
    memo = InversionMemo()
    a = invert_keypoints(model, ref.rgb, ref.depth, cam, xy, z, cfg, memo=memo.bind(model))
    b = invert_keypoints(model, ref.rgb, ref.depth, cam, xy, z, cfg, memo=memo.bind(model))
    c = invert_keypoints(load_model(scene.model), ref.rgb, ref.depth, cam, xy, z, cfg)  # fresh, another load
    assert [r.reused for r in a] == [False, False] and [r.reused for r in b] == [True, True]
    for x, y, w in zip(a, b, c):
        for f in ("code", "T_cam_nerfel", "T_cam_nerfel_init"):
            assert torch.equal(getattr(x, f), getattr(y, f)) and torch.equal(getattr(y, f), getattr(w, f))
        np.testing.assert_array_equal(y.loss_history, w.loss_history)
        np.testing.assert_array_equal(y.hypothesis_losses, w.hypothesis_losses)
        assert (y.loss_final, y.photometric_error, y.hypothesis) == (w.loss_final, w.photometric_error, w.hypothesis)
    # a handed-out copy cannot change what the memo keeps
    b[0].code.zero_()
    d = invert_keypoints(model, ref.rgb, ref.depth, cam, xy, z, cfg, memo=memo.bind(model))
    assert torch.equal(d[0].code, a[0].code) and memo.hits == 4


def test_the_key_sees_the_model_the_config_and_the_reference(scene, pair):
    from nerfels.geometry.camera import PinholeCamera
    from nerfels.solve.inversion import InversionConfig, invert_keypoints
    from nerfels.train import load_model

    ref, _ = pair
    model = load_model(scene.model)
    assert model_digest(model) == model_digest(load_model(scene.model))  # the same file loaded twice
    cam = PinholeCamera.from_K(ref.K, ref.width, ref.height)
    xy = np.array([[60.0, 50.0]])
    z = np.array([float(ref.depth[50, 60])])
    cfg = InversionConfig.preset("cpu", n_hypotheses=2, iters=3, ray_budget=64, crop_size=12)
    memo = InversionMemo()

    def run(m=model, rgb=ref.rgb, config=cfg):
        return invert_keypoints(m, rgb, ref.depth, cam, xy, z, config, memo=memo.bind(m))[0]

    run()
    assert run().reused and memo.misses == 1
    assert not run(config=cfg.replace(iters=4)).reused  # another inversion config
    assert not run(config=cfg.replace(seed=1)).reused  # another seed
    brighter = np.clip(ref.rgb.astype(np.int16) + 9, 0, 255).astype(np.uint8)
    assert not run(rgb=brighter).reused  # another reference image
    other = load_model(scene.model)
    with torch.no_grad():
        next(other.decoder.parameters()).add_(1e-6)  # one weight moved
    assert model_digest(other) != model_digest(model)
    assert not run(m=other).reused
    assert memo.misses == 5 and memo.hits == 1
    # The up vector fixes each hypothesis's roll: another one is another inversion.
    up = torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)
    tilted = torch.tensor([0.3, -0.95, 0.0], dtype=torch.float64)
    invert_keypoints(model, ref.rgb, ref.depth, cam, xy, z, cfg, up_cam=up, memo=memo.bind(model))
    again = invert_keypoints(model, ref.rgb, ref.depth, cam, xy, z, cfg, up_cam=up, memo=memo.bind(model))[0]
    other_up = invert_keypoints(model, ref.rgb, ref.depth, cam, xy, z, cfg, up_cam=tilted, memo=memo.bind(model))[0]
    assert again.reused and not other_up.reused


def test_model_digest_and_bake_key_see_every_input():
    """Stale-key class: each input of ``model_digest`` (decoder, codes, textures, radius)
    and of ``bake_key`` (model, latents, Nerfel poses, bake config) changes the key when
    changed alone, and only then."""
    from types import SimpleNamespace

    from nerfels.methods.memo import bake_key

    g = torch.Generator().manual_seed(0)
    decoder = torch.nn.Linear(4, 3).double()
    base = dict(decoder=decoder, codes=torch.randn(5, 4, generator=g, dtype=torch.float64),
                textures=torch.randn(5, 2, 2, 3, generator=g, dtype=torch.float64), radius=0.1, config=None)

    def digest(**changed):
        return model_digest(SimpleNamespace(**{**base, **changed}))

    d0 = digest()
    assert digest() == d0
    moved = torch.nn.Linear(4, 3).double()
    moved.load_state_dict(decoder.state_dict())
    with torch.no_grad():
        moved.bias[0] += 1e-9
    changes = {"decoder": moved, "codes": base["codes"] + 1e-12, "radius": 0.1000001,
               "textures": base["textures"].clone().index_fill_(0, torch.tensor([2]), 0.5)}
    for name, value in changes.items():
        assert digest(**{name: value}) != d0, name
    latents = torch.randn(3, 4, generator=g, dtype=torch.float64)
    poses = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    k0 = bake_key(d0, latents, poses, "bake-config-a")
    assert bake_key(d0, latents.clone(), poses.clone(), "bake-config-a") == k0
    shifted = poses.clone()
    shifted[1, 0, 3] += 1e-6
    for key in (bake_key(digest(radius=0.2), latents, poses, "bake-config-a"),
                bake_key(d0, latents + 1e-9, poses, "bake-config-a"),
                bake_key(d0, latents, shifted, "bake-config-a"),
                bake_key(d0, latents, poses, "bake-config-b")):
        assert key != k0


def test_memo_size_is_checked():
    with pytest.raises(ValueError, match="size"):
        InversionMemo(size=0)


def test_a_rerun_without_observers_takes_the_keypoints_list_at_once(scene, pair, inversions, monkeypatch):
    """``InversionMemo.keypoints`` (docs/results.md §3.26): with no observer, a re-run of
    the same reference and keypoints cuts no crop and hashes none, returns the same
    Nerfels flagged reused and the pose a fresh run returns; any change of the reference's
    content, the keypoints, the config or the up direction is another key."""
    import nerfels.solve.inversion as inv
    from nerfels.methods.memo import keypoints_key

    ref, query = pair
    memo = InversionMemo()
    first = _method(scene, memo).estimate(ref, query)
    n = first.extras["n_selected"]
    assert inversions["n"] == n and memo.frame_hits == 0
    crops = {"n": 0}
    real = inv.reference_crop

    def counted(*a, **kw):
        crops["n"] += 1
        return real(*a, **kw)

    monkeypatch.setattr(inv, "reference_crop", counted)
    again = _method(scene, memo, solver="lm", lambda_photo=300.0).estimate(ref, query)
    assert crops["n"] == 0 and inversions["n"] == n and memo.frame_hits == 1 and memo.hits == n
    assert again.extras["inversion_reused"] == n and again.extras["bake_reused"] is True
    fresh = _method(scene, None, solver="lm", lambda_photo=300.0).estimate(ref, query)
    np.testing.assert_array_equal(again.T_query_ref, fresh.T_query_ref)
    for a, b in zip(again.extras["inversion"], fresh.extras["inversion"]):
        assert {k: v for k, v in a.items() if k != "seconds"} == {k: v for k, v in b.items() if k != "seconds"}

    from nerfels.geometry.camera import PinholeCamera
    from nerfels.solve.inversion import InversionConfig

    cam = PinholeCamera.from_K(ref.K, ref.width, ref.height)
    xy, z = np.array([[60.0, 50.0]]), np.array([2.0])
    cfg = InversionConfig.preset("cpu")
    up = torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)
    base = keypoints_key("m", ref.rgb, ref.depth, cam, xy, z, cfg, up)
    assert base == keypoints_key("m", ref.rgb.copy(), ref.depth.copy(), cam, xy.copy(), z.copy(), cfg, up.clone())
    rgb = ref.rgb.copy()
    rgb[0, 0, 0] ^= 1
    depth = ref.depth.copy()
    depth[5, 5] += 1e-3
    others = [keypoints_key("m2", ref.rgb, ref.depth, cam, xy, z, cfg, up),
              keypoints_key("m", rgb, ref.depth, cam, xy, z, cfg, up),
              keypoints_key("m", ref.rgb, depth, cam, xy, z, cfg, up),
              keypoints_key("m", ref.rgb, ref.depth, dataclasses.replace(cam, fx=cam.fx + 1), xy, z, cfg, up),
              keypoints_key("m", ref.rgb, ref.depth, cam, xy + 0.5, z, cfg, up),
              keypoints_key("m", ref.rgb, ref.depth, cam, xy, z + 0.1, cfg, up),
              keypoints_key("m", ref.rgb, ref.depth, cam, xy, z, cfg.replace(iters=cfg.iters + 1), up),
              keypoints_key("m", ref.rgb, ref.depth, cam, xy, z, cfg, None)]
    assert len({base, *others}) == len(others) + 1
    # a pickled memo (basin --workers) keeps the lists
    import pickle

    copy = pickle.loads(pickle.dumps(memo))
    assert len(copy._frames) == len(memo._frames) >= 1 and copy.frame_hits == memo.frame_hits
