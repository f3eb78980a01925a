#!/usr/bin/env bash
# Reproduces docs/results.md §3 (issue 5): PnP vs PnP + Nerfels / simulated Nerfels /
# colour / planar refinement.
#
# Usage: bash scripts/results_refine.sh [STAGE ...]
#   stages (default: all, in this order):
#     synth     the synthetic experiment: gt matches at 0/1/2/4/8 px keypoint noise on
#               the 20 pairs runs/results/pairs/synth-s0-20.csv: pnp, nerfels, simulated
#     reproj    lambda_photo = 0 at 1, 2, 4 and 8 px (reprojection-only refinement)
#     balanced  simulated Nerfels at lambda 1e5 at 0/1/2/8 px (4 px: the sweep)
#     sift      both real sequences, sift: colour and planar on the first $PATCH_PAIRS
#               pairs, then nerfels on the first $NERFELS_PAIRS (defaults: all 120)
#     sweep     lambda_photo sweep at 4 px on the synthetic pairs (nerfels, simulated;
#               lambdas $SWEEP, default "1e3 1e5 1e6"; 1e4 is the synth stage's)
#     learned   the first $LEARNED_PAIRS pairs (default 20) of each real sequence with
#               the presets $LEARNED (default "aliked+lightglue disk"): pnp, colour,
#               planar, nerfels; matches computed once, kept in the --match-cache
#     mlp       baked vs MLP renderer of the nerfels method (scripts/refine_baked_vs_mlp.py):
#               patch PSNR at the PnP pose on $PSNR_PAIRS pairs per sequence (default 5,
#               no iterations), final-pose difference after 200 iterations on
#               $MLP_POSE_PAIRS pairs per sequence (default 5; the MLP renderer costs
#               ~0.4 s per iteration here, 73 s a pair, so this is the expensive part)
#     report    nerfels compare per experiment, scripts/refine_report.py: tables and
#               docs/figures/refine-*.png
# Needs: runs/results/synth-s0 and runs/results/pairs/*.csv (scripts/results_pnp.sh,
# scripts/results_simulated.sh), the models of scripts/results_train.sh
# (runs/train/{synth,holo,kitchen}-cpu/model.pt) and ../shared/data.
# Every eval resumes: rerunning the script (or raising a pair count) computes only the
# pairs not yet done.  docs/results.md §3 says which counts its numbers used.
set -euo pipefail
DATA=${DATA:-../shared/data}
RES=${RES:-runs/results}
OUT=${OUT:-$RES/refine}
N=${NERFELS:-.venv/bin/nerfels}
PY=${PYTHON:-.venv/bin/python}
WORKERS=${WORKERS:-2}
LEARNED_PAIRS=${LEARNED_PAIRS:-20}
LEARNED=${LEARNED:-aliked+lightglue disk}
NERFELS_PAIRS=${NERFELS_PAIRS:-120}
PATCH_PAIRS=${PATCH_PAIRS:-120}
SWEEP=${SWEEP:-1e3 1e5 1e6}
PSNR_PAIRS=${PSNR_PAIRS:-5}
MLP_POSE_PAIRS=${MLP_POSE_PAIRS:-5}
CACHE=${CACHE:-$OUT/match-cache}
SYNTH=$RES/synth-s0
SYNTH_PAIRS=$RES/pairs/synth-s0-20.csv
SYNTH_MODEL=runs/train/synth-cpu/model.pt
# The synthetic runs use the paper's synthetic lambda (1e4) with 200 iterations, not the
# paper's 1000: 1000 cost 26 s per pair here (22 s of it refining), 5x the budget; the
# learning rate decays 0.8 per 100 iterations, so iterations past 200 move the pose little.
SYNTH_JOINT=(--option preset=paper-synthetic --option iters=200)
declare -A MODEL=([hololens-000]=runs/train/holo-cpu/model.pt [7scenes-redkitchen]=runs/train/kitchen-cpu/model.pt)

ev() {  # ev DATASET PAIRS OUTDIR ARGS...: one resumable nerfels eval
  local ds=$1 pairs=$2 out=$3
  shift 3
  echo "== $(date +%T) $out" >&2
  "$N" eval "$ds" --pairs "$pairs" --out "$out" --workers "$WORKERS" --threads 1 --no-progress "$@" > /dev/null
}

stage_synth() {
  for n in 0 1 2 4 8; do
    ev "$SYNTH" "$SYNTH_PAIRS" "$OUT/synth/pnp-noise$n" --method pnp --features gt --keypoint-noise $n
    ev "$SYNTH" "$SYNTH_PAIRS" "$OUT/synth/simulated-noise$n" --method simulated --features gt --keypoint-noise $n \
      "${SYNTH_JOINT[@]}"
    ev "$SYNTH" "$SYNTH_PAIRS" "$OUT/synth/nerfels-noise$n" --method nerfels --model "$SYNTH_MODEL" \
      --features gt --keypoint-noise $n "${SYNTH_JOINT[@]}"
  done
}

