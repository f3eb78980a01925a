"""``eval --ray`` and ``train-many`` on a real local Ray instance (started once for the
module on this machine, 2 CPUs, no dashboard; stopped at the end).

The method is the harness tests' ``perturbed-gt`` (exact, known errors; a global-RNG
draw that only the harness's per-pair reseeding makes reproducible), and ``dies-once``,
the same method whose process SIGKILLs itself on chosen pairs: once (a marker file
remembers it), or every time.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from nerfels.data.pairs import PairRecord, write_pairs_csv
from nerfels.errors import ConfigError, NerfelsError
from nerfels.eval.harness import run_evaluation
from nerfels.eval.ray_backend import RayOptions
from nerfels.methods import MethodContext, register

from .test_harness import HOLD_ENV, PerturbedGroundTruth, perturbation_matrix, pose_file

HERE = Path(__file__).resolve().parent
N_FRAMES = 6
SCENES = ("scene-a", "scene-b", "scene-c")


class DiesOnce(PerturbedGroundTruth):
    """``perturbed-gt`` whose worker process is killed (SIGKILL) on the pairs of option
    ``die_once`` the first time it meets them (per ``marker_dir``), and on those of
    ``die_always`` every time.  Each attempt is logged to ``log`` first."""

    name = "dies-once"

    def estimate(self, ref, query, observers=()):
        key = [ref.name, query.name]
        if key in self.opts.get("die_once", []) or key in self.opts.get("die_always", []):
            marker = Path(self.opts["marker_dir"]) / f"{ref.name},{query.name}"
            if key in self.opts.get("die_always", []) or not marker.exists():
                marker.touch()
                with open(self.opts["log"], "a") as f:
                    f.write(f"{ref.name},{query.name},died\n")
                os.kill(os.getpid(), signal.SIGKILL)
        return super().estimate(ref, query, observers)


@register("dies-once")
def make_dies_once(context: MethodContext) -> DiesOnce:
    return DiesOnce(context)


@pytest.fixture(scope="module")
def ray_instance():
    """One local Ray instance for the module, bound to the loopback interface as the CLI's
    (``ray_backend._init_local``); the test process's signal handlers (which ``ray.init``
    replaces) are put back."""
    import ray

    from nerfels.eval.ray_backend import _init_local

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.perf_counter()
    _init_local(ray, dict(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
                          configure_logging=False))
    started = time.perf_counter() - t0
    for s, h in handlers.items():
        signal.signal(s, h)
    try:
        yield ray, started
    finally:
        ray.shutdown()


@pytest.fixture(scope="module")
def collection(tmp_path_factory) -> tuple[Path, Path, list[tuple[str, str, str]]]:
    """(collection folder, pairs CSV with a scene column, keys): three 6-frame 40x30
    synthetic scenes, 9 pairs each."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("ray")
    for seed, name in enumerate(SCENES):
        write_synthetic_sequence(root / "scenes" / name, SynthConfig(seed=seed, frames=N_FRAMES, width=40, height=30),
                                 progress=False)
    names = [f"frame-{i:06d}" for i in range(N_FRAMES)]
    keys = [(s, names[i], names[j]) for s in SCENES for i in range(N_FRAMES) for j in range(i + 1, N_FRAMES)
            if j - i <= 2]
    pairs = root / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord(r, q, 0.5, 10.0, 0.3, s) for s, r, q in keys])
    return root / "scenes", pairs, keys


def _poses(results: dict) -> dict:
    return {(p.get("scene"), p["ref"], p["query"]): p["T_query_ref"] for p in results["pairs"]}


def _without_timing(results: dict) -> dict:
    out = {k: v for k, v in results.items() if k != "pairs"}
    out["pairs"] = [{k: v for k, v in rec.items() if k != "seconds"} for rec in results["pairs"]]
    return out


