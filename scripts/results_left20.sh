#!/usr/bin/env bash
# docs/testing.md "Session 20: plants, RNGs, writers": the plants of scripts/plants_s20.py (session 19's
# code) against main's tests before this session (BEFORE_COMMIT unpacked with `git archive`, the plant
# file copied in) and against this checkout's (each in a tree of its own: the batch edits files); the
# process-state check's cost with the global generators read; the headless-viewer screenshot test with
# another run's viewer of its size running beside it (the old test and this one); the touched tests, once.
#
#   bash scripts/results_left20.sh [BEFORE_COMMIT] [OUT] [PARTS]
#
# BEFORE_COMMIT (default f89faaa, main before session 20's helpers); PARTS (default "before after cost
# shot touched") picks steps.  Every run niced, `/usr/bin/time -v` in OUT/*.time (CPU seconds: user +
# system).  Run it from the repository root.
set -euo pipefail
source "$(dirname "$0")/runs.sh"
BEFORE=${1:-f89faaa}
OUT=${2:-runs/left20}
PARTS=${3:-before after cost shot touched}
mkdir -p "$OUT"
has() { [[ " $PARTS " == *" $1 "* ]]; }

# a tree of REV (or of this checkout's HEAD) with this checkout's plant file, ../shared beside it
tree_of() {
  local rev=$1 dir=$2
  if [[ ! -f $dir/tree/scripts/plants_s20.py ]]; then
    rm -rf "$dir/tree" && mkdir -p "$dir/tree" && git archive "$rev" | tar -x -C "$dir/tree"
    cp scripts/plants_s20.py "$dir/tree/scripts/"
    ln -sfn "$(cd .. && pwd)/shared" "$dir/shared"
  fi
}

# 1. The plants against main's tests before this session (the train-many plant: NOT PLANTED there, its
#    test file is this session's).
if has before; then
  mkdir -p "$OUT/before" && tree_of "$BEFORE" "$OUT/before"
  (cd "$OUT/before/tree" && plants_run .. scripts/plants_s20.py) || true
fi

# 2. Every plant file applies, and this session's plants against this checkout's tests (HEAD's tree).
if has after; then
  mkdir -p "$OUT/after" && tree_of HEAD "$OUT/after"
  (cd "$OUT/after/tree" && plants_run .. scripts/plants_s20.py)
fi

# 3. The check's cost, main's helpers and this checkout's side by side (twice each; CPU seconds in the
#    check's helpers, timed in the run itself).
if has cost; then
  mkdir -p "$OUT/before" && tree_of "$BEFORE" "$OUT/before"
  T="tests/test_errors.py tests/test_config.py tests/test_jsonio.py"
  for i in 1 2; do
    (cd "$OUT/before/tree" && COLUMNS=200 PYTHONPATH=$PWD nice -n 10 "$PY" scripts/state_check_cost.py $T 2>&1 | tail -1 \
      | sed 's/^/main: /')
    COLUMNS=200 PYTHONPATH=$PWD nice -n 10 "$PY" scripts/state_check_cost.py $T 2>&1 | tail -1 | sed 's/^/here: /'
  done | tee "$OUT/cost.txt"
fi

# 4. The screenshot test with another run's 480x320 headless viewer running: main's test fails on it
#    (any viewer of that size counted as its own), this one passes.
if has shot; then
  mkdir -p "$OUT/shot"
  PYTHONPATH=$PWD nice -n 10 "$PY" - > "$OUT/shot/foreign.log" 2>&1 <<'PYEOF' &
import time
from nerfels_viz.rerun_screenshot import _HeadlessViewer, find_rerun
v = _HeadlessViewer(find_rerun(None), 480, 320)
print("foreign viewer up", v.proc.pid, flush=True)
try:
    time.sleep(150)
finally:
    v.close()
PYEOF
  foreign=$!
  sleep 5
  git show "$BEFORE":tests/viz/test_rerun_screenshot.py > tests/viz/test_shot_before_tmp.py
  PYTHONPATH=$PWD nice -n 10 "$PY" -m pytest -q -p no:cacheprovider tests/viz/test_shot_before_tmp.py -k headless \
    2>&1 | tail -3 | tee "$OUT/shot/before.txt" || true
  rm -f tests/viz/test_shot_before_tmp.py
  PYTHONPATH=$PWD nice -n 10 "$PY" -m pytest -q -p no:cacheprovider tests/viz/test_rerun_screenshot.py -k headless \
    2>&1 | tail -1 | tee "$OUT/shot/after.txt"
  kill "$foreign" 2>/dev/null || true
  wait "$foreign" 2>/dev/null || true
fi

# 5. The test files this session touched, once.
if has touched; then
  TOUCHED="tests/eval/test_global_rngs.py tests/test_process_state.py tests/test_numerics.py tests/data/test_synth.py
           tests/data/test_degrade.py tests/test_library_outputs.py tests/cli/test_train_many_signals.py
           tests/viz/test_rerun_sink_window.py tests/viz/test_rerun_screenshot.py tests/test_mean_ends_script.py
           tests/cli/test_signals.py tests/cli/test_interrupts.py tests/viz/test_demo.py
           tests/solve/test_inversion_spread.py tests/train/test_report_counts.py tests/train/test_cli_refusals.py
           tests/test_plant_bug.py"
  timed "$OUT" touched "$PY" -m pytest -q -p no:cacheprovider $TOUCHED 2>&1 | tail -3 | tee "$OUT/touched.txt"
  echo "touched: $(cpu "$OUT/touched") CPU s" | tee "$OUT/cpu.txt"
fi
