#!/usr/bin/env bash
# docs/testing.md "Session 14": the stale plants brought up to date and run, the thread
# state every test starts from, and the per-file timings before / after.
#
#   bash scripts/results_reliab14.sh [BEFORE_COMMIT] [OUT]
#
# BEFORE_COMMIT (default 2c749e2, main before session 14) is unpacked with `git archive`
# into OUT/before (with OUT/shared -> ../shared beside it, so both trees see the same data);
# the after tree is this checkout.  Each pytest run is niced, with `/usr/bin/time -v` (CPU
# seconds: user + system, the figure on a shared machine).  Run it from the repository root.
set -euo pipefail
source "$(dirname "$0")/runs.sh"
BEFORE=${1:-2c749e2}
OUT=${2:-runs/reliab14}
mkdir -p "$OUT"
HERE=$PWD

# 1. Every plant of every plant file applies (exit 1 and one line per stale plant otherwise).
"$PY" scripts/plant_bug.py --check scripts/plants_*.py | tee "$OUT/check.txt"

# 2. The plants that session 13 found stale, as rewritten, against their target tests.
PYTHONPATH=$PWD nice -n 10 "$PY" scripts/plant_bug.py --batch scripts/plants_wave.py --only "memo key" \
  | tee "$OUT/plants-wave.md"
PYTHONPATH=$PWD nice -n 10 "$PY" scripts/plant_bug.py --batch scripts/plants_wave7.py --only "key ignores" \
  | tee "$OUT/plants-wave7.md"
PYTHONPATH=$PWD nice -n 10 "$PY" scripts/plant_bug.py --batch scripts/plants_wave.py --only "K_crop" \
  | tee "$OUT/plants-kcrop.md"

# 3. The before tree, and the thread state at each test's and fixture's setup in the first
#    three files of the suite's order (a pytest plugin written here: torch's count, OMP_NUM_THREADS).
rm -rf "$OUT/before" && mkdir -p "$OUT/before" && git archive "$BEFORE" | tar -x -C "$OUT/before"
ln -sfn "$(cd .. && pwd)/shared" "$OUT/shared"
cat > "$OUT/threadprobe_plugin.py" <<'EOF'
import os, sys
import pytest
LOG = os.environ["THREADPROBE"]
def _line(what):
    t = sys.modules.get("torch")
    with open(LOG, "a") as f:
        f.write(f"{what}\t{t.get_num_threads() if t else '-'}\t{os.environ.get('OMP_NUM_THREADS')}\n")
@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    _line(item.nodeid)
@pytest.hookimpl(tryfirst=True)
def pytest_fixture_setup(fixturedef, request):
    _line(f"  fixture {fixturedef.argname} ({fixturedef.scope})")
EOF
FIRST="tests/cli/test_allocator.py tests/cli/test_cache_roots.py tests/cli/test_device.py"
for tree in before after; do
  dir=$HERE; [ "$tree" = before ] && dir=$HERE/$OUT/before
  rm -f "$HERE/$OUT/probe-$tree.log"
  (cd "$dir" && THREADPROBE=$HERE/$OUT/probe-$tree.log PYTHONPATH=$dir:$HERE/$OUT nice -n 10 "$PY" -m pytest -q \
     -p no:cacheprovider -p threadprobe_plugin $FIRST > "$HERE/$OUT/probe-$tree.out" 2>&1 || true)
  echo "$tree: tests by (torch threads, OMP_NUM_THREADS) at setup, in order:"
  grep -v '^  fixture' "$OUT/probe-$tree.log" | awk -F'\t' '{print $2, $3}' | uniq -c
done

# 4. Files whose module or session fixtures train, invert or solve, before and after, twice
#    each in turn (the first run of a fresh tree also writes its __pycache__).
FILES="tests/methods/test_inversion_memo.py tests/eval/test_inversion_cache.py tests/eval/test_basin.py
       tests/solve/test_inversion.py tests/methods/test_inerf_method.py"
for run in 1 2; do
  for tree in before after; do
    dir=$HERE; [ "$tree" = before ] && dir=$HERE/$OUT/before
    (cd "$dir" && nice -n 10 /usr/bin/time -v -o "$HERE/$OUT/A-$tree-$run.time" env PYTHONPATH=$dir "$PY" -m pytest \
       -q -p no:cacheprovider --durations=0 $FILES > "$HERE/$OUT/A-$tree-$run.log" 2>&1 || true)
    echo "A $tree run $run: CPU $(cpu "$OUT/A-$tree-$run") s, $(grep Elapsed "$OUT/A-$tree-$run.time" | awk '{print $NF}') wall," \
         "$(tail -1 "$OUT/A-$tree-$run.log")"
  done
done

# 5. The levers measured alone: a Chromium start as the browser tests make it; the Ray file's phases.
"$PY" - <<'EOF'
import resource, time
from nerfels_viz.viser_app.browser import Browser, find_chromium
if find_chromium() is None:
    print("chromium / chromedriver absent: the browser start not measured")
else:
    for _ in range(3):
        c0 = sum(resource.getrusage(resource.RUSAGE_CHILDREN)[:2])
        t0 = time.perf_counter()
        b = Browser(1280, 800)
        b.open("about:blank")
        t1 = time.perf_counter()
        b.close()
        c1 = sum(resource.getrusage(resource.RUSAGE_CHILDREN)[:2])
        print(f"Chromium start + a blank page {t1 - t0:.2f} s wall, with its close {time.perf_counter() - t0:.2f} s, "
              f"children's CPU {c1 - c0:.2f} s")
EOF
(nice -n 10 /usr/bin/time -v -o "$OUT/ray.time" env PYTHONPATH=$PWD "$PY" -m pytest -q -p no:cacheprovider --durations=0 \
   tests/eval/test_ray_backend.py > "$OUT/ray.log" 2>&1 || true)
echo "tests/eval/test_ray_backend.py: CPU (the pytest process and the children it waited for) $(cpu "$OUT/ray") s," \
     "$(grep Elapsed "$OUT/ray.time" | awk '{print $NF}') wall"
grep -E '^[0-9.]+s (setup|call)' "$OUT/ray.log" | head -6
