"""The public API (``nerfels.api``, exported lazily by ``nerfels``): cheap to import, and
each function the same computation as the modules the commands use.

The pair is a tiny synthetic one with ``gt`` features (exact correspondences from the
scene's depth and poses), so PnP recovers the ground truth to numerical precision."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import nerfels
from nerfels.errors import ConfigError


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("api")
    return write_synthetic_sequence(root / "seq", SynthConfig(frames=4, width=80, height=60), progress=False)


def test_import_nerfels_loads_neither_numpy_nor_torch_and_names_resolve_lazily():
    code = ("import sys, nerfels; heavy = [m for m in ('numpy', 'torch', 'cv2', 'nerfels.api') if m in sys.modules];"
            "f = nerfels.solve_pair; print(','.join(heavy), f.__module__, 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["nerfels.api", "False"], out  # nothing heavy before; the API itself loads no torch
    for name in nerfels.__all__:
        assert getattr(nerfels, name) is not None and name in dir(nerfels)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        nerfels.nope  # noqa: B018


def test_the_registry_survives_importing_the_methods_package():
    import nerfels.methods  # binds nerfels.methods to the package: the API's function has another name

    assert nerfels.available_methods() == nerfels.methods.available_methods()
    assert {"pnp", "nerfels", "planar"} <= set(nerfels.available_methods())


def test_solve_pair_is_the_pipelines_solve(scene):
    from nerfels.pipeline import MethodSpec, prepare_pair

    pair = nerfels.open_pair(scene, 0, "frame-000002")
    assert (pair.ref.name, pair.query.name) == ("frame-000000", "frame-000002")
    res = nerfels.solve_pair(pair, method="pnp", features="gt", seed=3)
    ref = prepare_pair(pair, MethodSpec("pnp", nerfels.MethodContext(features="gt", seed=3))).estimate()
    assert res.status == "ok" and np.array_equal(res.T_query_ref, ref.T_query_ref)
    t_err, r_err = pair.errors(res.T_query_ref)
    assert t_err < 1e-6 and r_err < 1e-4
    assert isinstance(res, nerfels.PoseResult)
    # a refining method from that start, observed: every step reaches the recorder
    rec = nerfels.Recorder()
    refined = nerfels.solve_pair(pair, method="planar", features="gt", options={"iters": "3"}, observers=[rec],
                                 initial_pose=res.T_query_ref)
    assert refined.status == "ok" and np.array_equal(refined.T_query_ref_init, res.T_query_ref)
    steps = [e for e in rec.events if type(e).__name__ == "StepState"]
    assert [type(e).__name__ for e in rec.events][0] == "StageStart" and len(steps) == 4  # iterations 0..3
    with pytest.raises(ConfigError, match="unknown method 'nope'"):
        nerfels.solve_pair(pair, method="nope")
    with pytest.raises(ConfigError, match=r"^initial_pose must be a \[4, 4\] T_query_ref, got shape \(3, 3\)$"):
        nerfels.solve_pair(pair, method="planar", features="gt", initial_pose=np.eye(3))


def test_evaluate_is_run_evaluation(scene, tmp_path):
    from nerfels.eval import run_evaluation

    pairs = [("frame-000000", "frame-000001"), ("frame-000001", "frame-000002")]
    res = nerfels.evaluate(scene, pairs, "pnp", tmp_path / "a", features="gt", progress=False)
    ref = run_evaluation(scene, pairs, "pnp", nerfels.MethodContext(features="gt"), tmp_path / "b", progress=False)
    assert [p["T_query_ref"] for p in res["pairs"]] == [p["T_query_ref"] for p in ref["pairs"]]
    assert res["config"] == ref["config"] and (res["summary"]["n_pairs"], res["summary"]["n_failed"]) == (2, 0)
    assert (tmp_path / "a" / "results.json").is_file()


def test_context_and_shipped_models(tmp_path):
    ctx = nerfels.context(model=tmp_path / "m.pt", features="disk", options={"iters": 5}, seed=2, device="cuda:0")
    assert nerfels.MethodContext.from_dict(ctx.to_dict()) == ctx
    from nerfels.resources import shipped_models

    assert set(shipped_models()) == {"demo", "hololens-000", "7scenes-redkitchen"}
    model = nerfels.load_model(nerfels.shipped_model("demo"))
    assert model.codes.shape[0] == 256 and np.isfinite(model.codes.numpy()).all()
    with pytest.raises(ConfigError, match="no shipped model 'nope'; shipped: demo, "):
        nerfels.shipped_model("nope")


def test_every_keyword_of_context_reaches_its_field(tmp_path):
    """Each keyword of ``nerfels.context`` (and so of ``solve_pair``) at a non-default
    value lands in the MethodContext field of that name, and changes nothing else."""
    import inspect

    default = nerfels.context()
    values = {"model": tmp_path / "m.pt", "features": "disk", "options": {"iters": 5}, "seed": 7,
              "device": "cuda:1", "keypoint_noise_px": 1.5}
    assert set(values) == set(inspect.signature(nerfels.context).parameters)
    field = {"model": "model_path"}
    for name, value in values.items():
        ctx = nerfels.context(**{name: value})
        got = getattr(ctx, field.get(name, name))
        assert got == (Path(value) if name == "model" else value), name
        others = {f: getattr(ctx, f) for f in ctx.to_dict() if f != field.get(name, name)}
        assert others == {f: getattr(default, f) for f in others}, name


@pytest.mark.parametrize("keywords, message", [
    ({"options": ["iters=3"]}, r"^options must be a mapping of option names to values, such as \{'iters': 100\}, "
                               r"got a list: \['iters=3'\]$"),
    ({"options": {3: 1}}, r"^options must be keyed by option names \(strings\), got keys \[3\]$"),
    ({"seed": "a"}, r"^seed must be an integer, got 'a'$"),
    ({"seed": True}, r"^seed must be an integer, got True$"),
    ({"seed": 2.5}, r"^seed must be an integer, got 2\.5$"),
    ({"features": 3}, r"^features must be a preset name \(a string such as 'sift'\), got 3$"),
    ({"keypoint_noise_px": "1"}, r"^keypoint_noise_px must be a number of pixels, got '1'$"),
    ({"device": "gpu"}, r"^device 'gpu': not a device name \(expected cpu, cuda, cuda:N or mps\)$"),
])
def test_a_keyword_of_the_wrong_type_is_one_line_naming_it(scene, keywords, message):
    """Each was Python's own error from inside (``dict(['iters=3'])``: "dictionary update
    sequence element #0 has length 7"; ``int('a')``), or was taken (``device="gpu"`` for
    a method without a model, ``seed=2.5``), before session 17."""
    pair = nerfels.open_pair(scene, 0, 1)
    with pytest.raises(ConfigError, match=message):
        nerfels.solve_pair(pair, method="pnp", **{"features": "gt", **keywords})
    with pytest.raises(ConfigError, match=message):
        nerfels.context(**keywords)
    assert nerfels.context(seed=np.int64(3)).seed == 3  # a numpy integer is an integer


@pytest.mark.parametrize("pose, message", [
    (np.full((4, 4), np.nan), r"^initial_pose must be finite, got 16 NaN or infinite entries of 16$"),
    (np.where(np.eye(4) == 1, np.inf, 0.0), r"^initial_pose must be finite, got 4 NaN or infinite entries of 16$"),
    ("gt", r"^initial_pose must be a \[4, 4\] array of numbers \(T_query_ref\), got 'gt'$"),
    ([[1, 0], [0]], r"^initial_pose must be a \[4, 4\] array of numbers \(T_query_ref\), got \[\[1, 0\], \[0\]\]$"),
])
def test_a_bad_initial_pose_says_what_is_wrong_with_it(scene, pose, message):
    """A NaN start said "must be a finite [4, 4] T_query_ref, got shape (4, 4)" (its shape
    was right), and a string was numpy's ValueError, before session 17."""
    pair = nerfels.open_pair(scene, 0, 1)
    with pytest.raises(ConfigError, match=message):
        nerfels.solve_pair(pair, method="planar", features="gt", initial_pose=pose)


