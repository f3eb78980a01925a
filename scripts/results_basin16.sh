#!/usr/bin/env bash
# docs/results.md §3.69: which photometric minimum is lower (the from-truth end or the from-PnP end),
# and can a solve from PnP reach the near-truth one?  (session 16, helper basin16)
#   PARTS=check3 bash scripts/results_basin16.sh   # the saved baselines' first 3 pairs on today's main
#   PARTS=cost   bash scripts/results_basin16.sh   # the cost at truth / PnP / both ends, oracle, holo-150
#   PARTS=nrf22  bash scripts/results_basin16.sh   # the same for the Nerfels' two ends, holo-22
#   PARTS=restart bash scripts/results_basin16.sh  # the oracle's objectives solved again from the other start / end
#   PARTS=nrf22r bash scripts/results_basin16.sh   # the Nerfels, holo-22: the from-PnP objective from the near-truth end / truth
#   PARTS=report bash scripts/results_basin16.sh   # the tables of §3.69
#   PARTS=nrf150 bash scripts/results_basin16.sh   # the Nerfels from PnP on holo-150, then the same
#   PARTS=room   bash scripts/results_basin16.sh   # the control on exact data: the oracle's objectives on the room
#   PARTS=ref22  bash scripts/results_basin16.sh   # holo-22: the truth, PnP and §3.66's per-frame reference scored
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/b16}
B=/work/runs9/base
S15=/work/runs15-saved
O150=$S15/coord/o150
BH=$S15/bstH/bH
H=(../shared/data/hololens-000 --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1
   --no-progress)
HC=(../shared/data/hololens-000 --features sift --match-cache /work/cache/hololens-000-sift)   # cost_at_poses.py
SIM=(--method simulated --option n_select=24)
NRF=(--method nerfels --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens
     --option n_select=24)
BP=(--option brightness=patch --option robust_photo=student-t)
PH=(--option preset=noise --option reprojection=false)
P150=/work/runs9/pairs/holo-150-ok.csv
P22=/work/runs9/pairs/holo-22.csv
first() { head -n $(( $2 + 1 )) "$1" > "$OUT/$(basename "$1" .csv)-first$2.csv"; echo "$OUT/$(basename "$1" .csv)-first$2.csv"; }
# costs OUT ARGS...: scripts/cost_at_poses.py over both objectives (from the truth, from PnP), skipped when
# OUT.json exists; one thread, niced, CPU in OUT.time (`cpu OUT`)
costs() {
  local out=$1; shift
  if [ -s "$out.json" ]; then echo "have $out"; "$PY" scripts/cost_at_poses.py --report "$out.json" > "$out.md"; return; fi
  echo "$(date -u +%T) $out"
  nice -n 10 /usr/bin/time -v -o "$out.time" env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$PWD \
    "$PY" scripts/cost_at_poses.py "$@" --anchor gt --anchor pnp --out "$out.json" > "$out.log" 2>&1
}
agree() { "$PY" /work/notes/agree.py "$@"; }
mkdir -p "$OUT"
for part in ${PARTS:-cost}; do case $part in
check3)
  p150=$(first $P150 3); p22=$(first $P22 3)
  ev "$OUT/c3/sim24-bp-gt" "${H[@]}" --pairs "$p150" "${SIM[@]}" "${PH[@]}" "${BP[@]}" --start gt
  ev "$OUT/c3/sim24-bp-pnp" "${H[@]}" --pairs "$p150" "${SIM[@]}" "${PH[@]}" "${BP[@]}"
  ev "$OUT/c3/nrf24-bp-gt" "${H[@]}" --pairs "$p22" "${NRF[@]}" "${PH[@]}" "${BP[@]}" --start gt
  ev "$OUT/c3/nrf24-bp-pnp" "${H[@]}" --pairs "$p22" "${NRF[@]}" "${PH[@]}" "${BP[@]}"
  ev "$OUT/c3/h150-nrf24-bp-gt" "${H[@]}" --pairs "$p150" "${NRF[@]}" "${PH[@]}" "${BP[@]}" --start gt
  for r in sim24-bp-gt:$O150/sim24-bp-gt sim24-bp-pnp:$O150/sim24-bp-pnp nrf24-bp-gt:$BH/nrf24-bp-gt \
           nrf24-bp-pnp:$BH/nrf24-bp-pnp h150-nrf24-bp-gt:$BH/h150-nrf24-bp-gt; do
    agree "$OUT/c3/${r%%:*}" "${r#*:}" | tail -1
  done ;;
