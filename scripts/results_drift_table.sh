#!/usr/bin/env bash
# Reproduces the drift table of docs/results.md §3.18 (issue 20 item 6): every refining method
# started at the ground truth (`--start gt`), photometric term alone and joint (photometric +
# reprojection), each run's final error being its drift from the truth, beside PnP's own error;
# then the information ratio (photometric against reprojection at the truth) from
# `nerfels diagnose` on a subset of pairs.
#
# Usage: bash scripts/results_drift_table.sh [STAGE ...]      (default: holo40 kitchen synth report)
#   holo40   HoloLens, the 40 pairs of `nerfels pairs ... --stride 2 --max-pairs 40 --seed 0`, SIFT
#   kitchen  redkitchen, the 60 pairs of scripts/results_drift.sh (inside the first 250 frames), SIFT
#   synth    the demo room (`nerfels synth ... --seed 0 --frames 60 --width 320 --height 240`, the
#            scene assets/demo/model.pt and model-cpu-mlp.pt were trained on), the first 20 pairs of
#            `nerfels pairs ... --stride 1 --max-pairs 100 --seed 0`, `gt` matches with
#            $SYNTH_NOISE px of keypoint noise
#   diag     `nerfels diagnose --start gt` on the first $DIAG_PAIRS pairs PnP solves of each
#            sequence, for each method of $DIAG_METHODS (photometric only)
#   report   scripts/drift_table_report.py: the tables (runs/drift-table/report.md)
# Runs (folder names under $OUT/<seq>/):  pnp; <method>-photo and <method>-joint for
#   colour, planar, simulated, nerfels (the shipped textured model; and nerfels-mlp, the cpu-mlp
#   one, where a model ships: only the demo room's) with --option preset=noise (LM to
#   convergence; photo adds --option reprojection=false); direct (photo: reprojection=false,
#   joint: reprojection=true); dense (Open3D; photo: --option term=colour, its photometric term
#   alone with the query's depth only choosing correspondences; joint: its default hybrid
#   photometric + depth term: neither has a keypoint term).
# Every eval resumes (an interrupted run continues where it stopped; a complete one is skipped), so
# after a fix elsewhere rerun with FORCE=1 (every eval again, with --overwrite) or delete the run
# folders that should be redone.  Copies of this script may run side by side (e.g. one per
# sequence): each eval takes a lock folder <run>.lock while it runs (a stale one, left by a killed
# run, must be removed by hand).  Nerfels runs keep their inverted Nerfels in
# /work/cache/inv-<seq> ($INV_CACHE) so reruns with other refinement options skip inversion.
set -euo pipefail
DATA=${DATA:-../shared/data}
OUT=${OUT:-runs/drift-table}
N=${NERFELS:-nerfels}  # a command line: NERFELS="python -m nerfels.cli" works too
PY=${PYTHON:-python}
WORKERS=${WORKERS:-1}
NICE=${NICE:-nice -n 10}
METHODS=${METHODS:-direct dense simulated planar colour nerfels nerfels-mlp}
MODES=${MODES:-photo joint}
INV_CACHE=${INV_CACHE:-/work/cache}
HOLO_CACHE=${HOLO_CACHE:-/work/cache/hololens-000-sift}
KITCHEN_CACHE=${KITCHEN_CACHE:-/work/cache/7scenes-redkitchen-sift}
SYNTH_NOISE=${SYNTH_NOISE:-8}
DIAG_PAIRS=${DIAG_PAIRS:-8}
DIAG_METHODS=${DIAG_METHODS:-planar simulated colour nerfels}
FORCE=${FORCE:-}

model_of() {  # model_of SEQ METHOD: the model file of a nerfels run ("" = none ships)
  case $1:$2 in
    holo40:nerfels) echo assets/models/hololens-000/model.pt ;;
    kitchen:nerfels) echo assets/models/7scenes-redkitchen/model.pt ;;
    synth:nerfels) echo assets/demo/model.pt ;;
    synth:nerfels-mlp) echo assets/demo/model-cpu-mlp.pt ;;
    *) echo "" ;;
  esac
}

run_opts() {  # run_opts SEQ METHOD MODE: the --method/--option arguments ("" = no such run)
  local seq=$1 m=$2 mode=$3 model
  case $m in
    direct)
      [ "$mode" = photo ] && echo "--method direct --option reprojection=false" \
        || echo "--method direct --option reprojection=true" ;;
    dense)
      [ "$mode" = photo ] && echo "--method dense --option term=colour" || echo "--method dense" ;;
    colour|planar|simulated)
      [ "$mode" = photo ] && echo "--method $m --option preset=noise --option reprojection=false" \
        || echo "--method $m --option preset=noise" ;;
    nerfels|nerfels-mlp)
      model=$(model_of "$seq" "$m")
      [ -n "$model" ] || return 0
      [ -f "$model" ] || { echo "missing model $model" >&2; return 0; }
      local base="--method nerfels --model $model"
      [ -n "${NO_INV:-}" ] || base="$base --inversion-cache $INV_CACHE/inv-$seq${m#nerfels}"
      [ "$mode" = photo ] && echo "$base --option preset=noise --option reprojection=false" \
        || echo "$base --option preset=noise" ;;
    *) echo "unknown method $m" >&2; return 1 ;;
  esac
}

