"""`train-many`'s summary never calls a scene done without its model, and a corrupt
report is a failed scene, not a traceback (issue 24's probe)."""

from __future__ import annotations

import json
from types import SimpleNamespace

from nerfels.cli.train_many import _write_summary


def test_missing_model_or_corrupt_report_is_failed(tmp_path):
    scenes = [SimpleNamespace(name=n) for n in ("good", "no-model", "corrupt", "list")]
    for s in scenes:
        (tmp_path / s.name).mkdir()
    (tmp_path / "good" / "model.pt").write_bytes(b"x")
    (tmp_path / "good" / "model.json").write_text(json.dumps({"val_psnr": 20.5}))
    (tmp_path / "no-model" / "model.json").write_text(json.dumps({"val_psnr": 19.0}))
    (tmp_path / "corrupt" / "model.pt").write_bytes(b"x")
    (tmp_path / "corrupt" / "model.json").write_text("{not json")
    (tmp_path / "list" / "model.pt").write_bytes(b"x")
    (tmp_path / "list" / "model.json").write_text("[1, 2]")
    status = {s.name: ("done", "report exists: skipped") for s in scenes}
    _write_summary(tmp_path, scenes, "model.pt", "train", status)
    rows = {r["scene"]: r for r in json.loads((tmp_path / "summary.json").read_text())["scenes"]}
    assert rows["good"]["status"] == "done" and rows["good"]["val_psnr"] == 20.5
    assert rows["no-model"]["status"] == "failed" and "model.pt missing" in rows["no-model"]["reason"]
    assert rows["corrupt"]["status"] == "failed" and "unreadable" in rows["corrupt"]["reason"]
    assert rows["list"]["status"] == "failed"
    assert [n for n, (s, _) in status.items() if s == "failed"] == ["no-model", "corrupt", "list"]
    assert "| no-model | failed |" in (tmp_path / "summary.md").read_text()


def test_unterminated_train_args_is_one_line_before_anything_is_made(tmp_path, capsys):
    from nerfels.cli import main

    (tmp_path / "coll").mkdir()
    rc = main(["train-many", str(tmp_path / "coll"), "--out", str(tmp_path / "out"), "--train-args", "--lr '1e-3"])
    assert rc == 1 and not (tmp_path / "out").exists()
    err = capsys.readouterr().err.strip()
    assert err.startswith("nerfels train-many: error: --train-args \"--lr '1e-3\": No closing quotation") and "\n" not in err
