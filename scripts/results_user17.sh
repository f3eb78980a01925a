#!/usr/bin/env bash
# docs/testing.md "Session 17: a new user's first hour": the session's new tests against main
# before it (each must FAIL there) and on this checkout (each passes), and a few of the probes
# (scripts/probe_cli.py) on a 12-frame room, before and after.
#
#   [PARTS='tests probes'] bash scripts/results_user17.sh [BEFORE_COMMIT] [OUT]
#
# BEFORE_COMMIT (default 6f18d38, main before session 17's helpers) is unpacked with
# `git archive` into OUT/before and this checkout's changed test files copied over it.  Run it
# from the repository root; every run niced.
set -euo pipefail
source "$(dirname "$0")/runs.sh"
BEFORE=${1:-6f18d38}
OUT=${2:-runs/user17}
mkdir -p "$OUT"

PARTS=${PARTS:-tests probes}

# 1. The new tests: failing before, passing now.
NEW="tests/test_api.py tests/methods/test_option_coercion.py tests/eval/test_report.py
     tests/cli/test_safe_loading.py tests/cli/test_solve.py tests/test_wheel.py"
K="wrong_type or bad_initial_pose or shipped_models_name or pipelines_solve or boolean_is_not or
   bool_field_takes_a_number or no_error_names or broken_history or cannot_be_written or warns_of_nothing or
   install_outside_the_checkout"
if [ ! -d "$OUT/before" ] || [[ " $PARTS " == *" tests "* ]]; then
  rm -rf "$OUT/before" && mkdir -p "$OUT/before" && git archive "$BEFORE" | tar -x -C "$OUT/before"
  for f in $NEW; do cp "$f" "$OUT/before/$f"; done
fi
if [[ " $PARTS " == *" tests "* ]]; then
  (cd "$OUT/before" && nice -n 10 env OMP_NUM_THREADS=1 PYTHONPATH=$PWD "$PY" -m pytest -q -p no:cacheprovider \
     $NEW -k "$(echo $K)" 2>&1 | grep -E "^FAILED|passed|failed" | sed 's/ - .*//') | tee "$OUT/before.txt" || true
  nice -n 10 env OMP_NUM_THREADS=1 PYTHONPATH=$PWD "$PY" -m pytest -q -p no:cacheprovider $NEW -k "$(echo $K)" 2>&1 \
     | tail -2 | tee "$OUT/after.txt"
fi
[[ " $PARTS " == *" probes "* ]] || exit 0

# 2. Probes on a 12-frame 160x120 room, before (OUT/before) and now.
S="$OUT/S"
[ -d "$S" ] || nice -n 10 env PYTHONPATH=$PWD "$PY" -m nerfels.cli synth "$S" --frames 12 --width 160 --height 120 \
    --quiet --workers 1 >/dev/null
: > "$OUT/empty.npz"
python3 - "$OUT" <<'PY'
import json, sys
out = sys.argv[1]
rec = {"ref": "frame-000000", "query": "frame-000003", "status": "ok", "t_err_m": float("nan"), "r_err_deg": 0.1}
doc = {"dataset": "S", "method": "pnp", "features": "gt", "config": {}, "pairs": [rec]}
open(f"{out}/nan-results.json", "w").write(json.dumps(doc))
PY
: > "$OUT/probes.txt"
for tree in "$PWD/$OUT/before" "$PWD"; do
  echo "== $tree" | tee -a "$OUT/probes.txt"
  P() { "$PY" scripts/probe_cli.py --pythonpath "$tree" "$@" | tee -a "$OUT/probes.txt"; }
  P history-empty -- record --history "$OUT/empty.npz" --out "$OUT/r.rrd"
  P results-nan -- compare "$OUT/nan-results.json" --out "$OUT/cmp"
  P model-folder -- solve "$S" --ref 0 --query 3 --model "$S" --features gt
  P model-name -- solve "$S" --ref 0 --query 3 --model demo --features gt --option iters=2 --option inversion_iters=2
  P history-folder -- solve "$S" --ref 0 --query 3 --method planar --features gt --option iters=2 --save-history "$S"
done
