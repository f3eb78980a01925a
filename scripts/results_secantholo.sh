#!/bin/bash
# docs/results.md §3.47: a secant LM (lm_fd_schedule / lm_fd_step) on HoloLens, goals 1 and 2 of issue 20.
# Runs from the worktree root; every run under runs/sh/, one at a time, nice -n 10, one worker, one thread.
#   bash scripts/results_secantholo.sh            # holo-22: goal 1 (photometric only, from the truth and from PnP), goal 2 (defaults)
#   PART=h150 bash scripts/results_secantholo.sh  # holo-150's 102 PnP solves (goal 1 and 2 with the better schedule)
#   PART=k20 bash scripts/results_secantholo.sh   # kitchen-20 defaults (goal 3)
# SCHED (default "s41") picks the schedule of parts h150 / k20 / the holo-22 defaults:
#   s41 = lm_fd_schedule=0.004,0.001 (then the exact derivative); s4c = lm_fd_schedule=0.004 + a secant solve over 0.001
set -u
cd "$(dirname "$0")/.."
export PYTHONPATH=$PWD OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
N="nice -n 10 ${PYTHON:-/work/main/.venv/bin/python} -m nerfels.cli"
P=/work/runs9/pairs; O=runs/sh
mkdir -p $O
[ -d $O/inv ] || cp -r /work/cache/inv-hololens $O/inv    # the CLI adds its misses to the cache: a copy
MODEL="--model assets/models/hololens-000/model.pt --inversion-cache $O/inv"
H="../shared/data/hololens-000 --pairs $P/holo-22.csv --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress --method nerfels $MODEL"
H150="../shared/data/hololens-000 --pairs $P/holo-150.csv --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress --method nerfels $MODEL"
K="../shared/data/7scenes-redkitchen --pairs $P/kitchen-20.csv --features sift --match-cache /work/cache/7scenes-redkitchen-sift --workers 1 --threads 1 --no-progress --method nerfels --model assets/models/7scenes-redkitchen/model.pt --inversion-cache $O/inv-kitchen"
PHOTO="--option preset=noise --option reprojection=false"
s41="--option lm_fd_schedule=0.004,0.001"
s4c="--option lm_fd_schedule=0.004 --option lm_jacobian=central-differences --option lm_fd_step=0.001"
SCHED=${SCHED:-s41}; eval "S=\$$SCHED"
ev() { local out=$1; shift; if grep -q '"complete": true' "$out/results.json" 2>/dev/null; then echo "have $out"; return; fi
  echo "== $(date +%T) $out"; /usr/bin/time -v -o "$out.time" $N eval "$@" --out "$out" > "$out.log" 2>&1
  grep -E "User time|System time|Elapsed" "$out.time" | tr '\n' ' '; echo; }
case "${PART:-h22}" in
h22)
  ev $O/H-s41-gt  $H $PHOTO $s41 --start gt
  ev $O/H-s41-pnp $H $PHOTO $s41
  ev $O/H-s4c-gt  $H $PHOTO $s4c --start gt
  ev $O/H-s4c-pnp $H $PHOTO $s4c
  ev $O/H-plain-pnp $H $PHOTO                  # the plain LM from PnP, photometric only (no saved holo-22 run)
  ev $O/H-def-$SCHED $H $S                     # goal 2: the defaults (joint) from PnP with the schedule
  ;;
repro)
  ev $O/H-plain-gt $H $PHOTO --start gt        # main's plain path against the saved H-nerfels-gt-here
  ;;
h150)
  ev $O/H150-$SCHED-gt  $H150 $PHOTO $S --start gt
  ev $O/H150-def-$SCHED $H150 $S
  ;;
k20)
  [ -d $O/inv-kitchen ] || cp -r /work/runs11-saved/paired/s11/inv-kitchen $O/inv-kitchen
  ev $O/K-def-$SCHED $K $S
  ;;
esac
echo "done ${PART:-h22} $(date +%T)"
