"""Ray as the execution backend of ``nerfels eval --ray`` and ``nerfels train-many``.

Pairs run as Ray tasks on a local Ray instance (the default) or on an existing cluster
(``address="auto"``, ``"HOST:PORT"``, ``"ray://HOST:10001"``).  A task solves one pair
with the harness's own code path (``pair_solver.PairSolver`` via ``solve_in_worker``, as a
worker process does), so poses are bit-identical to ``--workers 1`` at the same
``--threads``.  What travels:

- **frames by path**: the ``EvalSpec`` holds each scene's folder, so every node must see
  the data at the same path (shared storage);
- **models once per worker**: each model file's bytes go into Ray's object store once
  (``ray.put``); a worker process fetches them on its first pair that needs them, keeps a
  local copy and builds the method once, then reuses it for every later pair;
- **records back**: each task returns its record; the driver keeps ``results.json``
  (atomic, resumable) as with ``--workers``.

A task whose worker dies (killed, out of memory, node lost) is retried ``max_retries``
times by Ray, then recorded as a failed pair with the reason; a finished pair is never
lost.  ``ray`` is imported only here, when a run asks for it, so ``import nerfels``
never touches it.

Safe by default: a local instance starts no dashboard unless asked, usage statistics
are off (``RAY_USAGE_STATS_ENABLED=0`` unless set), Ray 2.61's token authentication
(on by default: ``~/.ray/auth_token``) guards its ports, and the local instance is
bound to the loopback interface.  Ray's gRPC servers (GCS, raylet, object manager,
every worker's core worker) listen on 127.0.0.1 only when the node's IP address is
127.0.0.1 (``listen_to_localhost_only`` in Ray's C++), but ``ray.init`` replaces a
loopback ``_node_ip_address`` by the machine's routable address unless Ray's
single-machine mode is on (``ray_constants.ENABLE_RAY_CLUSTER`` false, what Ray does on
macOS and Windows).  ``ray_session`` turns that mode on for the duration of starting a
local instance and passes ``_node_ip_address="127.0.0.1"`` and
``dashboard_host="127.0.0.1"``; then the GCS, raylet, workers, runtime-env agent and
dashboard all listen on loopback (``tests/eval/test_ray_backend.py`` lists every
listening socket of the run's processes).  What cannot be bound: a cluster
(``--ray auto``, ``HOST:PORT``) is as its head was started (``ray start
--node-ip-address``), and a driver joining one must be reachable from its nodes; and
an older Ray without that mode (a warning says so).  Token authentication stays on
either way (a warning is printed when a local instance runs without it).

Teardown: while a session is open, SIGINT, SIGTERM and SIGHUP are recorded instead of
interrupting whatever Ray call the main thread is in, and delivered to the command's
own handlers between Ray calls (``tasks_as_completed`` waits in slices of
``SIGNAL_POLL_S``); pending tasks are cancelled (and their cancellation awaited) only
on an instance this session does not stop itself -- a local instance's
``ray.shutdown()`` ends its workers -- so no cancellation is in flight when Ray tears
down.  Before this, a SIGTERM mid-run (``ray.cancel(force=True)`` of every pending task
followed at once by ``ray.shutdown()``) occasionally ended the driver with a C++ stack
trace from ``_raylet.so`` and exit 1 instead of 143.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import signal
import sys
import tempfile
import threading
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from nerfels._config import check_fields
from nerfels.errors import ConfigError, NerfelsError
from nerfels.eval.pair_solver import (EvalSpec, PairKey, PairSolver, lost_record, raise_worker_error,
                                      solve_in_worker)
from nerfels.numerics import set_threads


@dataclass(frozen=True)
class RayOptions:
    """Where and how pairs (or trainings) run as Ray tasks.

    Attributes:
        address: None for a new local instance (or the Ray connection this process
            already has); ``"auto"`` for the cluster this node belongs to; ``"HOST:PORT"``
            of a head node's GCS; ``"ray://HOST:PORT"`` for a Ray client server.
        cpus_per_task: CPUs Ray reserves for each task (``num_cpus``).
        gpus_per_task: GPUs Ray reserves for each task (``num_gpus``; fractions share one).
        max_retries: times Ray reruns a task whose worker died before it is recorded as
            a failed pair.
        local_cpus: CPUs of a new local instance (None: all of this machine's).
        dashboard: start the dashboard with a new local instance (on 127.0.0.1).
    """

    address: str | None = None
    cpus_per_task: float = 1.0
    gpus_per_task: float = 0.0
    max_retries: int = 2
    local_cpus: int | None = None
    dashboard: bool = False

    def __post_init__(self) -> None:
        check_fields(self, [
            ("cpus_per_task", isinstance(self.cpus_per_task, (int, float)) and self.cpus_per_task > 0, "a number > 0"),
            ("gpus_per_task", isinstance(self.gpus_per_task, (int, float)) and self.gpus_per_task >= 0,
             "a number >= 0"),
            ("max_retries", isinstance(self.max_retries, int) and self.max_retries >= 0, "an integer >= 0"),
            ("local_cpus", self.local_cpus is None or (isinstance(self.local_cpus, int) and self.local_cpus >= 1),
             "None or an integer >= 1"),
        ])
        if self.address is not None and (not isinstance(self.address, str) or not self.address.strip()):
            raise ConfigError(f"the Ray address (--ray) must be None, 'auto', HOST:PORT or ray://HOST:PORT, "
                              f"found {self.address!r}")


CONNECT_TIMEOUT_S = 5.0  # a head node that does not answer a TCP connect by then is not there


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of ``HOST:PORT`` or ``ray://HOST:PORT`` (``[v6]:PORT`` too), else None."""
    rest = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = rest.rpartition(":")
    if host.startswith("[") and host.endswith("]"):  # an IPv6 literal is bracketed
        host = host[1:-1]
    elif ":" in host:  # garbage::addr, or IPv6 without brackets
        return None
    if not sep or not host or "/" in host or not port.isdigit() or not 0 < int(port) < 65536:
        return None
    return host, int(port)


def address_problem(address: str) -> str | None:
    """Why ``address`` is no Ray address this project can use (``auto``, ``HOST:PORT``,
    ``ray://HOST:PORT`` with Ray's client installed), or None."""
    if address == "auto":
        return None
    if _host_port(address) is None:
        return "expected auto, HOST:PORT of a Ray head node or ray://HOST:PORT of a Ray client server"
    if address.startswith("ray://"):
        try:
            import grpc  # noqa: F401 - what ray[client] adds
        except ImportError:
            return "a ray:// address needs Ray's client (pip install 'ray[client]'); or give the head's HOST:PORT"
    return None


def _reachable(address: str) -> str | None:
    """None when something accepts a TCP connection at ``address``'s host and port within
    ``CONNECT_TIMEOUT_S``; else why not (Ray itself would retry for minutes)."""
    import socket

    host, port = _host_port(address)
    try:
        with socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S):
            return None
    except OSError as exc:
        return f"nothing answers at {host}:{port} ({exc.strerror or type(exc).__name__}, {CONNECT_TIMEOUT_S:g} s)"