@pytest.mark.timeout(120)
def test_ray_gives_the_records_of_one_worker_on_a_collection(ray_instance, collection, tmp_path):
    root, pairs, keys = collection
    ctx = MethodContext(features="gt", seed=7, options={"fail": [list(keys[1][1:])]})
    one = run_evaluation(root, pairs, "perturbed-gt", ctx, tmp_path / "w1", progress=False)
    ray = run_evaluation(root, pairs, "perturbed-gt", ctx, tmp_path / "ray", progress=False, ray=RayOptions())
    # Bit-identical poses, errors, global-RNG draws, in pairs-file order.
    assert _without_timing(ray) == _without_timing(one)
    assert [(p["scene"], p["ref"], p["query"]) for p in ray["pairs"]] == keys
    assert json.loads((tmp_path / "ray" / "results.json").read_text())["pairs"] == ray["pairs"]
    for rec in ray["pairs"]:
        if rec["status"] == "ok":  # the pose is the method's, rebuilt from the scene's own pose files
            seq = root / rec["scene"]
            T_gt = np.linalg.inv(pose_file(seq, rec["query"])) @ pose_file(seq, rec["ref"])
            np.testing.assert_allclose(rec["T_query_ref"], T_gt @ perturbation_matrix(7, rec["ref"], rec["query"]),
                                       rtol=0, atol=2e-9)
    assert sum(r["status"] != "ok" for r in ray["pairs"]) == 3  # the chosen pair fails in each scene
    # Each scene's records are those of a run on that scene alone (same pair seeds).
    alone = run_evaluation(root / "scene-b", [k[1:] for k in keys if k[0] == "scene-b"], "perturbed-gt", ctx,
                           tmp_path / "alone", progress=False)
    assert [{k: v for k, v in r.items() if k not in ("scene", "seconds")} for r in ray["pairs"]
            if r["scene"] == "scene-b"] == [{k: v for k, v in r.items() if k != "seconds"} for r in alone["pairs"]]
    assert ray["summary_by_scene"]["scene-b"] == alone["summary"]
    # table.md: the total over the 27 pairs, then one row per scene.
    table = (tmp_path / "ray" / "table.md").read_text()
    assert "| perturbed-gt / gt: all 3 scenes | perturbed-gt | gt | 27 | 3 |" in table
    for scene in SCENES:
        assert f"| {scene} | perturbed-gt | gt | 9 | 1 |" in table


@pytest.mark.timeout(180)
def test_killed_tasks_are_retried_then_recorded_as_failed(ray_instance, collection, tmp_path):
    root, _, keys = collection
    scene_keys = [k[1:] for k in keys if k[0] == "scene-a"]
    log, markers = tmp_path / "calls.txt", tmp_path / "markers"
    markers.mkdir()
    once, always = list(scene_keys[2]), list(scene_keys[5])
    ctx = MethodContext(features="gt", seed=3, options={"die_once": [once], "die_always": [always],
                                                         "marker_dir": str(markers), "log": str(log)})
    res = run_evaluation(root / "scene-a", scene_keys, "dies-once", ctx, tmp_path / "ray", progress=False,
                         ray=RayOptions(max_retries=1))
    by_key = {(p["ref"], p["query"]): p for p in res["pairs"]}
    assert len(by_key) == len(scene_keys) and res["complete"] is True
    calls = log.read_text().splitlines()
    # Killed once, rerun by Ray: the pose of an undisturbed run.
    assert calls.count(f"{once[0]},{once[1]},died") == 1 and calls.count(f"{once[0]},{once[1]}") == 1
    reference = run_evaluation(root / "scene-a", scene_keys, "perturbed-gt", MethodContext(features="gt", seed=3),
                               tmp_path / "w1", progress=False)
    for rec in reference["pairs"]:
        key = (rec["ref"], rec["query"])
        if list(key) != always:
            assert by_key[key]["status"] == "ok" and by_key[key]["T_query_ref"] == rec["T_query_ref"]
    # Killed on both attempts: a failed pair with the reason, not a dead run.
    lost = by_key[tuple(always)]
    assert calls.count(f"{always[0]},{always[1]},died") == 2
    assert lost["status"] == "failed" and lost["T_query_ref"] is None and lost["t_err_m"] is None
    assert lost["reason"].startswith("Ray task lost after 2 attempts: ")
    assert res["summary"]["n_failed"] == 1


def _eval_ray_then_sigterm(root: Path, pairs: Path, out: Path, log: Path) -> tuple[int, str]:
    """``nerfels eval --ray`` in a subprocess (its own local Ray instance), sent SIGTERM
    once results.json holds 3 pairs; its exit status and stderr.  From then on every pair
    that starts is held until its worker is killed (``test_harness.HOLD_ENV``, in the
    command's environment only): the signal always finds the run unfinished, however slow
    the test process is to send it (the 0.4 s pairs keep the run from finishing before the 3
    are saved)."""
    argv = ["eval", str(root), "--pairs", str(pairs), "--method", "perturbed-gt", "--features", "gt", "--out",
            str(out), "--option", "sleep_s=0.4", "--option", f"log={log}", "--no-progress"]
    script = ("import sys; sys.path.insert(0, sys.argv[1]); import test_harness\n"  # registers perturbed-gt
              "from nerfels.cli import main; sys.exit(main(sys.argv[2:]))")
    hold = {HOLD_ENV: f"{out / 'results.json'}:3"}
    proc = subprocess.Popen([sys.executable, "-c", script, str(HERE), *argv, "--ray", "--ray-local-cpus", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, **hold})
    results = out / "results.json"
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if results.exists() and len(json.loads(results.read_text())["pairs"]) >= 3:
                break
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, err


