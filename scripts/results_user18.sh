#!/usr/bin/env bash
# Reruns docs/testing.md "Session 18: outputs kept, near misses" (helper user18).
#
#   bash scripts/results_user18.sh                     # PARTS="before after demo"
#   PARTS=sigint bash scripts/results_user18.sh        # item 5: 50 Ctrl-Cs of solve --record --save-history
#
#   before  the session's new and changed tests copied over `git archive` of main 6f9e930 and run
#           there (fail_before): all but one must fail there, the guard that a far name gets no guess
#           (OUT/{imports,new,changed,readme}/before.txt; readme: ~5 min)
#   after   the same tests here: every one must pass (OUT/after.txt)
#   demo    `make demo`'s command, `nerfels demo`, twice from a fresh folder (--headless), then once
#           serving and stopped by SIGINT after the viewer line: each exits 0 (the served demo
#           returns 0 on Ctrl-C, as on main) and the second replaces the first's files (OUT/demo.txt)
#   sigint  scripts/sigint_abort.py: SIGINT at a uniform LO..HI s (default 2..20) (TREE=main: the
#           tree of 6f9e930, else this one) into `solve S 0 -> 4 --method planar --option iters=10000 --record
#           --save-history`, N=50 tries (OUT/sig-TREE.jsonl); an abort is rc -6 / "terminate called"
set -u
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/user18}
PARTS=${PARTS:-before after demo}
REV=6f9e930
mkdir -p "$OUT"
# two new files import what main lacks (keep_existing, model_sha256): they fail there at collection,
# which would stop the others' run, so they run apart
NEW_IMPORTS="tests/test_errors.py tests/eval/test_model_identity.py"
NEW_RUN="tests/cli/test_outputs_kept.py tests/cli/test_near_misses.py tests/test_api_threads.py"
NEW="$NEW_IMPORTS $NEW_RUN"
# in the changed files, the tests that changed
CHANGED="tests/cli/test_truth.py tests/data/test_pairs.py"
KC="needs_overwrite_or_its_older_name_force or test_cli_writes_pairs_and_prints_a_summary"

has() { [[ " $PARTS " == *" $1 "* ]]; }

if has before; then
  # shellcheck disable=SC2086
  fail_before "$REV" "$OUT/imports" "test_" $NEW_IMPORTS
  # shellcheck disable=SC2086
  fail_before "$REV" "$OUT/new" "test_" $NEW_RUN
  # shellcheck disable=SC2086
  fail_before "$REV" "$OUT/changed" "$KC" $CHANGED
  # the README's Python block with no thread variable against `nerfels solve` (slow: two solves, ~5 min there)
  fail_before "$REV" "$OUT/readme" "prints_what_solve_prints" tests/test_readme.py
fi
if has after; then
  # shellcheck disable=SC2086
  (nice -n 10 env OMP_NUM_THREADS=1 PYTHONPATH=$PWD "$PY" -m pytest -q -p no:cacheprovider $NEW 2>&1 | tail -2
   nice -n 10 env OMP_NUM_THREADS=1 PYTHONPATH=$PWD "$PY" -m pytest -q -p no:cacheprovider $CHANGED -k "$KC" 2>&1 \
     | tail -2
   nice -n 10 env PYTHONPATH=$PWD "$PY" -m pytest -q -p no:cacheprovider tests/test_readme.py 2>&1 | tail -1) \
    | tee "$OUT/after.txt"
fi
if has demo; then
  D="$OUT/demo-cwd"
  rm -rf "$D" && mkdir -p "$D"
  : > "$OUT/demo.txt"
  for i in 1 2; do
    (cd "$D" && nice -n 10 env PYTHONPATH="$OLDPWD" "$PY" -m nerfels.cli demo --headless --quiet > "run$i.log" 2>&1
     echo "headless run $i: rc $? $(md5sum runs/demo/demo.json | cut -c1-12) $(grep -E 'final ' "run$i.log" | tr -s ' ')") \
      | tee -a "$OUT/demo.txt"
  done
  # the served demo, as make demo runs it: SIGINT once the viewer prints its line
  (cd "$D" && "$PY" - "$OLDPWD" <<'PYEOF'
import os, signal, subprocess, sys, time
env = {**os.environ, "PYTHONPATH": sys.argv[1]}
p = subprocess.Popen(["nice", "-n", "10", sys.executable, "-m", "nerfels.cli", "demo", "--quiet", "--port", "0"],
                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                     preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
lines = []
for line in p.stdout:
    lines.append(line.rstrip())
    if line.startswith("viewer: "):
        time.sleep(2)
        p.send_signal(signal.SIGINT)
rc = p.wait()
print(f"served run 3: rc {rc}; " + " | ".join(l for l in lines if l.startswith(("viewer:", "  final", "nerfels demo"))))
PYEOF
  ) | tee -a "$OUT/demo.txt"
fi
if has sigint; then
  TREE=${TREE:-here}
  S="$OUT/S"
  [ -d "$S" ] || nice -n 10 env PYTHONPATH=$PWD "$PY" -m nerfels.cli synth "$S" --frames 12 --width 160 --height 120 \
      --quiet --workers 1
  if [ "$TREE" = main ]; then
    rm -rf "$OUT/main" && mkdir -p "$OUT/main" && git archive "$REV" | tar -x -C "$OUT/main"
    (cd "$OUT" && OVERWRITE=0 PYTHONPATH="$PWD/main" "$PY" "$OLDPWD/scripts/sigint_abort.py" S sig-main "${N:-50}" \
       ${LO:-2} ${HI:-20} > sig-main.jsonl)
  else
    (cd "$OUT" && PYTHONPATH="$OLDPWD" "$PY" "$OLDPWD/scripts/sigint_abort.py" S sig-here "${N:-50}" ${LO:-2} ${HI:-20} \
       > sig-here.jsonl)
  fi
  "$PY" -c '
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
n = {k: sum(bool(r[k]) for r in rows) for k in ("abort", "unchanged", "tmp_left")}
n["exit130"] = sum(r["rc"] == 130 for r in rows)
print("%d tries: %d aborts, %d exit 130, %d left the outputs unchanged, %d left a temporary"
      % (len(rows), n["abort"], n["exit130"], n["unchanged"], n["tmp_left"]))
' "$OUT/sig-$TREE.jsonl" | tee "$OUT/sig-$TREE.txt"
fi
