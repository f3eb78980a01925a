#!/usr/bin/env bash
# docs/results.md §3.74 "One objective for every start: regridding the patches" (session 17, helper
# regrid17): the `regrid=K` option (nerfels.solve.regrid: the patches' query pixels and the noise
# scales re-chosen where a solve ended, and solved again, until the pose stops moving) on the oracle
# (`simulated`) and the Nerfels, 24 patches + bp, photometric only from the truth (gt) and from PnP
# (pnp), and in the defaults (def).  Tags: bp = --option brightness=patch --option robust_photo=student-t;
# -rgK = --option regrid=K.  The regrid=0 twins are session 15's saved runs (checked by `check`).
#   bash scripts/results_regrid17.sh                 # PARTS="check room h22sim h22nrf h150sim def22"
#   PARTS=room [MAX=N] bash scripts/results_regrid17.sh  # the demo room synth-20 (the first N), the oracle, gt and pnp, regrid=5
#   PARTS=wall                                       # the exact wall of the tests, b0 and bp, regrid 0 and 3
#   PARTS=roomb0 [MAX=N]                             # the same without bp (least squares), regrid=0 and 5: the control
#   PARTS=h22sim / h22nrf / def22 [MAX=N]            # holo-22: the oracle / the Nerfels (the first N pairs), gt and pnp, regrid=5
#   PARTS=h22b0 [MAX=N]                              # holo-22, the oracle without bp, regrid 0 and 5: the control
#   PARTS=h22all                                     # h22sim's runs (MAX=11) carried on to all 22 pairs
#   PARTS=h150sim MAX=N                              # holo-150's 102 PnP solves (the first N), the oracle, regrid=5
#   PARTS=def22                                      # holo-22, the defaults with regrid=3, the oracle and the Nerfels
#   PARTS=report bash scripts/results_regrid17.sh    # every table of §3.74 (complete runs only)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh   # ev OUT ARGS (skipped when complete; nice, one thread, OUT.time), cpu OUT
OUT=${OUT:-runs/rg17}
mkdir -p "$OUT"
B=/work/runs9/base
S15=/work/runs15-saved
BH=$S15/bstH/bH; BR=$S15/bstR/bstR; O150=$S15/coord/o150
HOLO=(../shared/data/hololens-000 --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1
      --no-progress)
ROOM=(/work/runs9/demo-room --pairs /work/runs9/pairs/synth-20.csv --features sift --match-cache /work/cache/demo-room-sift
      --workers 1 --threads 1 --no-progress)
P22=(--pairs /work/runs9/pairs/holo-22.csv)
P150=(--pairs /work/runs9/pairs/holo-150-ok.csv)
SIM=(--method simulated --option n_select=24)
NRF=(--method nerfels --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens
     --option n_select=24)
BP=(--option brightness=patch --option robust_photo=student-t)
PH=(--option preset=noise --option reprojection=false)
MAXA=(); [ -n "${MAX:-}" ] && MAXA=(--max-pairs "$MAX")
N=(env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite)
AG=("$PY" /work/notes/agree.py)
done_run() { grep -q '"complete": true' "$1/results.json" 2>/dev/null; }
start() { case $1 in gt) echo "${PH[*]} --start gt" ;; pnp) echo "${PH[*]}" ;; def) echo "" ;; esac; }

for part in ${PARTS:-check room h22sim h22nrf h150sim def22}; do case $part in
check)  # today's branch, regrid unset, on the first 3 pairs of each saved baseline: the same poses?
  mkdir -p "$OUT/check"
  ev "$OUT/check/R-sim24-bp-gt" "${ROOM[@]}" "${SIM[@]}" "${BP[@]}" $(start gt) --max-pairs 3
  ev "$OUT/check/R-sim24-bp-pnp" "${ROOM[@]}" "${SIM[@]}" "${BP[@]}" $(start pnp) --max-pairs 3
  ev "$OUT/check/sim24-bp-gt" "${HOLO[@]}" "${P22[@]}" "${SIM[@]}" "${BP[@]}" $(start gt) --max-pairs 3
  ev "$OUT/check/nrf24-bp-gt" "${HOLO[@]}" "${P22[@]}" "${NRF[@]}" "${BP[@]}" $(start gt) --max-pairs 3
  ev "$OUT/check/nrf24-bp-pnp" "${HOLO[@]}" "${P22[@]}" "${NRF[@]}" "${BP[@]}" $(start pnp) --max-pairs 3
  ev "$OUT/check/o150-sim24-bp-pnp" "${HOLO[@]}" "${P150[@]}" "${SIM[@]}" "${BP[@]}" $(start pnp) --max-pairs 3
  # regrid=0 given explicitly is the option left out (bit for bit)
  ev "$OUT/check/o150-sim24-bp-pnp-rg0" "${HOLO[@]}" "${P150[@]}" "${SIM[@]}" "${BP[@]}" $(start pnp) --max-pairs 3 \
    --option regrid=0
  for c in R-sim24-bp-gt:$BR/R-sim24-bp-gt R-sim24-bp-pnp:$BR/R-sim24-bp-pnp sim24-bp-gt:$BH/sim24-bp-gt \
      nrf24-bp-gt:$BH/nrf24-bp-gt nrf24-bp-pnp:$BH/nrf24-bp-pnp o150-sim24-bp-pnp:$O150/sim24-bp-pnp \
      o150-sim24-bp-pnp-rg0:$O150/sim24-bp-pnp; do
    echo "${c%%:*}: $("${AG[@]}" "$OUT/check/${c%%:*}" "${c#*:}" | tail -1)"
  done ;;
room)  # the demo room synth-20 (PnP R-pnp 0.165 deg / 0.98 cm), the oracle 24 + bp, regrid=5
  for st in gt pnp; do
    ev "$OUT/R-sim24-bp-$st-rg5" "${ROOM[@]}" "${SIM[@]}" "${BP[@]}" $(start $st) --option regrid=5 "${MAXA[@]}"
    echo "R-sim24-bp-$st-rg5 $(cpu "$OUT/R-sim24-bp-$st-rg5") CPU s"
  done ;;
