"""nerfels.jsonio: one converter to strict JSON, and every writer of the project uses it."""

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from nerfels.cli._training import write_report
from nerfels.jsonio import dumps, jsonable, unjson_nonfinite, write_json
from nerfels.solve.events import Recorder, StageEnd, StageStart, StepState


def _strict_load(text: str):
    """json.loads that refuses NaN/Infinity tokens (what strict readers do)."""
    def refuse(token):
        raise AssertionError(f"non-strict token {token}")
    return json.loads(text, parse_constant=refuse)


@dataclass(frozen=True)
class _Cfg:
    lr: float
    shape: tuple


def test_jsonable_converts_numpy_nonfinite_paths_dataclasses():
    obj = {"a": np.float32(0.5), "b": np.int64(-3), "c": np.array([[1.0, np.inf], [-np.inf, np.nan]]),
           "d": (Path("/x"), np.bool_(False)), 7: _Cfg(lr=math.nan, shape=(2, 3)), "e": None, "f": object}
    out = jsonable(obj)
    assert out == {"a": 0.5, "b": -3, "c": [[1.0, None], [None, None]], "d": ["/x", False],
                   "7": {"lr": None, "shape": [2, 3]}, "e": None, "f": repr(object)}
    assert type(out["b"]) is int and type(out["d"][1]) is bool
    assert _strict_load(dumps(obj)) == out


def test_dumps_without_conversion_refuses():
    with pytest.raises(ValueError):
        dumps({"a": math.nan}, convert=False)
    with pytest.raises(TypeError):
        dumps({"a": np.arange(2)}, convert=False)
    assert dumps({"a": [1, 2.5]}, convert=False) == '{"a": [1, 2.5]}'


def test_write_json_is_strict_and_atomic(tmp_path):
    path = tmp_path / "r.json"
    write_json(path, {"psnr": math.nan, "x": np.float64(2.0)})
    assert path.read_text() == '{\n "psnr": null,\n "x": 2.0\n}\n'
    with pytest.raises(ValueError):
        write_json(path, {"psnr": math.inf}, convert=False)
    assert _strict_load(path.read_text()) == {"psnr": None, "x": 2.0}  # the old file, untouched
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_training_report_with_no_held_out_crops_is_strict(tmp_path):
    # `nerfels train` on a set without held-out crops: val PSNR is NaN (issue #13 item 7)
    path = tmp_path / "model.json"
    write_report(path, {"val_psnr": float("nan"), "bytes": np.int64(780), "hist": [(1, np.float32(0.25))]})
    assert _strict_load(path.read_text()) == {"val_psnr": None, "bytes": 780, "hist": [[1, 0.25]]}
    assert "NaN" not in path.read_text()


def test_unjson_nonfinite_reads_old_spellings():
    old = {"a": "nan", "b": ["inf", "-inf", "x"], "c": {"d": "nan"}, "e": 1}
    out = unjson_nonfinite(old)
    assert math.isnan(out["a"]) and out["b"][:2] == [math.inf, -math.inf] and out["b"][2] == "x"
    assert math.isnan(out["c"]["d"]) and out["e"] == 1


def _history(nonfinite: float):
    rec = Recorder()
    rec.on_event(StageStart(stage="refine", config={"lam": nonfinite}, T_query_ref=np.eye(4)))
    rec.on_event(StepState(stage="refine", step=0, T_query_ref=np.eye(4), losses={"total": nonfinite, "p": 1.5},
                           lr=nonfinite))
    rec.on_event(StageEnd(stage="refine", result={"loss_final": nonfinite, "message": None},
                          T_query_ref=np.eye(4), seconds=0.25))
    return rec


def test_history_header_is_strict_and_losses_come_back_as_nan(tmp_path):
    path = _history(math.inf).save(tmp_path / "h.npz")
    with np.load(path, allow_pickle=False) as data:
        header = _strict_load(str(data["__meta__"]))
    assert header["events"][1]["fields"]["losses"] == {"total": None, "p": 1.5}
    again = Recorder.load(path)
    step = again.steps("refine")[0]
    assert math.isnan(step.losses["total"]) and step.losses["p"] == 1.5 and math.isnan(step.lr)
    assert again.events[0].config == {"lam": None}
    assert again.events[2].result == {"loss_final": None, "message": None} and again.events[2].seconds == 0.25
    np.testing.assert_array_equal(again.history("refine", "total"), [np.nan])


def test_history_written_with_nan_strings_still_loads(tmp_path):
    # Files from before jsonio spelled non-finite floats as strings; write one that way.
    path = _history(1.0).save(tmp_path / "old.npz")
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    header = json.loads(str(arrays["__meta__"]))
    header["events"][1]["fields"]["losses"]["total"] = "nan"
    header["events"][1]["fields"]["lr"] = "inf"
    header["events"][2]["fields"]["result"]["loss_final"] = "-inf"
    arrays["__meta__"] = np.array(json.dumps(header))
    np.savez_compressed(tmp_path / "old.npz", **arrays)
    again = Recorder.load(tmp_path / "old.npz")
    step = again.steps("refine")[0]
    assert math.isnan(step.losses["total"]) and step.lr == math.inf
    assert again.events[2].result["loss_final"] == -math.inf
