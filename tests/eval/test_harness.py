"""The evaluation harness end to end on a tiny synthetic sequence.

``perturbed-gt`` below is a real (if simple) method: it returns the ground-truth
``T_query_ref`` right-multiplied by a rotation of a known angle and a translation of a
known length, both drawn from the pair's seed, so the harness must report exactly
those errors.  Options make it fail, raise, log its calls or get interrupted on chosen
pairs; the environment variable ``HOLD_ENV`` (set only for a command a test starts, so
not part of the run's config) holds its later pairs until the process is killed.  It is
registered at import; spawned workers find it because the harness imports the module
that registered it.
"""

from __future__ import annotations

import json
import math
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from nerfels.cli import main as cli_main
from nerfels.data.pairs import PairRecord, write_pairs_csv
from nerfels.errors import ConfigError, DatasetError, NerfelsError
from nerfels.eval.harness import jsonable, run_config, run_evaluation
from nerfels.eval.report import write_json_atomic
from nerfels.geometry.numpy_ops import relative_pose
from nerfels.methods import MethodContext, PoseResult, register
from nerfels.data.pairs import pair_seed

HERE = Path(__file__).resolve().parent
N_FRAMES = 6


def expected_perturbation(seed: int, ref: str, query: str) -> tuple[float, float, np.ndarray, np.ndarray]:
    """(angle deg, length m, unit axis [3], unit direction [3]) the test method applies."""
    rng = np.random.default_rng(pair_seed(seed, ref, query))
    angle = float(rng.uniform(0.5, 12.0))
    length = float(rng.uniform(0.01, 0.6))
    axis = rng.normal(size=3)
    direction = rng.normal(size=3)
    return angle, length, axis / np.linalg.norm(axis), direction / np.linalg.norm(direction)


def _rotation(axis: np.ndarray, angle_deg: float) -> np.ndarray:  # [3] -> [3, 3] (Rodrigues)
    a = math.radians(angle_deg)
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(a) * Kx + (1 - math.cos(a)) * Kx @ Kx


def perturbation_matrix(seed: int, ref: str, query: str) -> np.ndarray:
    """``[4, 4]`` ``[R_d, t_d]`` of ``expected_perturbation``: rotation of its angle about its
    axis, translation of its length along its direction."""
    angle, length, axis, direction = expected_perturbation(seed, ref, query)
    D = np.eye(4)
    D[:3, :3] = _rotation(axis, angle)
    D[:3, 3] = length * direction
    return D


def pose_file(seq: Path, name: str) -> np.ndarray:
    """``T_world_cam [4, 4]`` of frame ``name`` read straight from its 7-Scenes pose file."""
    return np.loadtxt(seq / f"{name}.pose.txt")


HOLD_ENV = "PERTURBED_GT_HOLD"  # "RESULTS:N": once RESULTS (a results.json) lists N pairs, new pairs are held
HELD_S = 300.0  # a held pair's wait at most (it is killed long before), then it raises


def held_once_saved(hold: str) -> None:
    """Hold this pair (``HOLD_ENV``'s value ``RESULTS:N``) when the run's results.json
    already lists at least N pairs: wait, using no CPU, until the process is killed or
    orphaned (a worker whose parent ended).  A signal test that waits for N saved pairs
    then finds the run unfinished however fast or loaded the machine (the pairs finish at
    ``sleep_s`` each until the N are saved; none starts after), where a window of pairs of
    a fixed length was missed on a loaded machine (the test process was not scheduled in
    time and the run finished, rc 0)."""
    path, n = hold.rsplit(":", 1)
    try:
        saved = len(json.loads(Path(path).read_text())["pairs"])
    except (FileNotFoundError, ValueError, KeyError):  # not written yet (it is replaced atomically)
        saved = 0
    if saved < int(n):
        return
    parent, deadline = os.getppid(), time.monotonic() + HELD_S
    while os.getppid() == parent and time.monotonic() < deadline:
        time.sleep(0.05)
    raise RuntimeError(f"{HOLD_ENV}: a held pair was never killed")


