"""``nerfels bench``: the fast benchmarks run and report sane, JSON-serialisable numbers."""

import json

import pytest

from nerfels.bench import BENCHMARKS, run_benchmarks
from nerfels.cli import main
from nerfels.errors import ConfigError


def test_fast_benchmarks_report_numbers(tmp_path):
    res = run_benchmarks(["se3", "pnp"], repeats=1, workdir=tmp_path, progress=False)
    json.dumps(res, allow_nan=False)
    assert res["machine"]["cpus"] >= 1
    assert res["results"]["se3"]["exp_log_per_s"] > 0
    for solver in ("poselib", "opencv"):
        r = res["results"]["pnp"][solver]
        # 500 of the 1000 sampled matches are inliers with 1 px noise; RANSAC at 4 px finds ~all of them.
        assert r["status"] == "ok" and 490 <= r["n_inliers"] <= 510 and r["seconds"] > 0


def test_unknown_benchmark_is_a_clear_error():
    with pytest.raises(ConfigError, match="unknown benchmark"):
        run_benchmarks(["nope"], progress=False)


def test_cli_writes_json_file(tmp_path, capsys):
    out = tmp_path / "bench.json"
    # se3 (a fraction of a second), not pnp: the CLI writes the named benchmarks' JSON either
    # way, and pnp's numbers are test_fast_benchmarks_report_numbers' (one pnp run, not two)
    assert main(["bench", "se3", "--repeats", "1", "--quiet", "--out", str(out)]) == 0
    assert set(json.loads(out.read_text())["results"]) == {"se3"}
    assert main(["bench", "--list"]) == 0
    listed = capsys.readouterr().out
    assert all(name in listed for name in BENCHMARKS)


def test_threads_are_set_recorded_and_restored(tmp_path):
    import cv2
    import torch

    before, cv_before = torch.get_num_threads(), cv2.getNumThreads()
    want = 2 if before == 1 else 1
    cv2.setNumThreads(3)  # neither setting: the run's OpenCV threads are the bench's, as eval's
    try:
        res = run_benchmarks(["se3"], repeats=1, workdir=tmp_path, progress=False, threads=want)
        assert res["threads"] == want and res["machine"]["torch_threads"] == want
        assert res["machine"]["opencv_threads"] == want
        assert torch.get_num_threads() == before and cv2.getNumThreads() == 3
    finally:
        cv2.setNumThreads(cv_before)
    with pytest.raises(ConfigError, match="--threads must be an integer >= 1"):
        run_benchmarks(["se3"], progress=False, threads=0)
    out = tmp_path / "b.json"
    assert main(["bench", "se3", "--repeats", "1", "--quiet", "--threads", str(want), "--out", str(out)]) == 0
    assert json.loads(out.read_text())["machine"]["torch_threads"] == want
    assert torch.get_num_threads() == before


def test_bad_bench_option_is_a_one_line_error(capsys):
    assert main(["bench", "pair", "--quiet", "--option", "solver"]) == 1
    assert "--option 'solver': expected KEY=VALUE" in capsys.readouterr().err
