#!/usr/bin/env bash
# Reruns docs/testing.md "Session 19: signals, paths, reports" (helper user19).
#
#   bash scripts/results_user19.sh                 # PARTS="before after"
#
#   before  each item's new and changed tests copied over `git archive` of main f4d4c43 and run there
#           (fail_before, OUT/<item>/before.txt): every one must fail there (interrupts: ~6 min, three
#           real demos; demo: one real demo, ~1 min)
#   after   the same tests here (OUT/after.txt): every one must pass
set -u
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/user19}
PARTS=${PARTS:-before after}
REV=f4d4c43
mkdir -p "$OUT"
has() { [[ " $PARTS " == *" $1 "* ]]; }

# item: "K FILES" (K selects the new or changed tests of FILES)
declare -A ITEMS=(
  [signals]="test_ tests/cli/test_interrupts.py"
  [signals-changed]="eval_signalled or train_signalled or main_reports or workers_signalled tests/cli/test_signals.py"
  [paths]="moved or relative_to_the_file tests/viz/test_demo.py"
  [writers]="test_ tests/test_library_outputs.py"
  [reports]="test_ tests/train/test_report_counts.py"
  [reports-changed]="report_budget tests/cli/test_training.py"
  [config]="test_ tests/eval/test_config_keys.py"
)

if has before; then
  for item in signals signals-changed paths writers reports reports-changed config; do
    spec=${ITEMS[$item]}
    k=${spec% tests/*}; f=${spec#"$k" }
    # shellcheck disable=SC2086
    fail_before "$REV" "$OUT/$item" "$k" $f
  done
fi

if has after; then
  (nice -n 10 env OMP_NUM_THREADS=1 PYTHONPATH=$PWD "$PY" -m pytest -q -p no:cacheprovider \
     tests/cli/test_interrupts.py tests/cli/test_signals.py tests/viz/test_demo.py tests/test_library_outputs.py \
     tests/train/test_report_counts.py tests/cli/test_training.py tests/eval/test_config_keys.py 2>&1 | tail -15) \
    | tee "$OUT/after.txt"
fi
