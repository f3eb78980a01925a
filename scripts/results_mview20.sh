#!/usr/bin/env bash
# docs/results.md §3.83: Nerfels fitted to several views (session 20, helper mview20).
# Resumable (`ev` skips a complete run). STAGE=known|check|gt|def|more|report stops after that stage.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
R=runs/m20
mkdir -p $R
HOLO=../shared/data/hololens-000
H22=/work/runs9/pairs/holo-22.csv
SHIPPED=assets/models/hololens-000/model.pt
SEED0=/work/runs19-saved/seeds19/s19/seed0/model.pt
COMMON=(--pairs $H22 --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress
        --option n_select=24 --option brightness=patch --option robust_photo=student-t)
GT=(--option preset=noise --option reprojection=false --start gt)
stage() { [ "${STAGE:-all}" = "$1" ] && { echo "stopped after $1"; exit 0; } || true; }

# 1. the training Nerfels as they are (nerfels-known), from the truth, and the leakage check
ev $R/known-shipped-gt $HOLO "${COMMON[@]}" --method nerfels-known --model $SHIPPED "${GT[@]}"
ev $R/known-seed0-gt $HOLO "${COMMON[@]}" --method nerfels-known --model $SEED0 "${GT[@]}"
stage known

# the K=1 check: today's branch reproduces the saved default runs' first 3 pairs (shared warm caches)
head -4 $H22 > $R/holo-22-first3.csv
FIRST3=("${COMMON[@]}")
FIRST3[1]=$R/holo-22-first3.csv
ev $R/check/shipped-k1-first3 $HOLO "${FIRST3[@]}" --method nerfels --model $SHIPPED \
  --inversion-cache /work/cache/inv-hololens "${GT[@]}"
samepose $R/check/shipped-k1-first3 /work/runs15-saved/bstH/bH/nrf24-bp-gt | tee $R/check/shipped.txt
[ -d $R/inv-seed0 ] || cp -r /work/runs19-saved/seeds19/s19/inv-seed0 $R/inv-seed0  # a copy: the saved one stays read-only
ev $R/check/seed0-k1-first3 $HOLO "${FIRST3[@]}" --method nerfels --model $SEED0 \
  --inversion-cache $R/inv-seed0 "${GT[@]}"
samepose $R/check/seed0-k1-first3 /work/runs19-saved/seeds19/s19/ev/seed0-nrf24-bp-gt | tee $R/check/seed0.txt
stage check

# 2-3. multi-view inversion from the truth: K = 3, 5 with the shipped and seed 0's model (K = 1: the saved runs)
VIEWS=(--option inversion_views_dataset=$HOLO --inversion-cache $R/inv-views)
for K in 3 5; do
  ev $R/shipped-k$K-gt $HOLO "${COMMON[@]}" --method nerfels --model $SHIPPED "${VIEWS[@]}" --option inversion_views=$K "${GT[@]}"
  ev $R/seed0-k$K-gt $HOLO "${COMMON[@]}" --method nerfels --model $SEED0 "${VIEWS[@]}" --option inversion_views=$K "${GT[@]}"
done
stage gt

# pair by pair against each model's own K = 1, and the two models' means (K against K = 1)
K1_SHIPPED=/work/runs15-saved/bstH/bH/nrf24-bp-gt
K1_SEED0=/work/runs19-saved/seeds19/s19/ev/seed0-nrf24-bp-gt
cmp() { PYTHONPATH=$PWD "$PY" -m nerfels.cli compare "$@" --overwrite > /dev/null; }
for K in 3 5; do
  cmp $R/shipped-k$K-gt --baseline $K1_SHIPPED --line 0.75 --out $R/cmp/shipped-k$K-vs-k1
  cmp $R/seed0-k$K-gt --baseline $K1_SEED0 --line 0.75 --out $R/cmp/seed0-k$K-vs-k1
  cmp $R/shipped-k$K-gt $R/seed0-k$K-gt --baseline /work/runs9/base/H-pnp --line 0.75 --out $R/cmp/k$K-pnp
  PYTHONPATH=$PWD "$PY" scripts/mean_ends.py $HOLO $R/shipped-k$K-gt $R/seed0-k$K-gt --vs $K1_SHIPPED $K1_SEED0 \
    --json $R/mean-k$K-vs-k1.json > $R/mean-k$K-vs-k1.txt
done
cmp $R/known-shipped-gt $R/known-seed0-gt --baseline /work/runs9/base/H-pnp --line 0.75 --out $R/cmp/known-pnp
"$PY" scripts/mview20_views.py $R/{shipped,seed0}-k{3,5}-gt/results.json > $R/views.txt
for m in shipped seed0; do
  "$PY" scripts/mview20_leak.py /work/runs18/tex/holo.mined.npz $R/known-$m-gt/results.json \
    --pnp /work/runs9/base/H-pnp/results.json > $R/leak-$m.txt
