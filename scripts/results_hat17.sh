#!/usr/bin/env bash
# docs/results.md §3.73: how large is the truth's own error?  An N-cornered hat over the truth, PnP,
# depth-free relative poses (ALIKED + LightGlue, SIFT) and PnP on ALIKED (session 17, helper hat17).
#   PARTS=collect bash scripts/results_hat17.sh   # every match and PnP pose (gt_floor.py collect): room, room-100, holo-150 ok, kitchen-20
#   PARTS=check3  bash scripts/results_hat17.sh   # the saved photometric runs' first 3 pairs on today's main
#   PARTS=room    bash scripts/results_hat17.sh   # the control on exact data: synth-20 (with the photometric ends)
#   PARTS=room100 bash scripts/results_hat17.sh   # the control on 100 room pairs (synth-20's draw with --max-pairs 100)
#   PARTS=holo    bash scripts/results_hat17.sh   # HoloLens holo-150's 102 PnP solves, with the oracle and Nerfels ends
#   PARTS=holo490 bash scripts/results_hat17.sh   # the same base with the depth-free poses read through fx = fy = 490 px
#   PARTS=kitchen bash scripts/results_hat17.sh   # redkitchen kitchen-20 (19 PnP solves)
#   PARTS=holorev bash scripts/results_hat17.sh   # holo with a second depth source: PnP on the reversed pairs (the query's depth), inverted
#   PARTS=table   bash scripts/results_hat17.sh   # the tables of §3.73 from the JSON files
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/h17}
B=/work/runs9/base
S15=/work/runs15-saved
O150=$S15/coord/o150
BH=$S15/bstH/bH
BR=$S15/bstR/bstR
ROOM=/work/runs9/demo-room
HOLO=../shared/data/hololens-000
KIT=/work/shared/data/7scenes-redkitchen
P150=/work/runs9/pairs/holo-150-ok.csv
NP="nice -n 10 env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$PWD"
mkdir -p "$OUT" "$OUT/pairs"
# collect NAME DATASET PAIRS FEATURES CACHE: gt_floor.py collect, skipped when OUT/NAME-data.npz exists
collect() {
  [ -f "$OUT/$1-data.npz" ] && { echo "have $OUT/$1-data.npz"; return; }
  echo "$(date -u +%T) collect $1"
  $NP /usr/bin/time -v -o "$OUT/$1.time" "$PY" scripts/gt_floor.py collect "$2" "$3" "$OUT/$1-data.npz" \
    --features "$4" --match-cache "$5" > "$OUT/$1.log" 2>&1
}
# hat NAME DATASET PAIRS ARGS...: scripts/cornered_hat.py, skipped when OUT/NAME.json exists
hat() {
  local name=$1 ds=$2 pairs=$3; shift 3
  [ -f "$OUT/$name.json" ] && { echo "have $OUT/$name.json"; return; }
  echo "$(date -u +%T) hat $name"
  $NP /usr/bin/time -v -o "$OUT/$name.time" "$PY" scripts/cornered_hat.py "$ds" "$pairs" "$@" --label "$name" \
    --out "$OUT/$name.json" --png "$OUT/$name.png" > "$OUT/$name.log" 2>&1
  tail -4 "$OUT/$name.log"
}
first() { head -n $(( $2 + 1 )) "$1" > "$OUT/pairs/$(basename "$1" .csv)-first$2.csv"; echo "$OUT/pairs/$(basename "$1" .csv)-first$2.csv"; }
# the depth-free and ALIKED-PnP estimators, and the shared inputs: P and E_sift share the SIFT matches,
# P and P_aliked the reference depth, E_aliked and P_aliked the ALIKED matches
BASE=(--base T,P,E_aliked,E_sift,P_aliked --shared P~E_sift --shared P~P_aliked --shared E_aliked~P_aliked
      --combine P,E_aliked,E_sift --metric T,P,P_aliked)
# a photometric end from the truth shares the start with T and the depth with P, P_aliked; one from PnP
# (photometric only, or the joint defaults) shares the start and the depth with P (so the SIFT matches with E_sift)
ENDS_SHARED=(--shared O_gt~T --shared O_gt~P --shared O_gt~P_aliked --shared O_pnp~P --shared O_pnp~P_aliked
             --shared O_pnp~E_sift --shared O_def~P --shared O_def~P_aliked --shared O_def~E_sift
             --shared N_gt~T --shared N_gt~P --shared N_gt~P_aliked --shared N_def~P --shared N_def~P_aliked
             --shared N_def~E_sift)
