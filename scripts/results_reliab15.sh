#!/usr/bin/env bash
# docs/testing.md "Session 15": the plants of scripts/plants_s15.py against their target tests,
# each of the tests this session wrote for a probe run against main before it (they must fail
# there), and the probes' commands on a small room.
#
#   bash scripts/results_reliab15.sh [BEFORE_COMMIT] [OUT]
#
# BEFORE_COMMIT (default decf4db, main before session 15) is unpacked with `git archive` into
# OUT/before, this checkout's test files copied over it.  Every run niced, `/usr/bin/time -v` in
# OUT/*.time (CPU seconds: user + system).  Run it from the repository root.
set -euo pipefail
source "$(dirname "$0")/runs.sh"
BEFORE=${1:-decf4db}
OUT=${2:-runs/reliab15}
mkdir -p "$OUT"
T() { timed "$OUT" "$@"; }

# 1. Every plant of every plant file applies; the session's plants, each against its tests.
plants_run "$OUT" scripts/plants_s15.py

# 2. The probes' tests against main before this session: each must FAIL there.
NEW="tests/cli/test_start_file.py tests/methods/test_secant_schedule.py tests/methods/test_size_bounds.py
     tests/data/test_synth.py tests/eval/test_report.py tests/render/test_bake_density.py
     tests/solve/test_information_secant.py tests/solve/test_smoothed_acceptance.py"
K="none_of_the_pairs or past_a_million or overflowing_rotation or names_a_file_start or two_scenes
   or at_most_eight or (huge_size_is_refused and n_select) or not_booleans or sharing_no_pair
   or renderer_does_not_use"
fail_before "$BEFORE" "$OUT" "$(echo $K)" $NEW
T after "$PY" -m pytest -q -p no:cacheprovider $NEW 2>&1 | tail -3 | tee "$OUT/after.txt"

# 3. The probes by hand (section "Session 15", table of probes): a 12-frame 160x120 room.
N() { nice -n 10 env PYTHONPATH=$PWD "$PY" -m nerfels.cli "$@"; }
P=$OUT/probe
mkdir -p "$P"
N synth "$P/S" --seed 0 --frames 12 --width 160 --height 120 --quiet
printf '1 0 0 1e300\n0 1 0 0\n0 0 1 0\n0 0 0 1\n' > "$P/bigt.txt"
printf '{"pairs": [{"ref": "frame-000000", "query": "frame-000009", "status": "ok", "T_query_ref": %s}]}\n' \
  '[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]' > "$P/other.json"
N pairs "$P/S" --stride 3 --max-pairs 3 --seed 0 --out "$P/pairs3.csv"
SOLVE=(solve "$P/S" --ref frame-000000 --query frame-000003 --method planar --features gt)
{
  N "${SOLVE[@]}" --start "$P/bigt.txt" 2>&1 | tail -1 || true
  N eval "$P/S" --pairs "$P/pairs3.csv" --method planar --features gt --workers 1 --threads 1 --no-progress \
    --start "$P/other.json" --out "$P/ev-other" 2>&1 | tail -1 || true
  N "${SOLVE[@]}" --option "lm_fd_schedule=$(printf '0.01,%.0s' $(seq 9))0.01" 2>&1 | tail -1 || true
  N "${SOLVE[@]}" --option n_select=100000 --option strategy=coverage 2>&1 | tail -1 || true
  N solve /work/runs9/demo-room --ref frame-000000 --query frame-000004 --features gt --method nerfels \
    --model assets/demo/model.pt --option renderer=mlp --option bake_density=raw 2>&1 | tail -1 || true
} | tee "$OUT/probes.txt"
