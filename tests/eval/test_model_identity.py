"""A run's model is identified by its content (``run_config``'s ``model_sha256``): a saved
run resumes with the same model file from another checkout or folder, and is refused
with another file under the same path; files written before the hash (schema 2, the
model's path only) still resume where they did and nowhere else.  Before session 18 a
run saved in one worktree refused to resume from another though the model was the same
(``scripts/join_runs.py --ignore model_path`` worked around it)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from nerfels.errors import ConfigError
from nerfels.eval import run_evaluation
from nerfels.eval.harness import model_sha256, run_config
from nerfels.methods import MethodContext

ROOT = Path(__file__).resolve().parents[2]
PAIRS = [("frame-000000", "frame-000002"), ("frame-000001", "frame-000003")]


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    return write_synthetic_sequence(tmp_path_factory.mktemp("ident") / "S", SynthConfig(frames=6, width=64, height=48),
                                    progress=False)


def _two_checkouts(tmp_path: Path) -> tuple[Path, Path]:
    """The shipped demo model copied to two checkouts' ``assets/demo/model.pt``."""
    models = []
    for name in ("wt-a", "wt-b"):
        model = tmp_path / name / "assets" / "demo" / "model.pt"
        model.parent.mkdir(parents=True)
        shutil.copyfile(ROOT / "assets" / "demo" / "model.pt", model)
        models.append(model)
    return models[0], models[1]


def _run(room, out, model, **kw):
    # pnp takes a model path and never loads it: the harness's identity check alone is tested
    return run_evaluation(room, PAIRS, "pnp", MethodContext(features="gt", model_path=model), out, progress=False, **kw)


def test_the_config_holds_the_model_s_sha256_beside_its_path(tmp_path):
    a, b = _two_checkouts(tmp_path)
    ca, cb = (run_config("pnp", MethodContext(features="gt", model_path=m), None) for m in (a, b))
    assert ca["model_sha256"] == cb["model_sha256"] == model_sha256(ROOT / "assets" / "demo" / "model.pt")
    assert len(ca["model_sha256"]) == 64 and ca["model_path"] == str(a.resolve()) != cb["model_path"]
    # no model, or a {scene} template: no hash, the path decides as before
    assert "model_sha256" not in run_config("pnp", MethodContext(features="gt"), None)
    templ = run_config("pnp", MethodContext(features="gt", model_path=Path("runs/many/{scene}/model.pt")), None)
    assert "model_sha256" not in templ


def test_the_sha256_is_of_every_byte_of_the_file(tmp_path):
    # read in 1 MiB blocks: two files alike but for their last byte, 2.5 MiB in, differ, and
    # each is hashlib's digest of the whole file (the shipped models are 1-4 MiB)
    import hashlib

    data = bytes(range(256)) * (10 * 1024)  # 2.5 MiB
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    a.write_bytes(data)
    b.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    assert model_sha256(a) == hashlib.sha256(data).hexdigest()
    assert model_sha256(b) == hashlib.sha256(b.read_bytes()).hexdigest() != model_sha256(a)
    assert model_sha256(tmp_path / "gone.pt") is None


def test_a_saved_run_resumes_with_the_same_model_from_another_checkout(room, tmp_path, pnp_calls):
    a, b = _two_checkouts(tmp_path)
    out = tmp_path / "run"
    first = _run(room, out, a)
    assert first["complete"] and pnp_calls["pnp"] == 2
    again = _run(room, out, b)  # the other worktree's copy: the same bytes
    assert pnp_calls["pnp"] == 2  # resumed: no pair solved again
    assert [p["T_query_ref"] for p in again["pairs"]] == [p["T_query_ref"] for p in first["pairs"]]


def test_another_model_file_under_the_same_path_is_refused(room, tmp_path):
    a, _ = _two_checkouts(tmp_path)
    out = tmp_path / "run"
    _run(room, out, a)
    saved = (out / "results.json").read_bytes()
    a.write_bytes(a.read_bytes() + b"\0")  # retrained in place, say
    with pytest.raises(ConfigError, match=r"its run used the model .*wt-a.*model.pt \(sha256 [0-9a-f]{12}\.\.\.\); the "
                                          r"model now given, .*, is another file \(sha256 [0-9a-f]{12}\.\.\.\)"):
        _run(room, out, a)
    assert (out / "results.json").read_bytes() == saved  # refused before anything is written
    _run(room, out, a, overwrite=True)  # --overwrite redoes it with the new file
    assert json.loads((out / "results.json").read_text())["config"]["model_sha256"] == model_sha256(a)


def test_a_file_from_before_the_hash_resumes_where_it_did_and_nowhere_else(room, tmp_path, pnp_calls):
    a, b = _two_checkouts(tmp_path)
    out = tmp_path / "run"
    _run(room, out, a)
    doc = json.loads((out / "results.json").read_text())
    del doc["config"]["model_sha256"]  # as session 17 wrote it: schema 2, the resolved path only
    assert doc["config"]["results_schema"] == 2
    (out / "results.json").write_text(json.dumps(doc))
    pnp_calls["pnp"] = 0
    _run(room, out, a)  # the same path: resumed, as it was
    assert pnp_calls["pnp"] == 0
    (out / "results.json").write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"holds results of a different run \(model_path: stored .*wt-a"):
        _run(room, out, b)  # another path: refused, as it was (nothing says the bytes were these)