def check_resources(resources: dict, options: "RayOptions") -> str | None:
    """Why no task of ``options`` could ever start on a cluster of ``resources``
    (``ray.cluster_resources()``), or None: Ray would wait for them for ever."""
    for flag, kind, want in (("--ray-cpus-per-task", "CPU", options.cpus_per_task),
                             ("--ray-gpus-per-task", "GPU", options.gpus_per_task)):
        have = float(resources.get(kind, 0.0))
        if want > have:
            return f"{flag} {want:g}: the Ray cluster has {have:g} {kind}s in all, so no task could ever start"
    return None


def _import_ray():
    try:
        import ray
    except ImportError:  # pragma: no cover - a dependency; missing only in a broken install
        raise ConfigError("--ray needs the ray package (pip install 'ray>=2.40', done by `make install`)") from None
    return ray


LOOPBACK = "127.0.0.1"
# How long tasks_as_completed waits for a task before it delivers a deferred signal.
SIGNAL_POLL_S = 0.25
# How long an interrupted run waits for its cancelled tasks to settle (a shared instance).
CANCEL_SETTLE_S = 10.0
_DEFERRABLE = tuple(s for s in (signal.SIGINT, getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None))
                    if s is not None)


class _DeferredSignals:
    """While active (main thread only), the deferrable signals whose handler is a Python
    callable are recorded instead of handled; :meth:`deliver` runs each recorded signal's
    own handler (which raises ``KeyboardInterrupt`` / ``Terminated`` for the command to
    save and stop) at a point the caller chooses: between Ray calls, never inside one.
    Leaving restores the handlers and delivers what is still recorded."""

    def __init__(self) -> None:
        self.previous: dict[int, Any] = {}
        self.pending: list[int] = []
        self.active = False

    def __enter__(self) -> "_DeferredSignals":
        if threading.current_thread() is threading.main_thread():
            for signum in _DEFERRABLE:
                handler = signal.getsignal(signum)
                if callable(handler):
                    self.previous[signum] = handler
                    signal.signal(signum, self._record)
        self.active = True
        return self

    def _record(self, signum: int, frame) -> None:
        self.pending.append(signum)

    def deliver(self) -> None:
        while self.pending:
            signum = self.pending.pop(0)
            self.previous[signum](signum, None)

    def __exit__(self, exc_type, exc, tb) -> None:
        self.active = False
        for signum, handler in self.previous.items():
            signal.signal(signum, handler)
        if exc_type is None:
            self.deliver()
        else:  # already unwinding: the handlers still see (and record) the signals
            with contextlib.suppress(KeyboardInterrupt):
                self.deliver()