for part in ${PARTS:-room}; do case $part in
collect)
  [ -f "$OUT/pairs/synth-100.csv" ] || $NP "$PY" -m nerfels.cli pairs $ROOM --stride 1 --max-pairs 100 --seed 0 \
    --out "$OUT/pairs/synth-100.csv" > /dev/null 2>&1   # its first 20 rows are synth-20's
  collect R-sift $ROOM /work/runs9/pairs/synth-20.csv sift /work/cache/demo-room-sift
  collect R-al $ROOM /work/runs9/pairs/synth-20.csv aliked+lightglue $OUT/cache/demo-room-aliked+lightglue
  collect H-sift $HOLO $P150 sift /work/cache/hololens-000-sift
  collect H-al $HOLO $P150 aliked+lightglue $OUT/cache/hololens-000-aliked+lightglue
  collect R100-sift $ROOM "$OUT/pairs/synth-100.csv" sift /work/cache/demo-room-sift
  collect R100-al $ROOM "$OUT/pairs/synth-100.csv" aliked+lightglue $OUT/cache/demo-room-aliked+lightglue
  collect K-sift $KIT /work/runs9/pairs/kitchen-20.csv sift /work/cache/7scenes-redkitchen-sift
  collect K-al $KIT /work/runs9/pairs/kitchen-20.csv aliked+lightglue $OUT/cache/7scenes-redkitchen-aliked+lightglue ;;
check3)
  H=($HOLO --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress)
  PH=(--option preset=noise --option reprojection=false)
  BP=(--option brightness=patch --option robust_photo=student-t --option n_select=24)
  NRF=(--method nerfels --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens)
  p150=$(first $P150 3)
  ev "$OUT/c3/sim24-bp-gt" "${H[@]}" --pairs "$p150" --method simulated "${PH[@]}" "${BP[@]}" --start gt
  ev "$OUT/c3/h150-nrf24-bp-gt" "${H[@]}" --pairs "$p150" "${NRF[@]}" "${PH[@]}" "${BP[@]}" --start gt
  ev "$OUT/c3/h150-nrf24-bp-def" "${H[@]}" --pairs "$p150" "${NRF[@]}" "${BP[@]}"
  for r in sim24-bp-gt:$O150/sim24-bp-gt h150-nrf24-bp-gt:$BH/h150-nrf24-bp-gt h150-nrf24-bp-def:$BH/h150-nrf24-bp-def; do
    "$PY" /work/notes/agree.py "$OUT/c3/${r%%:*}" "${r#*:}" | tail -1
  done
  # collect's PnP poses against the saved PnP runs (the same matches and seed: bit-identical expected)
  $NP "$PY" - "$OUT" <<'EOF'
import json, sys
import numpy as np
out = sys.argv[1]
for npz, run in (("R-sift", "/work/runs9/base/R-pnp"), ("R100-sift", "/work/runs9/base/R-pnp"),
                 ("H-sift", "/work/runs9/base/H150-pnp"), ("K-sift", "/work/runs9/base/K-pnp")):
    try:
        z = np.load(f"{out}/{npz}-data.npz")
    except FileNotFoundError:
        print(f"{npz}: not collected yet (PARTS=collect)")
        continue
    pnp = {(p["ref"], p["query"]): np.asarray(p["T_query_ref"]) for p in json.load(open(f"{run}/results.json"))["pairs"]
           if p["status"] == "ok"}
    d = [np.abs(z[f"p{k}_T_pnp"] - pnp[tuple(str(x) for x in z[f"p{k}_names"])]).max()
         for k in range(int(z["n"])) if f"p{k}_T_pnp" in z.files and tuple(str(x) for x in z[f"p{k}_names"]) in pnp]
    print(f"{npz} vs {run}: {len(d)} common pairs, max |dT| = {max(d):.3g}")
EOF
  ;;
room)
  hat room $ROOM /work/runs9/pairs/synth-20.csv --run P=$B/R-pnp/results.json \
    --run O_gt=$BR/R-sim24-bp-gt/results.json --run O_pnp=$BR/R-sim24-bp-pnp/results.json \
    --run O_def=$BR/R-sim24-bp-def/results.json --run N_gt=$BR/R-nrf24-bp-gt/results.json \
    --run N_def=$BR/R-nrf24-bp-def/results.json \
    --depth-free aliked=$OUT/R-al-data.npz --depth-free sift=$OUT/R-sift-data.npz --pnp-of aliked=$OUT/R-al-data.npz \
    "${BASE[@]}" --extra O_gt,O_pnp,O_def,N_gt,N_def "${ENDS_SHARED[@]}" ;;