stage_sweep() {
  for lam in $SWEEP; do
    ev "$SYNTH" "$SYNTH_PAIRS" "$OUT/synth/simulated-noise4-lambda$lam" --method simulated --features gt \
      --keypoint-noise 4 "${SYNTH_JOINT[@]}" --option lambda_photo=$lam
    ev "$SYNTH" "$SYNTH_PAIRS" "$OUT/synth/nerfels-noise4-lambda$lam" --method nerfels --model "$SYNTH_MODEL" \
      --features gt --keypoint-noise 4 "${SYNTH_JOINT[@]}" --option lambda_photo=$lam
  done
}

stage_reproj() {
  # lambda_photo = 0: the joint optimiser on the reprojection term alone (the patch model
  # is irrelevant then), to separate what the photometric term does from what re-solving
  # the reprojection term over the PnP inliers does.
  for n in 4 8 1 2; do
    ev "$SYNTH" "$SYNTH_PAIRS" "$OUT/synth/reproj-noise$n" --method simulated --features gt --keypoint-noise $n \
      "${SYNTH_JOINT[@]}" --option lambda_photo=0
  done
}

stage_balanced() {
  # Simulated Nerfels with lambda_photo = 1e5 at every noise level: the lambda at which
  # the two terms of Eq. 3 are of the same order with gt matches (see the sweep).
  for n in 8 2 1 0; do
    ev "$SYNTH" "$SYNTH_PAIRS" "$OUT/synth/simulated-noise$n-lambda1e5" --method simulated --features gt \
      --keypoint-noise $n "${SYNTH_JOINT[@]}" --option lambda_photo=1e5
  done
}

stage_sift() {
  for ds in hololens-000 7scenes-redkitchen; do
    for m in colour planar; do
      ev "$DATA/$ds" "$RES/pairs/$ds.csv" "$OUT/$ds-sift-$m" --method $m --features sift --max-pairs "$PATCH_PAIRS"
    done
  done
  for ds in hololens-000 7scenes-redkitchen; do
    ev "$DATA/$ds" "$RES/pairs/$ds.csv" "$OUT/$ds-sift-nerfels" --method nerfels --model "${MODEL[$ds]}" \
      --features sift --max-pairs "$NERFELS_PAIRS"
  done
}

stage_learned() {
  for f in $LEARNED; do
    for ds in hololens-000 7scenes-redkitchen; do
      # pnp first: it fills the matches cache the refining methods then read.
      for m in pnp colour planar nerfels; do
        local model=()
        [ $m = nerfels ] && model=(--model "${MODEL[$ds]}")
        ev "$DATA/$ds" "$RES/pairs/$ds.csv" "$OUT/$ds-$f-$m" --method $m "${model[@]}" --features "$f" \
          --max-pairs "$LEARNED_PAIRS" --match-cache "$CACHE"
      done
    done
  done
}

stage_mlp() {
  for ds in hololens-000 7scenes-redkitchen; do
    echo "== $(date +%T) $OUT/mlp/$ds" >&2
    "$PY" scripts/refine_baked_vs_mlp.py "$DATA/$ds" --model "${MODEL[$ds]}" \
      --pnp-results "$RES/pnp/$ds-sift/results.json" -n "$PSNR_PAIRS" --iters 0 --out "$OUT/mlp/$ds-psnr.json"
    [ "$MLP_POSE_PAIRS" -gt 0 ] || continue
    "$PY" scripts/refine_baked_vs_mlp.py "$DATA/$ds" --model "${MODEL[$ds]}" \
      --pnp-results "$RES/pnp/$ds-sift/results.json" -n "$MLP_POSE_PAIRS" --iters 200 --out "$OUT/mlp/$ds-pose.json"
  done
}

stage_report() {
  local runs=()
  for n in 0 1 2 4 8; do runs+=("$OUT/synth/pnp-noise$n" "$OUT/synth/nerfels-noise$n" "$OUT/synth/simulated-noise$n"); done
  "$N" compare --overwrite "${runs[@]}" --out "$OUT/synth/compare"
  for ds in hololens-000 7scenes-redkitchen; do
    "$N" compare --overwrite "$RES/pnp/$ds-sift" "$OUT/$ds-sift-nerfels" "$OUT/$ds-sift-colour" "$OUT/$ds-sift-planar" \
      --out "$OUT/$ds-sift-compare"
    for f in $LEARNED; do
      [ -f "$OUT/$ds-$f-nerfels/results.json" ] || continue
      "$N" compare --overwrite "$OUT/$ds-$f-pnp" "$OUT/$ds-$f-nerfels" "$OUT/$ds-$f-colour" "$OUT/$ds-$f-planar" \
        --out "$OUT/$ds-$f-compare"
    done
  done
  "$PY" scripts/refine_report.py --res "$RES" --out "$OUT" --figures docs/figures
}

stages=("$@")
[ ${#stages[@]} -gt 0 ] || stages=(synth reproj sift sweep balanced learned mlp report)
for s in "${stages[@]}"; do
  "stage_$s"
done
