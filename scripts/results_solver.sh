#!/usr/bin/env bash
# Reproduces docs/results.md §3.6–§3.8 (issue 11): the refining methods under the paper's
# Adam + summed-squares weighting against Levenberg-Marquardt + the noise model, beside
# PnP and the dense Open3D baseline, all on the same matches (one --match-cache).
#
# Usage: bash scripts/results_solver.sh [STAGE ...]
#   stages (default: holo40 report):
#     holo40    HoloLens, the issue's 40 pairs (stride 2, seed 0), sift: pnp, dense, then
#               $METHODS under each configuration of $CONFIGS
#     holo150   the same on `--stride 1 --max-pairs 150` pairs, configurations $CONFIGS150
#     kitchen   7scenes-redkitchen, pairs inside the first 250 frames (stride 5), the same
#               as holo150
#     basin     the PnP pose moved by $BASIN_M m and $BASIN_DEG deg (init_perturb_m/deg)
#               on the first $BASIN_PAIRS PnP-solved pairs of holo40: planar with
#               lambda_photo=0 (reprojection only) and joint, under adam-paper and lm-noise
#     synth     the synthetic experiment of §3.1 (gt matches, $SYNTH_NOISE px) with simulated
#               under each of $SYNTH_CONFIGS (default lm-noise: no hand-tuned lambda)
#     weak      a weak-PnP regime like the paper's: SIFT on images downscaled to a longest
#               side of $WEAK_RESIZE px, at most $WEAK_KEYPOINTS keypoints, on the first
#               $WEAK_PAIRS pairs of holo150 (--option features_resize_max / features_max_keypoints;
#               the refinement still sees the full images): pnp, dense, $WEAK_METHODS under $WEAK_CONFIGS
#     patches   gain against the number of patches on holo40's pairs: $PATCH_METHODS under
#               $PATCH_CONFIGS with --option n_select=N for N in $PATCH_COUNTS, on a
#               $PATCH_GRID grid (8x6 has only 48 cells, one patch each); the report
#               compares them with holo40's pnp and dense
#     report    scripts/solver_report.py: the tables of §3.6 into $OUT/report.md
# Configurations (names used in the run folders):
#     adam-paper  --option solver=adam --option weighting=paper (the paper-real preset)
#     lm-noise    --option preset=noise (solver=lm, weighting=noise, lambda_photo=1, 50 iterations)
#     lm-noise-lambdaX  the same with --option lambda_photo=X
# Every eval resumes: rerunning (or raising a count) computes only the missing pairs.
set -euo pipefail
DATA=${DATA:-../shared/data}
OUT=${OUT:-runs/issue11}
N=${NERFELS:-.venv/bin/nerfels}
PY=${PYTHON:-.venv/bin/python}
WORKERS=${WORKERS:-1}
METHODS=${METHODS:-planar simulated colour nerfels}
CONFIGS=${CONFIGS:-adam-paper lm-noise}
CONFIGS150=${CONFIGS150:-lm-noise adam-paper}
METHODS150=${METHODS150:-simulated planar colour}
BASIN_PAIRS=${BASIN_PAIRS:-10}
BASIN_M=${BASIN_M:-0.1 0.3}
BASIN_DEG=${BASIN_DEG:-2 5}
SYNTH_NOISE=${SYNTH_NOISE:-8 2 0}
CACHE=${CACHE:-$OUT/match-cache}
HOLO_MODEL=${HOLO_MODEL:-$OUT/train/holo-cpu/model.pt}
RES=${RES:-runs/results}
SYNTH_CONFIGS=${SYNTH_CONFIGS:-lm-noise}
WEAK_RESIZE=${WEAK_RESIZE:-135}
WEAK_KEYPOINTS=${WEAK_KEYPOINTS:-64}
WEAK_PAIRS=${WEAK_PAIRS:-60}
WEAK_METHODS=${WEAK_METHODS:-planar simulated nerfels}
WEAK_CONFIGS=${WEAK_CONFIGS:-adam-paper lm-noise}
PATCH_COUNTS=${PATCH_COUNTS:-6 12 24 48}
PATCH_GRID=${PATCH_GRID:-16x12}
PATCH_METHODS=${PATCH_METHODS:-simulated planar}
PATCH_CONFIGS=${PATCH_CONFIGS:-lm-noise}

