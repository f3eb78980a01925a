#!/usr/bin/env bash
# Reproduces the PnP baseline figures of docs/results.md (issue 3):
#   PnP with sift / disk / aliked+lightglue on 120 pairs (40-80% overlap) of each real
#   sequence, and PnP with ground-truth matches at 0-8 px keypoint noise on a synthetic scene.
# Usage: bash scripts/results_pnp.sh [DATA_DIR] [OUT_DIR]   (make results-pnp)
set -euo pipefail
DATA=${1:-../shared/data}
OUT=${2:-runs/results}
NERFELS=${NERFELS:-.venv/bin/nerfels}
WORKERS=${WORKERS:-2}
mkdir -p "$OUT/pairs"

"$NERFELS" pairs "$DATA/hololens-000" --stride 1 --max-pairs 120 --seed 0 --overwrite --out "$OUT/pairs/hololens-000.csv"
"$NERFELS" pairs "$DATA/7scenes-redkitchen" --stride 5 --max-pairs 120 --seed 0 --overwrite --out "$OUT/pairs/7scenes-redkitchen.csv"
for ds in hololens-000 7scenes-redkitchen; do
  for f in sift disk aliked+lightglue; do
    "$NERFELS" eval "$DATA/$ds" --pairs "$OUT/pairs/$ds.csv" --method pnp --features "$f" \
      --out "$OUT/pnp/$ds-$f" --workers "$WORKERS" --no-progress
  done
  "$NERFELS" compare --overwrite "$OUT/pnp/$ds-sift" "$OUT/pnp/$ds-disk" "$OUT/pnp/$ds-aliked+lightglue" --out "$OUT/pnp/$ds-compare"
done

# HoloLens with the stricter pair rule (the smaller of the two directional overlaps).
"$NERFELS" pairs "$DATA/hololens-000" --stride 1 --combine min --max-pairs 60 --seed 0 --overwrite --out "$OUT/pairs/hololens-000-min.csv"
"$NERFELS" eval "$DATA/hololens-000" --pairs "$OUT/pairs/hololens-000-min.csv" --method pnp --features sift \
  --out "$OUT/pnp/hololens-000-min-sift" --workers "$WORKERS" --no-progress

# The paper's synthetic experiment, PnP part: gt matches with keypoint noise.
[ -f "$OUT/synth-s0/scene.json" ] || "$NERFELS" synth "$OUT/synth-s0" --seed 0 --frames 60
"$NERFELS" pairs "$OUT/synth-s0" --stride 1 --max-pairs 100 --seed 0 --overwrite --out "$OUT/pairs/synth-s0.csv"
runs=()
for n in 0 1 2 4 8; do
  "$NERFELS" eval "$OUT/synth-s0" --pairs "$OUT/pairs/synth-s0.csv" --method pnp --features gt --keypoint-noise "$n" \
    --out "$OUT/pnp/synth-s0-gt-noise$n" --workers "$WORKERS" --no-progress
  runs+=("$OUT/pnp/synth-s0-gt-noise$n")
done
"$NERFELS" compare --overwrite "${runs[@]}" --out "$OUT/pnp/synth-s0-compare"
