"""Helpers shared by test packages (import as ``from tests.helpers import ...``): a real
full disk (the fixture that mounts one is ``full_disk`` in ``tests/conftest.py``), a
script of ``scripts/`` imported as a module (``load_script``), the tiny mined room that
the training, inversion and ``nerfels``-method tests share (``tiny_room``), torch's
intra-op thread count set for a block and restored after it (``torch_threads``), and the
process state a test must leave as it found it (``process_state``, checked after every test
by ``tests/conftest.py``'s ``_process_state_kept``)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """torch's intra-op thread count is ``n`` inside the block and what it was before
    after it (also when the block raises)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


STATE_ENV_PREFIXES = ("MKL_", "OMP_", "KMP_", "GOMP_", "OPENBLAS_", "BLIS_", "ATEN_", "ONEDNN_", "DNNL_", "TORCH_",
                      "PYTORCH_", "OPENCV_", "NUMEXPR_", "MALLOC_", "NERFELS_")
"""Environment variables a numeric library (or nerfels itself) reads: any whose name starts
with one of these, ``nerfels.numerics.PINNED`` and ``THREAD_VARIABLES`` among them."""

SET_ON_IMPORT = {"KMP_INIT_AT_FORK": "FALSE", "KMP_DUPLICATE_LIB_OK": "True"}
"""What a library sets when it first loads (scikit-learn, imported by ``nerfels.train.tsne`` inside
a test that trains with a t-SNE): the first test to load it is not at fault, so these appearing
with these values is no change."""


class RngState:
    """One global generator's state in a :func:`process_state` reading: compared by a short
    digest of the state (readable in a failure line; computed only when compared, so a
    reading costs only the copy of the state), and holding the state itself so that
    :func:`restore_process_state` can put it back."""

    def __init__(self, name: str, state: object):
        self.name, self.state = name, state
        self._digest: str | None = None

    @property
    def digest(self) -> str:
        if self._digest is None:
            import hashlib

            if self.name == "numpy":
                data = self.state[1].tobytes() + repr(self.state[2:]).encode()
            elif self.name == "torch":
                data = self.state.numpy().tobytes()
            else:
                data = repr(self.state).encode()
            self._digest = hashlib.blake2b(data, digest_size=6).hexdigest()
        return self._digest

    def __eq__(self, other: object) -> bool:
        return isinstance(other, RngState) and (other is self or other.digest == self.digest)

    def __repr__(self) -> str:
        return f"state {self.digest}"


def rng_states() -> dict[str, RngState]:
    """``rng:random``, ``rng:numpy`` and (when torch is loaded) ``rng:torch``: the global
    generators' states (``nerfels.numerics.global_rng_states``)."""
    from nerfels.numerics import global_rng_states

    return {f"rng:{k}": RngState(k, v) for k, v in global_rng_states().items()}


LIBRARY_RESEEDS: dict[str, object] = {"pending": 0, "by": []}
"""The library's reseeds of the global generators during the running test (``watch_library_reseeds``):
``pending`` counts ``nerfels.numerics.seed_global_rngs`` calls from the packages' own code in the
main thread (the test's) not yet followed by a ``restore_global_rngs``, ``by`` names their callers
(``file:line``)."""

_PACKAGES = tuple(str(Path(__file__).resolve().parents[1] / name) + os.sep for name in ("nerfels", "nerfels_viz"))


def watch_library_reseeds() -> None:
    """Wrap ``nerfels.numerics.seed_global_rngs`` and ``restore_global_rngs`` (once, before any
    test module imports them: ``tests/conftest.py``'s ``pytest_configure``) so that a reseed by the
    packages' own code is counted in :data:`LIBRARY_RESEEDS` until a restore puts the generators
    back (``global_rngs_seeded``).  A test's or a script's own reseed is not counted: the global
    generators are theirs to draw from (``_process_state_kept``)."""
    import sys
    import threading

    from nerfels import numerics

    if getattr(numerics.seed_global_rngs, "_watched", False):
        return
    seed, restore = numerics.seed_global_rngs, numerics.restore_global_rngs

    def watched_seed(value: int) -> None:
        caller = sys._getframe(1)
        # the test's own thread only: a viewer's worker thread mid-pair at a test's teardown
        # (a module's app solving in the background) is not that test's leak
        if threading.current_thread() is threading.main_thread() and caller.f_code.co_filename.startswith(_PACKAGES):
            LIBRARY_RESEEDS["pending"] += 1
            where = caller  # the library's own caller, past numerics' context manager
            while where.f_back is not None and where.f_code.co_filename.endswith(("numerics.py", "contextlib.py")):
                where = where.f_back
            name = os.path.relpath(where.f_code.co_filename, Path(__file__).resolve().parents[1])
            LIBRARY_RESEEDS["by"].append(f"{name}:{where.f_lineno}")
        seed(value)

    def watched_restore(states) -> None:
        restore(states)
        if threading.current_thread() is threading.main_thread():
            LIBRARY_RESEEDS["pending"] = max(0, LIBRARY_RESEEDS["pending"] - 1)

    watched_seed._watched = True
    numerics.seed_global_rngs, numerics.restore_global_rngs = watched_seed, watched_restore