cfg() {  # cfg NAME: the --option arguments of a configuration (header)
  case $1 in
    adam-paper) echo "--option solver=adam --option weighting=paper" ;;
    lm-noise) echo "--option preset=noise" ;;
    lm-noise-lambda*) echo "--option preset=noise --option lambda_photo=${1#lm-noise-lambda}" ;;
    *) echo "unknown configuration $1" >&2; return 1 ;;
  esac
}

ev() {  # ev DATASET PAIRS OUTDIR ARGS...: one resumable nerfels eval
  local ds=$1 pairs=$2 out=$3
  shift 3
  echo "== $(date +%T) $out" >&2
  "$N" eval "$ds" --pairs "$pairs" --out "$out" --workers "$WORKERS" --threads 1 --no-progress "$@" > /dev/null
}

refine_all() {  # refine_all DATASET PAIRS OUTDIR MODEL "METHODS" "CONFIGS" [EXTRA...]
  local ds=$1 pairs=$2 out=$3 model=$4 methods=$5 configs=$6
  shift 6
  ev "$ds" "$pairs" "$out/pnp" --method pnp --features sift --match-cache "$CACHE" "$@"
  ev "$ds" "$pairs" "$out/dense" --method dense --features sift --match-cache "$CACHE" "$@"
  for c in $configs; do
    for m in $methods; do
      local extra=()
      if [ "$m" = nerfels ]; then
        [ -f "$model" ] || { echo "== no model $model: nerfels skipped" >&2; continue; }
        extra=(--model "$model")
      fi
      # shellcheck disable=SC2086
      ev "$ds" "$pairs" "$out/$m-$c" --method "$m" --features sift --match-cache "$CACHE" $(cfg "$c") \
        "${extra[@]}" "$@"
    done
  done
}

holo40_pairs() {
  mkdir -p "$OUT/pairs"
  [ -f "$OUT/pairs/holo-40.csv" ] || "$N" pairs "$DATA/hololens-000" --stride 2 --max-pairs 40 --seed 0 \
    --out "$OUT/pairs/holo-40.csv"
}

stage_holo40() {
  holo40_pairs
  refine_all "$DATA/hololens-000" "$OUT/pairs/holo-40.csv" "$OUT/holo40" "$HOLO_MODEL" "$METHODS" "$CONFIGS"
}

holo150_pairs() {
  mkdir -p "$OUT/pairs"
  [ -f "$OUT/pairs/holo-150.csv" ] || "$N" pairs "$DATA/hololens-000" --stride 1 --max-pairs 150 --seed 0 \
    --out "$OUT/pairs/holo-150.csv"
}

stage_holo150() {
  holo150_pairs
  refine_all "$DATA/hololens-000" "$OUT/pairs/holo-150.csv" "$OUT/holo150" "" "$METHODS150" "$CONFIGS150"
}

stage_kitchen() {
  mkdir -p "$OUT/pairs"
  if [ ! -f "$OUT/pairs/kitchen-250.csv" ]; then
    "$N" pairs "$DATA/7scenes-redkitchen" --stride 5 --seed 0 --overwrite --out "$OUT/pairs/kitchen-all.csv"
    # the first 250 frames (the redkitchen model's training frames, docs/results.md §2)
    "$PY" - "$DATA/7scenes-redkitchen" "$OUT/pairs/kitchen-all.csv" "$OUT/pairs/kitchen-250.csv" "${KITCHEN_PAIRS:-60}" <<'PYEOF'
import sys
import numpy as np
from nerfels.data.pairs import read_pairs_csv, write_pairs_csv
from nerfels.data.readers import open_sequence

first = set(open_sequence(sys.argv[1]).names[:250])
cand = [p for p in read_pairs_csv(sys.argv[2]) if p.ref in first and p.query in first]
idx = np.sort(np.random.default_rng(0).choice(len(cand), size=min(int(sys.argv[4]), len(cand)), replace=False))
write_pairs_csv(sys.argv[3], [cand[i] for i in idx])
print(f"redkitchen: {len(idx)} of {len(cand)} pairs inside the first 250 frames")
PYEOF
  fi
  refine_all "$DATA/7scenes-redkitchen" "$OUT/pairs/kitchen-250.csv" "$OUT/kitchen" "" "$METHODS150" "$CONFIGS150"
}

