"""A run's ``MethodContext`` survives its written config: ``run_config`` ->
``_context_from_config`` gives back every stored field, the device included, in every
backend that builds methods (this process, spawned worker processes; Ray in
``test_ray_backend.py``).

``device-echo`` is a real method for this: it returns the ground-truth pose and reports
the device and model path of the context it was built with, so a record shows what the
backend handed to the method's factory.  The device is a CUDA name on purpose: nothing
here renders, so a CPU-only machine builds it, and a backend that drops it reports
``cpu``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nerfels.data.pairs import PairRecord, write_pairs_csv
from nerfels.errors import ConfigError
from nerfels.eval.harness import _context_from_config, run_config, run_evaluation
from nerfels.geometry.numpy_ops import relative_pose
from nerfels.methods import MethodContext, PoseResult, register

N_FRAMES = 4


class DeviceEcho:
    """The ground-truth pose, with the building context's device and model path as extras."""

    def __init__(self, context: MethodContext):
        self.context = context

    def estimate(self, ref, query, observers=()):
        model = self.context.model_path
        return PoseResult(status="ok", T_query_ref=relative_pose(ref.T_world_cam, query.T_world_cam),
                          extras={"device": self.context.device, "model_path": None if model is None else str(model),
                                  "model_path_is_path": isinstance(model, Path), "options": dict(self.context.options)})


@register("device-echo")
def make_device_echo(context: MethodContext) -> DeviceEcho:
    return DeviceEcho(context)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("ctx")
    seq = write_synthetic_sequence(root / "seq", SynthConfig(frames=N_FRAMES, width=32, height=24), progress=False)
    names = [f"frame-{i:06d}" for i in range(N_FRAMES)]
    pairs = root / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord(names[i], names[i + 1], 0.5, 5.0, 0.1) for i in range(N_FRAMES - 1)])
    return seq, pairs


def test_method_context_round_trips_through_to_dict(tmp_path):
    ctx = MethodContext(features="gt", keypoint_noise_px=0.5, model_path=tmp_path / "m.pt", seed=3,
                        options={"iters": 7, "fail": [["a", "b"]]}, device="cuda:1",
                        initial_pose=np.eye(4))  # run-time state: not stored
    d = ctx.to_dict()
    assert d == {"features": "gt", "keypoint_noise_px": 0.5, "model_path": str(tmp_path / "m.pt"), "seed": 3,
                 "options": {"iters": 7, "fail": [["a", "b"]]}, "device": "cuda:1", "start": "pnp"}
    back = MethodContext.from_dict(d)
    assert back == ctx and isinstance(back.model_path, Path) and back.initial_pose is None
    assert MethodContext.from_dict({}) == MethodContext()  # an old config: every default, the CPU
    with pytest.raises(ConfigError, match="MethodContext has no field matcher"):
        MethodContext.from_dict({"matcher": None})


def test_the_device_survives_run_config():
    # the expression: this returned 'cpu'
    assert _context_from_config(run_config("nerfels", MethodContext(device="cuda:0"), None)).device == "cuda:0"
    ctx = MethodContext(features="disk", seed=5, options={"a": 1}, device="cuda:0")
    assert _context_from_config(run_config("x", ctx, "7scenes")) == ctx
    cpu = run_config("x", MethodContext(), None)
    assert "device" not in cpu and _context_from_config(cpu).device == "cpu"  # files of before: still the CPU
    # the start likewise: stored only when it is not PnP's, and read back
    assert "start" not in cpu and _context_from_config(cpu).start == "pnp"
    gt = MethodContext(features="disk", seed=5, start="gt")
    assert run_config("x", gt, None)["start"] == "gt" and _context_from_config(run_config("x", gt, None)) == gt


@pytest.mark.parametrize("workers", [1, 2])
def test_every_backend_builds_the_method_on_the_runs_device(scene, tmp_path, workers):
    seq, pairs = scene
    model = tmp_path / "model.pt"  # only named: device-echo reports it, loads nothing
    ctx = MethodContext(features="gt", model_path=model, options={"k": "v"}, device="cuda:0")
    res = run_evaluation(seq, pairs, "device-echo", ctx, tmp_path / "out", workers=workers, progress=False)
    assert res["config"]["device"] == "cuda:0"
    assert len(res["pairs"]) == N_FRAMES - 1
    for rec in res["pairs"]:
        assert rec["status"] == "ok" and rec["t_err_m"] == pytest.approx(0.0, abs=1e-9)
        assert rec["extras"] == {"device": "cuda:0", "model_path": str(model.resolve()), "model_path_is_path": True,
                                 "options": {"k": "v"}}
