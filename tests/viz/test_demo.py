"""``nerfels demo --headless`` end to end on the shipped assets (one run, ~30-50 s on 2
shared cores), and the recipe / scene-cache checks around it.

The run must regenerate the scene byte-for-byte (its content digest is checked against
``assets/demo/recipe.json``), write a recording that ``rerun rrd verify`` accepts and
that holds the documented entities with one row per recorded step, a history that
``Recorder.load`` reads back with inversion and refine steps, and print finite errors
that are the errors of the pose it saved against the scene's ground truth.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from nerfels.cli import main
from nerfels.errors import DatasetError, NerfelsError
from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose
from nerfels.solve.events import Recorder
from nerfels_viz import cli_demo

from .test_rerun_sink import read_rrd, verify

ERR_LINE = re.compile(r"^\s+(initial \(PnP\)|final)\s+t_err (\S+) m\s+r_err (\S+) deg$", re.M)


DOCUMENTED = {"initial (PnP)": (0.0113, 0.181), "final": (0.0063, 0.085)}
"""(t_err m, r_err deg) as README.md and assets/README.md quote them, at the printed precision."""


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """(out folder, stdout, demo.json) of one ``nerfels demo --headless`` run, in its own
    process as a user runs it: the demo pins its CPU numerics before torch and numpy
    load (nerfels/numerics.py), which this test process has already loaded."""
    import subprocess
    import sys

    out = tmp_path_factory.mktemp("demo")
    proc = subprocess.run([sys.executable, "-m", "nerfels.cli", "demo", "--headless", "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out, proc.stdout, json.loads((out / "demo.json").read_text())


def test_demo_prints_the_documented_errors(demo):
    """The printed errors are the documented ones, to the last printed digit, on any x86-64
    machine with the default one thread (measured 0.011312 m / 0.180617 deg PnP and
    0.006277 m / 0.085497 deg final with the pinned numerics and the textured decoder of
    issue 12; the cpu-mlp decoder it replaced gave 0.007454 m / 0.200413 deg)."""
    _, text, summary = demo
    assert "note: torch or numpy was loaded" not in text  # the pin came first
    printed = {m.group(1): (m.group(2), m.group(3)) for m in ERR_LINE.finditer(text)}
    assert printed == {k: (f"{t:.4f}", f"{r:.3f}") for k, (t, r) in DOCUMENTED.items()}, text
    assert (summary["n_matches"], summary["n_inliers"]) == (41, 37)


def test_demo_prints_finite_errors_of_the_saved_pose(demo):
    out, text, summary = demo
    printed = {m.group(1): (float(m.group(2)), float(m.group(3))) for m in ERR_LINE.finditer(text)}
    assert set(printed) == {"initial (PnP)", "final"}, text
    assert all(np.isfinite(v).all() for v in printed.values())
    assert "stage seconds" in text and "invert" in text and "refine" in text

    # the errors are those of the saved poses against the ground truth of the scene's own files
    pair = cli_demo.load_assets().pair
    assert (summary["ref"], summary["query"]) == (pair.ref, pair.query)
    T_world = {n: np.loadtxt(out / "scene" / f"{n}.pose.txt") for n in (pair.ref, pair.query)}
    T_gt = relative_pose(T_world[pair.ref], T_world[pair.query])
    for label, key, T_key in (("initial (PnP)", "initial", "T_query_ref_init"), ("final", "final", "T_query_ref")):
        T = np.asarray(summary[T_key], np.float64)
        assert T.shape == (4, 4) and np.isfinite(T).all()
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)  # a rotation, not NaN
        t_err, r_err = pose_errors_np(T, T_gt)
        assert printed[label] == pytest.approx((t_err, r_err), abs=1e-3)
        assert summary["errors"][key]["r_err_deg"] == pytest.approx(r_err, abs=1e-9)
    # the refinement moved the estimate away from PnP (this is what the demo shows)
    T_final, T_init = (np.asarray(summary[k]) for k in ("T_query_ref", "T_query_ref_init"))
    moved_t, moved_r = pose_errors_np(T_final, T_init)
    assert moved_t > 1e-3 or moved_r > 0.01
    # a sane pair: PnP is close (assets/README.md documents 0.011 m / 0.18 deg) and so is the refined pose
    for key in ("initial", "final"):
        assert summary["errors"][key]["r_err_deg"] < 1.0 and summary["errors"][key]["t_err_m"] < 0.05


def test_demo_history_has_inversion_and_refine_steps(demo):
    out, _, summary = demo
    rec = Recorder.load(out / "demo.npz")
    inv, ref = rec.steps("inversion"), rec.steps("refine")
    assert len(inv) == summary["steps"]["inversion"] > 0
    assert len(ref) == summary["steps"]["refine"] > 1
    assert len({s.nerfel for s in inv}) == summary["n_inverted"] >= 1  # one inversion per inverted Nerfel
    # the Recorder asked for patches and codes: both are in the saved history
    assert all(s.patches is not None for s in ref) and all(s.patches is not None for s in inv)
    assert any(s.codes is not None for s in inv)
    poses = rec.poses("refine")  # [n_steps, 4, 4]
    assert np.isfinite(poses).all()
    # the refinement starts at the PnP pose
    np.testing.assert_allclose(poses[0], np.asarray(summary["T_query_ref_init"]), atol=1e-9)


def test_demo_recording_is_valid_with_the_documented_entities(demo):
    out, _, summary = demo
    rrd = out / "demo.rrd"
    verify(rrd)
    assert len(rr.chunk.RrdReader(rrd).blueprints()) == 1
    static, rows = read_rrd(rrd)
    for entity in ("world", "world/points", "world/ref", "world/ref/image", "world/query_gt", "world/query_gt/image",
                   "world/query_init", "world/query_est/image", "world/ref/image/keypoints", "codes/tsne",
                   "codes/tsne/recovered"):
        assert "/" + entity in static, entity
    rec = Recorder.load(out / "demo.npz")
    refine = rec.steps("refine")
    inverted = sorted({s.nerfel for s in rec.steps("inversion")})
    assert len(inverted) == summary["n_inverted"]
    for i in inverted:
        assert f"/world/nerfels/{i}" in static
        steps = [s.step for s in rec.steps("inversion", nerfel=i)]
        for entity in ("inversion/observed", "inversion/rendered", "inversion/residual", "inversion/mask"):
            assert [s for s, _ in rows[(f"/nerfels/{i}/{entity}", "inversion_step")]] == steps, (i, entity)
        assert [s for s, _ in rows[(f"/plots/inversion/{i}/total", "inversion_step")]] == steps
    # one row per refine step on the estimated camera, the loss plots and each patch
    steps = [s.step for s in refine]
    n_patches = refine[0].patches.mask.shape[0]
    timed = ["/world/query_est", "/plots/refine/loss/total", "/plots/refine/loss/reprojection", "/plots/refine/loss/photometric",
             "/plots/refine/pose_error/t_err_m", "/plots/refine/pose_error/r_err_deg"]
    assert n_patches == len(inverted)  # every inverted Nerfel is a patch, named by its inversion index
    timed += [f"/nerfels/{i}/{k}" for i in inverted for k in ("observed", "rendered", "residual", "mask")]
    for entity in timed:
        assert [s for s, _ in rows[(entity, "refine_step")]] == steps, entity
    # the recorded curve starts at the printed PnP error
    r_err = [row["Scalars:scalars"][0] for _, row in rows[("/plots/refine/pose_error/r_err_deg", "refine_step")]]
    assert np.isfinite(r_err).all()
    assert r_err[0] == pytest.approx(summary["errors"]["initial"]["r_err_deg"], abs=1e-9)


def test_scene_cache_is_reused_and_a_wrong_digest_is_an_error(demo, tmp_path):
    out, _, _ = demo
    assets = cli_demo.load_assets()
    folder, reused = cli_demo.ensure_scene(assets, out / "scene", progress=False)
    assert reused and folder == out / "scene"
    assert cli_demo.scene_digest(folder) == assets.content_sha256
    # a tiny scene under a recipe whose digest it does not match: rendered, then refused
    from dataclasses import replace

    from nerfels.data.synth import SynthConfig

    tiny = replace(assets, synth=SynthConfig(frames=2, width=32, height=24), content_sha256="0" * 64)
    with pytest.raises(NerfelsError, match="no longer reproduces"):
        cli_demo.ensure_scene(tiny, tmp_path / "tiny", progress=False)
    # a cached scene whose pixels changed is rendered again (digest is over decoded pixels)
    good = replace(tiny, content_sha256=cli_demo.scene_digest(tmp_path / "tiny"))
    import cv2

    png = tmp_path / "tiny" / "frame-000000.color.png"
    img = cv2.imread(str(png))
    img[0, 0] ^= 255
    cv2.imwrite(str(png), img)
    assert cli_demo.scene_digest(tmp_path / "tiny") != good.content_sha256
    _, reused = cli_demo.ensure_scene(good, tmp_path / "tiny", progress=False)
    assert not reused and cli_demo.scene_digest(tmp_path / "tiny") == good.content_sha256
    with pytest.raises(NerfelsError, match="generator version"):
        cli_demo.ensure_scene(replace(good, generator_version=good.generator_version + 1), tmp_path / "t2")


def test_shipped_assets_are_small_and_consistent():
    root = cli_demo.load_assets().root
    files = [p for p in root.parent.rglob("*") if p.is_file()]
    total = sum(p.stat().st_size for p in files)
    # issue 12: three textured models (demo, HoloLens, redkitchen), each <= 5 MB, and the
    # demo's former cpu-mlp decoder for the benchmarks' side-by-side run
    assert total < 12 * 2**20, f"assets/ holds {total} bytes"
    models = [p for p in files if p.suffix == ".pt"]
    assert {p.parent.name for p in models} >= {"demo", "hololens-000", "7scenes-redkitchen"}
    assert all(p.stat().st_size <= 5_000_000 for p in models), [(p, p.stat().st_size) for p in models]
    for p in models:  # every shipped model has its report beside it
        assert p.with_suffix(".json").is_file(), p
    assets = cli_demo.load_assets()
    model = json.loads((root / "model.json").read_text())
    assert assets.synth.seed == 0 and (assets.synth.width, assets.synth.height, assets.synth.frames) == (320, 240, 60)
    assert np.load(root / "model.tsne.npy").shape == (model["n_nerfels"], 2)
    assert assets.pair.method == "nerfels"


def test_bad_assets_name_the_file_and_field(tmp_path, capsys):
    root = tmp_path / "assets"
    shutil.copytree(cli_demo.load_assets().root, root)
    pair = json.loads((root / "pair.json").read_text())
    del pair["query"]
    (root / "pair.json").write_text(json.dumps(pair))
    with pytest.raises(DatasetError, match="query"):
        cli_demo.load_assets(root)
    recipe = json.loads((root / "recipe.json").read_text())
    recipe["synth_config"]["width"] = 3
    (root / "recipe.json").write_text(json.dumps(recipe))
    with pytest.raises(DatasetError, match="width"):
        cli_demo.load_assets(root)
    (root / "recipe.json").unlink()
    assert main(["demo", "--headless", "--assets", str(root), "--out", str(tmp_path / "o")]) == 1
    assert "recipe.json" in capsys.readouterr().err
    assert main(["demo", "--headless", "--record", str(tmp_path / "x.txt"), "--out", str(tmp_path / "o")]) == 1
    assert ".rrd" in capsys.readouterr().err


def test_a_moved_demo_folder_names_its_own_files(demo, tmp_path):
    """demo.json's recording, history and scene are relative to its own folder: a copy
    elsewhere names the copy's files (before, the run's paths as typed: absolute here, so
    the copy named the original's; relative ones meant nothing from another folder), for
    the demo's rerun check and for ``nerfels view DIR``."""
    import argparse

    out, _, doc = demo
    moved = tmp_path / "elsewhere" / "d"
    shutil.copytree(out, moved)
    # the rerun check of the copy: its own files (before: the original's)
    assert cli_demo.previous_demo(moved) == {moved / "demo.json", moved / "demo.rrd", moved / "demo.npz"}
    assert doc["paths"] == cli_demo.PATHS_RULE
    assert (doc["recording"], doc["history"], doc["scene"], doc["model"]) == ("demo.rrd", "demo.npz", "scene", "demo")
    from nerfels_viz.cli_view import demo_arguments

    read = cli_demo.read_demo(moved)
    assert (read["recording"], read["history"], read["scene"]) == (moved / "demo.rrd", moved / "demo.npz",
                                                                  moved / "scene")
    args = argparse.Namespace(dataset=str(moved), model=None, pairs=None, history=None, ref=None, query=None,
                              method="nerfels", features="sift", option=[], keypoint_noise=0.0)
    pairs = demo_arguments(args)
    assert (args.dataset, args.history, args.ref, args.query) == (str(moved / "scene"), str(moved / "demo.npz"),
                                                                   doc["ref"], doc["query"])
    assert (args.method, args.features, dict(args.option)) == (doc["method"], doc["features"], doc["options"])
    assets = cli_demo.load_assets()
    assert args.model == assets.model and pairs == assets.pairs_csv
    # the history replays on the moved scene (its pair is checked by the scene folder's name)
    Recorder.load(args.history).check_pair(args.dataset, args.ref, args.query)


