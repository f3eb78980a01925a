"""Plant one bug, run the tests that should catch it, restore the file (docs/testing.md).

    python scripts/plant_bug.py FILE 'old text' 'new text' tests/path/test_x.py [more pytest args]

``old text`` must occur exactly once in FILE.  The file is restored whatever happens
(also on Ctrl-C).  Prints one line: ``CAUGHT`` (the tests failed) or ``MISSED``, the
plant, pytest's summary and the first failing test.  Run it from the repository root.
"""

from __future__ import annotations

import os
import subprocess
import sys


def main(argv: list[str]) -> int:
    if len(argv) < 4:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    path, old, new, *tests = argv
    src = open(path, encoding="utf-8").read()
    n = src.count(old)
    if n != 1:
        print(f"plant_bug: {path}: {n} occurrences of {old!r}, need exactly 1", file=sys.stderr)
        return 2
    with open(path, "w", encoding="utf-8") as f:
        f.write(src.replace(old, new))
    try:
        r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests],
                           capture_output=True, text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})
    finally:
        with open(path, "w", encoding="utf-8") as f:
            f.write(src)
    lines = [line for line in r.stdout.splitlines() if line.strip()]
    failed = [line for line in lines if line.startswith(("FAILED", "ERROR"))]
    verdict = "CAUGHT" if r.returncode else "MISSED"
    print(f"{verdict} {path}: {old!r} -> {new!r} :: {lines[-1] if lines else ''} :: {failed[:1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