done
stage cmp

# goal 2: the defaults from PnP with the better K (KBEST), the shipped model
KBEST=${KBEST:-3}
ev $R/check/shipped-k1-def-first3 $HOLO "${FIRST3[@]}" --method nerfels --model $SHIPPED --inversion-cache /work/cache/inv-hololens
samepose $R/check/shipped-k1-def-first3 /work/runs15-saved/bstH/bH/nrf24-bp-def | tee $R/check/shipped-def.txt
ev $R/shipped-k$KBEST-def $HOLO "${COMMON[@]}" --method nerfels --model $SHIPPED "${VIEWS[@]}" --option inversion_views=$KBEST
cmp $R/shipped-k$KBEST-def --baseline /work/runs15-saved/bstH/bH/nrf24-bp-def --line 0.85 --out $R/cmp/shipped-k$KBEST-def-vs-k1
cmp $R/shipped-k$KBEST-def --baseline /work/runs9/base/H-pnp --line 0.85 --out $R/cmp/shipped-k$KBEST-def-pnp
stage def

# the exact room (synth-20: no error in the file poses, so only the inversion can differ): K = 1 check, K = KBEST
ROOM=/work/runs9/demo-room
RCOMMON=(--pairs /work/runs9/pairs/synth-20.csv --features sift --match-cache /work/cache/demo-room-sift --workers 1
         --threads 1 --no-progress --option n_select=24 --option brightness=patch --option robust_photo=student-t)
head -4 /work/runs9/pairs/synth-20.csv > $R/synth-20-first3.csv
RFIRST3=("${RCOMMON[@]}")
RFIRST3[1]=$R/synth-20-first3.csv
ev $R/check/room-k1-first3 $ROOM "${RFIRST3[@]}" --method nerfels --model assets/demo/model.pt \
  --inversion-cache /work/cache/inv-room "${GT[@]}"
samepose $R/check/room-k1-first3 /work/runs15-saved/bstR/bstR/R-nrf24-bp-gt | tee $R/check/room.txt
ev $R/room-k$KBEST-gt $ROOM "${RCOMMON[@]}" --method nerfels --model assets/demo/model.pt \
  --option inversion_views_dataset=$ROOM --inversion-cache $R/inv-views --option inversion_views=$KBEST "${GT[@]}"
cmp $R/room-k$KBEST-gt --baseline /work/runs15-saved/bstR/bstR/R-nrf24-bp-gt --line 0.75 --out $R/cmp/room-k$KBEST-vs-k1
cmp $R/room-k$KBEST-gt /work/runs15-saved/bstR/bstR/R-nrf24-bp-gt --baseline /work/runs9/base/R-pnp --line 0.75 --out $R/cmp/room-pnp
"$PY" scripts/mview20_views.py $R/room-k$KBEST-gt/results.json >> $R/views.txt
stage room

# 4. the inversion's CPU per Nerfel against K (thread CPU seconds, no memo), pair 00031 -> 00035's first 8 Nerfels
[ -s $R/cost.txt ] || timed $R cost "$PY" scripts/mview20_cost.py $HOLO $SHIPPED $R/shipped-k3-gt/results.json \
  --pair 4 --nerfels 8 --views 1,3,5 | tee $R/cost.txt
stage cost

# a third model: seed 1 (§3.82), K = 1 check and K = 3 from the truth
SEED1=/work/runs19-saved/seeds19/s19/seed1/model.pt
K1_SEED1=/work/runs19-saved/seeds19/s19/ev/seed1-nrf24-bp-gt
[ -d $R/inv-seed1 ] || cp -r /work/runs19-saved/seeds19/s19/inv-seed1 $R/inv-seed1  # a copy: the saved one stays read-only
ev $R/check/seed1-k1-first3 $HOLO "${FIRST3[@]}" --method nerfels --model $SEED1 --inversion-cache $R/inv-seed1 "${GT[@]}"
samepose $R/check/seed1-k1-first3 $K1_SEED1 | tee $R/check/seed1.txt
ev $R/seed1-k3-gt $HOLO "${COMMON[@]}" --method nerfels --model $SEED1 "${VIEWS[@]}" --option inversion_views=3 "${GT[@]}"
cmp $R/seed1-k3-gt --baseline $K1_SEED1 --line 0.75 --out $R/cmp/seed1-k3-vs-k1
cmp $R/seed1-k3-gt --baseline /work/runs9/base/H-pnp --line 0.75 --out $R/cmp/seed1-k3-pnp
PYTHONPATH=$PWD "$PY" scripts/mean_ends.py $HOLO $R/shipped-k3-gt $R/seed0-k3-gt $R/seed1-k3-gt \
  --vs $K1_SHIPPED $K1_SEED0 $K1_SEED1 --json $R/mean3-k3-vs-k1.json > $R/mean3-k3-vs-k1.txt
stage more