room100)
  # P is collect's PnP (bit-identical to R-pnp on the first 20: check3)
  hat room100 $ROOM "$OUT/pairs/synth-100.csv" \
    --depth-free aliked=$OUT/R100-al-data.npz --depth-free sift=$OUT/R100-sift-data.npz \
    --pnp-of aliked=$OUT/R100-al-data.npz --pnp-of sift=$OUT/R100-sift-data.npz \
    --base T,P_sift,E_aliked,E_sift,P_aliked --pnp P_sift --shared P_sift~E_sift --shared P_sift~P_aliked \
    --shared E_aliked~P_aliked --combine P_sift,E_aliked,E_sift --metric T,P_sift,P_aliked ;;
holo)
  hat holo $HOLO $P150 --run P=$B/H150-pnp/results.json \
    --run O_gt=$O150/sim24-bp-gt/results.json --run O_pnp=$O150/sim24-bp-pnp/results.json \
    --run O_def=$O150/sim24-bp-def/results.json --run N_gt=$BH/h150-nrf24-bp-gt/results.json \
    --run N_def=$BH/h150-nrf24-bp-def/results.json \
    --depth-free aliked=$OUT/H-al-data.npz --depth-free sift=$OUT/H-sift-data.npz --pnp-of aliked=$OUT/H-al-data.npz \
    "${BASE[@]}" --extra O_gt,O_pnp,O_def,N_gt,N_def "${ENDS_SHARED[@]}" ;;
holo490)
  # the depth-free estimators read through fx = fy = 490 px (§3.38's held-out focal) instead of the file's 495.6:
  # how much of T's figure is a camera error common to every image-based estimator
  hat holo490 $HOLO $P150 --run P=$B/H150-pnp/results.json \
    --depth-free aliked=$OUT/H-al-data.npz@490 --depth-free sift=$OUT/H-sift-data.npz@490 --pnp-of aliked=$OUT/H-al-data.npz \
    "${BASE[@]}" ;;
kitchen)
  hat kitchen $KIT /work/runs9/pairs/kitchen-20.csv --run P=$B/K-pnp/results.json \
    --depth-free aliked=$OUT/K-al-data.npz --depth-free sift=$OUT/K-sift-data.npz --pnp-of aliked=$OUT/K-al-data.npz \
    "${BASE[@]}" ;;
holorev)
  # P_rev: PnP on each pair reversed (the query frame's depth lifts its keypoints), its pose inverted to the
  # forward pair's T_query_ref; it shares the SIFT matches with P and E_sift, no depth with P or P_aliked
  awk -F, 'NR == 1 {print; next} {print $2 "," $1 "," $3 "," $4 "," $5}' $P150 > "$OUT/pairs/holo-150-ok-rev.csv"
  ev "$OUT/H150-pnp-rev" $HOLO --pairs "$OUT/pairs/holo-150-ok-rev.csv" --method pnp --features sift \
    --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress
  $NP "$PY" - "$OUT/H150-pnp-rev/results.json" "$OUT/H150-pnp-revinv/results.json" <<'EOF'
import json, sys
from pathlib import Path
import numpy as np
doc = json.loads(Path(sys.argv[1]).read_text())
for p in doc["pairs"]:
    p["ref"], p["query"] = p["query"], p["ref"]
    if p.get("T_query_ref") is not None:
        p["T_query_ref"] = np.linalg.inv(np.asarray(p["T_query_ref"], float)).tolist()
Path(sys.argv[2]).parent.mkdir(parents=True, exist_ok=True)
Path(sys.argv[2]).write_text(json.dumps(doc))
EOF
  hat holorev $HOLO $P150 --run P=$B/H150-pnp/results.json --run P_rev=$OUT/H150-pnp-revinv/results.json \
    --depth-free aliked=$OUT/H-al-data.npz --depth-free sift=$OUT/H-sift-data.npz --pnp-of aliked=$OUT/H-al-data.npz \
    --base T,P,E_aliked,E_sift,P_aliked,P_rev --shared P~E_sift --shared P~P_aliked --shared E_aliked~P_aliked \
    --shared P~P_rev --shared P_rev~E_sift --combine P,E_aliked,E_sift --metric T,P,P_aliked ;;
table)
  for n in room room100 holo kitchen; do [ -f "$OUT/$n.json" ] && $NP "$PY" scripts/cornered_hat.py --table "$OUT/$n.json"; done ;;
*) echo "unknown part $part"; exit 2 ;;
esac; done
