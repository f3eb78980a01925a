"""README.md's "Python" example runs as written and prints what ``nerfels solve`` prints.

The block is taken from the README itself and run in a fresh process whose working
folder looks like the repository's root (``assets`` there is a link to the shipped
folder; ``runs/demo/scene`` there is a copy of the session's rendered demo scene, which
``nerfels.demo_scene()`` checks by its digest and reuses, as it would a user's), beside
``nerfels solve`` with the same method, model, features and options, in parallel, neither
told a thread count: both run on one torch thread by their defaults (``nerfels solve
--threads 1``, ``solve_pair(threads=1)``, session 18's decision; before it the README's
process needed ``OMP_NUM_THREADS=1`` to print what the command prints).  The printed errors must be finite and the same,
digit for digit.  (The refined figures the README quotes were measured on one machine
without the demo's pinned CPU numerics, so only the PnP start is compared with them.)
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINE = re.compile(r"^(PnP|final) t_err (\S+) m, r_err (\S+) deg$", re.M)
SOLVE_LINE = re.compile(r"^\s+(initial \(PnP\)|final)\s+t_err (\S+) m\s+r_err (\S+) deg$", re.M)


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Python\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert blocks, "README.md's Python section has no ```python block"
    return blocks[0]


def test_the_example_is_short_and_uses_the_public_api():
    code = readme_example()
    lines = [ln for ln in code.splitlines() if ln.strip()]
    assert len(lines) <= 7 and lines[0] == "import nerfels"
    assert "nerfels.solve_pair(" in code and "nerfels.open_pair(" in code


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_readme_example_runs_and_prints_what_solve_prints(tmp_path, demo_scene_copy):
    (tmp_path / "assets").symlink_to(ROOT / "assets")
    demo_scene_copy(tmp_path / "runs" / "demo" / "scene")  # rendered once a session; before both runs
    # no thread variable: the API's default must give the command's figures by itself
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    env.update(PYTHONPATH=str(ROOT))
    (tmp_path / "example.py").write_text(readme_example())
    example = subprocess.Popen([sys.executable, "example.py"], cwd=tmp_path, env=env, text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    solve = subprocess.run([sys.executable, "-m", "nerfels.cli", "solve", "runs/demo/scene", "--ref", "frame-000010",
                            "--query", "frame-000018", "--model", "assets/demo/model.pt", "--features", "sift-v1",
                            "--option", "preset=paper-real"], cwd=tmp_path, env=env, text=True, capture_output=True,
                           timeout=850)
    out, err = example.communicate(timeout=850)
    assert example.returncode == 0, out + err
    assert solve.returncode == 0, solve.stdout + solve.stderr
    printed = {m.group(1): (m.group(2), m.group(3)) for m in LINE.finditer(out)}
    solved = {("PnP" if m.group(1).startswith("initial") else "final"): (m.group(2), m.group(3))
              for m in SOLVE_LINE.finditer(solve.stdout)}
    assert set(printed) == {"PnP", "final"}, out
    assert all(math.isfinite(float(v)) for pair in printed.values() for v in pair)
    assert printed == solved, (out, solve.stdout)
    # the PnP start is the demo's (same matches, same PnP: no numerics in question there)
    assert printed["PnP"] == ("0.0113", "0.181")
