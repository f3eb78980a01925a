"""``nerfels.numerics.pin_cpu_numerics``: what it sets, that a user's own setting wins,
and that it reports when it came too late (torch already loaded, as in this process)."""

from __future__ import annotations

import os
import subprocess
import sys

import torch  # noqa: F401  (loaded: the in-process call must say it came too late)

from nerfels import numerics


def test_pins_with_user_settings_winning_and_reports_lateness(monkeypatch):
    for key in numerics.PINNED:
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "default")  # a user's choice
    got = numerics.pin_cpu_numerics()
    assert got["effective"] is False  # torch is loaded in this process
    assert got["MKL_CBWR"] == "COMPATIBLE" and got["OPENBLAS_NUM_THREADS"] == "1" and got["MKL_DYNAMIC"] == "FALSE"
    assert got["ATEN_CPU_CAPABILITY"] == "default"
    assert "OPENBLAS_CORETYPE" not in got  # the machine's choice (some hosts set it on purpose)


def test_a_fresh_process_is_pinned_before_torch_loads():
    code = ("from nerfels.numerics import pin_cpu_numerics; p = pin_cpu_numerics(); import torch; "
            "print(p['effective'], torch.backends.cpu.get_cpu_capability())")
    env = {k: v for k, v in os.environ.items() if k not in numerics.PINNED}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    effective, capability = out.stdout.split()
    assert effective == "True" and capability in ("AVX2", "DEFAULT")  # never AVX512 once pinned