wall)  # the exact-data control: the oracle on the tests' exact wall, b0 and bp, regrid 0 and 3
  nice -n 10 /usr/bin/time -v -o "$OUT/wall.time" env OMP_NUM_THREADS=1 PYTHONPATH=$PWD "$PY" scripts/regrid17_wall.py \
    | tee "$OUT/wall.md"
  echo "wall $(cpu "$OUT/wall") CPU s" ;;
roomb0)  # the control: the same on the room without brightness or Student-t (least squares), regrid=0 and 5
  for st in gt pnp; do for k in 0 5; do
    ev "$OUT/R-sim24-b0-$st-rg$k" "${ROOM[@]}" "${SIM[@]}" $(start $st) --option regrid=$k "${MAXA[@]}"
    echo "R-sim24-b0-$st-rg$k $(cpu "$OUT/R-sim24-b0-$st-rg$k") CPU s"
  done; done ;;
h22b0)  # the control on holo-22: the oracle without bp (least squares), regrid=0 and 5
  for st in gt pnp; do for k in 0 5; do
    ev "$OUT/sim24-b0-$st-rg$k" "${HOLO[@]}" "${P22[@]}" "${SIM[@]}" $(start $st) --option regrid=$k "${MAXA[@]}"
    echo "sim24-b0-$st-rg$k $(cpu "$OUT/sim24-b0-$st-rg$k") CPU s"
  done; done ;;
h22sim)  # holo-22, the oracle 24 + bp; its regrid=0 run from PnP was not saved: run here
  ev "$OUT/sim24-bp-pnp" "${HOLO[@]}" "${P22[@]}" "${SIM[@]}" "${BP[@]}" $(start pnp) "${MAXA[@]}"
  for st in gt pnp; do
    ev "$OUT/sim24-bp-$st-rg5" "${HOLO[@]}" "${P22[@]}" "${SIM[@]}" "${BP[@]}" $(start $st) --option regrid=5 "${MAXA[@]}"
    echo "sim24-bp-$st-rg5 $(cpu "$OUT/sim24-bp-$st-rg5") CPU s"
  done ;;
h22all)  # the oracle's holo-22 runs of h22sim (made with MAX=11) carried on to all 22 pairs (evp resumes)
  evp /work/runs9/pairs/holo-22.csv "$OUT/sim24-bp-pnp" "${HOLO[@]}" "${SIM[@]}" "${BP[@]}" $(start pnp)
  for st in gt pnp; do
    evp /work/runs9/pairs/holo-22.csv "$OUT/sim24-bp-$st-rg5" "${HOLO[@]}" "${SIM[@]}" "${BP[@]}" $(start $st) \
      --option regrid=5
    echo "sim24-bp-$st-rg5 $(cpus "$OUT/sim24-bp-$st-rg5") CPU s (every stage)"
  done ;;
h22nrf)  # holo-22, the Nerfels 24 + bp (shipped model, warm inversion cache)
  for st in gt pnp; do
    ev "$OUT/nrf24-bp-$st-rg5" "${HOLO[@]}" "${P22[@]}" "${NRF[@]}" "${BP[@]}" $(start $st) --option regrid=5 \
      "${MAXA[@]}"
    echo "nrf24-bp-$st-rg5 $(cpu "$OUT/nrf24-bp-$st-rg5") CPU s"
  done ;;
h150sim)  # holo-150's 102 PnP solves (MAX: the first N), the oracle 24 + bp, regrid=5
  for st in gt pnp; do
    ev "$OUT/o150-sim24-bp-$st-rg5" "${HOLO[@]}" "${P150[@]}" "${SIM[@]}" "${BP[@]}" $(start $st) --option regrid=5 \
      "${MAXA[@]}"
    echo "o150-sim24-bp-$st-rg5 $(cpu "$OUT/o150-sim24-bp-$st-rg5") CPU s"
  done ;;