cost)   # the oracle's objectives on holo-150's 102 PnP solves, at the truth, PnP and both saved ends
  costs "$OUT/cost-sim150" "${HC[@]}" --pairs $P150 "${SIM[@]}" "${PH[@]}" "${BP[@]}" \
    --run gt=$O150/sim24-bp-gt --run pnp=$O150/sim24-bp-pnp --pnp $B/H150-pnp ;;
nrf22)  # the Nerfels' objectives on holo-22, at the truth, PnP and both saved ends
  costs "$OUT/cost-nrf22" "${HC[@]}" --pairs $P22 "${NRF[@]}" "${PH[@]}" "${BP[@]}" \
    --run gt=$BH/nrf24-bp-gt --run pnp=$BH/nrf24-bp-pnp --pnp $B/H-pnp ;;
restart) # every third pair: each objective solved again from the other start and the other end
  costs "$OUT/cost-sim150-r3" "${HC[@]}" --pairs $P150 "${SIM[@]}" "${PH[@]}" "${BP[@]}" \
    --run gt=$O150/sim24-bp-gt --run pnp=$O150/sim24-bp-pnp --pnp $B/H150-pnp --every 3 \
    --restart truth --restart pnp --restart end:gt --restart end:pnp ;;
nrf22r) # the Nerfels on holo-22: the from-PnP objective solved again from the near-truth end and the truth
  costs "$OUT/cost-nrf22-r" "${HC[@]}" --pairs $P22 "${NRF[@]}" "${PH[@]}" "${BP[@]}" \
    --run gt=$BH/nrf24-bp-gt --run pnp=$BH/nrf24-bp-pnp --pnp $B/H-pnp --restart end:gt --restart truth ;;
nrf150) # the Nerfels from PnP on holo-150 (no saved run), then both objectives at the four poses
  ev "$OUT/h150-nrf24-bp-pnp" "${H[@]}" --pairs $P150 "${NRF[@]}" "${PH[@]}" "${BP[@]}"
  agree "$BH/h150-nrf24-bp-gt" "$OUT/h150-nrf24-bp-pnp"
  costs "$OUT/cost-nrf150" "${HC[@]}" --pairs $P150 "${NRF[@]}" "${PH[@]}" "${BP[@]}" \
    --run gt=$BH/h150-nrf24-bp-gt --run pnp=$OUT/h150-nrf24-bp-pnp --pnp $B/H150-pnp ;;
room)   # the control (coordinator): the same on the exact room's 20 pairs, where the truth is exact
  R=/work/runs15-saved/bstR/bstR
  costs "$OUT/cost-room" /work/runs9/demo-room --features sift --match-cache /work/cache/demo-room-sift \
    --pairs /work/runs9/pairs/synth-20.csv "${SIM[@]}" "${PH[@]}" "${BP[@]}" \
    --run gt=$R/R-sim24-bp-gt --run pnp=$R/R-sim24-bp-pnp --pnp $B/R-pnp
  "$PY" scripts/cost_at_poses.py --summary "oracle, the room=$OUT/cost-room.json" ;;
ref22)  # the oracle's objectives on holo-22 at the truth, PnP and §3.66's per-frame reference (not certified)
  costs "$OUT/cost-h22-ref" "${HC[@]}" --pairs $P22 "${SIM[@]}" "${PH[@]}" "${BP[@]}" --pnp $B/H-pnp \
    --run gt=$BH/sim24-bp-gt --run ref=/work/runs15/ref/H22-ref-poses.json --run pnpp=$B/H-pnp --a ref --b pnpp
  "$PY" scripts/cost_at_poses.py --report "$OUT/cost-h22-ref.json" --a ref --b pnpp ;;
report)  # §3.69's tables from the JSONs above
  "$PY" scripts/cost_at_poses.py --summary "oracle, holo-150=$OUT/cost-sim150.json" \
    --summary "Nerfels, holo-150=$OUT/cost-nrf150.json" --summary "Nerfels, holo-22=$OUT/cost-nrf22.json"
  for f in cost-sim150-r3 cost-nrf22-r; do "$PY" scripts/cost_at_poses.py --report "$OUT/$f.json" | sed -n '/restart from/,$p'; done
  PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite "$OUT/h150-nrf24-bp-pnp" "$BH/h150-nrf24-bp-gt" --baseline $B/H150-pnp \
    --line 0.75 --out "$OUT/cmp-nrf150-pnp" | tail -12 ;;
*) echo "unknown part $part" >&2; exit 2 ;;
esac; done
