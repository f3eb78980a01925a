#!/bin/bash
# docs/results.md §3.47: a secant LM (lm_fd_schedule / lm_fd_step) on HoloLens, goals 1 and 2 of issue 20.
# Runs from the worktree root; every run under runs/sh/, one at a time, nice -n 10, one worker, one thread.
#   bash scripts/results_secantholo.sh                  # holo-22: goal 1 (photometric only, from the truth and from PnP), goal 2 (defaults)
#   PARTS="h150 k20" bash scripts/results_secantholo.sh # holo-150's 102 PnP solves (goal 1, goal 2), kitchen-20's defaults (goal 3)
#   PARTS=repro bash scripts/results_secantholo.sh      # main's plain path from the truth beside the saved run
#   PARTS=report bash scripts/results_secantholo.sh     # the tables of §3.47 (compare, start_pull, refine_stops)
# SCHED (default s4c) picks the schedule of the defaults and of parts h150 / k20:
#   s41 = lm_fd_schedule=0.004,0.001 (then the exact derivative); s4c = lm_fd_schedule=0.004, then a secant solve over 0.001
set -u
cd "$(dirname "$0")/.."
export PYTHONPATH=$PWD OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
N="nice -n 10 ${PYTHON:-/work/main/.venv/bin/python} -m nerfels.cli"
P=/work/runs9/pairs; O=runs/sh; S11=/work/runs11-saved/paired/s11; B=/work/runs9/base
REF=/work/runs10-saved/pgt/pgt/H-ref-poses.json
mkdir -p $O
[ -d $O/inv ] || cp -r /work/cache/inv-hololens $O/inv    # the CLI adds its misses to the cache: a copy
MODEL="--model assets/models/hololens-000/model.pt --inversion-cache $O/inv"
COMMON="--features sift --workers 1 --threads 1 --no-progress --method nerfels"
H="../shared/data/hololens-000 --pairs $P/holo-22.csv --match-cache /work/cache/hololens-000-sift $COMMON $MODEL"
# holo-150: only the 102 pairs PnP solved there (the medians are over those; the other 48 cost time and say nothing)
H150="../shared/data/hololens-000 --pairs $O/holo-150-pnp102.csv --match-cache /work/cache/hololens-000-sift $COMMON $MODEL"
K="../shared/data/7scenes-redkitchen --pairs $P/kitchen-20.csv --match-cache /work/cache/7scenes-redkitchen-sift $COMMON --model assets/models/7scenes-redkitchen/model.pt --inversion-cache $O/inv-kitchen"
PHOTO="--option preset=noise --option reprojection=false"
s41="--option lm_fd_schedule=0.004,0.001"
s4c="--option lm_fd_schedule=0.004 --option lm_jacobian=central-differences --option lm_fd_step=0.001"
s842="--option lm_fd_schedule=0.008,0.004 --option lm_jacobian=central-differences --option lm_fd_step=0.002"
SCHED=${SCHED:-s4c}; eval "S=\$$SCHED"
ev() { local out=$1; shift; if grep -q '"complete": true' "$out/results.json" 2>/dev/null; then echo "have $out"; return; fi
  echo "== $(date +%T) $out"; /usr/bin/time -v -o "$out.time" $N eval "$@" --out "$out" > "$out.log" 2>&1
  grep -E "User time|System time|Elapsed" "$out.time" | tr '\n' ' '; echo; }
cmp() { $N compare --overwrite "$@" > /dev/null && sed -n '/^## Paired/,$p' "${@: -1}/table.md" | grep -E '^\| |Holm'; }
for part in ${PARTS:-h22}; do case $part in
h22)
  ev $O/H-s41-gt  $H $PHOTO $s41 --start gt
  ev $O/H-s41-pnp $H $PHOTO $s41
  ev $O/H-s4c-gt  $H $PHOTO $s4c --start gt
  ev $O/H-s4c-pnp $H $PHOTO $s4c
  ev $O/H-plain-pnp $H $PHOTO                  # the plain LM from PnP, photometric only (no saved holo-22 run)
  ev $O/H-def-$SCHED $H $S                     # goal 2: the defaults (joint) from PnP with the schedule
  ;;
coarse)  # a coarser schedule on holo-22: 8 mm, 4 mm, then a secant solve over 2 mm
  ev $O/H-s842-gt  $H $PHOTO $s842 --start gt
  ev $O/H-s842-pnp $H $PHOTO $s842
  ;;
repro)
  ev $O/H-plain-gt $H $PHOTO --start gt        # main's plain path against the saved H-nerfels-gt-here
  ;;
h150)
  [ -f $O/holo-150-pnp102.csv ] || python3 -c "
import json; ok = {(p['ref'], p['query']) for p in json.load(open('$S11/H150-pnp/results.json'))['pairs'] if p['status'] == 'ok'}
lines = open('$P/holo-150.csv').read().splitlines()
open('$O/holo-150-pnp102.csv', 'w').write('\n'.join([lines[0]] + [l for l in lines[1:] if tuple(l.split(',')[:2]) in ok]) + '\n')"
  ev $O/H150-$SCHED-gt  $H150 $PHOTO $S --start gt
  ev $O/H150-def-$SCHED $H150 $S
  [ -n "${FROM_PNP:-}" ] && ev $O/H150-$SCHED-pnp $H150 $PHOTO $S   # from PnP: FROM_PNP=1 (~40 min at load 5; not run in session 12)
  ;;
k20)
  [ -d $O/inv-kitchen ] || cp -r $S11/inv-kitchen $O/inv-kitchen
  ev $O/K-def-$SCHED $K $S
  ;;
