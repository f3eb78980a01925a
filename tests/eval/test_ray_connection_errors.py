"""Ray connection and resource problems fail within seconds with one line naming the flag
(issue 24's probe: bad addresses gave tracebacks, `--ray 127.0.0.1:1` retried for over
400 s, per-task GPUs or CPUs the instance lacks hung silently)."""

from __future__ import annotations

import socket
import time

import pytest

from nerfels.eval.ray_backend import RayOptions, _host_port, _reachable, address_problem, check_resources


@pytest.mark.parametrize("address, host_port", [
    ("127.0.0.1:6379", ("127.0.0.1", 6379)), ("head.example:10001", ("head.example", 10001)),
    ("ray://10.0.0.2:10001", ("10.0.0.2", 10001)), ("[::1]:6379", ("::1", 6379)),
])
def test_addresses_of_the_known_forms(address, host_port):
    assert _host_port(address) == host_port


@pytest.mark.parametrize("address", ["garbage::addr", "http://x", "x", ":6379", "host:", "host:0", "host:70000",
                                     "host:port", "a/b:1"])
def test_addresses_of_no_known_form_are_refused(address):
    assert "expected auto, HOST:PORT" in address_problem(address)
    assert address_problem("auto") is None


def test_nothing_listening_is_said_within_the_connect_timeout():
    with socket.socket() as s:  # a port nobody listens on: bound, never listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        t0 = time.perf_counter()
        problem = _reachable(f"127.0.0.1:{port}")
    assert problem.startswith(f"nothing answers at 127.0.0.1:{port} (") and time.perf_counter() - t0 < 6.0
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        assert _reachable(f"127.0.0.1:{srv.getsockname()[1]}") is None


def test_resources_the_cluster_lacks_are_named():
    cluster = {"CPU": 2.0, "memory": 1e9}
    assert check_resources(cluster, RayOptions(cpus_per_task=1.0)) is None
    assert check_resources(cluster, RayOptions(cpus_per_task=2.0, gpus_per_task=0.0)) is None
    assert check_resources(cluster, RayOptions(gpus_per_task=1.0)) == (
        "--ray-gpus-per-task 1: the Ray cluster has 0 GPUs in all, so no task could ever start")
    assert check_resources(cluster, RayOptions(cpus_per_task=64.0)).startswith(
        "--ray-cpus-per-task 64: the Ray cluster has 2 CPUs in all")


@pytest.fixture(scope="module")
def tiny_seq(tmp_path_factory):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("ray_conn") / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=3, width=64, height=48), progress=False)
    return root


@pytest.mark.parametrize("extra, expect", [
    (["--ray", "garbage::addr"], "--ray garbage::addr: expected auto, HOST:PORT"),
    (["--ray", "http://x"], "--ray http://x: expected auto"),
    (["--ray", "127.0.0.1:1"], "--ray 127.0.0.1:1: nothing answers at 127.0.0.1:1"),
    (["--ray", "--ray-cpus-per-task", "0"], "--ray-cpus-per-task must be a number > 0"),
    (["--ray", "--ray-retries", "-1"], "--ray-retries must be an integer >= 0"),
    (["--threads", "0"], "(--threads) must be an integer >= 1"),
])
def test_eval_refuses_them_in_one_line_before_any_pair(tiny_seq, tmp_path, capsys, extra, expect):
    from nerfels.cli import main

    pairs = tmp_path / "pairs.csv"
    pairs.write_text("ref,query,overlap,rot_deg,trans_m\nframe-000000,frame-000001,0.5,1.0,0.1\n")
    t0 = time.perf_counter()
    rc = main(["eval", str(tiny_seq), "--pairs", str(pairs), "--method", "pnp", "--out", str(tmp_path / "out"),
               *extra])
    err = capsys.readouterr().err.strip()
    errors = [line for line in err.splitlines() if "error" in line]  # beside the plain progress lines
    assert rc == 1 and len(errors) == 1 and expect in errors[0] and "Traceback" not in err, err
    assert time.perf_counter() - t0 < 30.0


def test_a_local_instance_that_does_not_start_in_time_is_one_line(monkeypatch):
    """Ray waits a fixed 30 s for a new raylet to register, then raises a bare Exception
    (seen in the Ray suite at load 17 on 2 cores, session 8): one line naming --ray and
    the load, not a traceback.  ``ray.init`` is replaced here because a real raylet cannot
    be made to miss Ray's deadline on demand; its exact message is Ray 2.61's
    (``ray/_private/node.py``)."""
    import ray

    from nerfels.errors import NerfelsError
    from nerfels.eval.ray_backend import ray_session

    def late(**kwargs):
        raise Exception("The current node timed out during startup. This could happen because some of the raylet "
                        "failed to startup or the GCS has become overloaded.")

    monkeypatch.setattr(ray, "init", late)
    with pytest.raises(NerfelsError) as err:
        with ray_session(RayOptions()):
            pass
    msg = str(err.value)
    assert msg.startswith("--ray: the local Ray instance did not start within Ray's 30 s") and "\n" not in msg
    assert "load average" in msg and "--workers N" in msg
    monkeypatch.setattr(ray, "init", lambda **kwargs: (_ for _ in ()).throw(Exception("something else")))
    with pytest.raises(Exception, match="something else"):  # any other failure is not reworded
        with ray_session(RayOptions()):
            pass
