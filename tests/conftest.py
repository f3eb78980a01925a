"""Shared test helpers: where the real RGB-D data lives, and a fixture that skips without it.

    def test_something(shared_data):          # a Path; the test skips when it is absent
        seq = open_sequence(shared_data / "hololens-000")

Tests that use the fixture are marked ``shared_data`` automatically, so
``pytest -m "not shared_data"`` deselects them.  ``pnp_calls`` counts the real ``gt``
feature matching and PnP + RANSAC calls (what a reused PnP stage must not repeat).
``full_disk`` is a real small disk to fill (``tests.helpers.fill_disk``).  ``demo_scene_copy``
copies the demo scene, rendered once a session, into a folder.

Threads: every test and fixture runs at one intra-op torch thread with ``OMP_NUM_THREADS``,
``MKL_NUM_THREADS`` and ``OPENBLAS_NUM_THREADS`` at 1 (what child processes inherit), set
before any other fixture (``_one_thread_session``) and put back after each test
(``_threads_as_found``): no test's threads depend on the files that ran before it.  A test
that wants another count sets it (``tests.helpers.torch_threads``).  Any other process state
the numerics read that a test leaves changed (``tests.helpers.process_state``: numeric
libraries' environment variables, OpenCV's threads, torch's global flags, and the global
generators of ``random``, numpy and torch where the library reseeded them and did not put
them back) fails that test (``_process_state_kept``).
"""

from __future__ import annotations

import subprocess
import tempfile
from pathlib import Path

import pytest


