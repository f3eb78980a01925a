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