def process_state() -> dict[str, object]:
    """What a test must leave as it found it (``tests/conftest.py``, ``_process_state_kept``),
    read in a few microseconds: ``env:NAME`` for every variable of ``STATE_ENV_PREFIXES`` that
    is set, torch's intra- and inter-op thread counts and global flags (default dtype, grad
    mode, deterministic algorithms, anomaly detection, float32 matmul precision), numpy's
    floating-point error handling, and OpenCV's thread count and optimisation switch where
    OpenCV is loaded, and the global generators of ``random``, numpy and torch (:func:`rng_states`;
    since session 20, when the evaluation harness puts them back after each pair,
    ``nerfels.numerics.global_rngs_seeded``).  OpenCV's generator cannot be read."""
    import sys

    import numpy as np

    state: dict[str, object] = {f"env:{k}": v for k, v in os.environ.items() if k.startswith(STATE_ENV_PREFIXES)}
    torch = sys.modules.get("torch")
    if torch is not None:
        state.update({
            "torch.get_num_threads": torch.get_num_threads(),
            "torch.get_num_interop_threads": torch.get_num_interop_threads(),
            "torch.get_default_dtype": torch.get_default_dtype(),
            "torch.is_grad_enabled": torch.is_grad_enabled(),
            "torch.are_deterministic_algorithms_enabled": torch.are_deterministic_algorithms_enabled(),
            "torch.is_deterministic_algorithms_warn_only_enabled":
                torch.is_deterministic_algorithms_warn_only_enabled(),
            "torch.is_anomaly_enabled": torch.is_anomaly_enabled(),
            "torch.get_float32_matmul_precision": torch.get_float32_matmul_precision(),
        })
    state["numpy.geterr"] = tuple(sorted(np.geterr().items()))
    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        state["cv2.getNumThreads"] = cv2.getNumThreads()
        state["cv2.useOptimized"] = cv2.useOptimized()
    state.update(rng_states())
    return state


def state_changes(before: dict[str, object], after: dict[str, object]) -> str:
    """What differs between two :func:`process_state` readings, one ``name: was -> now``
    each (``unset`` for a variable not set), joined with ``; ``; ``""`` when nothing did.  A
    library first loaded between them (its readings only in ``after``) is no change."""
    keys = [k for k in dict.fromkeys([*before, *after]) if (k in before or k.startswith("env:"))
            and before.get(k, "unset") != after.get(k, "unset")
            and not (k not in before and SET_ON_IMPORT.get(k[4:], "unset") == after[k])]
    return "; ".join(f"{k}: {before.get(k, 'unset')!r} -> {after.get(k, 'unset')!r}".replace("'unset'", "unset")
                     for k in keys)


def restore_process_state(state: dict[str, object]) -> None:
    """Put back the :func:`process_state` reading ``state`` (after a test that changed it:
    one leak fails one test, not every test after it).  A library loaded since is left as it
    loaded."""
    import sys

    import numpy as np

    for k in [k for k in os.environ if k.startswith(STATE_ENV_PREFIXES) and f"env:{k}" not in state]:
        del os.environ[k]
    for k, v in state.items():
        if k.startswith("env:"):
            os.environ[k[4:]] = str(v)
    torch = sys.modules.get("torch")
    if torch is not None and "torch.get_num_threads" in state:
        torch.set_num_threads(state["torch.get_num_threads"])
        torch.set_default_dtype(state["torch.get_default_dtype"])
        torch.set_grad_enabled(state["torch.is_grad_enabled"])
        torch.use_deterministic_algorithms(state["torch.are_deterministic_algorithms_enabled"],
                                           warn_only=state["torch.is_deterministic_algorithms_warn_only_enabled"])
        torch.autograd.set_detect_anomaly(state["torch.is_anomaly_enabled"])
        torch.set_float32_matmul_precision(state["torch.get_float32_matmul_precision"])
    np.seterr(**dict(state["numpy.geterr"]))
    from nerfels.numerics import restore_global_rngs

    rngs = {k[4:]: v.state for k, v in state.items() if k.startswith("rng:")}
    if rngs:
        restore_global_rngs(rngs)
    cv2 = sys.modules.get("cv2")
    if cv2 is not None and "cv2.getNumThreads" in state:
        cv2.setNumThreads(state["cv2.getNumThreads"])
        cv2.setUseOptimized(state["cv2.useOptimized"])


def fill_disk(folder: Path, leave_bytes: int) -> None:
    """Fill ``folder``'s file system up to ``leave_bytes`` free (one file named filler)."""
    stat = os.statvfs(folder)
    with open(Path(folder) / "filler", "wb") as f:
        os.posix_fallocate(f.fileno(), 0, stat.f_bavail * stat.f_frsize - leave_bytes)


def load_script(name: str):
    """``scripts/<name>.py`` imported as a module (the scripts are not a package), entered in
    ``sys.modules`` under ``name`` before it runs (a dataclass of the script looks its module
    up there)."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def tiny_room(base: Path):
    """``(sequence folder, MinedSet)``: the 12-frame 160 x 120 synthetic room and its mined
    set (12 x 12 crops, at most 16 Nerfels 0.3 m apart), made once under ``base / "tiny_room"``
    (~2.5 CPU s) and reused by every later call with the same ``base`` (``mine_dataset``
    finds its own result).  ``tests/methods/conftest.py``'s model, ``tests/train``'s
    ``tiny_mined`` and ``tests/solve/test_inversion.py`` made the same room three times."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence
    from nerfels.mining import MiningConfig, mine_dataset

    root = Path(base) / "tiny_room"
    seq, done = root / "seq", root / "seq.done"
    if not done.exists():
        # the helper's own cache (done marks it complete): a folder without the mark is replaced
        write_synthetic_sequence(seq, SynthConfig(frames=12, width=160, height=120), overwrite=True, progress=False)
        done.touch()
    mined, _ = mine_dataset(seq, root / "mined", MiningConfig(crop_size=12, max_nerfels=16, min_spacing=0.3),
                            progress=False)
    return seq, mined