def shared_data_dir() -> Path:
    """``../shared/data`` next to the repository root (it may not exist)."""
    return (Path(__file__).resolve().parents[1] / ".." / "shared" / "data").resolve()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The shared real-data folder; skips the test with the reason when it is absent."""
    path = shared_data_dir()
    if not path.is_dir():
        pytest.skip(f"real RGB-D data not available: {path} is absent")
    return path


def pytest_configure(config) -> None:
    # before any test module imports nerfels.numerics' reseed: the library's are counted
    # (``_process_state_kept``, ``tests.helpers.watch_library_reseeds``)
    from tests.helpers import watch_library_reseeds

    watch_library_reseeds()


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if "shared_data" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.shared_data)


@pytest.fixture(scope="session")
def demo_scene_copy(tmp_path_factory):
    """``copy(folder) -> folder``: the demo scene (``nerfels.data.demo``, 60 frames of
    320 x 240, ~9 CPU s to render) rendered once for the session with ``ensure_scene``,
    copied into ``folder``, where ``ensure_scene`` finds it (digest checked) and reuses it.
    Each test gets its own copy: nothing one writes there reaches another."""
    import shutil

    from nerfels.data.demo import ensure_scene, load_assets

    master, _ = ensure_scene(load_assets(), tmp_path_factory.mktemp("demo-scene") / "scene", progress=False)

    def copy(folder: Path) -> Path:
        folder.parent.mkdir(parents=True, exist_ok=True)
        shutil.copytree(master, folder)
        return folder

    return copy


@pytest.fixture
def pnp_calls(monkeypatch) -> dict[str, int]:
    """``{"match": n, "pnp": m}``: calls of the ``gt`` preset's ``match_pair`` and of
    ``estimate_pnp`` in ``nerfels.methods.pnp`` during the test; the real ones run."""
    import nerfels.methods.pnp as pnp_module
    from nerfels.features.gt import GtPipeline

    counts = {"match": 0, "pnp": 0}
    match, estimate = GtPipeline.match_pair, pnp_module.estimate_pnp

    def counting_match(self, *a, **kw):
        counts["match"] += 1
        return match(self, *a, **kw)

    def counting_pnp(*a, **kw):
        counts["pnp"] += 1
        return estimate(*a, **kw)

    monkeypatch.setattr(GtPipeline, "match_pair", counting_match)
    monkeypatch.setattr(pnp_module, "estimate_pnp", counting_pnp)
    return counts


@pytest.fixture(scope="session", autouse=True)
def _one_thread_session():
    """One thread for the session, from before the first fixture (the root conftest's
    autouse session fixtures are set up before every other fixture) to its end.

    The suite runs one test at a time on 2 cores, its networks and renders are tiny, and one
    thread is faster than two fighting over the cores that the test's own child processes
    use.  Set here once, a module's or the session's fixtures (trainings, renders, solves)
    run at the count their tests run at.  Before, the count depended on order: a module
    fixture ran before its file's ``one_torch_thread``, at torch's default (all cores) when
    the file ran alone, and in the suite at whatever an earlier test had left -- one thread
    and ``OMP_NUM_THREADS=1`` from the first in-process ``nerfels`` command (``--threads``
    defaults to 1 and is not restored) or from a module fixture that set it and never put
    it back."""
    from nerfels.numerics import restore_threads, set_threads

    before = set_threads(1)  # torch (loaded: the test modules import it) and the variables
    try:
        yield
    finally:
        restore_threads(before)


@pytest.fixture(autouse=True)
def _threads_as_found(_process_state_kept):
    """After each test, torch's thread count and the thread variables are the session's
    again (one), whatever the test, a fixture of its module or an in-process ``nerfels``
    command set (``--threads`` is set for the command's process and not put back: the one
    state a test may leave).  Torn down before ``_process_state_kept`` checks the rest."""
    from nerfels.numerics import set_threads

    yield
    set_threads(1)


@pytest.fixture(autouse=True)
def _process_state_kept(request):
    """The test fails (at its teardown, one line naming it and what changed) when it left
    the process state the numerics read other than it found it (``tests.helpers.process_state``:
    the environment variables numeric libraries read, torch's and OpenCV's thread counts,
    torch's global flags, numpy's error handling, and the global generators of ``random``,
    numpy and torch when the library reseeded them in the test and did not put them back:
    ``tests.helpers.LIBRARY_RESEEDS``; a test's own draws and seeds are its own), after
    ``_threads_as_found`` has put the thread counts back.  Such a leak reaches the tests after it and the workers they spawn
    (session 18: an in-process ``nerfels demo`` set ``MKL_CBWR`` for the basin's workers,
    whose poses then differed from the main process's in the last bits).  What changed is
    put back, so one leak fails one test."""
    from tests.helpers import LIBRARY_RESEEDS, process_state, restore_process_state, state_changes

    LIBRARY_RESEEDS["pending"], LIBRARY_RESEEDS["by"] = 0, []
    before = process_state()
    yield
    after = process_state()
    if not LIBRARY_RESEEDS["pending"]:  # the generators moved by the test's own draws and seeds: its own
        before = {k: v for k, v in before.items() if not k.startswith("rng:")}
        after = {k: v for k, v in after.items() if not k.startswith("rng:")}
    changes = state_changes(before, after)
    if LIBRARY_RESEEDS["pending"] and "rng:" in changes:
        changes += f" (reseeded by {', '.join(dict.fromkeys(LIBRARY_RESEEDS['by']))} and not put back)"
    if changes:
        restore_process_state(before)
        pytest.fail(f"{request.node.nodeid} left process state changed: {changes}", pytrace=False)


@pytest.fixture
def one_torch_thread():
    """One intra-op torch thread for the test (restored after): the session's count
    already (``_one_thread_session``); a module marked with it
    (``pytestmark = pytest.mark.usefixtures("one_torch_thread")``) had its figures measured
    at one thread."""
    from tests.helpers import torch_threads

    with torch_threads(1):
        yield


@pytest.fixture
def full_disk():
    """A fresh 4 MiB tmpfs (a folder) to fill with ``tests.helpers.fill_disk``; skips,
    saying why, where one cannot be mounted (not root, or no CAP_SYS_ADMIN)."""
    where = Path(tempfile.mkdtemp(prefix="nerfels-full-"))
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(where)], capture_output=True,
                             text=True)
    if mounted.returncode != 0:
        where.rmdir()
        pytest.skip(f"cannot mount a tmpfs here to fill ({mounted.stderr.strip() or mounted.returncode})")
    try:
        yield where
    finally:
        subprocess.run(["umount", str(where)], check=False)
        where.rmdir()
