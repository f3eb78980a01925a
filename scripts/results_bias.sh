#!/usr/bin/env bash
# Reproduces docs/results.md §3.16 (issue 20 item 5): the patch models' own bias, one
# candidate cause at a time, each run started at the truth with the photometric term alone
# (--start gt --option reprojection=false), its final error being its drift from the truth.
# The pairs are scripts/results_drift.sh's (run its stages first for the pairs and the synthetic
# room, or let this script build them): synth = its 20 synthetic pairs; holo24 = the 40 HoloLens
# pairs' PnP-solved ones; kitchen = the first 20 of its 60 redkitchen pairs.
#
# Usage: bash scripts/results_bias.sh [STAGE ...]   (stages: synth holo24 kitchen nerfels report)
# (default: synth holo24 kitchen report; nerfels takes hours on 2 shared cores)
set -euo pipefail
DATA=${DATA:-../shared/data}
OUT=${OUT:-runs/drift}
N=${NERFELS:-nerfels}
PY=${PYTHON:-python}
WORKERS=${WORKERS:-1}
HOLO_CACHE=${HOLO_CACHE:-/work/cache/hololens-000-sift}
KITCHEN_CACHE=${KITCHEN_CACHE:-/work/cache/7scenes-redkitchen-sift}
INV_CACHE=${INV_CACHE:-/work/cache/inv-hololens}

run_opts() {  # run_opts NAME: the method and options of one candidate run
  case $1 in
    planar-noise) echo "--method planar --option preset=noise" ;;
    planar-depth) echo "--method planar --option preset=noise --option plane=depth" ;;
    planar-fit) echo "--method planar --option preset=noise --option plane=fit" ;;
    planar-depth-cauchy) echo "--method planar --option preset=noise --option plane=depth --option robust_photo=cauchy" ;;
    planar-depth-affine) echo "--method planar --option preset=noise --option plane=depth --option affine_brightness=true" ;;
    simulated-noise) echo "--method simulated --option preset=noise" ;;
    sim-tau1) echo "--method simulated --option preset=noise --option tau=1.0" ;;
    sim-sharp) echo "--method simulated --option preset=noise --option sigma_scale=0.3 --option sigma_min_px=0.3" ;;
    sim-qblur07) echo "--method simulated --option preset=noise --option query_blur_px=0.7" ;;
    sim-alpha09) echo "--method simulated --option preset=noise --option mask_alpha=0.9" ;;
    sim-iters200) echo "--method simulated --option preset=noise --option iters=200" ;;
    nerfels-noise) echo "--method nerfels --model assets/models/hololens-000/model.pt --option preset=noise --inversion-cache $INV_CACHE" ;;
    nerfels-qblur2) echo "--method nerfels --model assets/models/hololens-000/model.pt --option preset=noise --option query_blur_px=2 --inversion-cache $INV_CACHE" ;;
    *) echo "unknown run $1" >&2; return 1 ;;
  esac
}

ev() {  # ev DATASET PAIRS OUTDIR ARGS...
  local ds=$1 pairs=$2 out=$3
  shift 3
  echo "== $(date +%T) $out" >&2
  nice -n 10 $N eval "$ds" --pairs "$pairs" --out "$out" --workers "$WORKERS" --threads 1 --no-progress "$@" > /dev/null
}

runs() {  # runs DATASET PAIRS SEQ FEATURE-ARGS... -- RUN...
  local ds=$1 pairs=$2 seq=$3
  shift 3
  local feat=()
  while [ "$1" != "--" ]; do feat+=("$1"); shift; done
  shift
  ev "$ds" "$pairs" "$OUT/$seq/pnp" --method pnp "${feat[@]}"
  for r in "$@"; do
    # shellcheck disable=SC2046
    ev "$ds" "$pairs" "$OUT/$seq/$r" $(run_opts "$r") --start gt --option reprojection=false "${feat[@]}"
  done
}

