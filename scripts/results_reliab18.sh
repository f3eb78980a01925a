#!/usr/bin/env bash
# docs/testing.md "Session 18": the plants of scripts/plants_s18.py (session 17's code) against main's
# tests before this session (BEFORE_COMMIT unpacked with `git archive`, the plant file copied in) and
# against this checkout's; the slowest tests of session 17's test files; the test files this session
# touched, once.
#
#   bash scripts/results_reliab18.sh [BEFORE_COMMIT] [OUT] [PARTS]
#
# BEFORE_COMMIT (default 6f9e930, main before session 18's helpers); PARTS (default "before after
# durations touched") picks steps.  Every run niced, `/usr/bin/time -v` in OUT/*.time (CPU seconds:
# user + system).  Run it from the repository root.
set -euo pipefail
source "$(dirname "$0")/runs.sh"
BEFORE=${1:-6f9e930}
OUT=${2:-runs/reliab18}
PARTS=${3:-before after durations touched}
mkdir -p "$OUT"
has() { [[ " $PARTS " == *" $1 "* ]]; }

# Session 17's test files (git diff --stat 6f18d38 6f9e930 -- tests), the ones that cover its code.
S17_TESTS="tests/eval/test_cornered_hat.py tests/test_cornered_hat_script.py tests/solve/test_regrid.py
           tests/methods/test_regrid_method.py tests/viz/test_rerun_regrid.py tests/test_regrid17_table.py
           tests/eval/test_truth.py tests/cli/test_truth.py tests/viz/test_viser_truth.py tests/methods/test_memo.py
           tests/test_join_runs.py tests/test_translation_scale.py tests/test_api.py
           tests/methods/test_option_coercion.py tests/cli/test_safe_loading.py tests/solve/test_events.py
           tests/cli/test_solve.py tests/viz/test_viewer_exit.py"

# 1. The plants against main's tests before this session (a tree of its own: the batch edits files).
if has before; then
  tree=$OUT/before/tree
  rm -rf "$tree" && mkdir -p "$tree" && git archive "$BEFORE" | tar -x -C "$tree"
  cp scripts/plants_s18.py "$tree/scripts/"
  (cd "$tree" && plants_run .. scripts/plants_s18.py)
fi

# 2. Every plant file applies, and this session's plants against this checkout's tests.
if has after; then
  mkdir -p "$OUT/after"
  plants_run "$OUT/after" scripts/plants_s18.py
fi

# 3. The slowest tests of session 17's test files (one process, the durations pytest reports).
if has durations; then
  timed "$OUT" durations "$PY" -m pytest -q -p no:cacheprovider --durations=30 $S17_TESTS 2>&1 \
    | tee "$OUT/durations.txt" | tail -45
fi

# 4. The test files this session touched, once, with the plant check and the layers.
if has touched; then
  TOUCHED="tests/eval/test_cornered_hat.py tests/test_cornered_hat_script.py tests/methods/test_regrid_method.py
           tests/eval/test_truth.py tests/test_join_runs.py tests/test_translation_scale.py tests/test_plant_bug.py"
  timed "$OUT" touched "$PY" -m pytest -q -p no:cacheprovider $TOUCHED 2>&1 | tail -3 | tee "$OUT/touched.txt"
  echo "touched: $(cpu "$OUT/touched") CPU s" | tee "$OUT/cpu.txt"
fi
