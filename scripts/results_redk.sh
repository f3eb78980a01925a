#!/usr/bin/env bash
# docs/results.md §3.67 (session 15, helper redk): why redkitchen's Nerfels do not follow redkitchen's
# oracle.  Per patch at the truth, 24 patches, the same keypoints for both renderers
# (scripts/redk_patches.py): kitchen-20 (19 PnP solves) and, as the control where the Nerfels do
# follow the oracle, holo-22's first 10 pairs; then on kitchen-20 LM from the truth with the rows
# outside the oracle's coverage dropped (`refine ... masked`) and the oracle on the Nerfels' centres
# and pixels (`oracle-on-N`); then 200 LM iterations instead of the preset's 50 from the truth on
# kitchen-20 (`ev`, both renderers), compared
# with session 14's saved runs (/work/runs14-saved/nselpatch/np14/K-{nrf,sim}24-gt; their first 3
# pairs reproduced bit for bit by `refine ... plain`).
#   bash scripts/results_redk.sh [collect] [refine] [options] [report]     (all when no argument; resumable)
set -euo pipefail
source "$(dirname "$0")/runs.sh"
OUT=${OUT:-runs/redk}
WHAT=${*:-collect refine options report}
mkdir -p "$OUT"
D=../shared/data; P=/work/runs9/pairs; S14=/work/runs14-saved/nselpatch/np14; N22=/work/runs14-saved/nsel22/n22
KM=(--model assets/models/7scenes-redkitchen/model.pt --match-cache /work/cache/7scenes-redkitchen-sift
    --inversion-cache /work/cache/inv-kitchen --n 24)
HM=(--model assets/models/hololens-000/model.pt --match-cache /work/cache/hololens-000-sift
    --inversion-cache /work/cache/inv-hololens --n 24)
RP=(nice -n 10 env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$PWD "$PY" scripts/redk_patches.py)
KIT=("$D/7scenes-redkitchen" --pairs "$P/kitchen-20.csv" --match-cache /work/cache/7scenes-redkitchen-sift
     --workers 1 --threads 1 --no-progress --features sift)
KNRF=(--method nerfels --model assets/models/7scenes-redkitchen/model.pt --inversion-cache /work/cache/inv-kitchen)
GT=(--start gt --option preset=noise --option reprojection=false --option n_select=24)
head -11 "$P/holo-22.csv" > "$OUT/holo-10.csv"
head -4 "$P/kitchen-20.csv" > "$OUT/k3.csv"
has() { [[ " $WHAT " == *" $1 "* ]]; }

if has collect; then
  "${RP[@]}" "$D/7scenes-redkitchen" "$P/kitchen-20.csv" "$OUT/K24.jsonl" "${KM[@]}"
  "${RP[@]}" "$D/hololens-000" "$OUT/holo-10.csv" "$OUT/H24.jsonl" "${HM[@]}"
fi
if has refine; then
  [[ -f "$OUT/Kref3/plain/results.json" ]] || "${RP[@]}" refine "$D/7scenes-redkitchen" "$OUT/k3.csv" "$OUT/Kref3" "${KM[@]}"
  [[ -f "$OUT/Kref/masked/results.json" ]] || "${RP[@]}" refine "$D/7scenes-redkitchen" "$P/kitchen-20.csv" "$OUT/Kref" \
    "${KM[@]}" --variants masked,oracle-on-N
fi
if has options; then
  # session 14's from-the-truth runs stop at the noise preset's 50 LM iterations on 12 (Nerfels) and
  # 18 (oracle) of 19 pairs: the same with 200
  ev "$OUT/K-sim24-it200-gt" "${KIT[@]}" --method simulated "${GT[@]}" --option iters=200
  ev "$OUT/K-nrf24-it200-gt" "${KIT[@]}" "${KNRF[@]}" "${GT[@]}" --option iters=200
  # the inversion: the `depth` preset (16 steps of 512 rays against depth-lean's 4 of 256), on the
  # first 10 pairs only (cut for the session's time)
  head -11 "$P/kitchen-20.csv" > "$OUT/kitchen-10.csv"
  ev "$OUT/K10-nrf24-depth-gt" "$D/7scenes-redkitchen" --pairs "$OUT/kitchen-10.csv" "${KIT[@]:3}" "${KNRF[@]}" \
    "${GT[@]}" --option inversion_preset=depth
  "${RP[@]}" "$D/7scenes-redkitchen" "$OUT/kitchen-10.csv" "$OUT/K10depth.jsonl" "${KM[@]}" --option inversion_preset=depth