pairs() {  # the pairs files and the synthetic room of scripts/results_drift.sh, built alike
  mkdir -p "$OUT/pairs"
  [ -f "$OUT/synth-s0/scene.json" ] || $N synth "$OUT/synth-s0" --seed 0 --frames 60
  [ -f "$OUT/pairs/synth-s0.csv" ] || $N pairs "$OUT/synth-s0" --stride 1 --max-pairs 100 --seed 0 \
    --out "$OUT/pairs/synth-s0.csv"
  [ -f "$OUT/pairs/synth-s0-20.csv" ] || head -21 "$OUT/pairs/synth-s0.csv" > "$OUT/pairs/synth-s0-20.csv"
  [ -f "$OUT/pairs/holo-40.csv" ] || $N pairs "$DATA/hololens-000" --stride 2 --max-pairs 40 --seed 0 \
    --out "$OUT/pairs/holo-40.csv"
  if [ ! -f "$OUT/pairs/kitchen-250.csv" ]; then
    echo "$OUT/pairs/kitchen-250.csv is missing: run 'bash scripts/results_drift.sh kitchen' (its stage kitchen builds it)" >&2
    exit 2
  fi
}

stage_synth() {
  runs "$OUT/synth-s0" "$OUT/pairs/synth-s0-20.csv" synth --features gt --keypoint-noise 8 -- \
    planar-noise planar-depth planar-fit simulated-noise sim-tau1 sim-sharp sim-qblur07 sim-alpha09 sim-iters200
}

stage_holo24() {
  local f=(--features sift --match-cache "$HOLO_CACHE")
  ev "$DATA/hololens-000" "$OUT/pairs/holo-40.csv" "$OUT/holo/pnp" --method pnp "${f[@]}"
  [ -f "$OUT/pairs/holo-24.csv" ] || "$PY" - "$OUT/holo/pnp/results.json" "$OUT/pairs/holo-40.csv" "$OUT/pairs/holo-24.csv" <<'PYEOF'
import csv, json, sys
ok = {(p["ref"], p["query"]) for p in json.load(open(sys.argv[1]))["pairs"] if p["status"] == "ok"}
rows = list(csv.reader(open(sys.argv[2])))
csv.writer(open(sys.argv[3], "w"), lineterminator="\n").writerows([rows[0]] + [r for r in rows[1:] if (r[0], r[1]) in ok])
PYEOF
  runs "$DATA/hololens-000" "$OUT/pairs/holo-24.csv" holo24 "${f[@]}" -- \
    planar-noise planar-depth planar-fit planar-depth-cauchy planar-depth-affine simulated-noise sim-tau1
}

stage_kitchen() {
  [ -f "$OUT/pairs/kitchen-20.csv" ] || head -21 "$OUT/pairs/kitchen-250.csv" > "$OUT/pairs/kitchen-20.csv"
  runs "$DATA/7scenes-redkitchen" "$OUT/pairs/kitchen-20.csv" kitchen --features sift --match-cache "$KITCHEN_CACHE" -- \
    planar-noise planar-depth planar-fit simulated-noise sim-tau1
}

stage_nerfels() {  # the shipped textured HoloLens Nerfels (slow: hours on 2 shared cores)
  local f=(--features sift --match-cache "$HOLO_CACHE")
  runs "$DATA/hololens-000" "$OUT/pairs/holo-24.csv" holo24 "${f[@]}" -- nerfels-noise
  head -5 "$OUT/pairs/holo-24.csv" > "$OUT/pairs/holo-4.csv"
  runs "$DATA/hololens-000" "$OUT/pairs/holo-4.csv" holo4 "${f[@]}" -- nerfels-qblur2
  # pairs 5-8, in two processes (bias_report.py merges nerfels-qblur2-b and -c into the run)
  for x in b c; do
    local from=$([ $x = b ] && echo 6 || echo 8)
    { head -1 "$OUT/pairs/holo-24.csv"; sed -n "${from},$((from + 1))p" "$OUT/pairs/holo-24.csv"; } > "$OUT/pairs/holo-4$x.csv"
    # shellcheck disable=SC2046
    ev "$DATA/hololens-000" "$OUT/pairs/holo-4$x.csv" "$OUT/holo4/nerfels-qblur2-$x" $(run_opts nerfels-qblur2) \
      --start gt --option reprojection=false "${f[@]}"
  done
}

stage_report() {
  "$PY" scripts/bias_report.py --out "$OUT"
}

pairs
stages=("$@")
[ ${#stages[@]} -gt 0 ] || stages=(synth holo24 kitchen report)
for s in "${stages[@]}"; do
  "stage_$s"
done