# The deferral of the session open in this process (None outside ray_session).
_SESSION: dict[str, Any] = {"signals": None, "owns_instance": False}


def deliver_deferred_signals() -> None:
    """Run the handlers of the signals recorded since the last call (a no-op outside a
    ``ray_session``): the one place an interrupt leaves a Ray session's loop."""
    if _SESSION["signals"] is not None:
        _SESSION["signals"].deliver()


def _init_local(ray, kwargs: dict[str, Any]) -> None:
    """``ray.init`` of a local instance bound to the loopback interface (module docstring)."""
    try:
        from ray._private import ray_constants
        cluster_mode = ray_constants.ENABLE_RAY_CLUSTER
    except (ImportError, AttributeError):  # pragma: no cover - another Ray layout
        ray.init(**kwargs)
        print("nerfels: warning: this Ray version cannot be bound to the loopback interface; the local "
              "instance listens on every interface (token authentication still applies)", file=sys.stderr)
        return
    ray_constants.ENABLE_RAY_CLUSTER = False  # keeps _node_ip_address=127.0.0.1 as given
    try:
        ray.init(**kwargs, _node_ip_address=LOOPBACK, dashboard_host=LOOPBACK)
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = cluster_mode


@contextlib.contextmanager
def ray_session(options: RayOptions) -> Iterator[Any]:
    """Connect to Ray for the duration of the block; yields the ``ray`` module.

    Reuses the connection this process already has (a test's, a notebook's) and leaves
    it open; otherwise starts a local instance (``address`` None) on the loopback
    interface, or connects to the cluster at ``address``, and disconnects at the end (a
    local instance stops then).  ``ray.init`` replaces the process's SIGTERM handler;
    the caller's handlers are put back, so the command's own Ctrl-C / SIGTERM handling
    (save, then stop) still holds.  Once connected, until disconnected, those signals
    are deferred (``_DeferredSignals``): ``tasks_as_completed`` delivers them between
    Ray calls, and the rest arrive after ``ray.shutdown()``.
    """
    ray = _import_ray()
    if ray.is_initialized():
        with _session_signals(owns_instance=False):
            yield ray
        return
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage report sent anywhere
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    kwargs: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
    try:
        if options.address is None:
            _init_local(ray, dict(kwargs, address="local", num_cpus=options.local_cpus,
                                  include_dashboard=options.dashboard))
        else:
            problem = address_problem(options.address)
            if problem is None and options.address != "auto":
                problem = _reachable(options.address)
            if problem:
                raise NerfelsError(f"--ray {options.address}: {problem}")
            ray.init(**kwargs, address=options.address)
    except ConnectionError as exc:
        raise NerfelsError(f"--ray {options.address}: cannot connect to a Ray cluster there ({exc})") from None
    except Exception as exc:
        # Ray waits a fixed 30 s (not configurable) for a new raylet to register with its
        # GCS; on an overloaded machine it gives up with a bare Exception (a traceback).
        if options.address is None and "timed out during startup" in str(exc):
            raise NerfelsError(f"--ray: the local Ray instance did not start within Ray's 30 s (its raylet never "
                               f"registered; the machine may be overloaded, load average "
                               f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs); try again, or --workers N "
                               f"without Ray") from None
        raise
    finally:
        for signum, handler in handlers.items():
            if handler is not None and signal.getsignal(signum) is not handler:
                signal.signal(signum, handler)
    with _session_signals(owns_instance=options.address is None):
        try:
            problem = check_resources(ray.cluster_resources(), options)
            if problem:
                raise NerfelsError(problem)
            if options.address is None and not _token_auth_on():
                print("nerfels: warning: the local Ray instance runs without token authentication "
                      "(RAY_AUTH_MODE)", file=sys.stderr)
            yield ray
        finally:
            ray.shutdown()


