#!/usr/bin/env bash
# The data-side cause probes of docs/results.md §3.18 (issue 20 item 5): `direct` started at the
# truth with the photometric term alone (--start gt --option reprojection=false) on the pairs and
# matches of scripts/results_drift_table.sh (run its stages first: they make the pairs files, the
# demo room and the PnP runs), one option changed at a time:
#   edge01    --option depth_edge=0.01   (a stricter depth-edge mask: occlusion / depth edges)
#   levels1   --option levels=1          (no pyramid: the query resampled at full resolution only)
#   levels2   --option levels=2
#   noaffine  --option affine_brightness=false   (exposure: no per-frame gain / bias at all)
#   huber     --option robust=huber
# Usage: bash scripts/results_causes.sh [SEQ ...]   (holo40 kitchen synth; every eval resumes)
set -euo pipefail
OUT=${OUT:-runs/drift-table}
DATA=${DATA:-../shared/data}
N=${NERFELS:-nerfels}
PROBES=${PROBES:-edge01 levels1 levels2 noaffine}
probe_opts() {
  case $1 in
    edge01) echo "--option depth_edge=0.01" ;;
    levels1) echo "--option levels=1" ;;
    levels2) echo "--option levels=2" ;;
    noaffine) echo "--option affine_brightness=false" ;;
    huber) echo "--option robust=huber" ;;
    *) echo "unknown probe $1" >&2; return 1 ;;
  esac
}
seq_args() {
  case $1 in
    holo40) echo "$DATA/hololens-000 --pairs $OUT/pairs/holo-40.csv --features sift --match-cache /work/cache/hololens-000-sift" ;;
    kitchen) echo "$DATA/7scenes-redkitchen --pairs $OUT/pairs/kitchen-250.csv --features sift --match-cache /work/cache/7scenes-redkitchen-sift" ;;
    synth) echo "$OUT/demo-room --pairs $OUT/pairs/synth-20.csv --features gt --keypoint-noise 8" ;;
  esac
}
seqs=("$@")
[ ${#seqs[@]} -gt 0 ] || seqs=(holo40 kitchen synth)
for s in "${seqs[@]}"; do
  for p in $PROBES; do
    out=$OUT/$s/causes/direct-$p
    if [ -f "$out/results.json" ] && grep -q '"complete": true' "$out/results.json"; then continue; fi
    echo "== $(date +%T) $out" >&2
    # shellcheck disable=SC2046
    nice -n 10 $N eval $(seq_args "$s") --method direct --start gt --option reprojection=false $(probe_opts "$p") \
      --out "$out" --workers 1 --threads 1 --no-progress > /dev/null || echo "!! $out failed" >&2
  done
done