fi
if has report; then
  "${RP[@]}" --report "$OUT/K24.jsonl" --drift "N24=$S14/K-nrf24-gt" --drift "S24=$S14/K-sim24-gt" \
    --drift "N6=$S14/K-nrf6-gt" --drift "S6=$S14/K-sim6-gt" --drift "Nmasked=$OUT/Kref/masked" \
    --drift "SonN=$OUT/Kref/oracle-on-N" --drift "PnP=/work/runs9/base/K-pnp" --drift "N24it200=$OUT/K-nrf24-it200-gt" \
    --drift "Sit200=$OUT/K-sim24-it200-gt" --pnp /work/runs9/base/K-pnp
  "${RP[@]}" --report "$OUT/H24.jsonl" --drift "N24=$N22/n24-gt" --drift "S24=$S14/H-sim24-gt" \
    --drift "N6=$N22/n6-gt" --drift "S6=$S14/H-sim6-gt" \
    --pnp /work/runs9/base/H-pnp
  N=(env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite)
  # the first 10 pairs, the default inversion against the `depth` preset's
  head -10 "$OUT/K24.jsonl" > "$OUT/K24-first10.jsonl"   # the same 10 pairs, the default inversion
  "${RP[@]}" --report "$OUT/K24-first10.jsonl" --drift "N24=$S14/K-nrf24-gt" --drift "S24=$S14/K-sim24-gt"
  "${RP[@]}" --report "$OUT/K10depth.jsonl" --drift "N24=$OUT/K10-nrf24-depth-gt" --drift "S24=$S14/K-sim24-gt" \
    --drift "N24default=$S14/K-nrf24-gt"
  "${N[@]}" "$OUT/Kref/masked" "$OUT/Kref/oracle-on-N" "$S14/K-sim24-gt" --baseline "$S14/K-nrf24-gt" \
    --out "$OUT/cmp-K-nrf24" > /dev/null
  "${N[@]}" "$OUT/Kref/oracle-on-N" --baseline "$S14/K-sim24-gt" --out "$OUT/cmp-K-foot" > /dev/null
  "${N[@]}" "$OUT/Kref/oracle-on-N" --baseline "$OUT/Kref/masked" --out "$OUT/cmp-K-masked" > /dev/null
  "${N[@]}" "$OUT/K-nrf24-it200-gt" --baseline "$S14/K-nrf24-gt" --out "$OUT/cmp-K-nrf-it200" > /dev/null
  "${N[@]}" "$OUT/K-sim24-it200-gt" --baseline "$S14/K-sim24-gt" --out "$OUT/cmp-K-sim-it200" > /dev/null
  "${N[@]}" "$OUT/K-sim24-it200-gt" "$S14/K-sim24-gt" --baseline "$OUT/K-nrf24-it200-gt" --out "$OUT/cmp-K-it200" > /dev/null
  "${N[@]}" "$OUT/K-nrf24-it200-gt" "$OUT/K-sim24-it200-gt" "$S14/K-nrf24-gt" "$S14/K-sim24-gt" \
    --baseline /work/runs9/base/K-pnp --out "$OUT/cmp-K-pnp" > /dev/null
  [[ ! -f "$OUT/K10-nrf24-depth-gt/results.json" ]] || "${N[@]}" "$OUT/K10-nrf24-depth-gt" --baseline "$S14/K-nrf24-gt" \
    --out "$OUT/cmp-K-depth" > /dev/null
  for r in K-sim24-it200-gt K-nrf24-it200-gt K10-nrf24-depth-gt; do echo "$r: $(cpu "$OUT/$r") CPU s over the 20 pairs"; done
  for c in cmp-K-nrf24 cmp-K-foot cmp-K-masked cmp-K-nrf-it200 cmp-K-sim-it200 cmp-K-it200 cmp-K-pnp cmp-K-depth; do
    [[ -f "$OUT/$c/table.md" ]] || continue
    echo "== $c"; sed -n '/^| run |  | pairs/,$p' "$OUT/$c/table.md" | grep -E '^\| |Holm'
  done
fi
