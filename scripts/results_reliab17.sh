#!/usr/bin/env bash
# docs/testing.md "Session 17": the plants of scripts/plants_s17.py against their target tests and
# the earlier misses planted again against this session's tests; the viewer's exit test against
# main before this session (it must fail there); one viewer test run alone N times on either
# tree (exit status 134 "terminate called without an active exception" before, 0 now); the test
# files this session touched, once.
#
#   bash scripts/results_reliab17.sh [BEFORE_COMMIT] [OUT] [N]
#
# BEFORE_COMMIT (default 6f18d38, main before session 17's helpers) is unpacked with `git archive`
# into OUT/before.  Every run niced, `/usr/bin/time -v` in OUT/*.time (CPU seconds: user + system).
# Run it from the repository root.
set -euo pipefail
source "$(dirname "$0")/runs.sh"
BEFORE=${1:-6f18d38}
OUT=${2:-runs/reliab17}
N=${3:-8}
mkdir -p "$OUT"

# 1. Every plant applies; the session's plants; the earlier misses closed this session, again.
plants_run "$OUT" scripts/plants_s17.py
for only in "every client's callbacks" "default handlers"; do
  "$PY" scripts/plant_bug.py --batch scripts/plants_s16.py --only "$only"
done | tee "$OUT/plants-s16-misses.md"
"$PY" scripts/plant_bug.py --batch scripts/plants_unrun.py --only "stale result" | tee "$OUT/plants-unrun-miss.md"

# 2. The exit fix's test against main before this session: it must FAIL there.
fail_before "$BEFORE" "$OUT" "measurement_in_progress" tests/viz/test_viewer_exit.py

# 3. The test the abort was first seen on, alone, N times on each tree (exit status each time).
ALONE=tests/viz/test_viewer_misuse.py::test_two_clients_pressing_run_together_start_one_solve
for tree in before after; do
  dir=$PWD; [ "$tree" = before ] && dir=$OUT/before
  for i in $(seq "$N"); do
    (cd "$dir" && nice -n 10 env OMP_NUM_THREADS=1 PYTHONPATH=$PWD "$PY" -m pytest -q -p no:cacheprovider "$ALONE" \
       > /dev/null 2>&1; echo "$tree $i rc=$?")
  done
done | tee "$OUT/alone.txt"

# 4. The test files this session touched, and the viewer files whose apps close (Controller.stop), once.
TOUCHED="tests/solve/test_pose_cost.py tests/eval/test_pose_costs.py tests/test_cost_at_poses.py
         tests/solve/test_nerfel_patches_hybrid.py tests/methods/test_nerfels_method.py tests/methods/test_stages.py
         tests/eval/test_harness.py tests/viz/test_helpers.py tests/viz/test_viewer_exit.py tests/viz/test_viewer_load.py
         tests/viz/test_information.py tests/test_plant_bug.py tests/test_layers.py
         tests/viz/test_viewer_misuse.py tests/viz/test_viser_app.py tests/viz/test_viser_compare.py
         tests/viz/test_viewer_websocket_bounds.py"
timed "$OUT" touched "$PY" -m pytest -q -p no:cacheprovider $TOUCHED 2>&1 | tail -3 | tee "$OUT/touched.txt"
echo "touched: $(cpu "$OUT/touched") CPU s" | tee "$OUT/cpu.txt"
