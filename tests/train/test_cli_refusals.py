"""`nerfels train` never loses work or ignores a flag silently, and a model carries the
crop size it was trained with (issue 24's probe: `--out` over an existing model or file,
`--resume` with another preset, a crop size read from a side file relative to the
working directory, mining thresholds settable from the command line)."""

from __future__ import annotations

import json
import os

import pytest

from nerfels.cli import main

FAST = ["--batch-rays", "64", "--no-footprint", "--no-tsne", "--quiet", "--strip", "0", "--cross-view", "0",
        "--threads", "1", "--final-val-crops", "8", "--val-crops", "8"]


@pytest.fixture(scope="module")
def trained(tiny_mined, tmp_path_factory):
    """A 2-step model of the tiny mined scene (crop size 12) and its mined set's path."""
    root = tmp_path_factory.mktemp("refusals")
    mined = root / "m"
    tiny_mined.save(mined)
    out = root / "model.pt"
    assert main(["train", "unused", "--out", str(out), "--mined", f"{mined}.npz", "--iters", "2", *FAST]) == 0
    return out, f"{mined}.npz"


def _train(out, mined, *extra):
    return main(["train", "unused", "--out", str(out), "--mined", mined, "--iters", "3", *FAST, *extra])


def test_existing_model_is_refused_without_resume_or_overwrite(trained, capsys):
    out, mined = trained
    before = out.read_bytes()
    assert _train(out, mined) == 1
    err = capsys.readouterr().err
    assert f"--out {out} exists" in err and "--resume" in err and "--overwrite" in err
    assert len(err.strip().splitlines()) == 1 and out.read_bytes() == before


def test_ordinary_file_and_folder_are_refused(trained, tmp_path, capsys):
    _, mined = trained
    text = tmp_path / "afile.txt"
    text.write_text("keep me")
    assert _train(text, mined) == 1
    assert text.read_text() == "keep me" and not (tmp_path / "afile.json").exists()
    assert _train(tmp_path, mined) == 1
    err = capsys.readouterr().err
    assert "exists" in err and "is a folder" in err
    assert main(["train", "unused", "--out", str(text), "--mined", mined, "--resume", "--overwrite", *FAST]) == 1
    assert "either --resume or --overwrite" in capsys.readouterr().err


def test_overwrite_replaces_and_resume_continues(trained, tmp_path):
    out, mined = trained
    copy = tmp_path / "model.pt"
    copy.write_bytes(out.read_bytes())
    assert _train(copy, mined, "--overwrite") == 0
    assert json.loads(copy.with_suffix(".json").read_text())["iters"] == 3
    assert _train(copy, mined, "--resume", "--iters", "5") == 0
    assert json.loads(copy.with_suffix(".json").read_text())["iters"] == 5


@pytest.mark.parametrize("flag, value", [("--preset", "paper"), ("--lr", "0.01"), ("--batch-rays", "32")])
def test_resume_refuses_a_flag_that_would_be_ignored(trained, tmp_path, capsys, flag, value):
    out, mined = trained
    copy = tmp_path / "model.pt"
    copy.write_bytes(out.read_bytes())
    args = ["train", "unused", "--out", str(copy), "--mined", mined, "--iters", "3", "--resume",
            *[a for a in FAST if a not in ("--batch-rays", "64")], flag, value]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert f"{flag} {value} differs from {copy}'s" in err and copy.read_bytes() == out.read_bytes()


def test_resume_with_the_same_flags_and_report_keeps_the_stored_preset(trained, tmp_path):
    out, mined = trained
    copy = tmp_path / "model.pt"
    copy.write_bytes(out.read_bytes())
    assert _train(copy, mined, "--resume", "--preset", "textured", "--iters", "4") == 0
    assert json.loads(copy.with_suffix(".json").read_text())["preset"] == "textured"  # the default's