@pytest.mark.timeout(300)
def test_sigterm_mid_run_keeps_finished_pairs_and_the_run_resumes(ray_instance, collection, tmp_path):
    """``nerfels eval --ray`` in a subprocess (its own local Ray instance) gets SIGTERM after
    a few pairs: exit 143, every finished pair in results.json; resuming here (the
    module's instance) runs only the others."""
    root, pairs, keys = collection
    out, log = tmp_path / "run", tmp_path / "calls.txt"
    code, err = _eval_ray_then_sigterm(root, pairs, out, log)  # no retry: the teardown race is fixed
    results = out / "results.json"
    assert code == 128 + signal.SIGTERM, err[:3000]
    assert "nerfels eval: interrupted by SIGTERM" in err
    partial = json.loads(results.read_text())
    done = [(p["scene"], p["ref"], p["query"]) for p in partial["pairs"]]
    assert 3 <= len(done) < len(keys) and partial["complete"] is False
    # Resume on the module's instance: the finished pairs are kept as they were.
    options = {"sleep_s": "0.4", "log": str(log)}
    full = run_evaluation(root, pairs, "perturbed-gt", MethodContext(features="gt", options=options), out,
                          progress=False, ray=RayOptions())
    assert full["complete"] is True and len(full["pairs"]) == len(keys)
    # Kept as they were, timings included: a finished pair was not rerun.
    assert [p for p in full["pairs"] if (p["scene"], p["ref"], p["query"]) in set(done)] == partial["pairs"]
    # Every pair ran; only those in flight (or not yet collected) at the signal ran twice.
    assert len(keys) <= len(log.read_text().splitlines()) < len(keys) + 2 * 2 + 2


def _tree_listening(proc) -> tuple[set, dict]:
    """(the listening (ip, port, pid) of ``proc`` and its descendants, {pid: create time})."""
    import psutil

    procs = [proc]
    try:
        procs += proc.children(recursive=True)
    except psutil.Error:
        pass
    sockets, alive = set(), {}
    for p in procs:
        try:
            alive[p.pid] = p.create_time()
            sockets |= {(c.laddr.ip, c.laddr.port, p.pid) for c in p.net_connections(kind="inet")
                        if c.status == psutil.CONN_LISTEN}
        except psutil.Error:  # ended meanwhile
            pass
    return sockets, alive


