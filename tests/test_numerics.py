"""``nerfels.numerics.pin_cpu_numerics``: what it sets, that a user's own setting wins,
and that it reports when it came too late (torch already loaded, as in this process)."""

from __future__ import annotations

import os
import subprocess
import sys

import torch  # noqa: F401  (loaded: the in-process call must say it came too late)

from nerfels import numerics


def test_a_late_call_reports_lateness_and_sets_nothing(monkeypatch):
    # torch is loaded in this process: the variables would come too late for it, and a
    # worker it spawns would read them and compute other bits than this process
    for key in numerics.PINNED:
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "default")  # a user's choice
    got = numerics.pin_cpu_numerics()
    assert got["effective"] is False
    assert got["ATEN_CPU_CAPABILITY"] == "default" and got["MKL_CBWR"] is None
    assert all(key not in os.environ for key in numerics.PINNED if key != "ATEN_CPU_CAPABILITY")


def _fresh_python(code: str, unset) -> list[str]:
    """The words ``code`` prints in a new interpreter whose environment lacks ``unset``."""
    env = {k: v for k, v in os.environ.items() if k not in unset}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_a_fresh_process_is_pinned_before_torch_loads_with_user_settings_winning():
    code = ("import os; os.environ['OMP_DYNAMIC'] = 'TRUE'; from nerfels.numerics import pin_cpu_numerics; "
            "p = pin_cpu_numerics(); import torch; "
            "print(p['effective'], torch.backends.cpu.get_cpu_capability(), p['MKL_CBWR'], p['OPENBLAS_NUM_THREADS'], "
            "p['MKL_DYNAMIC'], p['OMP_DYNAMIC'], 'OPENBLAS_CORETYPE' in p)")
    effective, capability, cbwr, blas, mkl_dynamic, omp_dynamic, coretype = _fresh_python(code, numerics.PINNED)
    assert effective == "True" and capability in ("AVX2", "DEFAULT")  # never AVX512 once pinned
    assert (cbwr, blas, mkl_dynamic) == ("COMPATIBLE", "1", "FALSE")
    assert omp_dynamic == "TRUE"  # the user's choice wins
    assert coretype == "False"  # the machine's choice (some hosts set it on purpose)


def test_set_threads_sets_loaded_libraries_and_the_variables_and_restores_them(monkeypatch):
    import cv2

    for key in numerics.THREAD_VARIABLES:
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "7")  # a user's setting, back after restore
    torch_before, cv2_before = torch.get_num_threads(), cv2.getNumThreads()
    other = 1 if torch_before != 1 else 2
    before = numerics.set_threads(other, opencv=True)
    try:
        assert torch.get_num_threads() == other and cv2.getNumThreads() == other
        assert all(os.environ[k] == str(other) for k in numerics.THREAD_VARIABLES)
    finally:
        numerics.restore_threads(before)
    assert torch.get_num_threads() == torch_before and cv2.getNumThreads() == cv2_before
    assert os.environ["OMP_NUM_THREADS"] == "7"
    assert "MKL_NUM_THREADS" not in os.environ and "OPENBLAS_NUM_THREADS" not in os.environ
    # a command's --threads is torch's alone: OpenCV keeps its count
    cv2.setNumThreads(3)
    before = numerics.set_threads(other)
    try:
        assert torch.get_num_threads() == other and cv2.getNumThreads() == 3 and "cv2" not in before
    finally:
        numerics.restore_threads(before)
        cv2.setNumThreads(cv2_before)


def test_set_threads_refuses_counts_below_one_naming_the_setting():
    import pytest

    from nerfels.errors import ConfigError

    for bad in (0, -1, True, 1.5, "2"):
        with pytest.raises(ConfigError, match=r"^--threads must be an integer >= 1, got "):
            numerics.set_threads(bad, "--threads")


def test_set_threads_before_torch_loads_reaches_torch_without_importing_it():
    code = ("import sys; from nerfels.numerics import set_threads; set_threads(1); "
            "loaded = 'torch' in sys.modules; import torch; print(loaded, torch.get_num_threads())")
    assert _fresh_python(code, numerics.THREAD_VARIABLES) == ["False", "1"]


def test_seed_global_rngs_repeats_every_global_draw():
    import random

    import numpy as np

    def draws():
        return random.random(), float(np.random.random()), float(torch.rand(()))

    numerics.seed_global_rngs(12345)
    first = draws()
    numerics.seed_global_rngs(99)
    other = draws()
    numerics.seed_global_rngs(12345)
    assert draws() == first
    assert all(a != b for a, b in zip(first, other))


def test_a_call_after_numpy_alone_loaded_is_late_too():
    # numpy reads OPENBLAS_NUM_THREADS when it loads, as torch reads MKL's: a call after
    # either sets nothing (a process that loaded numpy only, such as a PnP evaluation)
    code = ("import sys, os, numpy; from nerfels.numerics import pin_cpu_numerics; p = pin_cpu_numerics(); "
            "print(p['effective'], 'torch' in sys.modules, os.environ.get('MKL_CBWR'))")
    assert _fresh_python(code, numerics.PINNED) == ["False", "False", "None"]
