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
    with pytest.raises(ConfigError, match=r"initial_pose must be a finite \[4, 4\]"):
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
