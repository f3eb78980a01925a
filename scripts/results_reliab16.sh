#!/usr/bin/env bash
# docs/testing.md "Session 16": the plants of scripts/plants_s16.py against their target tests,
# the leftovers' new tests against main before this session (they must fail there), and the
# test files made machine-speed independent run three times in a row and once beside a busy
# loop (the machine loaded).
#
#   bash scripts/results_reliab16.sh [BEFORE_COMMIT] [OUT]
#
# BEFORE_COMMIT (default 679b64c, main before session 16's helpers) is unpacked with
# `git archive` into OUT/before, this checkout's test files of the leftovers copied over it.
# Every run niced, `/usr/bin/time -v` in OUT/*.time (CPU seconds: user + system).  Run it from
# the repository root.
set -euo pipefail
source "$(dirname "$0")/runs.sh"
BEFORE=${1:-679b64c}
OUT=${2:-runs/reliab16}
mkdir -p "$OUT"
T() { timed "$OUT" "$@"; }

# 1. Every plant of every plant file applies; the session's plants, each against its tests.
plants_run "$OUT" scripts/plants_s16.py

# 2. The leftovers' tests against main before this session: each must FAIL there.
NEW="tests/solve/test_coarse_to_fine.py tests/data/test_synth.py tests/cli/test_start_file.py
     tests/methods/test_size_bounds.py"
K="at_most_eight_levels or integer_fields_take_numpy or lacking_the_pair_names_the_file or json_booleans
   or what_more_would_cost"
fail_before "$BEFORE" "$OUT" "$(echo $K)" $NEW
T after "$PY" -m pytest -q -p no:cacheprovider $NEW -k "$(echo $K)" 2>&1 | tail -3 | tee "$OUT/after.txt"

# 3. The test files made machine-speed independent: three times in a row, then once with a
#    niced busy loop beside them; the files whose waits only grew, once.
CHANGED="tests/viz/test_viewer_misuse.py tests/viz/test_viewer_websocket_bounds.py tests/viz/test_viewer_load.py
         tests/viz/test_viser_app.py tests/viz/test_viser_compare.py
         tests/eval/test_basin_workers.py::test_a_signal_stops_the_workers_keeps_the_finished_runs_and_leaves_no_worker
         tests/cli/test_signals.py::test_eval_workers_signalled_as_a_group_stop_quietly_and_keep_pairs
         tests/eval/test_ray_backend.py::test_sigterm_mid_run_keeps_finished_pairs_and_the_run_resumes"
ONCE="tests/viz/test_viser_options.py tests/viz/test_viser_inversion_memo.py tests/viz/test_viser_verdict.py
      tests/viz/test_information.py tests/solve/test_inversion.py"
for k in 1 2 3; do
  T "run$k" "$PY" -m pytest -q -p no:cacheprovider $CHANGED 2>&1 | tail -3 | tee "$OUT/run$k.txt" || true
done
nice -n 5 "$PY" -c "while True: pass" &
BUSY=$!
trap 'kill $BUSY 2>/dev/null || true' EXIT
T loaded "$PY" -m pytest -q -p no:cacheprovider $CHANGED 2>&1 | tail -3 | tee "$OUT/loaded.txt" || true
kill $BUSY
T once "$PY" -m pytest -q -p no:cacheprovider $ONCE 2>&1 | tail -3 | tee "$OUT/once.txt" || true
for f in run1 run2 run3 loaded once; do echo "$f: $(cpu "$OUT/$f") CPU s"; done | tee "$OUT/cpu.txt"
