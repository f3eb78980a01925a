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
"""

from __future__ import annotations

import os
import sys

PINNED = {"MKL_CBWR": "COMPATIBLE", "MKL_DYNAMIC": "FALSE", "OMP_DYNAMIC": "FALSE", "ATEN_CPU_CAPABILITY": "avx2",
          "OPENBLAS_NUM_THREADS": "1"}
"""Environment variables ``pin_cpu_numerics`` sets (module docstring for why)."""


def pin_cpu_numerics() -> dict[str, str | bool]:
    """Set ``PINNED``'s variables unless the caller's environment already sets them (a
    user's choice wins).

    Returns the values in effect and ``"effective"``: False when torch or numpy was
    already imported, so that the variables came too late for this process (an
    in-process caller such as a test; the ``nerfels`` console script imports neither
    before a command runs).
    """
    wanted = dict(PINNED)
    effective = not ({"torch", "numpy"} & set(sys.modules))
    for key, value in wanted.items():
        os.environ.setdefault(key, value)
    return {**{k: os.environ[k] for k in wanted}, "effective": effective}
