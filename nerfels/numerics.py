"""CPU numerics that give the same bits on any x86-64 machine, for runs whose printed
figures are quoted (``nerfels demo``: README.md, assets/README.md).

The Nerfel inversion and the joint optimisation are chaotic in the last bits: a
one-ulp change in one float32 matrix product grows, over 186 inversion and 200
refinement steps, into a different final pose.  Measured on the demo pair (one torch
thread, same code, data and seeds), the final error was 0.0082 m / 0.194 deg with MKL's
default kernel choice on a 2-core AMD EPYC, 0.0064 m / 0.144 deg with ``MKL_CBWR=AVX2``,
0.0075 m / 0.200 deg with ``MKL_CBWR=COMPATIBLE``, and 0.0082 m / 0.201 deg with ATen's
unvectorised kernels, while the README quoted 0.0075 m / 0.179 deg from another machine.
With MKL's default choice the thread count (1 or 2 torch threads, ``taskset -c 0``)
changed no bit.  What differs between two machines is which kernels the libraries pick
for the CPU they find:

- MKL (torch's BLAS) dispatches per CPU model and vendor; ``MKL_CBWR=COMPATIBLE`` is
  the branch Intel documents as reproducible on Intel and compatible processors
  (Conditional Numerical Reproducibility), for a fixed thread count without dynamic
  adjustment (``MKL_DYNAMIC`` / ``OMP_DYNAMIC`` false): the demo's figures hold for its
  default one thread (two gave 0.0124 m / 0.090 deg).  oneDNN is not used on this path
  (``ONEDNN_VERBOSE=1`` prints nothing), so it needs no pin.
- ATen's vectorised kernels (reductions, ``exp``, ...) exist per instruction set;
  ``ATEN_CPU_CAPABILITY=avx2`` keeps an AVX-512 machine on the AVX2 ones (a machine
  without AVX2 falls back to what it has).
- OpenBLAS (numpy: the descriptor distances of feature matching) splits products over
  its threads (1 and 2 threads gave different bits of the distance matrix): one
  thread.  Its kernel family (``OPENBLAS_CORETYPE``) is left to the machine: some
  hosts set it on purpose because older OpenBLAS builds compute wrong results on
  their cores.

The libraries read these variables once, when they load, so ``pin_cpu_numerics`` must
run before torch or numpy is imported: first thing in an entry point.

Thread counts and the global RNGs are process state too, set here only:
:func:`set_threads` is the one setter of thread counts, called once by each entry point
(a command's ``run``, the viewer's start, an evaluation worker's start), never from a
library function or a worker thread (torch's count is process-wide: a call from any
thread changes every thread's); :func:`seed_global_rngs` is the one reseeding of the
global generators, by the evaluation harness for each pair through
:func:`global_rngs_seeded`, which puts them back after the pair (an in-process
evaluation leaves the caller's generators as it found them; session 20);
:func:`seeded_torch` draws a network's initial weights from a seed without touching them
(the trainers' constructors).
"""

from __future__ import annotations

import contextlib
import os
import sys
from typing import Any, Iterator

from nerfels.errors import ConfigError

PINNED = {"MKL_CBWR": "COMPATIBLE", "MKL_DYNAMIC": "FALSE", "OMP_DYNAMIC": "FALSE", "ATEN_CPU_CAPABILITY": "avx2",
          "OPENBLAS_NUM_THREADS": "1"}
"""Environment variables ``pin_cpu_numerics`` sets (module docstring for why)."""


def pin_cpu_numerics() -> dict[str, str | bool]:
    """Set ``PINNED``'s variables unless the caller's environment already sets them (a
    user's choice wins).

    Returns the values in effect (None for one left unset) and ``"effective"``: False
    when torch or numpy was already imported, so that the variables would come too late
    for this process (an in-process caller such as a test; the ``nerfels`` console
    script imports neither before a command runs).  A late call sets nothing: this
    process keeps the kernels it loaded with, and a process it spawns later (a basin or
    evaluation worker) would read the variables and pick others, so that its poses would
    differ from this process's in the last bits.
    """
    effective = not ({"torch", "numpy"} & set(sys.modules))
    if effective:
        for key, value in PINNED.items():
            os.environ.setdefault(key, value)
    return {**{k: os.environ.get(k) for k in PINNED}, "effective": effective}


THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
"""What torch (OpenMP, MKL) and numpy (OpenBLAS) read for their thread counts when they load."""


