"""Plant one bug, run the tests that should catch it, restore the file (docs/testing.md).

    python scripts/plant_bug.py FILE 'old text' 'new text' tests/path/test_x.py [more pytest args]
    python scripts/plant_bug.py --batch scripts/plants_wave.py [--only SUBSTRING] [--span A:B]
    python scripts/plant_bug.py --check scripts/plants_wave.py [more plant files]

``old text`` must occur exactly once in FILE.  The file is restored whatever happens
(also on Ctrl-C).  Prints one line: ``CAUGHT`` (the tests failed) or ``MISSED``, the
plant, pytest's summary and the first failing test.  Run it from the repository root.
A plant whose old text no longer occurs exactly once (the code moved on) is ``NOT
PLANTED``: the batch says so in its row and its last line and exits 1; ``--check``
lists such plants (and test files that are gone) without running anything.
"""

from __future__ import annotations

import os
import subprocess
import sys


def _pytest(tests: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests],
                          capture_output=True, text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})


def load_plants(plants_file: str) -> list[tuple]:
    """``PLANTS`` of a plants file: ``(where, file, old, new, tests)`` each; ``old`` and
    ``new`` are one text each, or tuples of the same length for a mistake made in several
    places of the file (each old text occurring once, all replaced together)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("plants", plants_file)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return list(mod.PLANTS)


def stale(plant: tuple) -> str | None:
    """Why ``plant`` cannot be planted as written (None when it can): its file is gone,
    its old text occurs other than once, or a test file it names is gone."""
    where, path, old, new, tests = plant
    if not os.path.isfile(path):
        return f"{path} is gone"
    src = open(path, encoding="utf-8").read()
    olds = _edits(old, new)[0]
    counts = [src.count(o) for o in olds]
    if counts != [1] * len(olds):
        return f"{'/'.join(map(str, counts))} matches in {path}"
    gone = [t for t in tests if not t.startswith("-") and not os.path.exists(t.split("::")[0])]
    return f"test file(s) gone: {', '.join(gone)}" if gone else None


def _edits(old, new) -> tuple[tuple[str, ...], tuple[str, ...]]:
    olds, news = ((old,), (new,)) if isinstance(old, str) else (tuple(old), tuple(new))
    if len(olds) != len(news) or not olds:
        raise ValueError(f"a plant's old and new texts must pair up: {old!r} -> {new!r}")
    return olds, news


def planted(src: str, old, new) -> str:
    """``src`` with each old text (once each) replaced by its new text."""
    for o, n in zip(*_edits(old, new)):
        src = src.replace(o, n)
    return src


def check(plants_files: list[str]) -> int:
    """One line per plant that cannot be planted; 1 when there is any, else 0."""
    bad = 0
    for plants_file in plants_files:
        plants = load_plants(plants_file)
        for plant in plants:
            why = stale(plant)
            if why:
                bad += 1
                print(f"{plants_file}: NOT PLANTED {plant[0]!r}: {why}")
        print(f"{plants_file}: {len(plants)} plants")
    return 1 if bad else 0


def batch(plants_file: str, only: str | None, span: str | None = None) -> int:
    """Every plant of ``plants_file``'s ``PLANTS`` (``(where, file, old, new, tests)``) in
    turn, after one clean run of each distinct test set (a set that fails unplanted makes
    its plants ``BROKEN``, not caught); one Markdown row per plant, then the catch rate.
    Exit status 1 when a plant was not planted or broken."""
    import time

    plants = [p for p in load_plants(plants_file) if only is None or only in p[0]]
    if span:  # "a:b", a slice of the list (to split a long batch over processes)
        a, b = (int(x) if x else None for x in span.split(":"))
        plants = plants[a:b]
    clean: dict[tuple, bool] = {}
    caught, not_planted, broken = 0, [], 0
    print("| where | planted change | verdict | first failing test | s |\n|---|---|---|---|---|", flush=True)
    for plant in plants:
        where, path, old, new, tests = plant
        why = stale(plant)  # before the clean run: a stale plant costs no test run
        if why:
            not_planted.append(where)
            print(f"| {where} | `{path}` | NOT PLANTED ({why}) | | |", flush=True)
            continue
        key = tuple(tests)
        if key not in clean:
            clean[key] = _pytest(list(tests)).returncode == 0
        src = open(path, encoding="utf-8").read()
        t0 = time.perf_counter()
        with open(path, "w", encoding="utf-8") as f:
            f.write(planted(src, old, new))
        try:
            r = _pytest(list(tests))
        finally:
            with open(path, "w", encoding="utf-8") as f:
                f.write(src)
        failed = [line.split(" - ")[0].removeprefix("FAILED ").removeprefix("ERROR ")
                  for line in r.stdout.splitlines() if line.startswith(("FAILED", "ERROR"))]
        verdict = "BROKEN" if not clean[key] else ("CAUGHT" if r.returncode else "MISSED")
        caught += verdict == "CAUGHT"
        broken += verdict == "BROKEN"
        change = " and ".join(f"`{o.strip()[:60]}` -> `{n.strip()[:60]}`" for o, n in zip(*_edits(old, new)))
        change = change.replace("|", "\\|").replace("\n", " ")
        print(f"| {where} | {change} | {verdict} | {failed[0] if failed else ''} | {time.perf_counter() - t0:.0f} |",
              flush=True)
    print(f"\ncaught {caught} of {len(plants)}", flush=True)
    if not_planted:
        print(f"NOT PLANTED {len(not_planted)} of {len(plants)} (stale: the code moved on): "
              + "; ".join(not_planted), flush=True)
    return 1 if not_planted or broken else 0


def main(argv: list[str]) -> int:
    if argv[:1] == ["--batch"] and len(argv) >= 2:
        only = argv[argv.index("--only") + 1] if "--only" in argv else None
        span = argv[argv.index("--span") + 1] if "--span" in argv else None
        return batch(argv[1], only, span)
    if argv[:1] == ["--check"] and len(argv) >= 2:
        return check(argv[1:])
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