report)
  echo "## goal 1, holo-22, against the truth"
  cmp $B/H-pnp $S11/H-nerfels-gt-here $O/H-s41-gt $O/H-s4c-gt $O/H-plain-pnp $O/H-s41-pnp $O/H-s4c-pnp --baseline $B/H-pnp --line 0.75 --out $O/cmp-H-g1
  echo "## goal 1, holo-22, against §3.39's reference"
  cmp $B/H-pnp $S11/H-nerfels-gt-here $O/H-s41-gt $O/H-s4c-gt $O/H-plain-pnp $O/H-s41-pnp $O/H-s4c-pnp --baseline $B/H-pnp --line 0.75 --reference $REF --out $O/cmp-H-g1-ref
  echo "## secant against plain, from the truth / from PnP; s41 against s4c"
  cmp $O/H-s41-gt $O/H-s4c-gt --baseline $S11/H-nerfels-gt-here --out $O/cmp-H-gt-plain
  cmp $O/H-s41-pnp $O/H-s4c-pnp --baseline $O/H-plain-pnp --out $O/cmp-H-pnp-plain
  cmp $O/H-s41-gt --baseline $O/H-s4c-gt --out $O/cmp-s41-s4c-gt
  cmp $O/H-s41-pnp --baseline $O/H-s4c-pnp --out $O/cmp-s41-s4c-pnp
  echo "## the two starts"
  python scripts/start_pull.py $B/H-pnp/results.json $S11/H-nerfels-gt-here/results.json $O/H-plain-pnp/results.json \
    $O/H-s41-gt/results.json $O/H-s41-pnp/results.json $O/H-s4c-gt/results.json $O/H-s4c-pnp/results.json
  python scripts/refine_stops.py $S11/H-nerfels-gt-here/results.json $O/H-plain-pnp/results.json $O/H-s41-gt/results.json \
    $O/H-s41-pnp/results.json $O/H-s4c-gt/results.json $O/H-s4c-pnp/results.json $O/H-def-s*/results.json $S11/H-nerfels-def/results.json
  if [ -d $O/H-s842-pnp ]; then echo "## the coarser schedule s842"
    cmp $B/H-pnp $O/H-s842-gt $O/H-s842-pnp --baseline $B/H-pnp --line 0.75 --out $O/cmp-s842-g1
    for s in gt pnp; do cmp $O/H-s842-$s --baseline $O/H-s4c-$s --out $O/cmp-s842-s4c-$s; done
    cmp $O/H-s842-gt --baseline $S11/H-nerfels-gt-here --out $O/cmp-s842-plain-gt
    cmp $O/H-s842-pnp --baseline $O/H-plain-pnp --out $O/cmp-s842-plain-pnp
    python scripts/start_pull.py $B/H-pnp/results.json $O/H-s842-gt/results.json $O/H-s842-pnp/results.json
    python scripts/refine_stops.py $O/H-s842-gt/results.json $O/H-s842-pnp/results.json; fi
  echo "## goal 2, holo-22"
  cmp $B/H-pnp $S11/H-nerfels-def $(ls -d $O/H-def-s*/ | sed "s:/$::") --baseline $B/H-pnp --line 0.85 --out $O/cmp-H-g2
  cmp $B/H-pnp $S11/H-nerfels-def $(ls -d $O/H-def-s*/ | sed "s:/$::") --baseline $B/H-pnp --line 0.85 --reference $REF --out $O/cmp-H-g2-ref
  cmp $(ls -d $O/H-def-s*/ | sed "s:/$::") --baseline $S11/H-nerfels-def --out $O/cmp-H-g2-plain
  for r in $O/H150-s*-gt; do [ -d $r ] || continue; echo "## goal 1, holo-150 ($r)"
    cmp $S11/H150-pnp $S11/H150-nerfels-gt $r --baseline $S11/H150-pnp --line 0.75 --out $O/cmp-H150-g1
    cmp $r --baseline $S11/H150-nerfels-gt --out $O/cmp-H150-g1-plain
    cmp $r $S11/H150-direct-gt --baseline $S11/H150-simulated-gt --out $O/cmp-H150-g1-sim
    cmp $r --baseline $S11/H150-direct-gt --out $O/cmp-H150-g1-direct; done
  for r in $O/H150-s*-pnp; do [ -d $r ] || continue; echo "## goal 1 from PnP, holo-150 ($r)"
    cmp $S11/H150-pnp $r --baseline $S11/H150-pnp --line 0.75 --out $O/cmp-H150-g1-pnp
    python scripts/start_pull.py $S11/H150-pnp/results.json ${r%-pnp}-gt/results.json $r/results.json; done
  for r in $O/H150-def-s??; do [ -d $r ] || continue; echo "## goal 2, holo-150 ($r)"
    cmp $S11/H150-pnp $S11/H150-nerfels-def $r --baseline $S11/H150-pnp --line 0.85 --out $O/cmp-H150-g2
    cmp $r --baseline $S11/H150-nerfels-def --out $O/cmp-H150-g2-plain; done
  for r in $O/K-def-s??; do [ -d $r ] || continue; echo "## goal 3, kitchen-20 ($r)"
    cmp $B/K-pnp $S11/K-nerfels-def $r --baseline $B/K-pnp --out $O/cmp-K-g3
    cmp $r --baseline $S11/K-nerfels-def --out $O/cmp-K-g3-plain; done
  ;;
esac; done
echo "done ${PARTS:-h22} $(date +%T)"