@pytest.mark.timeout(300)
def test_an_eval_ray_run_listens_on_loopback_only_and_leaves_nothing_listening(collection, tmp_path):
    """``nerfels eval --ray`` in a subprocess (its own local instance): every socket any of
    its processes (driver, GCS, raylet, workers, agents, dashboard) listens on while it
    runs is on the loopback interface, and once it has exited none of those processes is
    alive and nothing listens on those ports."""
    import psutil

    root, pairs, keys = collection
    argv = ["eval", str(root / "scene-a"), "--pairs", str(pairs), "--method", "perturbed-gt", "--features", "gt",
            "--out", str(tmp_path / "run"), "--option", "sleep_s=0.3", "--max-pairs", "6", "--no-progress",
            "--ray", "--ray-local-cpus", "1"]
    script = ("import sys; sys.path.insert(0, sys.argv[1]); import test_harness\n"
              "from nerfels.cli import main; sys.exit(main(sys.argv[2:]))")
    scene_pairs = tmp_path / "pairs.csv"  # the collection's scene-a pairs, without the scene column
    write_pairs_csv(scene_pairs, [PairRecord(r, q, 0.5, 10.0, 0.3) for s, r, q in keys if s == "scene-a"])
    argv[3] = str(scene_pairs)
    proc = subprocess.Popen([sys.executable, "-c", script, str(HERE), *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    root_proc = psutil.Process(proc.pid)
    sockets, seen = set(), {}
    try:
        while proc.poll() is None:
            now, alive = _tree_listening(root_proc)
            sockets |= now
            seen.update(alive)
            time.sleep(0.1)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-3000:]
    assert len(json.loads((tmp_path / "run" / "results.json").read_text())["pairs"]) == 6
    # The GCS, the raylet (two ports) and at least one core worker were seen listening.
    ray_pids = {pid for _, _, pid in sockets}
    assert len(sockets) >= 4 and len(ray_pids) >= 3, sockets
    assert {ip for ip, _, _ in sockets} <= {"127.0.0.1", "::ffff:127.0.0.1", "::1"}, sockets
    # Ended: none of the run's processes is alive (a live pid with another start time is a reused pid).
    deadline = time.monotonic() + 20
    while True:
        left = {pid for pid, created in seen.items() if psutil.pid_exists(pid)
                and psutil.Process(pid).create_time() == created}
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert not left, [" ".join(psutil.Process(p).cmdline())[:120] for p in left]
    addresses = {(ip, port) for ip, port, _ in sockets}
    still = {(c.laddr.ip, c.laddr.port, c.pid) for c in psutil.net_connections(kind="inet")
             if c.status == psutil.CONN_LISTEN and (c.laddr.ip, c.laddr.port) in addresses}
    assert not still, still


@pytest.mark.timeout(30)
def test_the_local_instance_starts_no_dashboard_and_authenticates(ray_instance):
    import psutil
    from ray._raylet import AuthenticationMode, get_authentication_mode

    ray, started = ray_instance
    # Ray 2.61 still runs its dashboard process, in --minimal mode (no web UI), on 127.0.0.1.
    dash = [" ".join(p.info["cmdline"] or []) for p in psutil.process_iter(["cmdline"])
            if "dashboard/dashboard.py" in " ".join(p.info["cmdline"] or [])]
    assert all("--minimal" in c and "--host=127.0.0.1" in c for c in dash)
    listening = {c.laddr.port for c in psutil.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN}
    assert 8265 not in listening  # the dashboard's web port
    assert get_authentication_mode() == AuthenticationMode.TOKEN
    assert 0 < started < 60
    # The module's own instance is bound to loopback too: every socket its processes (this
    # driver, the GCS, the raylet, workers, agents) listen on.
    sockets, _ = _tree_listening(psutil.Process())
    assert len({pid for _, _, pid in sockets}) >= 3, sockets
    assert {ip for ip, _, _ in sockets} <= {"127.0.0.1", "::ffff:127.0.0.1", "::1"}, sockets


@pytest.mark.timeout(240)
def test_train_many_trains_each_scene_as_a_ray_task_and_resumes_per_scene(ray_instance, collection, tmp_path,
                                                                           capsys):
    from nerfels.cli import main
    from nerfels.train.scene import load_scene_checkpoint

    root, _, _ = collection
    out = tmp_path / "many"
    argv = ["train-many", str(root), "--out", str(out), "--scene-nerf", "--iters", "3", "--scenes", "scene-a",
            "scene-c", "--train-args", "--downsample 1 --val-stride 3 --val-downsample 2 --batch-rays 32", "--ray"]
    assert main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert [r["scene"] for r in summary["scenes"]] == ["scene-a", "scene-c"]
    for row in summary["scenes"]:
        report = json.loads((out / row["scene"] / "scene_nerf.json").read_text())
        assert row["status"] == "ok" and row["iters"] == report["iters"] == 3
        assert row["val_psnr"] == report["val_psnr"]
        assert load_scene_checkpoint(out / row["scene"] / "scene_nerf.pt").iteration == 3
    table = (out / "summary.md").read_text()
    assert "| scene-a | ok | 3 |" in table and "| scene-c | ok | 3 |" in table
    # Rerun: both reports exist, nothing trains again (the checkpoints keep their mtime).
    before = {s: (out / s / "scene_nerf.pt").stat().st_mtime_ns for s in ("scene-a", "scene-c")}
    capsys.readouterr()
    assert main(argv) == 0
    assert "2 scenes: 2 done before, 0 to train" in capsys.readouterr().out
    assert before == {s: (out / s / "scene_nerf.pt").stat().st_mtime_ns for s in ("scene-a", "scene-c")}
    assert [r["status"] for r in json.loads((out / "summary.json").read_text())["scenes"]] == ["done", "done"]


@pytest.mark.timeout(120)
def test_ray_tasks_build_the_method_on_the_runs_device(ray_instance, collection, tmp_path):
    """The device of the run's context reaches the method each Ray task builds (through
    the run's config, ``_context_from_config``); ``device-echo`` reports it."""
    from .test_context_roundtrip import make_device_echo  # noqa: F401  (registers device-echo)

    root, pairs, keys = collection
    ctx = MethodContext(features="gt", options={"k": "v"}, device="cuda:0")
    res = run_evaluation(root, pairs, "device-echo", ctx, tmp_path / "ray", progress=False, ray=RayOptions())
    assert res["config"]["device"] == "cuda:0" and len(res["pairs"]) == len(keys)
    assert {rec["extras"]["device"] for rec in res["pairs"]} == {"cuda:0"}
    assert all(rec["status"] == "ok" and rec["extras"]["options"] == {"k": "v"} for rec in res["pairs"])


class ReadsModel(PerturbedGroundTruth):
    """``perturbed-gt`` that needs a model file: it reads ``context.model_path`` when built
    (ConfigError naming that path unless it holds ``b"good model"``) and reports the
    path it read in each record's extras."""

    name = "reads-model"

    def __init__(self, context: MethodContext):
        super().__init__(context)
        if Path(context.model_path).read_bytes() != b"good model":
            raise ConfigError(f"reads-model: model {context.model_path}: not a model")
        self.loaded_from = str(context.model_path)

    def estimate(self, ref, query, observers=()):
        res = super().estimate(ref, query, observers)
        return dataclasses.replace(res, extras={**res.extras, "loaded_from": self.loaded_from})


@register("reads-model")
def make_reads_model(context: MethodContext) -> ReadsModel:
    return ReadsModel(context)


@pytest.mark.timeout(120)
def test_ray_model_copies_are_removed_and_errors_name_the_users_model(ray_instance, collection, tmp_path):
    """A worker loads ``--model`` from a copy of the object store's bytes: the copy is
    gone once the task ends (nothing piles up under the temp folder run after run), and
    a model the method refuses is named by the user's path, never the copy's."""
    root, pairs, keys = collection
    good = tmp_path / "good" / "model.pt"
    good.parent.mkdir()
    good.write_bytes(b"good model")
    some = [k[1:] for k in keys if k[0] == "scene-a"][:4]
    res = run_evaluation(root / "scene-a", some, "reads-model", MethodContext(features="gt", model_path=good),
                         tmp_path / "ok", progress=False, ray=RayOptions())
    loaded = {rec["extras"]["loaded_from"] for rec in res["pairs"]}
    assert len(res["pairs"]) == len(some) and all(rec["status"] == "ok" for rec in res["pairs"])
    assert str(good) not in loaded  # the workers read a copy ...
    assert not any(Path(p).exists() or Path(p).parent.exists() for p in loaded)  # ... removed with its folder
    bad = tmp_path / "bad" / "model.pt"
    bad.parent.mkdir()
    bad.write_bytes(b"not a model")
    with pytest.raises(NerfelsError) as err:
        run_evaluation(root / "scene-a", some, "reads-model", MethodContext(features="gt", model_path=bad),
                       tmp_path / "bad-run", progress=False, ray=RayOptions())
    assert f"model {bad}: not a model" in str(err.value) and "nerfels-ray-models" not in str(err.value)


@pytest.mark.timeout(30)
def test_signals_in_a_ray_session_wait_for_a_point_between_ray_calls():
    """Inside the deferral a SIGTERM does not interrupt (the main thread may be in a Ray
    call); ``deliver_deferred_signals`` raises it through the command's own handler, which
    sees it once; a signal left undelivered arrives when the deferral ends."""
    from nerfels.cli._signals import Terminated, interrupt_on_signals
    from nerfels.eval import ray_backend

    with interrupt_on_signals() as received:
        with ray_backend._session_signals(owns_instance=True):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)  # the handler has run: recorded, nothing raised
            assert received == [] and ray_backend._SESSION["signals"].pending == [signal.SIGTERM]
            with pytest.raises(Terminated) as info:
                ray_backend.deliver_deferred_signals()
            assert info.value.signum == signal.SIGTERM and received == [signal.SIGTERM]
            ray_backend.deliver_deferred_signals()  # nothing left
        assert ray_backend._SESSION["signals"] is None  # deferral over, handlers restored
    with interrupt_on_signals() as received:
        with pytest.raises(Terminated):
            with ray_backend._session_signals(owns_instance=False):
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.05)
        assert received == [signal.SIGTERM]
    # Ctrl-C's default handler is deferred the same way (set here: the module's Ray
    # instance may have left a handler of its own).
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with ray_backend._session_signals(owns_instance=True):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            with pytest.raises(KeyboardInterrupt):
                ray_backend.deliver_deferred_signals()
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, before if before is not None else signal.default_int_handler)