ev() {  # ev DATASET PAIRS OUTDIR ARGS...: one resumable nerfels eval
  local ds=$1 pairs=$2 out=$3
  shift 3
  if [ -f "$out/results.json" ] && grep -q '"complete": true' "$out/results.json" && [ -z "$FORCE" ]; then
    return 0
  fi
  mkdir -p "$(dirname "$out")"
  if ! mkdir "$out.lock" 2> /dev/null; then  # another copy of this script runs that eval now
    echo "-- $out is locked ($out.lock): skipped" >&2
    return 0
  fi
  echo "== $(date +%T) $out" >&2
  $NICE $N eval "$ds" --pairs "$pairs" --out "$out" --workers "$WORKERS" --threads 1 --no-progress \
    ${FORCE:+--overwrite} "$@" > /dev/null || echo "!! $out failed (rc $?)" >&2
  rmdir "$out.lock"
}

table_runs() {  # table_runs SEQ DATASET PAIRS FEATURE-ARGS...
  local seq=$1 ds=$2 pairs=$3
  shift 3
  ev "$ds" "$pairs" "$OUT/$seq/pnp" --method pnp "$@"
  for mode in $MODES; do
    for m in $METHODS; do
      local opts
      opts=$(run_opts "$seq" "$m" "$mode")
      [ -n "$opts" ] || continue
      # shellcheck disable=SC2086
      ev "$ds" "$pairs" "$OUT/$seq/$m-$mode" $opts --start gt "$@"
    done
  done
}

holo_pairs() {
  mkdir -p "$OUT/pairs"
  [ -f "$OUT/pairs/holo-40.csv" ] || $N pairs "$DATA/hololens-000" --stride 2 --max-pairs 40 --seed 0 \
    --out "$OUT/pairs/holo-40.csv"
}

kitchen_pairs() {
  mkdir -p "$OUT/pairs"
  if [ ! -f "$OUT/pairs/kitchen-250.csv" ]; then  # as scripts/results_drift.sh's stage kitchen
    $N pairs "$DATA/7scenes-redkitchen" --stride 5 --seed 0 --overwrite --out "$OUT/pairs/kitchen-all.csv"
    "$PY" - "$DATA/7scenes-redkitchen" "$OUT/pairs/kitchen-all.csv" "$OUT/pairs/kitchen-250.csv" 60 <<'PYEOF'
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
}

synth_pairs() {
  local synth=$OUT/demo-room
  mkdir -p "$OUT/pairs"
  [ -f "$synth/scene.json" ] || $N synth "$synth" --seed 0 --frames 60 --width 320 --height 240 --workers 1 --quiet
  [ -f "$OUT/pairs/synth-100.csv" ] || $N pairs "$synth" --stride 1 --max-pairs 100 --seed 0 \
    --out "$OUT/pairs/synth-100.csv"
  [ -f "$OUT/pairs/synth-20.csv" ] || head -21 "$OUT/pairs/synth-100.csv" > "$OUT/pairs/synth-20.csv"
}

HOLO_ARGS=(--features sift --match-cache "$HOLO_CACHE")
KITCHEN_ARGS=(--features sift --match-cache "$KITCHEN_CACHE")
SYNTH_ARGS=(--features gt --keypoint-noise "$SYNTH_NOISE")

stage_holo40() { holo_pairs; table_runs holo40 "$DATA/hololens-000" "$OUT/pairs/holo-40.csv" "${HOLO_ARGS[@]}"; }
stage_kitchen() { kitchen_pairs; table_runs kitchen "$DATA/7scenes-redkitchen" "$OUT/pairs/kitchen-250.csv" "${KITCHEN_ARGS[@]}"; }
stage_synth() { synth_pairs; table_runs synth "$OUT/demo-room" "$OUT/pairs/synth-20.csv" "${SYNTH_ARGS[@]}"; }

diag_seq() {  # diag_seq SEQ DATASET FEATURE-ARGS...: nerfels diagnose on the first $DIAG_PAIRS pairs PnP solved
  local seq=$1 ds=$2
  shift 2
  local pairs
  pairs=$("$PY" -c "
import json, sys
d = json.load(open('$OUT/$seq/pnp/results.json'))
print(' '.join([p['ref'] + ',' + p['query'] for p in d['pairs'] if p['status'] == 'ok'][:$DIAG_PAIRS]))")
  for m in $DIAG_METHODS; do
    local opts
    opts=$(NO_INV=1 run_opts "$seq" "$m" photo)  # diagnose inverts afresh (no --inversion-cache)
    [ -n "$opts" ] || continue
    for rq in $pairs; do
      local out="$OUT/diag/$seq/$m/${rq/,/-}"
      [ -f "$out/diagnosis.json" ] && continue
      echo "== $(date +%T) $out" >&2
      # shellcheck disable=SC2086
      $NICE $N diagnose "$ds" --ref "${rq%,*}" --query "${rq#*,}" $opts --start gt --slice-n 3 \
        --out "$out" "$@" > /dev/null || echo "!! $out failed" >&2
    done
  done
}

stage_diag() {
  diag_seq holo40 "$DATA/hololens-000" "${HOLO_ARGS[@]}"
  diag_seq kitchen "$DATA/7scenes-redkitchen" "${KITCHEN_ARGS[@]}"
  diag_seq synth "$OUT/demo-room" "${SYNTH_ARGS[@]}"
}

stage_report() {
  "$PY" scripts/drift_table_report.py --out "$OUT"
}

stages=("$@")
[ ${#stages[@]} -gt 0 ] || stages=(holo40 kitchen synth report)
for s in "${stages[@]}"; do
  "stage_$s"
done
