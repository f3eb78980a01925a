#!/usr/bin/env bash
# Reproduces docs/results.md §3.22 (issues 20, 21): the refining methods' default refinement
# against the paper's (Adam, 200 iterations), same pairs, same cached matches and inversions,
# on three sequences:
#   holo    the 22 PnP-solved pairs of the 40 HoloLens pairs (nerfels pairs ../shared/data/hololens-000
#           --stride 2 --max-pairs 40 --seed 0; /work/runs6/holo-22.csv), shipped model;
#   kitchen the first KITCHEN_N (20) pairs of nerfels pairs ../shared/data/7scenes-redkitchen --stride 5
#           --max-pairs 120 --seed 0, shipped model;
#   room    every 45th pair of assets/demo/pairs.csv, the first ROOM_N (20) on the demo room, assets/demo/model.pt,
#           sift-v1 and inversion_crop_size=32 as `nerfels demo`.
#
# Usage: CONFIGS="paper fast" METHODS="nerfels planar" bash scripts/results_defaults.sh [SEQ ...]
#   then: python scripts/defaults_report.py runs/defaults
set -euo pipefail
DATA=${DATA:-../shared/data}
OUT=${OUT:-runs/defaults}
N=${NERFELS:-nerfels}
PY=${PYTHON:-python}
CONFIGS=${CONFIGS:-paper fast}
METHODS=${METHODS:-nerfels nerfels-known planar simulated colour}
HOLO_PAIRS=${HOLO_PAIRS:-/work/runs6/holo-22.csv}
HOLO_CACHE=${HOLO_CACHE:-/work/cache/hololens-000-sift}
KITCHEN_CACHE=${KITCHEN_CACHE:-/work/cache/7scenes-redkitchen-sift}
INV_HOLO=${INV_HOLO:-/work/cache/inv-hololens}
KITCHEN_N=${KITCHEN_N:-20}  # the first N pairs of the 120
ROOM_N=${ROOM_N:-20}  # the first N of the every-45th pairs
mkdir -p "$OUT/pairs"

config_opts() {  # the --option flags of one refinement configuration
  case $1 in
    paper) echo "--option preset=paper" ;;          # Adam, 200 iterations, Eq. 3 as written
    noise) echo "--option preset=noise" ;;          # LM on the noise model, the old stopping rule
    fast) echo "--option preset=fast" ;;            # the default since §3.22
    default|none) echo "" ;;                        # whatever the method's default is
    *) echo "unknown configuration $1" >&2; return 1 ;;
  esac
}

ev() {  # ev SEQ METHOD CONFIG DATASET PAIRS ARGS...
  local seq=$1 method=$2 config=$3 ds=$4 pairs=$5
  shift 5
  local out="$OUT/$seq/$method-$config"
  if grep -q '"complete": true' "$out/results.json" 2>/dev/null && [ -z "${FORCE:-}" ]; then echo "== have $out" >&2; return; fi
  echo "== $(date +%T) $out" >&2
  mkdir -p "$(dirname "$out")"
  # shellcheck disable=SC2046
  /usr/bin/time -f "%U %S" -o "$out.time" nice -n 10 $N eval "$ds" --pairs "$pairs" --method "$method" --out "$out" \
    --workers 1 --threads 1 --no-progress --overwrite $(config_opts "$config") "$@" > /dev/null
}

model_args() {  # model_args SEQ METHOD
  local seq=$1 method=$2
  case $method in nerfels|nerfels-known) ;; *) return ;; esac
  case $seq in
    holo) echo "--model assets/models/hololens-000/model.pt" ;;
    kitchen) echo "--model assets/models/7scenes-redkitchen/model.pt" ;;
    room) echo "--model assets/demo/model.pt" ;;
  esac
  if [ "$method" = nerfels ]; then
    case $seq in
      holo) echo "--inversion-cache $INV_HOLO" ;;
      kitchen) echo "--inversion-cache $OUT/inv-kitchen" ;;
      room) echo "--inversion-cache $OUT/inv-room --option inversion_crop_size=32" ;;
    esac
  fi
}

seq_args() {  # seq_args SEQ: dataset, pairs, features
  case $1 in
    holo) echo "$DATA/hololens-000 $HOLO_PAIRS --features sift --match-cache $HOLO_CACHE" ;;
    kitchen)
      [ -f "$OUT/pairs/kitchen-120.csv" ] || $N pairs "$DATA/7scenes-redkitchen" --stride 5 --max-pairs 120 --seed 0 \
        --out "$OUT/pairs/kitchen-120.csv" >&2
      head -$((KITCHEN_N + 1)) "$OUT/pairs/kitchen-120.csv" > "$OUT/pairs/kitchen-$KITCHEN_N.csv"
      echo "$DATA/7scenes-redkitchen $OUT/pairs/kitchen-$KITCHEN_N.csv --features sift --match-cache $KITCHEN_CACHE" ;;
    room)
      awk -F, 'NR == 1 || NR % 45 == 2' assets/demo/pairs.csv | head -$((ROOM_N + 1)) > "$OUT/pairs/room-$ROOM_N.csv"
      "$PY" -c "import nerfels; nerfels.demo_scene('$OUT/room-scene')" >&2  # not under $OUT/room: a re-render clears it
      echo "$OUT/room-scene $OUT/pairs/room-$ROOM_N.csv --features sift-v1 --match-cache $OUT/match-room" ;;
  esac
}

SEQS=("$@")
[ ${#SEQS[@]} -gt 0 ] || SEQS=(holo kitchen room)
for seq in "${SEQS[@]}"; do
  # shellcheck disable=SC2046
  set -- $(seq_args "$seq")
  ds=$1 pairs=$2
  shift 2
  feat=("$@")
  # shellcheck disable=SC2046
  ev "$seq" pnp none "$ds" "$pairs" "${feat[@]}" || true
  for method in $METHODS; do
    for config in $CONFIGS; do
      # shellcheck disable=SC2046
      ev "$seq" "$method" "$config" "$ds" "$pairs" "${feat[@]}" $(model_args "$seq" "$method")
    done
  done
done