def test_quiet_draws_no_progress_bar(tiny_mined, tmp_path, capfd):
    """Every report on (the footprint's depth pass drew a bar under --quiet)."""
    mined = tmp_path / "m"
    tiny_mined.save(mined)
    quiet = [a for a in FAST if a not in ("--no-footprint", "--no-tsne")]
    assert main(["train", tiny_mined.meta["dataset"], "--out", str(tmp_path / "q.pt"), "--mined", f"{mined}.npz",
                 "--iters", "2", *quiet]) == 0
    err = capfd.readouterr().err
    assert "\r" not in err and "it/s" not in err and "%|" not in err


def test_model_carries_its_crop_size_whatever_the_working_directory(trained, tmp_path, monkeypatch):
    from nerfels.methods.nerfels import PATCH_DEFAULTS, inversion_config
    from nerfels.train import load_model

    out, mined = trained
    model = load_model(out)
    assert model.meta["crop_size"] == 12
    os.remove(mined)  # the side file gone: the crop size still comes from the model
    os.remove(mined.replace(".npz", ".json"))
    monkeypatch.chdir(tmp_path)
    assert inversion_config(dict(PATCH_DEFAULTS), load_model(out)).crop_size == 12


@pytest.mark.parametrize("path", ["assets/demo/model.pt",
                                  "assets/models/hololens-000/model.pt", "assets/models/7scenes-redkitchen/model.pt"])
def test_shipped_models_store_their_crop_size(path):
    from pathlib import Path

    from nerfels.train.checkpoint import load_checkpoint

    root = Path(__file__).resolve().parents[2]
    assert load_checkpoint(root / path).meta["crop_size"] == 32  # mined with 32 px crops (assets/README.md)


def test_reports_fit_their_budget_and_say_what_they_cut(tiny_mined, tmp_path, capsys):
    mined = tmp_path / "m"
    tiny_mined.save(mined)
    out = tmp_path / "r.pt"
    fast = ["--batch-rays", "64", "--no-footprint", "--no-tsne", "--quiet", "--threads", "1", "--val-crops", "8"]
    assert main(["train", "unused", "--out", str(out), "--mined", f"{mined}.npz", "--iters", "2", *fast,
                 "--report-minutes", "1e-6", "--strip", "3", "--cross-view", "4"]) == 0
    report = json.loads(out.with_suffix(".json").read_text())
    capped = report["reports"]["capped"]
    assert capped["held-out crops"]["used"] == 1 and report["validation"]["nerfel"]["n_crops"] <= 1
    assert capped["cross-view pairs per bin"] == {"used": 0, "asked": 4} and "cross_view_psnr" not in report
    assert capped["strip crops"]["used"] == 0 and "strip" not in report
    text = capsys.readouterr().out
    assert "reports cut to fit 0 s" in text and "cross-view PSNR skipped" in text


def test_resumable_overrides_take_zero_weights_and_every_frame_pose_flag_and_refuse_the_rest():
    """What a new or resumed ``nerfels train`` takes from the flags (``_resumable_overrides``):
    a loss weight of 0 is a weight (the term off), not refused; every ``--frame-pose-*`` flag
    given is taken, the warm-up too; a negative, NaN or infinite weight is refused naming its flag."""
    import argparse
    import math

    from nerfels.cli.train import _resumable_overrides
    from nerfels.errors import ConfigError

    def flags(**given):
        return argparse.Namespace(**{"texture_smooth": None, "depth_spread_weight": None, "frame_pose_lr": None,
                                     "frame_pose_warmup": None, "frame_pose_prior": None, **given})

    assert _resumable_overrides(flags()) == {}
    assert _resumable_overrides(flags(texture_smooth=0.0, depth_spread_weight=0.0)) == {
        "texture_smooth": 0.0, "depth_spread_weight": 0.0}
    assert _resumable_overrides(flags(frame_pose_lr=1e-3, frame_pose_warmup=7, frame_pose_prior=0.2)) == {
        "frame_pose_lr": 1e-3, "frame_pose_warmup": 7, "frame_pose_prior": 0.2}
    for flag, key in (("--texture-smooth", "texture_smooth"), ("--depth-spread-weight", "depth_spread_weight")):
        for bad in (-0.1, math.nan, math.inf):
            with pytest.raises(ConfigError, match=f"^{flag} must be a finite number >= 0, got {bad}$"):
                _resumable_overrides(flags(**{key: bad}))