def test_a_model_is_a_path_or_a_shipped_models_name(tmp_path, monkeypatch):
    """``model="demo"`` (and ``--model demo``) is the shipped demo model where no file of that
    name exists: a wheel's user has no ``assets/`` to point at.  A file of that name in the
    working folder wins; a path with a folder, or an unknown name, stays the path."""
    from nerfels.cli._args import model_arg
    from nerfels.errors import DatasetError
    from nerfels.resources import model_file, shipped_models

    monkeypatch.chdir(tmp_path)
    shipped = shipped_models()
    assert model_file("demo") == shipped["demo"] and model_file("hololens-000") == shipped["hololens-000"]
    assert nerfels.context(model="demo").model_path == shipped["demo"]
    assert model_arg("7scenes-redkitchen") == str(shipped["7scenes-redkitchen"])
    assert model_file("runs/demo") == Path("runs/demo") and model_file("nope") == Path("nope")
    (tmp_path / "demo").write_bytes(b"")
    assert model_file("demo") == Path("demo")  # the user's own file first
    assert nerfels.load_model("hololens-000").codes.shape == nerfels.load_model(shipped["hololens-000"]).codes.shape
    with pytest.raises(DatasetError, match=r"^nope.pt: nerfels model file is missing \(train one with `nerfels "
                                           r"train`, or name a shipped model: demo, 7scenes-redkitchen, hololens-000\)$"):
        nerfels.load_model("nope.pt")
    with pytest.raises(DatasetError, match=rf"^{tmp_path}: is a folder, expected a nerfels model file$"):
        nerfels.load_model(tmp_path)  # was "nerfels model file is missing"
