"""The opt-in store of inverted Nerfels (``nerfels.eval.inversion_cache``): a stored
Nerfel reads back bit for bit; a file of another format, version or key, or a torn
one, is refused (a miss, then rewritten), never used; ``nerfels eval --inversion-cache``
inverts nothing on a second run with another refinement option and gives exactly the
records of a run without the cache."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from nerfels.eval.inversion_cache import InversionCache
from nerfels.methods.memo import InversionMemo


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from tests.methods.conftest import make_nerfels_scene

    return make_nerfels_scene(tmp_path_factory.getbasetemp())


def _invert(scene, memo):
    from nerfels.data import open_sequence
    from nerfels.geometry.camera import PinholeCamera
    from nerfels.solve.inversion import InversionConfig, invert_keypoints
    from nerfels.train import load_model

    ref = open_sequence(scene.seq)[2]
    model = load_model(scene.model)
    cam = PinholeCamera.from_K(ref.K, ref.width, ref.height)
    xy = np.array([[60.0, 50.0], [100.0, 70.0]])
    z = ref.depth[xy[:, 1].astype(int), xy[:, 0].astype(int)].astype(np.float64)
    cfg = InversionConfig.preset("cpu", n_hypotheses=2, iters=4, ray_budget=64, crop_size=12)
    return invert_keypoints(model, ref.rgb, ref.depth, cam, xy, z, cfg, memo=memo.bind(model))


def test_a_stored_nerfel_reads_back_bit_for_bit(scene, tmp_path):
    cache = InversionCache(tmp_path / "inv")
    fresh = _invert(scene, InversionMemo(store=cache))
    assert len(list((tmp_path / "inv").glob("*.npz"))) == 2 and cache.misses == 2
    memo = InversionMemo(store=cache)  # another process: an empty memory, the same folder
    again = _invert(scene, memo)
    assert cache.hits == 2 and memo.store_hits == 2 and all(r.reused for r in again)
    for a, b in zip(fresh, again):
        for f in ("code", "T_cam_nerfel", "T_cam_nerfel_init"):
            x, y = getattr(a, f), getattr(b, f)
            assert x.dtype == y.dtype and torch.equal(x, y)
        assert a.texture is None and b.texture is None
        np.testing.assert_array_equal(a.loss_history, b.loss_history)
        np.testing.assert_array_equal(a.hypothesis_losses, b.hypothesis_losses)
        assert {k: v for k, v in a.summary().items() if k != "reused"} == \
            {k: v for k, v in b.summary().items() if k != "reused"}


def test_foreign_torn_or_mismatched_files_are_refused(scene, tmp_path):
    cache = InversionCache(tmp_path / "inv")
    _invert(scene, InversionMemo(store=cache))
    files = sorted((tmp_path / "inv").glob("*.npz"))
    key0, key1 = files[0].stem, files[1].stem
    # a file under the wrong name (another key's content), and a torn one
    files[0].write_bytes(files[1].read_bytes())
    files[1].write_bytes(files[1].read_bytes()[:100])
    assert cache.load(key0) is None and cache.load(key1) is None and cache.refused == 2
    # another version
    with np.load(files[0], allow_pickle=False) as z:
        meta, arrays = json.loads(str(z["meta"])), {k: z[k] for k in z.files if k != "meta"}
    meta.update(key=key0, version=meta["version"] + 1)
    with open(files[0], "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), **arrays)
    assert cache.load(key0) is None and cache.refused == 3
    # refused files are recomputed and rewritten: a later read hits
    memo = InversionMemo(store=cache)
    assert not any(r.reused for r in _invert(scene, memo)) and memo.misses == 2
    assert cache.load(key0) is not None and cache.load(key1) is not None


def test_a_folder_that_is_a_file_is_an_error(tmp_path):
    from nerfels.errors import ConfigError

    (tmp_path / "f").write_text("x")
    with pytest.raises(ConfigError, match="not a folder"):
        InversionCache(tmp_path / "f")


def test_eval_with_the_cache_inverts_once_and_equals_an_uncached_run(scene, tmp_path):
    from nerfels.data.pairs import PairRecord
    from nerfels.eval.harness import run_evaluation
    from nerfels.methods import MethodContext

    pairs = [PairRecord("frame-000002", "frame-000004", 0.6, 5.0, 0.1)]
    opts = {"iters": 6, "inversion_iters": 4, "inversion_hypotheses": 2, "inversion_rays": 64}

    def ev(name, cache, **extra):
        ctx = MethodContext(features="gt", keypoint_noise_px=1.0, model_path=scene.model, options={**opts, **extra})
        return run_evaluation(scene.seq, pairs, "nerfels", ctx, tmp_path / name, progress=False,
                              inversion_cache=cache)["pairs"][0]

    first = ev("a", tmp_path / "inv")
    n = first["extras"]["n_selected"]
    assert first["status"] == "ok" and n >= 1 and first["extras"]["inversion_reused"] == 0
    assert len(list((tmp_path / "inv").glob("*.npz"))) == n
    second = ev("b", tmp_path / "inv", lambda_photo=250.0)
    assert second["extras"]["inversion_reused"] == n
    plain = ev("c", None, lambda_photo=250.0)
    assert plain["extras"].get("inversion_reused") == 0
    assert second["T_query_ref"] == plain["T_query_ref"]
    assert (second["t_err_m"], second["r_err_deg"]) == (plain["t_err_m"], plain["r_err_deg"])