def test_demo_paths_are_read_relative_to_the_file_from_any_working_folder(tmp_path, monkeypatch):
    from nerfels.jsonio import write_json

    (tmp_path / "run" / "demo").mkdir(parents=True)
    (tmp_path / "other").mkdir()
    monkeypatch.chdir(tmp_path / "run")
    out = Path("demo")  # a relative --out, as `nerfels demo` defaults to (runs/demo)
    paths = cli_demo.demo_paths(out, recording=out / "demo.rrd", history=Path("elsewhere.npz"), scene=out / "scene")
    assert paths == {"recording": "demo.rrd", "history": "../elsewhere.npz", "scene": "scene",
                     "paths": cli_demo.PATHS_RULE}
    write_json(out / "demo.json", paths)
    monkeypatch.chdir(tmp_path / "other")
    read = cli_demo.read_demo(tmp_path / "run" / "demo")
    assert (read["recording"], read["history"], read["scene"]) == (
        tmp_path / "run" / "demo" / "demo.rrd", tmp_path / "run" / "elsewhere.npz", tmp_path / "run" / "demo" / "scene")
    # a file from before (no "paths"): read as it was written, relative to the working folder
    write_json(tmp_path / "run" / "demo" / "demo.json", {"recording": "demo/demo.rrd", "history": "demo/demo.npz",
                                                         "scene": "demo/scene"})
    assert cli_demo.read_demo(tmp_path / "run" / "demo")["recording"] == tmp_path / "other" / "demo" / "demo.rrd"
    assert cli_demo.read_demo(tmp_path / "other") is None  # no demo.json


