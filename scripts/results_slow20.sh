#!/usr/bin/env bash
# docs/results.md §3.85: where the defaults' ~10% since session 16 went (bench §3.29).  Session 16's final
# commit (6f18d38, a detached worktree OLDTREE) against this checkout, each run with PYTHONPATH=<its tree>
# through scripts/slow20_defaults.py (the bench pair's defaults alone: its setup, pairs, cold call, warm
# solves and re-runs; no paper configuration), one at a time, niced:
#   state   what each process runs with (environment, threads, torch flags, modules, RSS)
#   calls   the warm solves' Python calls (cProfile: deterministic)
#   cg      callgrind's instruction count of the first pair's warm defaults solve (~20 CPU min a tree under
#           valgrind; the machine's PMU is absent, so perf stat's instructions:u are not supported here)
#   ab      N alternations old / new of the driver (CPU s per warm solve), then of `nerfels bench pair`
#   invert  cProfile of the invert stage alone (new tree)
#
#   bash scripts/results_slow20.sh                 # every part, then the report
#   PARTS="ab" N=3 bash scripts/results_slow20.sh
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/sl20}
OLD=${OLD:-6f18d38}
OLDTREE=${OLDTREE:-/work/wt-slow20-old}
PARTS=${PARTS:-state calls cg ab invert}
N=${N:-3}
NEW=$PWD
DRV="$NEW/scripts/slow20_defaults.py"
mkdir -p "$OUT/ab" "$OUT/bench"
[ -d "$OLDTREE" ] || git worktree add --detach "$OLDTREE" "$OLD"
[ "$(git -C "$OLDTREE" rev-parse HEAD)" = "$(git rev-parse "$OLD")" ] || { echo "$OLDTREE is not at $OLD"; exit 1; }

drv() {  # drv TREE OUTFILE ARGS...: the driver with TREE's nerfels, run from TREE (its assets, ../shared)
  local tree=$1 out=$2; shift 2
  (cd "$tree" && PYTHONPATH=$tree nice -n 10 "$PY" "$DRV" --out "$out" "$@")
}
tree_of() { [ "$1" = old ] && echo "$OLDTREE" || echo "$NEW"; }

for part in $PARTS; do
  case $part in
    state) for t in old new; do [ -f "$OUT/state-$t.json" ] || drv "$(tree_of $t)" "$NEW/$OUT/state-$t.json" --pairs 1 --no-rerun; done ;;
    calls) for t in old new; do [ -f "$OUT/calls-$t.calls.json" ] || drv "$(tree_of $t)" "$NEW/$OUT/calls-$t.json" --cprofile > "$OUT/calls-$t.log"; done ;;
    cg)
      [ -f "$OUT/cgmark.so" ] || printf '%s\n' '#include <valgrind/callgrind.h>' \
        'void cg_start(void) { CALLGRIND_START_INSTRUMENTATION; }' 'void cg_stop(void) { CALLGRIND_STOP_INSTRUMENTATION; }' \
        'void cg_dump(const char *l) { CALLGRIND_DUMP_STATS_AT(l); }' | gcc -O1 -shared -fPIC -x c -o "$OUT/cgmark.so" -
      for t in old new; do
        d=$NEW/$OUT/cg-$t; ls "$d"/cg.*.out.1 > /dev/null 2>&1 && continue
        mkdir -p "$d"; tree=$(tree_of $t)
        (cd "$tree" && PYTHONPATH=$tree nice -n 10 /usr/bin/time -v -o "$d/time.txt" valgrind --tool=callgrind \
          --instr-atstart=no --callgrind-out-file="$d/cg.%p.out" "$PY" "$DRV" --pairs 1 --no-rerun \
          --callgrind "$NEW/$OUT/cgmark.so" --out "$d/r.json" > "$d/log.txt" 2>&1)
      done ;;
    ab)
      for i in $(seq 1 "$N"); do
        for t in old new; do
          f=$NEW/$OUT/ab/$t-$i.json; [ -f "$f" ] || drv "$(tree_of $t)" "$f"
        done
      done
      for i in $(seq 1 "${NB:-$N}"); do
        for t in old new; do
          f=$NEW/$OUT/bench/$t-$i.json; [ -f "$f" ] && continue
          (cd "$(tree_of $t)" && PYTHONPATH=$(tree_of $t) nice -n 10 "$PY" -m nerfels.cli bench pair \
            --dataset ../shared/data/hololens-000 --model assets/models/hololens-000/model.pt --pairs 3 --quiet --out "$f")
        done
      done ;;
    invert) [ -f "$OUT/invert-new.calls.json" ] || drv "$NEW" "$NEW/$OUT/invert-new.json" --cprofile --stage invert --no-rerun > "$OUT/invert-new.log" ;;
  esac
done
"$PY" scripts/slow20_report.py "$OUT" | tee "$OUT/report.md"
