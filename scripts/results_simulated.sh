#!/usr/bin/env bash
# First run of the paper's synthetic experiment (docs/results.md §3): PnP vs PnP +
# simulated Nerfels (ground-truth point clouds splatted differentiably) with gt matches
# at 4 and 8 px keypoint noise on the first 20 pairs of the synthetic scene that
# scripts/results_pnp.sh makes (runs/results/synth-s0, runs/results/pairs/synth-s0.csv).
set -euo pipefail
OUT=${1:-runs/results}
N=${NERFELS:-.venv/bin/nerfels}
head -21 "$OUT/pairs/synth-s0.csv" > "$OUT/pairs/synth-s0-20.csv"
for n in 4 8; do
  "$N" eval "$OUT/synth-s0" --pairs "$OUT/pairs/synth-s0-20.csv" --method pnp --features gt --keypoint-noise $n \
    --out "$OUT/sim/pnp-noise$n" --workers 2 --no-progress
  "$N" eval "$OUT/synth-s0" --pairs "$OUT/pairs/synth-s0-20.csv" --method simulated --features gt --keypoint-noise $n \
    --option preset=paper-synthetic --out "$OUT/sim/simulated-noise$n" --workers 2 --no-progress
done
"$N" compare --overwrite "$OUT/sim/pnp-noise4" "$OUT/sim/simulated-noise4" "$OUT/sim/pnp-noise8" "$OUT/sim/simulated-noise8" \
  --out "$OUT/sim/compare"
