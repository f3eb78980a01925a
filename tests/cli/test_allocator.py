"""``nerfels.cli._allocator``: the console script keeps freed heap instead of returning it
to the kernel (docs/results.md §3.29, session 13).  Each check runs in a fresh interpreter
(glibc's settings are per process) and measures what the allocator did with a freed 20 MB
block: ``mallinfo2``'s free bytes kept in the heap (``fordblks``) and the bytes mmapped
(``hblkhd``), against glibc's defaults in the same test."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from nerfels.cli._allocator import SETTINGS, tune_allocator

PROBE = textwrap.dedent("""
    import ctypes, json, os, sys
    from nerfels.cli._allocator import tune_allocator
    tuned = tune_allocator() if sys.argv[1] == "tune" else None
    class Info(ctypes.Structure):
        _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                   "fsmblks", "uordblks", "fordblks", "keepcost")]
    libc = ctypes.CDLL("libc.so.6")
    libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    libc.mallinfo2.restype = Info
    n = 20 * 1024 * 1024
    p = libc.malloc(n)
    ctypes.memset(p, 1, n)
    mapped = libc.mallinfo2().hblkhd
    libc.free(p)
    kept = libc.mallinfo2().fordblks
    print(json.dumps({"tuned": tuned, "mapped": mapped, "kept": kept,
                      "env": {k: os.environ.get(k) for k in %r}}))
""" % (list(SETTINGS),))


def _probe(mode: str, **env: str) -> dict:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_") and k != "NERFELS_MALLOC"}
    out = subprocess.run([sys.executable, "-c", PROBE, mode], env={**clean, **env}, capture_output=True,
                         text=True, check=True, timeout=60)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _glibc_with_mallinfo2() -> bool:
    import ctypes

    try:
        return hasattr(ctypes.CDLL("libc.so.6"), "mallinfo2")
    except OSError:
        return False


needs_glibc = pytest.mark.skipif(not _glibc_with_mallinfo2(), reason="glibc >= 2.33 (mallopt, mallinfo2) only")

MB20 = 20 * 1024 * 1024


@needs_glibc
def test_tuned_process_keeps_a_freed_block_that_the_defaults_return():
    default = _probe("plain")
    assert default["mapped"] >= MB20  # glibc's default: a 20 MB block is mmapped ...
    assert default["kept"] < MB20  # ... and given back at free
    tuned = _probe("tune")
    assert tuned["tuned"] is True
    assert tuned["mapped"] < 1024 * 1024  # from the heap (under the 32 MiB threshold)
    assert tuned["kept"] >= MB20  # and kept for the next render
    # exported for spawned workers, which read them at their first malloc
    assert tuned["env"] == {k: str(v) for k, (_, v) in SETTINGS.items()}


@needs_glibc
def test_exported_variables_alone_give_a_child_the_same_behaviour():
    child = _probe("plain", **{k: str(v) for k, (_, v) in SETTINGS.items()})
    assert child["mapped"] < 1024 * 1024 and child["kept"] >= MB20


@needs_glibc
@pytest.mark.parametrize("env", [{"MALLOC_TRIM_THRESHOLD_": "131072"}, {"MALLOC_MMAP_MAX_": "0"},
                                 {"NERFELS_MALLOC": "system"}])
def test_the_users_own_setting_is_left_alone(env):
    assert tune_allocator(dict(env)) is False
    got = _probe("tune", **env)
    assert got["tuned"] is False
    assert all(got["env"][k] == env.get(k) for k in SETTINGS)


@needs_glibc
def test_console_sets_it_before_the_command_runs():
    code = ("import os, sys; sys.argv = ['nerfels', '--help']\n"
            "from nerfels.cli import console\n"
            "try:\n    console()\nexcept SystemExit:\n    pass\n"
            "print('TRIM', os.environ.get('MALLOC_TRIM_THRESHOLD_'))")
    clean = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_") and k != "NERFELS_MALLOC"}
    out = subprocess.run([sys.executable, "-c", code], env=clean, capture_output=True, text=True, timeout=120)
    assert f"TRIM {SETTINGS['MALLOC_TRIM_THRESHOLD_'][1]}" in out.stdout.splitlines()[-1]
