"""glibc's allocator settings for the ``nerfels`` command (docs/results.md §3.29, session 13).

A refinement renders the same rays over and over; with the MLP in the loop
(``renderer=baked-colour``, ``mlp``, ...) every render allocates and frees tens of MB of
activations.  With glibc's defaults the heap's free top is given back to the kernel
(``brk`` down: the dynamic trim threshold is twice the largest block mmapped so far) and
taken again on the next render, every page faulted in afresh: 3.2 GB of heap growth and
682k minor page faults on one demo-room pair, 2.3 of its 13.5 CPU s in the kernel.

``tune_allocator`` fixes the three thresholds the way the ``MALLOC_*_`` environment
variables would (these are read once, at the process's first ``malloc``, so the running
interpreter is set with ``mallopt`` and the variables are exported for the spawned
workers of ``eval --workers`` / ``basin --workers``, which start fresh interpreters):

- ``M_MMAP_THRESHOLD`` 32 MiB (glibc's ceiling for it): smaller blocks come from the heap;
- ``M_TRIM_THRESHOLD`` 256 MiB: up to that much free heap top is kept for the next render;
- ``M_TOP_PAD`` 64 MiB: the heap grows in steps of at least that.

The cost is memory held, not returned: at most 256 MiB of free heap per process (the
demo pair's peak resident set 505 → 539 MB).  Nothing numeric changes (the same poses bit
for bit).  Left alone when any ``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_`` /
``MALLOC_TOP_PAD_`` / ``MALLOC_MMAP_MAX_`` is already set (the user's choice), when
``NERFELS_MALLOC=system``, and off glibc (``mallopt`` missing).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os

# mallopt's parameter numbers (glibc malloc.h)
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3

SETTINGS = {  # env variable: (mallopt parameter, value)
    "MALLOC_MMAP_THRESHOLD_": (M_MMAP_THRESHOLD, 32 * 1024 * 1024),
    "MALLOC_TRIM_THRESHOLD_": (M_TRIM_THRESHOLD, 256 * 1024 * 1024),
    "MALLOC_TOP_PAD_": (M_TOP_PAD, 64 * 1024 * 1024),
}
USER_VARIABLES = (*SETTINGS, "MALLOC_MMAP_MAX_")


def tune_allocator(environ: os._Environ | dict | None = None) -> bool:
    """Set glibc's thresholds (module docstring) in this process and export them for its
    children; True when they were set, False when left alone."""
    env = os.environ if environ is None else environ
    if env.get("NERFELS_MALLOC", "") == "system" or any(v in env for v in USER_VARIABLES):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False  # not glibc (musl, macOS): nothing to set
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    if not all(mallopt(param, value) == 1 for param, value in SETTINGS.values()):
        return False
    for name, (_, value) in SETTINGS.items():
        env[name] = str(value)
    return True
