#!/usr/bin/env bash
# Reproduces docs/results.md §3.13 (issue 20): the photometric term alone, started at the
# ground truth (--start gt --option reprojection=false), dense (`direct`, gradient-selected
# pixels) against the six keypoint patches (`direct_patches=6`, `planar` with the noise
# preset), each method's final error being its drift from the truth, beside PnP's own error.
#
# Usage: bash scripts/results_drift.sh [STAGE ...]
#   stages (default: holo40 report):
#     holo40   HoloLens, the 40 pairs of `nerfels pairs ... --stride 2 --max-pairs 40 --seed 0`
#              (§3.6), SIFT, the shared match cache: pnp, then the four drift runs
#     kitchen  7scenes-redkitchen, the 60 pairs of §3.6 inside the first 250 frames (built as
#              scripts/results_direct.sh builds them): the same
#     synth    the synthetic room of §3.1/§3.6 (`nerfels synth ... --seed 0 --frames 60`, the first 20
#              pairs of `nerfels pairs ... --stride 1 --max-pairs 100 --seed 0`), `gt` matches with
#              $SYNTH_NOISE px of keypoint noise (PnP's error for scale; the photometric runs never
#              read the keypoints except direct_patches=6's patch centres and planar's patches)
#     report   scripts/drift_report.py: the tables
# Drift runs (folder names):
#     direct-g2000  --method direct                                 (default: 2000 px)
#     direct-g500   --method direct --option direct_pixels=500
#     direct-p6     --method direct --option direct_patches=6       (the six keypoint patches' pixels)
#     planar-noise  --method planar --option preset=noise            (LM to convergence)
#     direct-p12, direct-p48  --option direct_patches=12|48 --option grid=16x12 (more patches;
#                   not in the default RUNS: RUNS="direct-p12 direct-p48" PNP_RUNS=" " ... holo40)
# each with --start gt --option reprojection=false; and, to see whether the photometric minimum
# is one point whatever the start, the runs of $PNP_RUNS again from the PnP pose (the same
# options without --start gt) under from-pnp/.  Every eval resumes.
set -euo pipefail
DATA=${DATA:-../shared/data}
OUT=${OUT:-runs/drift}
N=${NERFELS:-nerfels}  # a command line: NERFELS="python -m nerfels.cli" works too
PY=${PYTHON:-python}
WORKERS=${WORKERS:-1}
RUNS=${RUNS:-direct-g2000 direct-g500 direct-p6 planar-noise}
PNP_RUNS=${PNP_RUNS:-direct-g2000 direct-p6}
HOLO_CACHE=${HOLO_CACHE:-/work/cache/hololens-000-sift}
KITCHEN_CACHE=${KITCHEN_CACHE:-/work/cache/7scenes-redkitchen-sift}
SYNTH_NOISE=${SYNTH_NOISE:-8}

run_opts() {  # run_opts NAME: the method and --option arguments of a drift run
  case $1 in
    direct-g2000) echo "--method direct" ;;
    direct-g500) echo "--method direct --option direct_pixels=500" ;;
    direct-p6) echo "--method direct --option direct_patches=6" ;;
    direct-p12) echo "--method direct --option direct_patches=12 --option grid=16x12" ;;
    direct-p48) echo "--method direct --option direct_patches=48 --option grid=16x12" ;;
    planar-noise) echo "--method planar --option preset=noise" ;;
    *) echo "unknown drift run $1" >&2; return 1 ;;
  esac
}

ev() {  # ev DATASET PAIRS OUTDIR ARGS...: one resumable nerfels eval
  local ds=$1 pairs=$2 out=$3
  shift 3
  echo "== $(date +%T) $out" >&2
  nice -n 10 $N eval "$ds" --pairs "$pairs" --out "$out" --workers "$WORKERS" --threads 1 --no-progress "$@" > /dev/null
}

drift() {  # drift DATASET PAIRS OUTDIR FEATURE-ARGS...
  local ds=$1 pairs=$2 out=$3
  shift 3
  ev "$ds" "$pairs" "$out/pnp" --method pnp "$@"
  for r in $RUNS; do
    # shellcheck disable=SC2046
    ev "$ds" "$pairs" "$out/$r" $(run_opts "$r") --start gt --option reprojection=false "$@"
  done
  for r in $PNP_RUNS; do
    # shellcheck disable=SC2046
    ev "$ds" "$pairs" "$out/from-pnp/$r" $(run_opts "$r") --option reprojection=false "$@"
  done
}

stage_holo40() {
  mkdir -p "$OUT/pairs"
  [ -f "$OUT/pairs/holo-40.csv" ] || $N pairs "$DATA/hololens-000" --stride 2 --max-pairs 40 --seed 0 \
    --out "$OUT/pairs/holo-40.csv"
  drift "$DATA/hololens-000" "$OUT/pairs/holo-40.csv" "$OUT/holo40" --features sift --match-cache "$HOLO_CACHE"
}

stage_kitchen() {
  mkdir -p "$OUT/pairs"
  if [ ! -f "$OUT/pairs/kitchen-250.csv" ]; then  # as scripts/results_direct.sh's stage kitchen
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
  drift "$DATA/7scenes-redkitchen" "$OUT/pairs/kitchen-250.csv" "$OUT/kitchen" --features sift \
    --match-cache "$KITCHEN_CACHE"
}

stage_synth() {
  local synth=$OUT/synth-s0
  mkdir -p "$OUT/pairs"
  [ -f "$synth/scene.json" ] || $N synth "$synth" --seed 0 --frames 60
  [ -f "$OUT/pairs/synth-s0.csv" ] || $N pairs "$synth" --stride 1 --max-pairs 100 --seed 0 \
    --out "$OUT/pairs/synth-s0.csv"
  [ -f "$OUT/pairs/synth-s0-20.csv" ] || head -21 "$OUT/pairs/synth-s0.csv" > "$OUT/pairs/synth-s0-20.csv"
  drift "$synth" "$OUT/pairs/synth-s0-20.csv" "$OUT/synth" --features gt --keypoint-noise "$SYNTH_NOISE"
}

stage_report() {
  "$PY" scripts/drift_report.py --out "$OUT"
}

stages=("$@")
[ ${#stages[@]} -gt 0 ] || stages=(holo40 report)
for s in "${stages[@]}"; do
  "stage_$s"
done
