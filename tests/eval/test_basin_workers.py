"""``nerfels basin --workers N`` (``nerfels.eval.basin.solve_starts_in_workers``): the
starts solved in spawned processes give the serial run's records pose for pose (the
``nerfels`` method on a tiny trained model, so the Nerfels and their bake are handed to
the workers in the pickled ``InversionMemo``); the memos survive pickling with every
entry, so a method built on the copies inverts, bakes and matches nothing and returns
the same pose bit for bit; SIGINT and SIGTERM stop a run on workers promptly, keep the
finished runs and leave no worker behind; bad ``--workers`` values are one-line errors."""

from __future__ import annotations

import json
import os
import pickle
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from nerfels.cli import main
from nerfels.methods import register
from tests.viz.helpers import signal_when_ready

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@register("planar-not-in-workers")
def _planar_not_in_workers(context):
    """``planar``, but refusing to run in a spawned process: a worker's error must come
    back as the serial run's one line (spawned workers import this module to find it)."""
    import multiprocessing

    from nerfels.errors import ConfigError
    from nerfels.methods import get_method

    if multiprocessing.parent_process() is not None:
        raise ConfigError("planar-not-in-workers: refused in a worker process")
    return get_method("planar", context)

class _HeldAfterFirst:
    """A method whose first start in a process runs as usual and whose later ones wait
    (no CPU) until the process is killed or orphaned (``HELD_S`` at most, then raise)."""

    def __init__(self, method):
        self.method = method

    def __getattr__(self, name):
        return getattr(self.method, name)

    def estimate(self, ref, query, observers=()):
        _STARTS_HERE[0] += 1
        if _STARTS_HERE[0] > 1:
            parent, deadline = os.getppid(), time.monotonic() + HELD_S
            while os.getppid() == parent and time.monotonic() < deadline:
                time.sleep(0.05)
            raise RuntimeError("a held basin start was never killed")
        return self.method.estimate(ref, query, observers)


HELD_S = 300.0
_STARTS_HERE = [0]  # the starts this process has begun (a worker's count: each worker is a process)


@register("planar-held-in-workers")
def _planar_held_in_workers(context):
    """``planar``; in a spawned basin worker, every start after the worker's first is held
    until the worker is killed.  A signal then finds the run in one known state on any
    machine: the first start (solved in the main process) and one start per worker
    finished, each worker mid-start.  (With real 600-iteration starts and a 2 s settle, a
    machine a few times faster than this one finished more starts, or all, before the
    signal.)"""
    import multiprocessing

    from nerfels.methods import get_method

    planar = get_method("planar", context)
    return planar if multiprocessing.parent_process() is None else _HeldAfterFirst(planar)


# Small but real: 2 hypotheses, 6 inversion steps, 8 refinement iterations.
BASE = {"iters": 8, "inversion_iters": 6, "inversion_hypotheses": 2, "inversion_rays": 128}
WAIT_S = 90  # bounded waits: start-up under a loaded 2-core machine


@pytest.fixture(scope="module")
def nerfels_scene(tmp_path_factory):
    """A tiny synthetic sequence with a trained model (made once per session)."""
    from tests.methods.conftest import make_nerfels_scene

    return make_nerfels_scene(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory) -> Path:
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("basinw") / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=3, width=160, height=120), progress=False)
    return root


def _options(options: dict) -> list[str]:
    return [a for k, v in options.items() for a in ("--option", f"{k}={v}")]


def _basin(nerfels_scene, out: Path, workers: int) -> dict:
    rc = main(["basin", str(nerfels_scene.seq), "--ref", "2", "--query", "4", "--method", "nerfels",
               "--model", str(nerfels_scene.model), "--features", "gt", *_options(BASE), "--grid", "2",
               "--per-cell", "1", "--max-t", "0.05", "--max-r", "3", "--workers", str(workers), "--no-progress",
               "--out", str(out)])
    assert rc == 0
    return json.loads((out / "basin.json").read_text())


