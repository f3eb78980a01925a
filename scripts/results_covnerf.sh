#!/usr/bin/env bash
# Reproduces docs/results.md §3.33 (issue 20's goals with coverage-placed Nerfels, session 9).
# Every run is one `nerfels eval --workers 1 --threads 1 --no-progress` under nice 10, timed by
# /usr/bin/time into RUN.time (user + sys: the CPU seconds of the tables); report with
# scripts/covnerf_report.py (one line each at the end).
#
# Usage: bash scripts/results_covnerf.sh [STAGE ...]
#   weak   §3.7's weak keypoints: the first 60 pairs of the 150-pair file, SIFT on 135 px with at
#          most 64 keypoints; PnP on the 60, then every refining run on the 23 pairs PnP solves
#   H K S  from PnP on holo-22, kitchen-20, synth-20 (/work/runs9/pairs): the defaults
#          (6 keypoint Nerfels, preset fast) and 12 coverage Nerfels with photo_weight=chi2
#   HG     from the truth, photometric only (preset=noise, reprojection=false), holo-22
set -euo pipefail
OUT=${OUT:-runs/cn}
N=${NERFELS:-nerfels}
PAIRS=${PAIRS:-/work/runs9/pairs}
BASE=${BASE:-/work/runs9/base}   # the shared PnP runs of holo-22, kitchen-20, synth-20
NSEL=${NSEL:-12}

q() {  # q NAME ARGS...: one eval into $OUT/NAME, timed
  local name=$1
  shift
  mkdir -p "$OUT/$(dirname "$name")"
  echo "== $(date -u +%T) $name" >&2
  nice -n 10 /usr/bin/time -f "%U user %S sys %e wall" -o "$OUT/$name.time" \
    $N eval "$@" --workers 1 --threads 1 --no-progress --out "$OUT/$name" > "$OUT/$name.log" 2>&1
}

W="../shared/data/hololens-000 --features sift --option features_resize_max=135 --option features_max_keypoints=64
   --match-cache /work/cache/hololens-000-sift-weak"
NM="--method nerfels --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens-weak"
COV="--option strategy=coverage"

stage_weak() {
  # shellcheck disable=SC2086
  q weak/pnp $W --pairs "$PAIRS/holo-150-first60.csv" --method pnp
  python - "$OUT/weak/pnp/results.json" "$PAIRS/holo-150-first60.csv" "$OUT/weak-solved.csv" <<'EOF'
import csv, json, sys
ok = {(p["ref"], p["query"]) for p in json.load(open(sys.argv[1]))["pairs"] if p["status"] == "ok"}
rows = list(csv.DictReader(open(sys.argv[2])))
with open(sys.argv[3], "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(r for r in rows if (r["ref"], r["query"]) in ok)
EOF
  local S="--pairs $OUT/weak-solved.csv"
  # shellcheck disable=SC2086
  {
    q weak/nerfels-cov-n24 $W $S $NM $COV --option n_select=24
    q weak/nerfels-cov-n12-chi2 $W $S $NM $COV --option n_select=12 --option photo_weight=chi2
    q weak/nerfels-kp-chi2 $W $S $NM --option photo_weight=chi2
    q weak/nerfels-cov-n12 $W $S $NM $COV --option n_select=12
    q weak/nerfels-kp $W $S $NM
    q weak/simulated-kp $W $S --method simulated
  }
  python scripts/covnerf_report.py "$OUT/weak/pnp" "$OUT"/weak/*-*/
}

H="../shared/data/hololens-000 --pairs $PAIRS/holo-22.csv --features sift --match-cache /work/cache/hololens-000-sift"
K="../shared/data/7scenes-redkitchen --pairs $PAIRS/kitchen-20.csv --features sift
   --match-cache /work/cache/7scenes-redkitchen-sift"
S="/work/runs9/demo-room --pairs $PAIRS/synth-20.csv --features gt --keypoint-noise 8"
HM="--method nerfels --model assets/models/hololens-000/model.pt"
KM="--method nerfels --model assets/models/7scenes-redkitchen/model.pt --inversion-cache /work/cache/inv-kitchen-covnerf"
SM="--method nerfels --model assets/demo/model.pt --inversion-cache /work/cache/inv-room-covnerf"
C="--option strategy=coverage --option n_select=$NSEL --option photo_weight=chi2"
G="--start gt --option preset=noise --option reprojection=false"

# shellcheck disable=SC2086
stage_H() {
  q H/nerfels-cov-n$NSEL-chi2 $H $HM --inversion-cache /work/cache/inv-hololens-weak $C
  q H/nerfels-kp $H $HM --inversion-cache /work/cache/inv-hololens
  python scripts/covnerf_report.py "$BASE/H-pnp" "$OUT"/H/*/
}
# shellcheck disable=SC2086
stage_K() {
  q K/nerfels-cov-n$NSEL-chi2 $K $KM $C
  q K/nerfels-kp $K $KM
  python scripts/covnerf_report.py "$BASE/K-pnp" "$OUT"/K/*/
}
# shellcheck disable=SC2086
stage_S() {
  q S/nerfels-cov-n$NSEL-chi2 $S $SM $C
  q S/nerfels-kp $S $SM
  python scripts/covnerf_report.py "$BASE/S-pnp" "$OUT"/S/*/
}
# shellcheck disable=SC2086
stage_HG() {
  q HG/nerfels-cov-n$NSEL-chi2 $H $HM --inversion-cache /work/cache/inv-hololens-weak $C $G
  python scripts/covnerf_report.py --gt "$BASE/H-pnp" "$OUT"/HG/*/ "$BASE/H-nerfels-gt"
}

for stage in "${@:-weak H K S HG}"; do
  for s in $stage; do "stage_$s"; done
done
