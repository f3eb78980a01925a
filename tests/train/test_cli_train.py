"""`nerfels train` end to end on the tiny mined scene: model, report fields, strip PNG."""

from __future__ import annotations

import json

import numpy as np

from nerfels.cli import main


def test_train_cli_writes_model_report_and_strip(tiny_mined, tmp_path):
    mined_path = tmp_path / "m"
    tiny_mined.save(mined_path)
    out = tmp_path / "model.pt"
    rc = main(["train", "unused-dataset", "--out", str(out), "--mined", str(mined_path) + ".npz", "--iters", "3",
               "--batch-rays", "64", "--no-footprint", "--no-tsne", "--quiet", "--strip", "3", "--threads", "1"])
    assert rc == 0 and out.is_file()
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["iters"] == 3
    v = report["validation"]
    assert set(v["baseline_percentiles_deg"]) == {"p10", "p25", "p50", "p75", "p90", "p100"}
    assert sum(b["n_crops"] for b in v["by_baseline"]) == v["nerfel"]["n_crops"]
    import cv2

    strip = cv2.imread(str(out.with_suffix(".strip.png")))
    cell = tiny_mined.crop_size * 3 + 2
    assert strip.shape == (3 * cell, 3 * cell, 3)
    assert len(report["strip"]["rows"]) == 3 and np.all(tiny_mined.is_val[report["strip"]["rows"]])