def test_two_workers_write_the_serial_runs_pose_for_pose(nerfels_scene, tmp_path):
    one = _basin(nerfels_scene, tmp_path / "w1", 1)
    two = _basin(nerfels_scene, tmp_path / "w2", 2)
    assert one["complete"] and two["complete"] and len(one["runs"]) == len(two["runs"]) == 4
    assert [r["status"] for r in one["runs"]] == ["ok"] * 4, [r["reason"] for r in one["runs"]]
    for a, b in zip(one["runs"], two["runs"]):
        assert (a["cell"], a["k"]) == (b["cell"], b["k"])  # start order, whatever order they finished in
        assert a["T_query_ref"] == b["T_query_ref"]  # bit for bit, not approximately
        assert {k: v for k, v in a.items() if k != "seconds"} == {k: v for k, v in b.items() if k != "seconds"}
    # a real test: the starts differ, and so do their final poses
    assert len({json.dumps(r["T_query_ref"]) for r in one["runs"]}) > 1
    assert {k: v for k, v in one.items() if k != "runs"} == {k: v for k, v in two.items() if k != "runs"}


def test_the_python_api_maps_the_same_basin_on_workers(seq_path):
    import nerfels
    from nerfels.eval.basin import BasinConfig

    pair = nerfels.open_pair(seq_path, 0, 1)
    config = BasinConfig(grid=2, per_cell=1, max_t_m=0.05, max_r_deg=3.0)  # one start here, three on workers
    seen = []
    kw = dict(method="planar", features="gt", options={"iters": 12}, config=config)
    serial = nerfels.basin(pair, workers=1, **kw)
    parallel = nerfels.basin(pair, workers=2, on_run=lambda doc: seen.append(len(doc["runs"])), **kw)
    assert seen == [1, 2, 3, 4] and parallel["complete"]
    assert [r["T_query_ref"] for r in serial["runs"]] == [r["T_query_ref"] for r in parallel["runs"]]
    assert len({json.dumps(r["T_query_ref"]) for r in serial["runs"]}) == 4  # four starts, four answers
    assert [(r["cell"], r["k"]) for r in parallel["runs"]] == [([0, 0], 0), ([0, 1], 0), ([1, 0], 0), ([1, 1], 0)]


def test_the_memos_pickle_whole_and_a_method_on_the_copies_recomputes_nothing(nerfels_scene):
    from nerfels.data import open_sequence
    from nerfels.methods import MethodContext, get_method
    from nerfels.methods.memo import InversionMemo, PnPMemo

    seq = open_sequence(nerfels_scene.seq)
    ref, query = seq[2], seq[4]
    inv, pnp = InversionMemo(), PnPMemo()
    ctx = MethodContext(features="gt", model_path=nerfels_scene.model, options=BASE, inversion_memo=inv,
                        pnp_memo=pnp)
    first = get_method("nerfels", ctx).estimate(ref, query)
    n = first.extras["n_selected"]
    assert first.status == "ok" and n >= 2 and (inv.misses, inv.bake_misses, pnp.misses) == (n, 1, 1)

    inv2, pnp2 = pickle.loads(pickle.dumps(inv)), pickle.loads(pickle.dumps(pnp))
    assert list(inv2._entries) == list(inv._entries) and list(inv2._bakes) == list(inv._bakes)
    assert list(pnp2._stages) == list(pnp._stages) and list(pnp2._matched) == list(pnp._matched)
    assert inv2._digests == {} and pnp2.pipeline is None  # this process's model objects and detector stay here
    for key, res in inv._entries.items():
        for name, value in vars(res).items():
            copy = vars(inv2._entries[key])[name]
            if hasattr(value, "numpy"):
                assert np.array_equal(value.numpy(), copy.numpy()), name
    again = get_method("nerfels", MethodContext(features="gt", model_path=nerfels_scene.model, options=BASE,
                                                inversion_memo=inv2, pnp_memo=pnp2)).estimate(ref, query)
    assert again.extras["inversion_reused"] == n and again.extras["bake_reused"] is True
    assert (inv2.misses, inv2.bake_misses, pnp2.misses) == (n, 1, 1)  # nothing computed anew in the copy
    assert pnp2.hits == pnp.hits + 1
    assert np.array_equal(again.T_query_ref, first.T_query_ref)