MAIN_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")  # the main process's to handle (harness._MAIN_PROCESS_SIGNALS)


def signal_state() -> dict:
    """This process's pid, and for each of ``MAIN_SIGNALS`` its disposition (``SIG_IGN``,
    ``SIG_DFL`` or ``handler``) and whether it is blocked in this thread."""
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    out = {"pid": os.getpid()}
    for name in MAIN_SIGNALS:
        num = getattr(signal, name)
        h = signal.getsignal(num)
        out[name] = {"handler": "SIG_IGN" if h == signal.SIG_IGN else ("SIG_DFL" if h == signal.SIG_DFL else "handler"),
                     "blocked": num in blocked}
    return out


class PerturbedGroundTruth:
    """T_est = T_gt @ [R_d, t_d]: rotation error = angle(R_d), translation error = |t_d|
    (t_est - t_gt = R_gt t_d), both exact."""

    name = "perturbed-gt"

    def __init__(self, context: MethodContext):
        if context.options.get("bad_option"):
            raise ConfigError(f"perturbed-gt: bad_option={context.options['bad_option']!r} is not valid")
        self.context = context
        self.opts = context.options
        self.calls = 0

    def estimate(self, ref, query, observers=()):
        key = [ref.name, query.name]
        self.calls += 1
        if "log" in self.opts:
            with open(self.opts["log"], "a") as f:
                f.write(f"{ref.name},{query.name}\n")
        if self.opts.get("interrupt_after") and self.calls > self.opts["interrupt_after"]:
            raise KeyboardInterrupt
        if "signals_log" in self.opts:  # where this runs (a worker), what its signals do there
            with open(self.opts["signals_log"], "a") as f:
                f.write(json.dumps(signal_state()) + "\n")
        if os.environ.get(HOLD_ENV):
            held_once_saved(os.environ[HOLD_ENV])
        time.sleep(float(self.opts.get("sleep_s", 0.0)))  # a string from --option
        if key in self.opts.get("fail", []):
            return PoseResult.failed("chosen to fail", n_matches=3)
        if key in self.opts.get("raise", []):
            raise ValueError("boom")
        D = perturbation_matrix(self.context.seed, ref.name, query.name)
        T_gt = relative_pose(ref.T_world_cam, query.T_world_cam)
        # A global-RNG draw: identical across worker counts only because the harness
        # reseeds the global RNGs per pair.
        extras = {"global_draw": float(np.random.random()), "nan_value": math.nan, "arr": np.arange(2)}
        return PoseResult(
            status="ok", T_query_ref=T_gt @ D, n_matches=10, n_inliers=7, seconds={"solve": 1e-3}, extras=extras
        )