def test_demo_arguments_keep_what_the_user_gave_and_a_model_path(tmp_path):
    """``nerfels view DIR --ref R --option K=V --pairs P`` of a demo folder: the user's pair
    end, options (after the demo's, so that they win) and pairs are kept, the demo's fill in
    the rest; a demo run with another model (``model`` a path relative to DIR) opens that file,
    not the shipped one, and the shipped model's name ``demo`` is never read as a path."""
    import argparse

    from nerfels.jsonio import write_json
    from nerfels_viz.cli_view import demo_arguments

    out = tmp_path / "d"
    (out / "scene").mkdir(parents=True)
    (out / "demo.npz").write_bytes(b"history")
    (tmp_path / "mine.pt").write_bytes(b"model")
    doc = {**cli_demo.demo_paths(out, recording=out / "demo.rrd", history=out / "demo.npz", scene=out / "scene"),
           "ref": "frame-000010", "query": "frame-000014", "method": "nerfels", "features": "sift",
           "options": {"iters": 40, "n_select": 6}, "keypoint_noise_px": 0.5, "model": "demo"}
    write_json(out / "demo.json", doc)

    def args(**given):
        return argparse.Namespace(**{"dataset": str(out), "model": None, "pairs": None, "history": None, "ref": None,
                                     "query": None, "method": "planar", "features": "gt", "option": [],
                                     "keypoint_noise": 0.0, **given})

    a = args(ref="frame-000011", option=[("iters", 5)], pairs="my.csv")
    assert demo_arguments(a) == "my.csv"
    assert (a.ref, a.query) == ("frame-000011", "frame-000014")
    assert dict(a.option) == {"iters": 5, "n_select": 6}  # the user's --option wins
    assert a.model == cli_demo.load_assets().model and a.keypoint_noise == 0.5
    assert cli_demo.read_demo(out)["model"] == "demo"  # the shipped model's name, not a path

    write_json(out / "demo.json", {**doc, "model": "../mine.pt"})
    b = args()
    assert demo_arguments(b) is None  # another model: no shipped pairs to offer
    assert Path(b.model) == tmp_path / "mine.pt"