@pytest.mark.parametrize("argv,expected", [
    (["--workers", "0"], "--workers must be an integer in [1, 64], got 0"),
    (["--workers", "65"], "--workers must be an integer in [1, 64], got 65"),
    (["--workers", "2", "--record", "x.rrd"], "--record observes every start in this process: it needs --workers 1"),
])
def test_bad_workers_are_one_line_errors_and_write_nothing(seq_path, tmp_path, capsys, argv, expected):
    out = tmp_path / "b"
    assert main(["basin", str(seq_path), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt",
                 "--no-progress", "--out", str(out), *argv]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("nerfels basin: error:") and expected in err, err
    assert not out.exists()


def test_a_workers_error_is_the_one_line_of_a_serial_run_and_keeps_the_first_run(seq_path, tmp_path, capsys):
    out = tmp_path / "b"
    assert main(["basin", str(seq_path), "--ref", "0", "--query", "1", "--method", "planar-not-in-workers",
                 "--features", "gt", "--option", "iters=12", "--grid", "1", "--per-cell", "3", "--workers", "2",
                 "--no-progress", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "planar-not-in-workers: refused in a worker process" in err, err
    doc = json.loads((out / "basin.json").read_text())
    assert doc["complete"] is False and [r["k"] for r in doc["runs"]] == [0]  # the first start, solved here


def _workers(pid: int) -> list[int]:
    """The spawned worker processes whose parent is ``pid`` (from /proc; not
    multiprocessing's resource tracker)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
                cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid and b"spawn_main" in cmdline:
                out.append(int(entry))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_workers_keeps_the_finished_runs_and_leaves_no_worker(seq_path, tmp_path, sig):
    out = tmp_path / "b"
    # each worker held mid-start after its first (``planar-held-in-workers``): the state at the
    # signal is set by the test, not by how many starts the machine solved meanwhile
    workers: list[int] = []

    def runs() -> int:
        try:
            return len(json.loads((out / "basin.json").read_text())["runs"])
        except (OSError, ValueError):  # not written yet
            return 0

    def ready(proc) -> bool:  # the first start ran here, then one on each of the two spawned workers
        workers[:] = _workers(proc.pid)
        return len(workers) >= 2 and runs() >= 3

    def stopped(proc) -> float:  # seconds until the workers were killed and reaped
        t0 = time.monotonic()
        while any(_alive(p) for p in workers) and time.monotonic() - t0 < WAIT_S:
            time.sleep(0.01)
        return time.monotonic() - t0

    run = signal_when_ready(
        ["basin", str(seq_path), "--ref", "0", "--query", "1", "--method", "planar-held-in-workers", "--features",
         "gt", "--option", "preset=paper", "--option", "iters=12", "--grid", "2", "--per-cell", "2", "--workers", "2",
         "--no-progress", "--out", str(out)],
        sig, ready, what="workers", timeout=WAIT_S, after_signal=stopped, imports=("tests.eval.test_basin_workers",))
    rc, err, stopped_s = run.rc, run.err, run.after_signal
    assert rc == 128 + sig, (rc, err[-1500:])
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("nerfels basin: interrupted"), err
    assert not any(_alive(p) for p in workers), "a worker outlived the basin"
    doc = json.loads((out / "basin.json").read_text())
    # the three finished starts kept (the main process's and each worker's), none of the 8 - 3 others
    assert doc["complete"] is False and len(doc["runs"]) == 3, doc["runs"]
    assert all(r["status"] == "ok" for r in doc["runs"])
    assert (out / "basin.png").exists()
    # The workers end at the signal: the bound is a second on an idle machine; on
    # the shared 2-core one (load 16, nice 10) the main process took 6 s to be scheduled
    # and kill them, so the bound here is slack for that.  The process then draws the map
    # and exits (torch's own teardown: 0.3-2 s).
    assert stopped_s < 20, stopped_s
