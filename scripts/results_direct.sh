#!/usr/bin/env bash
# Reproduces docs/results.md §3.11 (issue 22): the `direct` method (photometric alignment
# of the reference's RGB-D to the query's colour) and its coverage curve, from 6 patches'
# pixels to every pixel with depth, beside PnP and `dense`, on the pairs and matches of
# §3.6-§3.8 (the same pairs files, SIFT, one --match-cache).
#
# Usage: bash scripts/results_direct.sh [STAGE ...]
#   stages (default: holo40 weak report):
#     holo40   HoloLens, the 40 pairs of `nerfels pairs ... --stride 2 --max-pairs 40 --seed 0`:
#              pnp, dense, then direct for every sample set of $SETS
#     weak     the weak-keypoint regime of §3.7 (SIFT on images downscaled to 135 px, at most 64
#              keypoints; the first 60 pairs of `--stride 1 --max-pairs 150 --seed 0`): the same
#     kitchen  7scenes-redkitchen, the 60 pairs of §3.6 inside the first 250 frames: pnp, dense,
#              direct (default sample set)
#     reproj   direct with --option reprojection=true on holo40, weak and (after kitchen) kitchen
#     report   scripts/direct_report.py: the tables and docs/figures/direct_coverage.png
# Sample sets (run folder names; each adds --option arguments to `--method direct`):
#     p6    --option direct_patches=6  (the paper's 8 x 6 grid)
#     p12   --option direct_patches=12 --option grid=16x12
#     p48   --option direct_patches=48 --option grid=16x12
#     g50 g100 g200 g500 g2000 g8000  --option direct_pixels=N (the gradient selection; g2000 is
#           the default)
#     all   --option direct_pixels=0 (every pixel with valid depth)
# Every eval resumes: rerunning computes only the missing pairs.
set -euo pipefail
DATA=${DATA:-../shared/data}
OUT=${OUT:-runs/direct}
N=${NERFELS:-.venv/bin/nerfels}
PY=${PYTHON:-.venv/bin/python}
WORKERS=${WORKERS:-1}
SETS=${SETS:-p6 p12 p48 g50 g100 g200 g500 g2000 g8000 all}
HOLO_CACHE=${HOLO_CACHE:-/work/cache/hololens-000-sift}
KITCHEN_CACHE=${KITCHEN_CACHE:-/work/cache/7scenes-redkitchen-sift}
WEAK=(--option features_resize_max=135 --option features_max_keypoints=64)

set_opts() {  # set_opts NAME: the --option arguments of a sample set
  case $1 in
    p6) echo "--option direct_patches=6" ;;
    p12) echo "--option direct_patches=12 --option grid=16x12" ;;
    p48) echo "--option direct_patches=48 --option grid=16x12" ;;
    g*) echo "--option direct_pixels=${1#g}" ;;
    all) echo "--option direct_pixels=0" ;;
    *) echo "unknown sample set $1" >&2; return 1 ;;
  esac
}

ev() {  # ev DATASET PAIRS OUTDIR ARGS...: one resumable nerfels eval
  local ds=$1 pairs=$2 out=$3
  shift 3
  echo "== $(date +%T) $out" >&2
  "$N" eval "$ds" --pairs "$pairs" --out "$out" --workers "$WORKERS" --threads 1 --no-progress "$@" > /dev/null
}

curve() {  # curve DATASET PAIRS OUTDIR CACHE [EXTRA...]
  local ds=$1 pairs=$2 out=$3 cache=$4
  shift 4
  ev "$ds" "$pairs" "$out/pnp" --method pnp --features sift --match-cache "$cache" "$@"
  ev "$ds" "$pairs" "$out/dense" --method dense --features sift --match-cache "$cache" "$@"
  for s in $SETS; do
    # shellcheck disable=SC2046
    ev "$ds" "$pairs" "$out/direct-$s" --method direct --features sift --match-cache "$cache" $(set_opts "$s") "$@"
  done
}

holo40_pairs() {
  mkdir -p "$OUT/pairs"
  [ -f "$OUT/pairs/holo-40.csv" ] || "$N" pairs "$DATA/hololens-000" --stride 2 --max-pairs 40 --seed 0 \
    --out "$OUT/pairs/holo-40.csv"
}

weak_pairs() {
  mkdir -p "$OUT/pairs"
  [ -f "$OUT/pairs/holo-150.csv" ] || "$N" pairs "$DATA/hololens-000" --stride 1 --max-pairs 150 --seed 0 \
    --out "$OUT/pairs/holo-150.csv"
  [ -f "$OUT/pairs/holo-150-first60.csv" ] || head -n 61 "$OUT/pairs/holo-150.csv" > "$OUT/pairs/holo-150-first60.csv"
}

stage_holo40() {
  holo40_pairs
  curve "$DATA/hololens-000" "$OUT/pairs/holo-40.csv" "$OUT/holo40" "$HOLO_CACHE"
}

stage_weak() {
  weak_pairs
  curve "$DATA/hololens-000" "$OUT/pairs/holo-150-first60.csv" "$OUT/weak" "$HOLO_CACHE" "${WEAK[@]}"
}

stage_kitchen() {
  mkdir -p "$OUT/pairs"
  if [ ! -f "$OUT/pairs/kitchen-250.csv" ]; then  # as scripts/results_solver.sh's stage kitchen
    "$N" pairs "$DATA/7scenes-redkitchen" --stride 5 --seed 0 --overwrite --out "$OUT/pairs/kitchen-all.csv"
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
  SETS=g2000 curve "$DATA/7scenes-redkitchen" "$OUT/pairs/kitchen-250.csv" "$OUT/kitchen" "$KITCHEN_CACHE"
}

stage_reproj() {
  holo40_pairs
  weak_pairs
  ev "$DATA/hololens-000" "$OUT/pairs/holo-40.csv" "$OUT/holo40/direct-g2000-reproj" --method direct --features sift \
    --match-cache "$HOLO_CACHE" --option reprojection=true
  ev "$DATA/hololens-000" "$OUT/pairs/holo-150-first60.csv" "$OUT/weak/direct-g2000-reproj" --method direct \
    --features sift --match-cache "$HOLO_CACHE" --option reprojection=true "${WEAK[@]}"
  if [ -f "$OUT/pairs/kitchen-250.csv" ]; then  # after the stage kitchen
    ev "$DATA/7scenes-redkitchen" "$OUT/pairs/kitchen-250.csv" "$OUT/kitchen/direct-g2000-reproj" --method direct \
      --features sift --match-cache "$KITCHEN_CACHE" --option reprojection=true
  fi
}

stage_report() {
  "$PY" scripts/direct_report.py --out "$OUT"
}

stages=("$@")
[ ${#stages[@]} -gt 0 ] || stages=(holo40 weak report)
for s in "${stages[@]}"; do
  "stage_$s"
done
