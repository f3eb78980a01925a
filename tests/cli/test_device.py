"""``--device`` of ``train``, ``train-scene``, ``solve`` and ``eval``: a device this torch
cannot use is one line naming the flag and the value, before any work; ``--device cpu``
is the default, bit for bit; an accelerator run is another run for ``eval``'s resume.
With CUDA, ``solve`` on the GPU lands where the CPU run lands."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from nerfels.cli import main
from nerfels.errors import ConfigError
from nerfels.methods import MethodContext, get_method

from ..methods.conftest import make_nerfels_scene
from .test_solve import FAST

needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device in this torch / machine")


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return make_nerfels_scene(tmp_path_factory.getbasetemp())  # shared with tests/methods when run together


@pytest.fixture(autouse=True)
def _restore_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


@pytest.fixture
def no_gpu(monkeypatch):
    """This torch as a CPU-only build would answer, whatever the machine has."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


@pytest.mark.parametrize("command", [
    ["train", "{data}", "--out", "{out}/model.pt"],
    ["train-scene", "{data}", "--out", "{out}/scene_nerf.pt"],
    ["solve", "{data}", "--ref", "0", "--query", "1", "--model", "{out}/model.pt"],
    ["eval", "{data}", "--pairs", "{out}/pairs.csv", "--method", "nerfels", "--model", "{out}/model.pt",
     "--out", "{out}/eval"],
    ["train-many", "{data}", "--out", "{out}/many", "--scene-nerf"],
])
def test_a_device_torch_cannot_use_is_one_line_before_any_work(command, tmp_path, capsys, no_gpu):
    """The dataset does not exist: the error names the device, not the dataset, so the
    check ran first; nothing was written (no mined cache, no output folder)."""
    argv = [a.format(data=tmp_path / "no-such-dataset", out=tmp_path) for a in command]
    assert main([*argv, "--device", "cuda"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith(f"nerfels {command[0]}: error: --device 'cuda': this torch ({torch.__version__}) cannot "
                          f"use CUDA (torch.cuda.is_available() is False); use cpu"), err
    assert list(tmp_path.iterdir()) == []
    assert main([*argv, "--device", "nope"]) == 1
    assert "--device 'nope': not a device name" in capsys.readouterr().err


def test_on_a_ray_cluster_the_driver_checks_the_name_only(no_gpu):
    """``--ray ADDRESS``: the tasks run on the cluster's nodes (which check where they
    run), so a driver without a GPU may ask for one; a local instance runs here."""
    from argparse import Namespace

    from nerfels.cli._args import device_arg

    assert device_arg(Namespace(device="cuda", ray="auto")) == "cuda"
    assert device_arg(Namespace(device="cuda:1", ray="10.0.0.1:6379")) == "cuda:1"
    assert device_arg(Namespace(device="cpu:0")) == "cpu"
    for args in (Namespace(device="cuda", ray="local"), Namespace(device="cuda", ray=None),
                 Namespace(device="nope", ray="auto")):
        with pytest.raises(ConfigError, match=r"^--device '(cuda|nope)': "):
            device_arg(args)


def test_methods_that_render_check_their_device_before_loading(tmp_path, no_gpu):
    missing = tmp_path / "none.pt"
    for method in ("nerfels", "nerfels-known", "inerf"):
        with pytest.raises(ConfigError, match=r"^device 'cuda': this torch .* cannot use CUDA"):
            get_method(method, MethodContext(model_path=missing, device="cuda"))
    get_method("pnp", MethodContext(device="cuda"))  # nothing to render: the device is not its concern


def _solve(scene, *extra):
    return ["solve", str(scene.seq), "--ref", "frame-000000", "--query", "frame-000001", "--model", str(scene.model),
            "--features", "gt", "--keypoint-noise", "1", "--threads", "1", "--json", *FAST, *extra]


def _pose_report(rep: dict) -> dict:
    """What a solve computed, without its wall times."""
    inv = [{k: v for k, v in x.items() if k != "seconds"} for x in rep["extras"]["inversion"]]
    return {"T": rep["T_query_ref"], "T0": rep["T_query_ref_init"], "errors": rep["errors"],
            "loss_initial": rep["loss_initial"], "loss_final": rep["loss_final"], "inversion": inv,
            "selected": rep["extras"]["selected"]}


def test_device_cpu_is_the_default_bit_for_bit(scene, capsys):
    assert main(_solve(scene)) == 0
    default = json.loads(capsys.readouterr().out)
    assert main(_solve(scene, "--device", "cpu")) == 0
    cpu = json.loads(capsys.readouterr().out)
    assert default["status"] == cpu["status"] == "ok" and default["extras"]["n_selected"] >= 1
    assert _pose_report(cpu) == _pose_report(default)  # JSON floats: every bit


def test_eval_run_config_names_an_accelerator_only():
    from nerfels.eval.harness import run_config

    assert "device" not in run_config("nerfels", MethodContext(), None)
    assert run_config("nerfels", MethodContext(device="cuda:0"), None)["device"] == "cuda:0"


@needs_cuda
def test_cuda_solve_lands_where_the_cpu_solve_lands(scene, capsys):
    """Inversion and bake on the GPU (the pose solver on the CPU): float32 rounding of
    the MLP differs, the result not beyond it on this tiny pair."""
    assert main(_solve(scene)) == 0
    cpu = json.loads(capsys.readouterr().out)
    assert main(_solve(scene, "--device", "cuda")) == 0
    gpu = json.loads(capsys.readouterr().out)
    assert gpu["status"] == "ok" and gpu["extras"]["n_selected"] == cpu["extras"]["n_selected"]
    np.testing.assert_allclose(gpu["T_query_ref_init"], cpu["T_query_ref_init"], atol=0)  # PnP: the CPU's
    np.testing.assert_allclose(gpu["T_query_ref"], cpu["T_query_ref"], atol=5e-3)
    for a, b in zip(gpu["extras"]["inversion"], cpu["extras"]["inversion"]):
        assert a["loss_final"] == pytest.approx(b["loss_final"], rel=0.05, abs=1e-3)