@contextlib.contextmanager
def _session_signals(owns_instance: bool) -> Iterator[None]:
    """Signals deferred for the block (the outermost session's deferral only)."""
    if _SESSION["signals"] is not None:  # nested (a run inside a bench's session): the outer one defers
        yield
        return
    with _DeferredSignals() as deferred:
        _SESSION.update(signals=deferred, owns_instance=owns_instance)
        try:
            yield
        finally:
            _SESSION.update(signals=None, owns_instance=False)


def _token_auth_on() -> bool:
    try:  # ray 2.5x+: token authentication, on by default
        from ray._raylet import AuthenticationMode, get_authentication_mode
    except ImportError:  # pragma: no cover - an older ray without it
        return False
    return get_authentication_mode() == AuthenticationMode.TOKEN


# ---- in a Ray worker process ----------------------------------------------------------

# This worker's solver of the run it last served: (run id, PairSolver).  Built on the
# worker's first pair of a run, so the sequence is opened and the method (with its
# model) built once per worker, not per pair.
_STATE: dict[str, Any] = {}


class _ObjectStoreModels:
    """``path -> local file``: a model's bytes fetched from the object store and written to
    a private temporary folder for the method to load (it loads a file).  The copies last
    one task (:meth:`release`): a method built from one holds the model in memory, and a
    failed build fetches it again at the next task."""

    def __init__(self, refs: dict[str, Any]):
        self.refs = refs
        self.files: dict[str, str] = {}
        self.folder: str | None = None

    def __call__(self, path: str) -> str:
        if path not in self.refs:
            return path  # not readable where the run started: the method names the file
        if path not in self.files:
            import ray

            data = ray.get(self.refs[path])
            self.folder = self.folder or tempfile.mkdtemp(prefix="nerfels-ray-models-")
            local = Path(self.folder) / f"{hashlib.sha256(path.encode()).hexdigest()[:16]}-{Path(path).name}"
            local.write_bytes(data)
            self.files[path] = str(local)
        return self.files[path]

    def release(self, result: tuple[str, Any]) -> tuple[str, Any]:
        """``result`` (``solve_in_worker``'s) naming the user's model path wherever it named
        a local copy, and the copies deleted."""
        def user(text: str) -> str:
            for path, local in self.files.items():
                text = text.replace(local, path)
            return text

        kind, payload = result
        if kind == "error":
            payload = (payload[0], user(payload[1]), user(payload[2]))
        elif isinstance(payload, dict) and payload.get("reason"):
            payload = {**payload, "reason": user(payload["reason"])}
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)
        self.folder = None
        self.files.clear()
        return kind, payload