@register("perturbed-gt")
def make_perturbed_gt(context: MethodContext) -> PerturbedGroundTruth:
    return PerturbedGroundTruth(context)


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> tuple[Path, Path, list[tuple[str, str]]]:
    """(sequence folder, pairs CSV, pair keys): 6 small synthetic frames, 10 pairs."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("eval")
    seq = write_synthetic_sequence(root / "seq", SynthConfig(frames=N_FRAMES, width=40, height=30), progress=False)
    names = [f"frame-{i:06d}" for i in range(N_FRAMES)]
    keys = [(names[i], names[j]) for i in range(N_FRAMES) for j in range(i + 1, N_FRAMES) if j - i <= 2]
    pairs = root / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord(r, q, 0.5, 10.0, 0.3) for r, q in keys])
    return seq, pairs, keys


def _without_timing(results: dict) -> dict:
    out = {k: v for k, v in results.items() if k != "pairs"}
    out["pairs"] = [{k: v for k, v in rec.items() if k != "seconds"} for rec in results["pairs"]]
    return out


def _strict_load(path: Path) -> dict:
    def no_constants(token):
        raise ValueError(f"non-strict JSON token {token}")

    return json.loads(path.read_text(), parse_constant=no_constants)


def test_each_eval_worker_ignores_the_main_process_signals_and_does_not_block_them(scene, tmp_path):
    """Every pair solved by a worker reports, from that worker, SIGINT, SIGTERM and SIGHUP
    ignored and unblocked (``harness._ignore_main_process_signals``: the main process saves
    the results and stops the pool).  (Not compared with the test process's own: a shell's
    background job starts with SIGINT ignored, so that is not the code's doing.)  The
    group-signal test could not see a worker left at the defaults: killed by the group's
    SIGHUP or by the main process, it leaves the same results (session 16's miss)."""
    seq, pairs, keys = scene
    log = tmp_path / "signals.jsonl"
    ctx = MethodContext(features="gt", seed=7, options={"signals_log": str(log)})
    run_evaluation(seq, pairs, "perturbed-gt", ctx, tmp_path / "w2", workers=2, progress=False)
    seen = [json.loads(line) for line in log.read_text().splitlines()]
    assert len(seen) == len(keys)
    assert os.getpid() not in {s["pid"] for s in seen}  # each in a worker
    for s in seen:
        for name in MAIN_SIGNALS:
            assert s[name] == {"handler": "SIG_IGN", "blocked": False}, (name, s)


def test_the_hold_begins_once_n_pairs_are_saved(tmp_path, monkeypatch):
    """``held_once_saved`` (``HOLD_ENV``): with N - 1 pairs in results.json a pair goes on at
    once, with N it is held (here until a short bound runs out: it raises), not one pair
    later; a results.json not written yet holds nothing."""
    import tests.eval.test_harness as me

    results = tmp_path / "results.json"
    monkeypatch.setattr(me, "HELD_S", 0.2)
    assert me.held_once_saved(f"{results}:3") is None  # not written yet
    for n, held in ((2, False), (3, True), (4, True)):
        results.write_text(json.dumps({"pairs": [{}] * n}))
        if held:
            with pytest.raises(RuntimeError, match="never killed"):
                me.held_once_saved(f"{results}:3")
        else:
            assert me.held_once_saved(f"{results}:3") is None


def test_errors_are_exact_and_workers_give_identical_results(scene, tmp_path):
    seq, pairs, keys = scene
    ctx = MethodContext(features="gt", seed=7, options={"fail": [list(keys[1])], "raise": [list(keys[4])]})
    r1 = run_evaluation(seq, pairs, "perturbed-gt", ctx, tmp_path / "w1", workers=1, progress=False)
    r2 = run_evaluation(seq, pairs, "perturbed-gt", ctx, tmp_path / "w2", workers=2, progress=False)
    assert _without_timing(r1) == _without_timing(r2)
    assert _strict_load(tmp_path / "w2" / "results.json") == r2
    assert [(p["ref"], p["query"]) for p in r2["pairs"]] == keys  # pairs-file order

    for rec in r1["pairs"]:
        key = (rec["ref"], rec["query"])
        if key in (keys[1], keys[4]):
            continue
        angle, length, _, _ = expected_perturbation(7, *key)
        assert rec["status"] == "ok"
        assert rec["r_err_deg"] == pytest.approx(angle, abs=1e-6)
        assert rec["t_err_m"] == pytest.approx(length, abs=1e-9)
        assert (rec["n_matches"], rec["n_inliers"]) == (10, 7)
        assert set(rec["seconds"]) == {"solve", "load_frames", "total"}
        assert rec["extras"]["nan_value"] is None and rec["extras"]["arr"] == [0, 1]
        np.testing.assert_allclose(np.array(rec["T_query_ref"]).shape, (4, 4))
        # the stored pose is the method's T_query_ref itself (not its inverse, not the ground
        # truth): rebuilt here from the frames' pose files, inv(T_world_query) @ T_world_ref
        T_gt = np.linalg.inv(pose_file(seq, key[1])) @ pose_file(seq, key[0])
        np.testing.assert_allclose(np.array(rec["T_query_ref"]), T_gt @ perturbation_matrix(7, *key), rtol=0,
                                   atol=2e-9)  # measured 5.0e-10: the pose files' text precision

    failed, raised = r1["pairs"][1], r1["pairs"][4]
    assert failed["status"] == "failed" and failed["reason"] == "chosen to fail" and failed["n_matches"] == 3
    assert raised["status"] == "failed" and raised["reason"] == "ValueError: boom"
    assert any("boom" in line for line in raised["traceback"])
    for rec in (failed, raised):
        assert rec["t_err_m"] is None and rec["r_err_deg"] is None and rec["T_query_ref"] is None

    s = r1["summary"]
    assert s["n_pairs"] == len(keys) and s["n_failed"] == 2
    ok_t = sorted(expected_perturbation(7, *k)[1] for i, k in enumerate(keys) if i not in (1, 4))
    n_under = sum(t < 0.25 for t in ok_t)
    assert s["cutoffs"]["0.25"]["n"] == n_under
    assert s["cutoffs"]["0.25"]["mean_t_err_m"] == pytest.approx(np.mean([t for t in ok_t if t < 0.25]))
    assert s["median_t_err_m"] == pytest.approx(float(np.median(ok_t + [math.inf, math.inf])))
    assert r1["complete"] is True
    assert r1["config"] == run_config("perturbed-gt", ctx, "7scenes")

    # The report files: a Markdown table and a real PNG of the size plot_curves draws.
    assert "| perturbed-gt / gt |" in (tmp_path / "w1" / "table.md").read_text()
    png = (tmp_path / "w1" / "curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert struct.unpack(">II", png[16:24]) == (1200, 480)


def test_resume_reruns_nothing_and_extends_max_pairs(scene, tmp_path):
    seq, pairs, keys = scene
    log = tmp_path / "calls.txt"
    ctx = MethodContext(features="gt", options={"log": str(log)})
    out = tmp_path / "run"
    first = run_evaluation(seq, pairs, "perturbed-gt", ctx, out, max_pairs=4, progress=False)
    assert len(first["pairs"]) == 4 and first["complete"] is True
    assert log.read_text().splitlines() == [f"{r},{q}" for r, q in keys[:4]]

    # The full run computes only the remaining pairs, and keeps the first four as they were.
    full = run_evaluation(seq, pairs, "perturbed-gt", ctx, out, progress=False)
    assert log.read_text().splitlines() == [f"{r},{q}" for r, q in keys]
    assert full["pairs"][:4] == first["pairs"]
    # A third run reruns nothing at all; the timings stay those of the first runs.
    again = run_evaluation(seq, pairs, "perturbed-gt", ctx, out, progress=False, workers=2)
    assert len(log.read_text().splitlines()) == len(keys)
    assert again["pairs"] == full["pairs"]


def test_config_mismatch_is_refused_unless_overwrite(scene, tmp_path):
    seq, pairs, _ = scene
    out = tmp_path / "run"
    run_evaluation(seq, pairs, "perturbed-gt", MethodContext(features="gt", seed=1), out, max_pairs=2, progress=False)
    with pytest.raises(ConfigError, match=r"seed: stored 1, now 2.*--overwrite"):
        run_evaluation(seq, pairs, "perturbed-gt", MethodContext(features="gt", seed=2), out, progress=False)
    res = run_evaluation(
        seq, pairs, "perturbed-gt", MethodContext(features="gt", seed=2), out, max_pairs=2, progress=False, overwrite=True
    )
    assert res["config"]["seed"] == 2 and len(res["pairs"]) == 2
    assert json.loads((out / "results.json").read_text())["config"]["seed"] == 2


def test_results_from_another_pairs_file_are_refused(scene, tmp_path):
    seq, pairs, keys = scene
    out = tmp_path / "run"
    ctx = MethodContext(features="gt")
    run_evaluation(seq, pairs, "perturbed-gt", ctx, out, progress=False)
    with pytest.raises(ConfigError, match="not in the pairs file"):
        run_evaluation(seq, keys[:3], "perturbed-gt", ctx, out, progress=False)


def test_interrupt_leaves_valid_partial_results_and_resumes(scene, tmp_path):
    seq, pairs, keys = scene
    log = tmp_path / "calls.txt"
    out = tmp_path / "run"
    ctx = MethodContext(features="gt", options={"log": str(log), "interrupt_after": 3})
    with pytest.raises(KeyboardInterrupt):
        run_evaluation(seq, pairs, "perturbed-gt", ctx, out, progress=False, save_every_s=3600)
    partial = _strict_load(out / "results.json")
    assert [(p["ref"], p["query"]) for p in partial["pairs"]] == keys[:3]
    assert partial["complete"] is False and partial["summary"]["n_pairs"] == 3
    # interrupt_after counts calls per built method, so a fresh run gets through 3 more.
    with pytest.raises(KeyboardInterrupt):
        run_evaluation(seq, pairs, "perturbed-gt", ctx, out, progress=False)
    assert len(_strict_load(out / "results.json")["pairs"]) == 6
    calls = log.read_text().splitlines()
    # Each run calls its interrupted pair once more; no finished pair is ever rerun.
    assert calls == [f"{r},{q}" for r, q in keys[:4]] + [f"{r},{q}" for r, q in keys[3:7]]


def test_killed_run_always_leaves_a_parseable_file(scene, tmp_path):
    """SIGKILL a run mid-way while reading results.json as fast as possible: every read
    parses (atomic replace), and the file holds the pairs finished by then."""
    seq, pairs, _ = scene
    out = tmp_path / "run"
    script = f"""
import sys
sys.path.insert(0, {str(HERE)!r})
import test_harness
from nerfels.eval.harness import run_evaluation
from nerfels.methods import MethodContext
run_evaluation({str(seq)!r}, {str(pairs)!r}, "perturbed-gt", MethodContext(features="gt", options={{"sleep_s": 0.15}}),
               {str(out)!r}, progress=False, save_every_s=0.0)
"""
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    results = out / "results.json"
    reads, n_pairs, deadline = 0, 0, time.monotonic() + 60
    try:
        while n_pairs < 3 and time.monotonic() < deadline and proc.poll() is None:
            if results.exists():
                n_pairs = len(_strict_load(results)["pairs"])
                reads += 1
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    assert n_pairs >= 3 and reads > 1
    final = _strict_load(results)
    assert final["complete"] is False and len(final["pairs"]) >= 3


def test_write_json_atomic_keeps_old_file_on_failure(tmp_path):
    path = tmp_path / "results.json"
    write_json_atomic(path, {"a": 1})
    with pytest.raises(ValueError):
        write_json_atomic(path, {"a": math.nan})  # strict JSON refuses NaN before touching the file
    with pytest.raises(TypeError):
        write_json_atomic(path, {"a": object()})
    assert json.loads(path.read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]


def test_worker_errors_reach_the_caller(scene, tmp_path):
    seq, pairs, _ = scene
    ctx = MethodContext(features="gt", options={"bad_option": "x"})
    with pytest.raises(NerfelsError, match="bad_option='x' is not valid"):
        run_evaluation(seq, pairs, "perturbed-gt", ctx, tmp_path / "run", workers=2, progress=False)


def test_bad_inputs_are_named(scene, tmp_path):
    seq, pairs, _ = scene
    ctx = MethodContext(features="gt")
    with pytest.raises(DatasetError, match=r"pair 2 \(frame-000000, frame-000099\): no frame named 'frame-000099'"):
        run_evaluation(seq, [("frame-000000", "frame-000001"), ("frame-000000", "frame-000099")], "perturbed-gt",
                       ctx, tmp_path / "a", progress=False)
    with pytest.raises(ConfigError, match="unknown method 'nope'"):
        run_evaluation(seq, pairs, "nope", ctx, tmp_path / "b", progress=False)
    with pytest.raises(ConfigError, match="workers"):
        run_evaluation(seq, pairs, "perturbed-gt", ctx, tmp_path / "c", workers=0, progress=False)
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "results.json").write_text("{not json")
    with pytest.raises(DatasetError, match="not valid JSON"):
        run_evaluation(seq, pairs, "perturbed-gt", ctx, tmp_path / "d", progress=False)


def test_jsonable_is_strict():
    obj = {"x": np.float32(1.5), "y": [math.inf, np.int64(3)], "z": np.array([[1.0, np.nan]]), 4: Path("/a"), "b": np.bool_(True)}
    assert jsonable(obj) == {"x": 1.5, "y": [None, 3], "z": [[1.0, None]], "4": "/a", "b": True}
    json.dumps(jsonable(obj), allow_nan=False)


def test_cli_eval_writes_the_three_files(scene, tmp_path, capsys):
    seq, pairs, _ = scene
    out = tmp_path / "cli"
    rc = cli_main(["eval", str(seq), "--pairs", str(pairs), "--method", "perturbed-gt", "--features", "gt",
                   "--out", str(out), "--max-pairs", "3", "--seed", "5", "--option", "sleep_s=0", "--no-progress"])
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == ["curves.png", "results.json", "table.md"]
    res = _strict_load(out / "results.json")
    assert res["config"]["seed"] == 5 and res["config"]["options"] == {"sleep_s": "0"}
    assert len(res["pairs"]) == 3
    assert "perturbed-gt / gt" in capsys.readouterr().out
    # A mismatching rerun is a clean CLI error (exit 1, no traceback).
    rc = cli_main(["eval", str(seq), "--pairs", str(pairs), "--method", "perturbed-gt", "--features", "gt",
                   "--out", str(out), "--no-progress"])
    assert rc == 1
    assert "different run" in capsys.readouterr().err


def test_cli_eval_intrinsics_reach_the_reader_and_the_config(scene, tmp_path, capsys):
    """``--intrinsics`` / ``--depth-intrinsics`` open the sequence with those matrices (a
    depth-to-colour registration) and are recorded in the run's config; a bad file is a clean error."""
    seq, pairs, _ = scene
    K = np.loadtxt(seq / "camera-intrinsics.txt")
    Kd = K.copy()
    Kd[0, 0] *= 1.02
    Kd[1, 2] -= 1.5
    np.savetxt(tmp_path / "K_depth.txt", Kd)
    np.savetxt(tmp_path / "K.txt", K)
    out = tmp_path / "reg"
    rc = cli_main(["eval", str(seq), "--pairs", str(pairs), "--method", "perturbed-gt", "--features", "gt",
                   "--out", str(out), "--max-pairs", "2", "--option", "sleep_s=0", "--no-progress",
                   "--intrinsics", str(tmp_path / "K.txt"), "--depth-intrinsics", str(tmp_path / "K_depth.txt")])
    assert rc == 0
    cfg = _strict_load(out / "results.json")["config"]
    np.testing.assert_allclose(cfg["open_kwargs"]["K_depth"], Kd)
    np.testing.assert_allclose(cfg["open_kwargs"]["K"], K)
    (tmp_path / "bad.txt").write_text("1 2\n3 4\n")
    rc = cli_main(["eval", str(seq), "--pairs", str(pairs), "--method", "perturbed-gt", "--features", "gt",
                   "--out", str(tmp_path / "bad"), "--no-progress", "--depth-intrinsics", str(tmp_path / "bad.txt")])
    assert rc == 1
    err = capsys.readouterr().err
    assert "bad.txt" in err and "3x3" in err and "Traceback" not in err


@pytest.mark.slow
def test_pnp_with_gt_matches_end_to_end(tmp_path):
    """The real ``pnp`` method on exact ``gt`` matches of a synthetic scene: errors at
    round-off level without noise; with keypoint noise, the same file from 1 and 2 workers."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    seq = write_synthetic_sequence(tmp_path / "seq", SynthConfig(frames=16, width=160, height=120), progress=False)
    names = [f"frame-{i:06d}" for i in range(16)]
    pairs = tmp_path / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord(names[i], names[i + 1], 0.5, 10.0, 0.3) for i in range(6)])

    exact = run_evaluation(seq, pairs, "pnp", MethodContext(features="gt"), tmp_path / "exact", progress=False)
    s = exact["summary"]
    assert s["n_failed"] == 0
    assert s["cutoffs"]["0.25"]["n"] == 6
    assert s["cutoffs"]["0.25"]["mean_t_err_m"] < 1e-6 and s["cutoffs"]["0.25"]["mean_r_err_deg"] < 1e-5
    assert s["recall"]["5cm_5deg"] == 1.0 and s["auc_r_deg"]["5"] > 0.9999

    noisy = MethodContext(features="gt", keypoint_noise_px=1.0, seed=3)
    n1 = run_evaluation(seq, pairs, "pnp", noisy, tmp_path / "n1", progress=False)
    n2 = run_evaluation(seq, pairs, "pnp", noisy, tmp_path / "n2", workers=2, progress=False)
    assert _without_timing(n1) == _without_timing(n2)
    assert n1["summary"]["median_r_err_deg"] > 1e-3  # the noise did reach the poses


def test_failed_start_leaves_no_file_to_block_a_corrected_run(scene, tmp_path):
    seq, pairs, _ = scene
    out = tmp_path / "run"
    with pytest.raises(ConfigError, match="bad_option"):
        run_evaluation(seq, pairs, "perturbed-gt", MethodContext(features="gt", options={"bad_option": 1}), out,
                       progress=False)
    assert not (out / "results.json").exists()
    res = run_evaluation(seq, pairs, "perturbed-gt", MethodContext(features="gt"), out, max_pairs=1, progress=False)
    assert len(res["pairs"]) == 1
    with pytest.raises(ConfigError, match="no pairs"):
        run_evaluation(seq, [], "perturbed-gt", MethodContext(features="gt"), tmp_path / "empty", progress=False)


def test_pair_worker_holds_its_solver_or_its_start_error(scene):
    """A worker process's state is one PairWorker: the solver's records, or the error its
    start met, handed back for every pair (no module dict filled in by the initializer)."""
    from nerfels.eval.harness import EvalSpec, PairWorker

    seq, _, keys = scene

    def spec(options: dict) -> EvalSpec:
        ctx = MethodContext(features="gt", seed=3, options=options)
        return EvalSpec(scenes=((None, str(seq), None),), open_kwargs={}, method_name="perturbed-gt",
                        method_module=None, config=run_config("perturbed-gt", ctx, None), threads=1)

    worker = PairWorker.start(spec({}))
    assert worker.error is None
    kind, rec = worker.solve((None, *keys[1]))
    angle, length, _, _ = expected_perturbation(3, *keys[1])
    assert kind == "ok" and (rec["ref"], rec["query"]) == keys[1]
    assert rec["t_err_m"] == pytest.approx(length, abs=1e-9) and rec["r_err_deg"] == pytest.approx(angle, abs=1e-6)

    broken = PairWorker.start(spec({"bad_option": "x"}))
    assert broken.solver is None
    kind, payload = broken.solve((None, *keys[0]))
    assert kind == "error" and payload[:2] == (True, "perturbed-gt: bad_option='x' is not valid")  # a serial run's words


@pytest.mark.timeout(120)
def test_an_interrupt_while_saving_keeps_every_pair_the_workers_finished(scene, tmp_path):
    """A signal arrives while the main process takes a record (``on_record``: saving
    results.json is slow under load), after the other worker has finished more pairs
    (in ``wait``'s done set, or still in the pool's pipe): every finished pair still
    reaches ``on_record``; only the pairs running when the workers are stopped (at most
    one per worker) are lost.  The race behind test_signals' flaky group-signal test."""
    from nerfels.eval.harness import EvalSpec, _registering_module, _run_parallel

    seq, _, keys = scene
    log = tmp_path / "calls.txt"
    ctx = MethodContext(features="gt", seed=3, options={"sleep_s": 0.2, "log": str(log)})
    spec = EvalSpec(scenes=((None, str(seq), None),), open_kwargs={}, method_name="perturbed-gt",
                    method_module=_registering_module("perturbed-gt"), config=run_config("perturbed-gt", ctx, None),
                    threads=1)
    taken: list = []

    def on_record(rec: dict) -> None:
        taken.append((rec["ref"], rec["query"]))
        if len(taken) == 1:  # hold on until the workers have started 4 pairs, so >= 1 more finished
            deadline = time.monotonic() + 60
            while len(log.read_text().splitlines()) < 4 and time.monotonic() < deadline:
                time.sleep(0.02)
            raise KeyboardInterrupt  # what the signal handler raises

    with pytest.raises(KeyboardInterrupt):
        _run_parallel([(None, *k) for k in keys], 2, spec, on_record)
    started = [tuple(line.split(",")) for line in log.read_text().splitlines()]
    # The record being taken when the signal came is handed over again (on_record keys
    # its records, so twice is harmless); every other one once.
    assert taken.count(taken[0]) <= 2 and len(set(taken)) >= len(taken) - 1
    assert len(started) >= 4 and set(taken) <= set(started)
    assert len(set(taken)) >= len(started) - 2


def test_a_resume_refuses_records_of_another_results_schema_and_overwrite_redoes_them(scene, tmp_path):
    """The run's config carries what its records mean (``results_schema``) and the code
    that wrote them (``nerfels_version``).  A results.json written before the confidence
    test (no schema: its ``ok`` poses passed RANSAC only) or by a newer nerfels is not
    resumed: one line names the schemas and ``--overwrite``, which redoes every pair.
    Another ``nerfels_version`` with the same schema resumes as before."""
    from nerfels.eval.harness import RESULTS_SCHEMA

    seq, pairs, keys = scene
    log = tmp_path / "calls.txt"
    ctx = MethodContext(features="gt", options={"log": str(log)})
    out = tmp_path / "run"
    first = run_evaluation(seq, pairs, "perturbed-gt", ctx, out, max_pairs=3, progress=False)
    assert first["config"]["results_schema"] == RESULTS_SCHEMA >= 2
    from nerfels import __version__

    assert first["config"]["nerfels_version"] == __version__
    results = out / "results.json"
    doc = json.loads(results.read_text())

    def write(config: dict) -> None:
        results.write_text(json.dumps({**doc, "config": config}))

    old = {k: v for k, v in doc["config"].items() if k not in ("results_schema", "nerfels_version")}
    for config, shown in ((old, "results schema 1, before the confidence test"),
                          ({**doc["config"], "results_schema": RESULTS_SCHEMA + 1},
                           f"results schema {RESULTS_SCHEMA + 1}, by a newer nerfels")):
        write(config)
        with pytest.raises(ConfigError) as err:
            run_evaluation(seq, pairs, "perturbed-gt", ctx, out, progress=False)
        assert shown in str(err.value) and "--overwrite" in str(err.value) and "\n" not in str(err.value)
        assert len(log.read_text().splitlines()) == 3  # nothing ran, and the file is untouched
        assert json.loads(results.read_text())["config"] == config

    # Another version of the code, same schema: resumed, the three records kept as they were.
    write({**doc["config"], "nerfels_version": "0.0.1"})
    full = run_evaluation(seq, pairs, "perturbed-gt", ctx, out, progress=False)
    assert full["pairs"][:3] == first["pairs"] and len(log.read_text().splitlines()) == len(keys)
    assert full["config"]["nerfels_version"] == __version__

    # --overwrite on a stale file redoes every pair.
    write(old)
    again = run_evaluation(seq, pairs, "perturbed-gt", ctx, out, progress=False, overwrite=True)
    assert len(log.read_text().splitlines()) == 2 * len(keys) and again["config"]["results_schema"] == RESULTS_SCHEMA
