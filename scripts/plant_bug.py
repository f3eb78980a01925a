"""Plant one bug, run the tests that should catch it, restore the file (docs/testing.md).

    python scripts/plant_bug.py FILE 'old text' 'new text' tests/path/test_x.py [more pytest args]
    python scripts/plant_bug.py --batch scripts/plants_wave.py [--only SUBSTRING] [--span A:B]

``old text`` must occur exactly once in FILE.  The file is restored whatever happens
(also on Ctrl-C).  Prints one line: ``CAUGHT`` (the tests failed) or ``MISSED``, the
plant, pytest's summary and the first failing test.  Run it from the repository root.
"""

from __future__ import annotations

import os
import subprocess
import sys


def _pytest(tests: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests],
                          capture_output=True, text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})


def batch(plants_file: str, only: str | None, span: str | None = None) -> int:
    """Every plant of ``plants_file``'s ``PLANTS`` (``(where, file, old, new, tests)``) in
    turn, after one clean run of each distinct test set (a set that fails unplanted makes
    its plants ``BROKEN``, not caught); one Markdown row per plant, then the catch rate."""
    import importlib.util
    import time

    spec = importlib.util.spec_from_file_location("plants", plants_file)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    plants = [p for p in mod.PLANTS if only is None or only in p[0]]
    if span:  # "a:b", a slice of the list (to split a long batch over processes)
        a, b = (int(x) if x else None for x in span.split(":"))
        plants = plants[a:b]
    clean: dict[tuple, bool] = {}
    caught = 0
    print("| where | planted change | verdict | first failing test | s |\n|---|---|---|---|---|", flush=True)
    for where, path, old, new, tests in plants:
        key = tuple(tests)
        if key not in clean:
            clean[key] = _pytest(list(tests)).returncode == 0
        src = open(path, encoding="utf-8").read()
        if src.count(old) != 1:
            print(f"| {where} | `{path}` | NOT PLANTED ({src.count(old)} matches) | | |", flush=True)
            continue
        t0 = time.perf_counter()
        with open(path, "w", encoding="utf-8") as f:
            f.write(src.replace(old, new))
        try:
            r = _pytest(list(tests))
        finally:
            with open(path, "w", encoding="utf-8") as f:
                f.write(src)
        failed = [line.split(" - ")[0].removeprefix("FAILED ").removeprefix("ERROR ")
                  for line in r.stdout.splitlines() if line.startswith(("FAILED", "ERROR"))]
        verdict = "BROKEN" if not clean[key] else ("CAUGHT" if r.returncode else "MISSED")
        caught += verdict == "CAUGHT"
        change = f"`{old.strip()[:60]}` -> `{new.strip()[:60]}`".replace("|", "\\|").replace("\n", " ")
        print(f"| {where} | {change} | {verdict} | {failed[0] if failed else ''} | {time.perf_counter() - t0:.0f} |",
              flush=True)
    print(f"\ncaught {caught} of {len(plants)}", flush=True)
    return 0


def main(argv: list[str]) -> int:
    if argv[:1] == ["--batch"] and len(argv) >= 2:
        only = argv[argv.index("--only") + 1] if "--only" in argv else None
        span = argv[argv.index("--span") + 1] if "--span" in argv else None
        return batch(argv[1], only, span)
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
        r = _pytest(tests)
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