def22)  # holo-22, the defaults (the joint fast LM from PnP) with 24 + bp and regrid=3 (goal 2)
  ev "$OUT/sim24-bp-def-rg3" "${HOLO[@]}" "${P22[@]}" "${SIM[@]}" "${BP[@]}" --option regrid=3 "${MAXA[@]}"
  ev "$OUT/nrf24-bp-def-rg3" "${HOLO[@]}" "${P22[@]}" "${NRF[@]}" "${BP[@]}" --option regrid=3 "${MAXA[@]}"
  for r in sim24-bp-def-rg3 nrf24-bp-def-rg3; do echo "$r $(cpu "$OUT/$r") CPU s"; done ;;
report)  # the tables: scripts/regrid17_table.py rows (distances, medians, rounds) and nerfels compare
  T=(env PYTHONPATH=$PWD "$PY" scripts/regrid17_table.py)
  rows=()
  add() { done_run "$2" && done_run "$3" && done_run "$4" && done_run "$5" && rows+=("$1=$2,$3,$4,$5") || true; }
  # label=GT0,PNP0,GTK,PNPK (the regrid=0 twins, the regrid runs)
  add room-sim-b0 "$OUT/R-sim24-b0-gt-rg0" "$OUT/R-sim24-b0-pnp-rg0" "$OUT/R-sim24-b0-gt-rg5" "$OUT/R-sim24-b0-pnp-rg5"
  add room-sim "$BR/R-sim24-bp-gt" "$BR/R-sim24-bp-pnp" "$OUT/R-sim24-bp-gt-rg5" "$OUT/R-sim24-bp-pnp-rg5"
  add h22-sim-b0 "$OUT/sim24-b0-gt-rg0" "$OUT/sim24-b0-pnp-rg0" "$OUT/sim24-b0-gt-rg5" "$OUT/sim24-b0-pnp-rg5"
  add h22-sim "$BH/sim24-bp-gt" "$OUT/sim24-bp-pnp" "$OUT/sim24-bp-gt-rg5" "$OUT/sim24-bp-pnp-rg5"
  add h22-nrf "$BH/nrf24-bp-gt" "$BH/nrf24-bp-pnp" "$OUT/nrf24-bp-gt-rg5" "$OUT/nrf24-bp-pnp-rg5"
  add h150-sim "$O150/sim24-bp-gt" "$O150/sim24-bp-pnp" "$OUT/o150-sim24-bp-gt-rg5" "$OUT/o150-sim24-bp-pnp-rg5"
  [ ${#rows[@]} -gt 0 ] && "${T[@]}" ends "${rows[@]}" | tee "$OUT/ends.md"
  # ratios to PnP and to the regrid=0 twin (nerfels compare --baseline), per run
  cmp() {  # cmp NAME RUN PNP TWIN
    done_run "$2" || return 0
    [ -e "$OUT/cmp-$1-pnp/compare.json" ] || "${N[@]}" "$2" --baseline "$3" --out "$OUT/cmp-$1-pnp" > /dev/null
    [ -e "$OUT/cmp-$1-b0/compare.json" ] || "${N[@]}" "$2" --baseline "$4" --out "$OUT/cmp-$1-b0" > /dev/null
    "${T[@]}" ratio "$1" "$OUT/cmp-$1-pnp" "$OUT/cmp-$1-b0"
  }
  {
    echo "| run | pairs | median R / t | ratio to PnP R / t (90% interval) | nearer / farther than PnP R, t (sign p) | ratio to the regrid=0 twin R / t | nearer / farther than the twin R, t |"
    echo "|---|---|---|---|---|---|---|"
    cmp room-sim-gt "$OUT/R-sim24-bp-gt-rg5" "$B/R-pnp" "$BR/R-sim24-bp-gt"
    cmp room-sim-pnp "$OUT/R-sim24-bp-pnp-rg5" "$B/R-pnp" "$BR/R-sim24-bp-pnp"
    cmp h22-sim-gt "$OUT/sim24-bp-gt-rg5" "$B/H-pnp" "$BH/sim24-bp-gt"
    cmp h22-sim-pnp "$OUT/sim24-bp-pnp-rg5" "$B/H-pnp" "$OUT/sim24-bp-pnp"
    cmp h22-nrf-gt "$OUT/nrf24-bp-gt-rg5" "$B/H-pnp" "$BH/nrf24-bp-gt"
    cmp h22-nrf-pnp "$OUT/nrf24-bp-pnp-rg5" "$B/H-pnp" "$BH/nrf24-bp-pnp"
    cmp h150-sim-gt "$OUT/o150-sim24-bp-gt-rg5" "$B/H150-pnp" "$O150/sim24-bp-gt"
    cmp h150-sim-pnp "$OUT/o150-sim24-bp-pnp-rg5" "$B/H150-pnp" "$O150/sim24-bp-pnp"
    cmp h22-sim-def "$OUT/sim24-bp-def-rg3" "$B/H-pnp" "$BH/sim24-bp-def"
    cmp h22-nrf-def "$OUT/nrf24-bp-def-rg3" "$B/H-pnp" "$BH/nrf24-bp-def"
  } | tee "$OUT/ratios.md" ;;
*) echo "unknown part $part" >&2; exit 2 ;;
esac; done
