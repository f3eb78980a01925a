#!/usr/bin/env bash
# docs/results.md §3.80: how much of the Nerfels' drift from the truth is their training's noise?
# Fine-tunes of the shipped HoloLens model to other lengths (the coordinator's control, 7000 steps, and
# 6000 / 8000 / 9000), each run from the truth on holo-22 (24 Nerfels + bp), then the mean of the runs'
# ends against the truth (scripts/mean_ends.py).  Resumable; OUT=/work/runs18 by default.
#
#   bash scripts/results_ens18.sh            # train, run, report
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-/work/runs18}
MINED=${MINED:-$OUT/tex/holo.mined.npz}
[ -f "$MINED" ] || "$PY" -m nerfels.cli mine ../shared/data/hololens-000 --out "${MINED%.npz}" --quiet
for it in 6000 7000 8000 9000; do
  d=$OUT/tex/it$it
  [ $it = 7000 ] && d=$OUT/tex/ctrl
  if [ ! -f "$d/model.json" ] || ! grep -q "\"iters\": $it," "$d/model.json"; then
    mkdir -p "$d" && cp assets/models/hololens-000/model.pt assets/models/hololens-000/model.json "$d/"
    timed "$d" train "$PY" -m nerfels.cli train ../shared/data/hololens-000 --mined "$MINED" --out "$d/model.pt" \
      --preset textured --resume --iters $it --report-minutes 4 --quiet > "$d/train.log" 2>&1
  fi
done
H="../shared/data/hololens-000 --pairs /work/runs9/pairs/holo-22.csv --features sift --match-cache /work/cache/hololens-000-sift
   --workers 1 --threads 1 --no-progress"
NM="--method nerfels --option n_select=24 --option brightness=patch --option robust_photo=student-t"
GT="--option preset=noise --option reprojection=false --start gt"
ev $OUT/ctrl/holo22-nrf24-bp-gt $H $NM --model $OUT/tex/ctrl/model.pt --inversion-cache /work/cache/inv-ctrl18 $GT
ev $OUT/ctrl/holo22-nrf24-bp-def $H $NM --model $OUT/tex/ctrl/model.pt --inversion-cache /work/cache/inv-ctrl18
for it in 6000 8000 9000; do
  ev $OUT/ens/it$it-nrf24-bp-gt $H $NM --model $OUT/tex/it$it/model.pt --inversion-cache /work/cache/inv-it$it-18 $GT
done
# the shipped model's run (session 15) and the session's other fine-tunes (pose18's two, texture18's)
SHIPPED=/work/runs15-saved/bstH/bH/nrf24-bp-gt
OTHERS="/work/runs18-saved/pose18/p18/ev/holo22-pose-gt /work/runs18-saved/pose18/p18/ev/holo22-rep-t1-gt
        /work/runs18-saved/texture18/t18/tex31-gt"
FIVE="$SHIPPED $OUT/ens/it6000-nrf24-bp-gt $OUT/ctrl/holo22-nrf24-bp-gt $OUT/ens/it8000-nrf24-bp-gt $OUT/ens/it9000-nrf24-bp-gt"
PYTHONPATH=$PWD "$PY" scripts/mean_ends.py ../shared/data/hololens-000 $FIVE --json $OUT/ens/mean5.json
PYTHONPATH=$PWD "$PY" scripts/mean_ends.py ../shared/data/hololens-000 $FIVE $OTHERS --json $OUT/ens/mean8.json
PYTHONPATH=$PWD "$PY" -m nerfels.cli compare $OUT/ctrl/holo22-nrf24-bp-gt --baseline $SHIPPED --overwrite --out $OUT/ens/cmp-ctrl-shipped
# the same five models with the fuller inversion (--option inversion_preset=depth; the shipped model's run is §3.71's)
SHIPPED_D=${SHIPPED_D:-/work/runs16-saved/render16/r16/lev-depth}
DEP="--option inversion_preset=depth"
ev $OUT/ensd/ctrl-nrf24-bp-gt-depth $H $NM --model $OUT/tex/ctrl/model.pt --inversion-cache /work/cache/inv-ctrl18 $GT $DEP
for it in 6000 8000 9000; do
  ev $OUT/ensd/it$it-nrf24-bp-gt-depth $H $NM --model $OUT/tex/it$it/model.pt --inversion-cache /work/cache/inv-it$it-18 $GT $DEP
done
PYTHONPATH=$PWD "$PY" scripts/mean_ends.py ../shared/data/hololens-000 $SHIPPED_D $OUT/ensd/it6000-nrf24-bp-gt-depth \
  $OUT/ensd/ctrl-nrf24-bp-gt-depth $OUT/ensd/it8000-nrf24-bp-gt-depth $OUT/ensd/it9000-nrf24-bp-gt-depth --json $OUT/ensd/mean5d.json