def set_threads(n: int, what: str = "threads", *, opencv: bool = False) -> dict[str, Any]:
    """Give torch ``n`` threads, and OpenCV too with ``opencv`` (the evaluation's
    ``--threads``; a command's ``--threads`` is torch's alone); ``what`` names the setting
    in the error if ``n`` is not an integer >= 1.  Returns what was there before, for
    :func:`restore_threads`.

    A library already loaded is set directly; one not loaded yet is not imported for
    this (torch costs seconds, and a PnP evaluation worker never needs it): the
    variables of ``THREAD_VARIABLES`` it reads when it loads are set instead, so it
    starts with ``n``.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigError(f"{what} must be an integer >= 1, got {n!r}")
    before: dict[str, Any] = {"environ": {k: os.environ.get(k) for k in THREAD_VARIABLES}}
    for key in THREAD_VARIABLES:
        os.environ[key] = str(n)
    torch, cv2 = sys.modules.get("torch"), (sys.modules.get("cv2") if opencv else None)
    if torch is not None:
        before["torch"] = torch.get_num_threads()
        torch.set_num_threads(n)
    if cv2 is not None:
        before["cv2"] = cv2.getNumThreads()
        cv2.setNumThreads(n)
    return before


def seed_global_rngs(seed: int) -> None:
    """Reseed the global generators of ``random``, numpy, torch and OpenCV with ``seed``.

    Methods draw from generators seeded from their pair's seed; this is for one that
    draws from a global generator without asking, so that its pair's result does not
    depend on the pairs a process solved before (``workers=1`` and ``workers=N`` agree).
    As in :func:`set_threads`, torch and OpenCV are reseeded only if loaded (a library
    loaded later starts from its own fixed default seed).
    """
    import random

    import numpy as np

    random.seed(seed)
    np.random.seed(seed)
    torch, cv2 = sys.modules.get("torch"), sys.modules.get("cv2")
    if torch is not None:
        torch.manual_seed(seed)
    if cv2 is not None:
        cv2.setRNGSeed(seed & 0x7FFFFFFF)  # a C int


def global_rng_states() -> dict[str, Any]:
    """The states of the global generators of ``random``, numpy and (when loaded) torch's
    default CPU generator: what :func:`restore_global_rngs` puts back.  OpenCV's global
    generator cannot be read from Python (``cv2.setRNGSeed`` has no getter), so it is not
    among them."""
    import random

    import numpy as np

    states: dict[str, Any] = {"random": random.getstate(), "numpy": np.random.get_state()}
    torch = sys.modules.get("torch")
    if torch is not None:
        states["torch"] = torch.random.get_rng_state()
    return states


def restore_global_rngs(states: dict[str, Any]) -> None:
    """Put back the generator states :func:`global_rng_states` read."""
    import random

    import numpy as np

    random.setstate(states["random"])
    np.random.set_state(states["numpy"])
    torch = sys.modules.get("torch")
    if torch is not None and "torch" in states:
        torch.random.set_rng_state(states["torch"])


@contextlib.contextmanager
def global_rngs_seeded(seed: int) -> Iterator[None]:
    """Inside, the global generators start from ``seed`` (:func:`seed_global_rngs`); on
    leaving, also by an exception or Ctrl-C, ``random``'s, numpy's and torch's are put back
    as they were (:func:`global_rng_states`), so one pair's evaluation in a process (the
    API, a test, the viewer) leaves the caller's generators as it found them.  OpenCV's is
    left reseeded (it cannot be read back); torch loaded inside the block starts from its
    own default seed and is left so."""
    states = global_rng_states()
    try:
        seed_global_rngs(seed)
        yield
    finally:
        restore_global_rngs(states)


@contextlib.contextmanager
def seeded_torch(seed: int) -> Iterator[None]:
    """Inside, torch's global CPU generator starts from ``seed`` (what ``nn.Module``
    initialisers draw from); on leaving, it is restored to its state before: a library
    function draws seeded weights without changing the process's global generator."""
    import torch

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def restore_threads(before: dict[str, Any]) -> None:
    """Undo :func:`set_threads` (``before`` is what it returned): for an in-process
    caller, such as ``run_evaluation`` in a test, that must leave the process as it was."""
    for key, value in before["environ"].items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value
    if "torch" in before:
        sys.modules["torch"].set_num_threads(before["torch"])
    if "cv2" in before:
        sys.modules["cv2"].setNumThreads(before["cv2"])
