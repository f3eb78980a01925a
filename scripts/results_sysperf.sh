#!/bin/bash
# docs/results.md §3.29 "Session 13: system time of the MLP renderer": one pair, photometric only from the
# truth, each run with /usr/bin/time -v (user, system, minor page faults) into runs/sp/TAG.time, the poses
# compared after.  NERFELS_MALLOC=system runs with glibc's own allocator settings (the "before"); a
# MALLOC_*_ variable given leaves the console script's settings alone (nerfels/cli/_allocator.py).
#   bash scripts/results_sysperf.sh              # the demo room's first synth-20 pair, HoloLens holo-22's first,
#                                                # the weak regime's first (weak150-solved.csv): bake and baked-colour
#   PARTS=env bash scripts/results_sysperf.sh    # the demo pair under each glibc variable alone and together
#   PARTS=s4c bash scripts/results_sysperf.sh    # the demo pair with baked-colour and s4c (the secant LM)
set -u
cd "${ROOT:-$(dirname "$0")/..}"
PY=${PY:-/work/main/.venv/bin/python}; O=runs/sp; P=/work/runs9/pairs; mkdir -p $O
head -2 $P/synth-20.csv > $O/P.csv; head -2 $P/holo-22.csv > $O/H1.csv
head -2 /work/runs12-saved/secantpatch/s12/weak150-solved.csv > $O/W1.csv
ROOM="/work/runs9/demo-room --pairs $O/P.csv --match-cache /work/cache/demo-room-sift --model assets/demo/model.pt"
HOLO="../shared/data/hololens-000 --pairs $O/H1.csv --match-cache /work/cache/hololens-000-sift --model assets/models/hololens-000/model.pt"
WEAK="../shared/data/hololens-000 --pairs $O/W1.csv --match-cache /work/cache/hololens-000-sift-weak --model assets/models/hololens-000/model.pt --option features_resize_max=135 --option features_max_keypoints=64"
BC="--option renderer=baked-colour"
# one TAG INVCACHE "ENV..." ARGS...: a fresh private copy of the inversion cache each run
one() {
  local tag=$1 inv=$2 env=$3; shift 3
  rm -rf $O/$tag $O/inv-$tag; cp -r $inv $O/inv-$tag
  nice -n 10 /usr/bin/time -v -o $O/$tag.time env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $env PYTHONPATH=$PWD \
    $PY -m nerfels.cli eval "$@" --features sift --inversion-cache $O/inv-$tag --workers 1 --threads 1 --no-progress \
    --method nerfels --option preset=noise --option reprojection=false --start gt --out $O/$tag > $O/$tag.log 2>&1
  awk -F': ' -v t=$tag '/User time/{u=$2} /System time/{s=$2} /Minor/{f=$2} END{printf "%-10s user %6.2f  sys %6.2f  minor faults %8d\n", t, u, s, f}' $O/$tag.time
}
same() { $PY -c "import json,sys; a,b=[[p['T_query_ref'] for p in json.load(open(f'$O/{t}/results.json'))['pairs']] for t in sys.argv[1:]]; print(sys.argv[1], sys.argv[2], 'same poses' if a == b else 'POSES DIFFER')" $1 $2; }
SYS=NERFELS_MALLOC=system
for part in ${PARTS:-main}; do case $part in
main)
  for r in def bc; do X=""; [ $r = bc ] && X=$BC
    one R-$r-sys /work/cache/inv-demo-room-clean $SYS $ROOM $X;  one R-$r-fix /work/cache/inv-demo-room-clean "" $ROOM $X;  same R-$r-sys R-$r-fix
    one H-$r-sys /work/runs12-saved/secantholo/sh/inv $SYS $HOLO $X;  one H-$r-fix /work/runs12-saved/secantholo/sh/inv "" $HOLO $X;  same H-$r-sys H-$r-fix
  done
  one W-bc-sys /work/cache/inv-hololens-weak $SYS $WEAK $BC;  one W-bc-fix /work/cache/inv-hololens-weak "" $WEAK $BC;  same W-bc-sys W-bc-fix
  ;;
env)
  for e in MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=268435456 MALLOC_TOP_PAD_=67108864 MALLOC_ARENA_MAX=1; do
    one R-bc-${e%%=*} /work/cache/inv-demo-room-clean "$SYS $e" $ROOM $BC
  done
  ;;
esac; done
# PARTS=s4c: the demo pair with baked-colour and the secant LM of §3.46 (s4c), before / after
if [[ " ${PARTS:-main} " == *" s4c "* ]]; then
  S4C="--option lm_fd_schedule=0.004 --option lm_jacobian=secant --option lm_fd_step=0.001"
  one R-s4c-sys /work/cache/inv-demo-room-clean $SYS $ROOM $BC $S4C;  one R-s4c-fix /work/cache/inv-demo-room-clean "" $ROOM $BC $S4C
  same R-s4c-sys R-s4c-fix
fi
