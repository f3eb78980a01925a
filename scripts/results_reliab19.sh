#!/usr/bin/env bash
# docs/testing.md "Session 19": the plants of scripts/plants_s19.py (session 18's code) against main's
# tests before this session (BEFORE_COMMIT unpacked with `git archive`, the plant file copied in) and
# against this checkout's (session 18's leak, the old pin_cpu_numerics, is one of them: caught only by
# tests/conftest.py's `_process_state_kept`); the check's cost on tests/cli; the test files this session
# touched, once.
#
#   bash scripts/results_reliab19.sh [BEFORE_COMMIT] [OUT] [PARTS]
#
# BEFORE_COMMIT (default f4d4c43, main before session 19's helpers); PARTS (default "before after cost
# touched") picks steps.  Every run niced, `/usr/bin/time -v` in OUT/*.time (CPU seconds: user +
# system).  Run it from the repository root.
set -euo pipefail
source "$(dirname "$0")/runs.sh"
BEFORE=${1:-f4d4c43}
OUT=${2:-runs/reliab19}
PARTS=${3:-before after cost touched}
mkdir -p "$OUT"
has() { [[ " $PARTS " == *" $1 "* ]]; }
tree=$OUT/before/tree

unpack_before() {
  if [[ ! -f $tree/scripts/plants_s19.py ]]; then
    rm -rf "$tree" && mkdir -p "$tree" && git archive "$BEFORE" | tar -x -C "$tree"
    cp scripts/plants_s19.py "$tree/scripts/"
    ln -sfn "$(cd .. && pwd)/shared" "$OUT/before/shared"  # ../shared/data from the tree, as here
  fi
}

# 1. The plants against main's tests before this session (a tree of its own: the batch edits files).
if has before; then
  unpack_before
  (cd "$tree" && plants_run .. scripts/plants_s19.py)
fi

# 2. Every plant file applies, and this session's plants against this checkout's tests.
if has after; then
  mkdir -p "$OUT/after"
  plants_run "$OUT/after" scripts/plants_s19.py
fi

# 3. The check's cost on tests/cli (CPU seconds inside its helpers, timed in the run itself), and
#    its own tests.
if has cost; then
  COLUMNS=200 timed "$OUT" cost "$PY" scripts/state_check_cost.py tests/cli 2>&1 | tail -4 | tee "$OUT/cost.txt"
  echo "tests/cli with the check: $(cpu "$OUT/cost") CPU s" | tee -a "$OUT/cost.txt"
fi

# 4. The test files this session touched, once, with the plant check.
if has touched; then
  TOUCHED="tests/test_process_state.py tests/test_thread_state.py tests/test_errors.py tests/test_api_threads.py
           tests/eval/test_model_identity.py tests/test_mean_ends_script.py tests/test_numerics.py
           tests/train/test_depth_spread.py tests/train/test_frame_poses.py tests/test_plant_bug.py"
  timed "$OUT" touched "$PY" -m pytest -q -p no:cacheprovider $TOUCHED 2>&1 | tail -3 | tee "$OUT/touched.txt"
  echo "touched: $(cpu "$OUT/touched") CPU s" | tee "$OUT/cpu.txt"
fi
