#!/bin/bash
# One photometric-only drift run from the truth for docs/results.md §3.31 (the patch term
# against `direct`, one switch at a time): an `eval` of METHOD with the given options on
# SEQ (H: the 22 PnP-solved HoloLens pairs, K: redkitchen's first 20, S: the demo room's 20),
# one worker, one thread, nice 10, into runs/ab/SEQ-NAME (an eval resumes: remove the folder
# to run it again).
#   bash scripts/ablate_switch.sh SEQ NAME METHOD [eval options...]
#   e.g. bash scripts/ablate_switch.sh H pd-ps16 planar --start gt --option preset=noise \
#          --option reprojection=false --option plane=depth --option patch_size=16
cd "$(dirname "$0")/.."
SEQ=$1; NAME=$2; M=$3; shift 3
P=${PAIRS:-/work/runs9/pairs}
case $SEQ in
H) A="../shared/data/hololens-000 --pairs $P/holo-22.csv --features sift --match-cache /work/cache/hololens-000-sift";;
K) A="../shared/data/7scenes-redkitchen --pairs $P/kitchen-20.csv --features sift --match-cache /work/cache/7scenes-redkitchen-sift";;
S) A="/work/runs9/demo-room --pairs $P/synth-20.csv --features gt --keypoint-noise 8";;
*) echo "SEQ must be H, K or S, got '$SEQ'" >&2; exit 2;;
esac
mkdir -p runs/ab
OUT=runs/ab/$SEQ-$NAME
PYTHONPATH=$PWD OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 /usr/bin/time -f "%U user %S sys %e wall" -o $OUT.time \
  nice -n 10 ${PYTHON:-python} -m nerfels.cli eval $A --workers 1 --threads 1 --no-progress --method $M "$@" \
  --out $OUT > $OUT.log 2>&1
echo "$SEQ $NAME rc=$? $(cat $OUT.time)"