def _solve_task(run_id: str, boxed: list, key: PairKey) -> tuple[str, Any]:
    """One pair in a Ray worker: ``solve_in_worker``'s ``("ok", record)`` or ``("error",
    payload)``.  ``boxed`` is ``[spec ref, {model path: bytes ref}]``: refs inside a list
    are not fetched by Ray for every task, only here, once per worker and run."""
    if _STATE.get("run_id") != run_id:
        import ray

        spec_ref, model_refs = boxed
        spec: EvalSpec = ray.get(spec_ref)
        set_threads(spec.threads, opencv=True)  # this worker's entry into the run, before its method is built
        _STATE.clear()
        models = _ObjectStoreModels(model_refs)
        _STATE.update(run_id=run_id, models=models, solver=PairSolver(spec, local_model=models))
    try:
        result = solve_in_worker(_STATE["solver"], key)
    except BaseException:
        _STATE["models"].release(("ok", None))
        raise
    return _STATE["models"].release(result)


# ---- in the driver ----------------------------------------------------------------------


def _model_refs(ray, spec: EvalSpec) -> dict[str, Any]:
    """Each distinct model file of the run, put into the object store once."""
    paths = {spec.model_path(scene) for scene, _, _ in spec.scenes} - {None}
    return {p: ray.put(Path(p).read_bytes()) for p in sorted(paths) if Path(p).is_file()}


def _death_reason(exc: BaseException, attempts: int) -> str:
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"Ray task lost after {attempts} attempts: {type(exc).__name__}: {first}"[:500]


def run_ray(keys: list[PairKey], spec: EvalSpec, options: RayOptions, on_record: Callable[[dict], None]) -> None:
    """Evaluate ``keys`` as Ray tasks, handing each record to ``on_record`` as it arrives.

    A task's error that must stop the run (``solve_in_worker``'s ``"error"``) is raised
    here as in the process pool; a task that died ``1 + max_retries`` times gives a
    failed record.  Interrupted or failed, the pending tasks are cancelled before the
    error propagates (the caller has saved every record by then).
    """
    with ray_session(options) as ray:
        task = ray.remote(
            num_cpus=options.cpus_per_task, num_gpus=options.gpus_per_task, max_retries=options.max_retries,
            retry_exceptions=False,
            max_calls=0,  # keep workers (and their built methods) alive; Ray's default for GPU tasks is 1
        )(_solve_task)
        boxed = [ray.put(spec), _model_refs(ray, spec)]
        run_id = uuid.uuid4().hex
        pending = {task.remote(run_id, boxed, key): key for key in keys}
        with tasks_as_completed(ray, pending) as finished:
            for key, ref in finished:
                try:
                    kind, payload = ray.get(ref)
                except ray.exceptions.RayTaskError:
                    raise  # not a method's error (those are records): a bug to see
                except ray.exceptions.RayError as exc:  # the worker or its node died every time
                    on_record(lost_record(key, _death_reason(exc, 1 + options.max_retries)))
                    continue
                if kind == "error":
                    raise_worker_error(payload)
                on_record(payload)


@contextlib.contextmanager
def tasks_as_completed(ray, pending: dict) -> Iterator[Iterator[tuple[Any, Any]]]:
    """Iterate ``(pending[ref], ref)`` as each Ray task finishes (popping it from
    ``pending``), delivering the session's deferred signals between waits of at most
    ``SIGNAL_POLL_S``.  On any exception in the block (an interrupt included) the tasks
    still pending are stopped before it propagates (the caller has kept every finished
    result by then): on a local instance this session started, by its own
    ``ray.shutdown()``, which ends every worker; elsewhere (a shared instance, a cluster)
    by ``ray.cancel(force=True)``, and the cancellations are awaited (at most
    ``CANCEL_SETTLE_S``) so that none is in flight when the connection closes."""
    def finished() -> Iterator[tuple[Any, Any]]:
        while pending:
            deliver_deferred_signals()
            done, _ = ray.wait(list(pending), num_returns=1, timeout=SIGNAL_POLL_S)
            for ref in done:
                yield pending.pop(ref), ref
        deliver_deferred_signals()

    try:
        yield finished()
    except BaseException:
        if pending and not _SESSION["owns_instance"]:
            refs = list(pending)
            for ref in refs:
                ray.cancel(ref, force=True)
            ray.wait(refs, num_returns=len(refs), timeout=CANCEL_SETTLE_S)
        raise
