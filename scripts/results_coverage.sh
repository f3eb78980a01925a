#!/usr/bin/env bash
# Reproduces docs/results.md §3.17 (issue 20, item 5 / goals 1-3, the placement side): patch
# centres placed for coverage (`--option strategy=coverage`, nerfels.solve.selection.coverage_centres)
# against the paper's keypoint placement, for `planar` and `nerfels` (and `simulated`), on the
# pairs and match caches of scripts/results_drift.sh (holo40, kitchen, synth) and of the weak-keypoint
# regime of §3.7 (scripts/results_solver.sh's stage weak).
#
# Usage: bash scripts/results_coverage.sh [STAGE ...]
#   holo40-gt   HoloLens 40 pairs, started at the truth, photometric term only
#               (--start gt --option preset=noise --option reprojection=false): $GT_RUNS
#   holo40      the same pairs from PnP with the joint objective (preset=noise): $PNP_RUNS
#   kitchen, synth   redkitchen / the synthetic room of results_drift.sh from PnP: $OTHER_RUNS
#   weak        §3.7's weak keypoints (first 60 pairs of the 150-pair file, SIFT on 135 px, 64 keypoints): $WEAK_RUNS
#   report      scripts/drift_report.py over the folders
# Run names: METHOD-kp-nN (the paper's placement: PnP inliers on the grid, N > 6 on 16x12) and
# METHOD-cov-nN (coverage, N centres); -paper: the default preset (paper-real, Adam 200) instead of noise.
# nerfels uses the shipped textured model and --inversion-cache $INV_CACHE (re-runs invert nothing).
set -euo pipefail
DATA=${DATA:-../shared/data}
OUT=${OUT:-runs/cov}
N=${NERFELS:-nerfels}
PY=${PYTHON:-python}
WORKERS=${WORKERS:-1}
MODEL=${MODEL:-assets/models/hololens-000/model.pt}
INV_CACHE=${INV_CACHE:-/work/cache/inv-hololens}
HOLO_CACHE=${HOLO_CACHE:-/work/cache/hololens-000-sift}
KITCHEN_CACHE=${KITCHEN_CACHE:-/work/cache/7scenes-redkitchen-sift}
GT_RUNS=${GT_RUNS:-planar-kp-n6 planar-cov-n6 planar-cov-n12 planar-cov-n24 planar-cov-n48 nerfels-kp-n6 nerfels-cov-n12 nerfels-cov-n24}
PNP_RUNS=${PNP_RUNS:-planar-kp-n6 planar-cov-n24 nerfels-kp-n6 nerfels-cov-n24}
OTHER_RUNS=${OTHER_RUNS:-planar-kp-n6 planar-cov-n24}
WEAK_RUNS=${WEAK_RUNS:-planar-kp-n6 planar-cov-n24 nerfels-kp-n6 nerfels-cov-n24}
RUN_EXTRA=${RUN_EXTRA:-}

run_opts() {  # run_opts NAME: the method and --option arguments of a run
  local name=$1 preset="--option preset=noise"
  case $name in *-paper) preset=""; name=${name%-paper} ;; esac
  local method=${name%%-*} rest=${name#*-}
  local place=${rest%%-*} n=${rest##*-n}
  local extra=""
  [ "$method" = nerfels ] && extra="--model $MODEL --inversion-cache $INV_CACHE"
  case $place in
    kp) [ "$n" -gt 6 ] && extra="$extra --option grid=16x12"; echo "--method $method $preset --option n_select=$n $extra" ;;
    cov) echo "--method $method $preset --option strategy=coverage --option n_select=$n $extra" ;;
    *) echo "unknown run $1" >&2; return 1 ;;
  esac
}

ev() {  # ev DATASET PAIRS OUTDIR ARGS...: one resumable nerfels eval
  local ds=$1 pairs=$2 out=$3
  shift 3
  echo "== $(date +%T) $out" >&2
  nice -n 10 $N eval "$ds" --pairs "$pairs" --out "$out" --workers "$WORKERS" --threads 1 --no-progress "$@" > /dev/null
}

runs() {  # runs DATASET PAIRS OUTDIR "RUNS" EXTRA...: pnp, then each run with $RUN_EXTRA too
  local ds=$1 pairs=$2 out=$3 list=$4
  shift 4
  ev "$ds" "$pairs" "$out/pnp" --method pnp "$@"
  for r in $list; do
    # shellcheck disable=SC2046,SC2086
    ev "$ds" "$pairs" "$out/$r" $(run_opts "$r") $RUN_EXTRA "$@"
  done
}

holo_pairs() {
  mkdir -p "$OUT/pairs"
  [ -f "$OUT/pairs/holo-40.csv" ] || $N pairs "$DATA/hololens-000" --stride 2 --max-pairs 40 --seed 0 \
    --out "$OUT/pairs/holo-40.csv"
}

stage_holo40-gt() {
  holo_pairs
  RUN_EXTRA="--start gt --option reprojection=false" runs "$DATA/hololens-000" "$OUT/pairs/holo-40.csv" \
    "$OUT/holo40-gt" "$GT_RUNS" --features sift --match-cache "$HOLO_CACHE"
}

stage_holo40() {
  holo_pairs
  runs "$DATA/hololens-000" "$OUT/pairs/holo-40.csv" "$OUT/holo40" "$PNP_RUNS" --features sift --match-cache "$HOLO_CACHE"
}

stage_kitchen() {  # the pairs of scripts/results_drift.sh's stage kitchen (run it first: OUT=$OUT ... kitchen)
  runs "$DATA/7scenes-redkitchen" "$OUT/pairs/kitchen-250.csv" "$OUT/kitchen" "$OTHER_RUNS" --features sift \
    --match-cache "$KITCHEN_CACHE"
}

stage_synth() {  # the scene and pairs of scripts/results_drift.sh's stage synth
  runs "$OUT/synth-s0" "$OUT/pairs/synth-s0-20.csv" "$OUT/synth" "$OTHER_RUNS" --features gt --keypoint-noise 8
}

stage_weak() {
  mkdir -p "$OUT/pairs"
  [ -f "$OUT/pairs/holo-150.csv" ] || $N pairs "$DATA/hololens-000" --stride 1 --max-pairs 150 --seed 0 \
    --out "$OUT/pairs/holo-150.csv"
  [ -f "$OUT/pairs/holo-150-first60.csv" ] || head -n 61 "$OUT/pairs/holo-150.csv" > "$OUT/pairs/holo-150-first60.csv"
  runs "$DATA/hololens-000" "$OUT/pairs/holo-150-first60.csv" "$OUT/weak" "$WEAK_RUNS" --features sift \
    --match-cache "$HOLO_CACHE" --option features_resize_max=135 --option features_max_keypoints=64
}

stage_report() {
  "$PY" scripts/drift_report.py --out "$OUT"
}

stages=("$@")
[ ${#stages[@]} -gt 0 ] || stages=(holo40-gt holo40 report)
for s in "${stages[@]}"; do
  "stage_$s"
done