stage_basin() {
  # The first BASIN_PAIRS pairs of holo40 that PnP solved.
  "$PY" - "$OUT/holo40/pnp/results.json" "$OUT/pairs/holo-40.csv" "$OUT/pairs/holo-basin.csv" "$BASIN_PAIRS" <<'PYEOF'
import json, sys
from nerfels.data.pairs import read_pairs_csv, write_pairs_csv

ok = {(p["ref"], p["query"]) for p in json.load(open(sys.argv[1]))["pairs"] if p["status"] == "ok"}
write_pairs_csv(sys.argv[3], [p for p in read_pairs_csv(sys.argv[2]) if (p.ref, p.query) in ok][:int(sys.argv[4])])
PYEOF
  local p="$OUT/pairs/holo-basin.csv"
  for m in $BASIN_M; do
    for d in $BASIN_DEG; do
      for c in adam-paper lm-noise; do
        # shellcheck disable=SC2086
        ev "$DATA/hololens-000" "$p" "$OUT/basin/reproj-$c-${m}m-${d}deg" --method planar --features sift \
          --match-cache "$CACHE" $(cfg "$c") --option lambda_photo=0 --option init_perturb_m=$m --option init_perturb_deg=$d
        # shellcheck disable=SC2086
        ev "$DATA/hololens-000" "$p" "$OUT/basin/planar-$c-${m}m-${d}deg" --method planar --features sift \
          --match-cache "$CACHE" $(cfg "$c") --option init_perturb_m=$m --option init_perturb_deg=$d
      done
    done
  done
}

stage_synth() {
  local synth=$RES/synth-s0 pairs=$RES/pairs/synth-s0-20.csv
  [ -f "$synth/scene.json" ] || "$N" synth "$synth" --seed 0 --frames 60
  if [ ! -f "$pairs" ]; then
    mkdir -p "$RES/pairs"
    [ -f "$RES/pairs/synth-s0.csv" ] || "$N" pairs "$synth" --stride 1 --max-pairs 100 --seed 0 \
      --out "$RES/pairs/synth-s0.csv"
    head -21 "$RES/pairs/synth-s0.csv" > "$pairs"
  fi
  for n in $SYNTH_NOISE; do
    ev "$synth" "$pairs" "$OUT/synth/pnp-noise$n" --method pnp --features gt --keypoint-noise "$n"
    for c in $SYNTH_CONFIGS; do
      # shellcheck disable=SC2046
      ev "$synth" "$pairs" "$OUT/synth/simulated-$c-noise$n" --method simulated --features gt \
        --keypoint-noise "$n" $(cfg "$c")
    done
  done
}

stage_weak() {
  holo150_pairs
  local p="$OUT/pairs/holo-150-first$WEAK_PAIRS.csv"
  [ -f "$p" ] || head -n $((WEAK_PAIRS + 1)) "$OUT/pairs/holo-150.csv" > "$p"  # header + the first pairs
  refine_all "$DATA/hololens-000" "$p" "$OUT/weak" "$HOLO_MODEL" "$WEAK_METHODS" "$WEAK_CONFIGS" \
    --option features_resize_max="$WEAK_RESIZE" --option features_max_keypoints="$WEAK_KEYPOINTS"
}

stage_patches() {
  holo40_pairs
  # holo40's pnp and dense, the rows the report compares with (resumed: nothing to do once they ran)
  refine_all "$DATA/hololens-000" "$OUT/pairs/holo-40.csv" "$OUT/holo40" "" "" ""
  for c in $PATCH_CONFIGS; do
    for m in $PATCH_METHODS; do
      for n in $PATCH_COUNTS; do
        # shellcheck disable=SC2046
        ev "$DATA/hololens-000" "$OUT/pairs/holo-40.csv" "$OUT/patches/$m-$c-n$n" --method "$m" --features sift \
          --match-cache "$CACHE" $(cfg "$c") --option n_select="$n" --option grid="$PATCH_GRID"
      done
    done
  done
}

stage_report() {
  "$PY" scripts/solver_report.py --out "$OUT"
}

stages=("$@")
[ ${#stages[@]} -gt 0 ] || stages=(holo40 report)
for s in "${stages[@]}"; do
  "stage_$s"
done
