#!/usr/bin/env bash
# docs/results.md §3.70: a wider basin from PnP for the oracle (`simulated`) with 24 patches and
# brightness + Student-t (bp) on holo-150: coarse to fine (`blur_sigmas`), the secant `s4c` (§3.47) and
# both, photometric only from PnP (pnp), against §3.68's unsmoothed runs (session 15, saved read-only).
# Develop on every third of holo-150's 102 PnP solves (`awk 'NR==1 || NR%3==2'`, 34 pairs), then the
# best configuration on all 102 (pnp and the defaults, def) and for the Nerfels.
#   bash scripts/results_c2f16.sh                    # PARTS="sub dev": the 34-pair subsets and runs from PnP
#                                                    # (DEV="c4210 b4 b4i i200"; s4c: MAX=12 PARTS=dev DEV=s4c)
#   PARTS=devgt BEST="b4 b4i" bash scripts/results_c2f16.sh   # BEST from the truth on the 34 (does its minimum move?)
#   PARTS=devdef BEST=c4210 bash scripts/results_c2f16.sh  # BEST in the defaults on the 34 (goal 2)
#   PARTS=all BEST=c4210 bash scripts/results_c2f16.sh     # BEST on the 102: from PnP and in the defaults
#   PARTS=nrf NBEST=s4c NRFSET=d34 bash scripts/results_c2f16.sh   # the Nerfels 24 + bp with NBEST, from PnP and
#                                                  # the defaults, on the 34 (NRFSET=d34) or the 102 (h150)
#   MAX=12 ...                                     # any part on the first MAX pairs of its file (--max-pairs)
#   PARTS=report bash scripts/results_c2f16.sh             # every table of §3.70 (complete runs only)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/c2f}
S15=${S15:-/work/runs15-saved}
O150=$S15/coord/o150                       # §3.68: sim24-bp-{gt,pnp,def}, sim24-b0-*
NB=$S15/bstH/bH                            # §3.63: h150-nrf24-bp-{gt,def}
BNPNP=/work/wt-basin16/runs/b16/h150-nrf24-bp-pnp   # helper basin16's Nerfels 24 + bp from PnP (holo-150's 102)
NPNP=${NPNP:-$OUT/ext/h150-nrf24-bp-pnp}  # a copy of it (part sub), the Nerfels' unsmoothed twin from PnP
PNP=/work/runs9/base/H150-pnp
ALL=/work/runs9/pairs/holo-150-ok.csv
SUBCSV=$OUT/pairs/h150-ok-3rd.csv
D=(../shared/data/hololens-000 --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1
   --no-progress --option n_select=24 --option brightness=patch --option robust_photo=student-t)
SIM=(--method simulated)
NRF=(--method nerfels --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens)
PH=(--option preset=noise --option reprojection=false)
# the configurations (the same options under every start)
declare -A CFG=(
  [c4210]="--option blur_sigmas=4,2,1,0"
  [c8421]="--option blur_sigmas=8,4,2,1,0"
  [b4]="--option blur_sigmas=4"             # one level, blurred 4 px, no sharp level: the smoothed cost alone
  [b4i]="--option blur_sigmas=4 --option iters=200"   # the same to convergence (b4 stops at the cap on half)
  [s4c]="--option lm_fd_schedule=0.004 --option lm_jacobian=central-differences --option lm_fd_step=0.001"
  [both]="--option lm_fd_schedule=0.004 --option lm_jacobian=central-differences --option lm_fd_step=0.001 --option blur_sigmas=4,2,1,0"
  [i200]="--option iters=200"
)
cfg() { read -ra _c <<< "${CFG[$1]}"; printf '%s\n' "${_c[@]}"; }
run() {  # run OUT_NAME METHOD(sim|nrf) PAIRS START(pnp|gt|def) CONFIG
  local out=$1 m=$2 pairs=$3 st=$4 c=$5 mm=() opts=()
  [ "$m" = sim ] && mm=("${SIM[@]}") || mm=("${NRF[@]}")
  mapfile -t opts < <(cfg "$c")
  [ -n "${MAX:-}" ] && opts+=(--max-pairs "$MAX")
  case $st in
    pnp) ev "$out" "${D[@]}" --pairs "$pairs" "${mm[@]}" "${PH[@]}" "${opts[@]}" ;;
    gt)  ev "$out" "${D[@]}" --pairs "$pairs" "${mm[@]}" "${PH[@]}" --start gt "${opts[@]}" ;;
    def) ev "$out" "${D[@]}" --pairs "$pairs" "${mm[@]}" "${opts[@]}" ;;
  esac
}
tab() { PYTHONPATH=$PWD "$PY" scripts/c2f16_table.py "$@"; }
cmp() { PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite "$@" > /dev/null; }
npairs() { "$PY" -c 'import json, sys; print(len(json.load(open(sys.argv[1] + "/results.json"))["pairs"]))' "$1"; }
done_() { grep -q '"complete": true' "$1/results.json" 2>/dev/null; }
sec() { sed -n '/^## Paired/,$p' "$1/table.md"; }   # the paired section of a compare table
for part in ${PARTS:-sub dev}; do case $part in
sub)   mkdir -p "$OUT/pairs" "$OUT/d34/base"
       awk 'NR==1 || NR%3==2' $ALL > "$SUBCSV"
       for r in pnp gt def; do [ -f "$OUT/d34/base/sim24-bp-$r/results.json" ] ||
         tab subset $O150/sim24-bp-$r "$SUBCSV" "$OUT/d34/base/sim24-bp-$r"; done
       [ -f "$OUT/d34/base/pnp/results.json" ] || tab subset $PNP "$SUBCSV" "$OUT/d34/base/pnp"
       if [ ! -f "$NPNP/results.json" ] && grep -q '"complete": true' $BNPNP/results.json 2>/dev/null; then
         mkdir -p "$NPNP"; cp $BNPNP/results.json "$NPNP/"; fi
       for r in $NB/h150-nrf24-bp-gt $NB/h150-nrf24-bp-def $NPNP; do n=$(basename $r); n=${n#h150-}
         [ -f "$OUT/d34/base/$n/results.json" ] || [ ! -f "$r/results.json" ] || tab subset $r "$SUBCSV" "$OUT/d34/base/$n"; done ;;
dev)   for c in ${DEV:-c4210 b4 b4i i200}; do run "$OUT/d34/$c-pnp" sim "$SUBCSV" pnp $c; done ;;
devdef) for c in ${BEST:-c4210}; do run "$OUT/d34/$c-def" sim "$SUBCSV" def $c; done ;;
devgt) for c in ${BEST:-c4210}; do run "$OUT/d34/$c-gt" sim "$SUBCSV" gt $c; done ;;
all)   for st in ${ALLSTARTS:-pnp def}; do run "$OUT/h150/${BEST:-c4210}-$st" sim $ALL $st ${BEST:-c4210}; done ;;
nrf)   set_=${NRFSET:-h150}; [ "$set_" = d34 ] && f=$SUBCSV || f=$ALL
       for st in ${NRFSTARTS:-pnp def}; do run "$OUT/$set_/nrf24-${NBEST:-s4c}-$st" nrf "$f" $st ${NBEST:-s4c}; done ;;
report)
  B=$OUT/d34/base
  echo "## 1. the 34 pairs, from PnP (ratios to PnP)"
  rows=(); runs=(); cut=()   # cut: runs on the first MAX pairs only, each in a table of its own pairs
  for c in c4210 c8421 b4 b4i s4c both i200; do done_ "$OUT/d34/$c-pnp" || continue
    g=; done_ "$OUT/d34/$c-gt" && g=",$OUT/d34/$c-gt"
    runs+=("$OUT/d34/$c-pnp")
    if [ "$(npairs "$OUT/d34/$c-pnp")" -lt 34 ]; then cut+=("$c=$OUT/d34/$c-pnp$g")
    else rows+=("$c=$OUT/d34/$c-pnp$g"); fi; done
  tab rows --pnp $PNP --gt0 $B/sim24-bp-gt --twin $B/sim24-bp-pnp --pairs "$SUBCSV" "unsmoothed=$B/sim24-bp-pnp,$B/sim24-bp-gt" "${rows[@]}"
  for r in "${cut[@]}"; do
    tab rows --pnp $PNP --gt0 $B/sim24-bp-gt --twin $B/sim24-bp-pnp --pairs "$SUBCSV" "unsmoothed=$B/sim24-bp-pnp,$B/sim24-bp-gt" "$r"; done
  cmp "$B/sim24-bp-pnp" "${runs[@]}" --baseline $B/pnp --line 0.75 --out "$OUT/d34/cmp-pnp"; sec "$OUT/d34/cmp-pnp"
  echo "## 2. the 34 pairs, from PnP, against the unsmoothed twin"
  cmp "${runs[@]}" --baseline $B/sim24-bp-pnp --out "$OUT/d34/cmp-b"; sec "$OUT/d34/cmp-b"
  gts=(); for c in c4210 c8421 b4 b4i s4c both i200; do done_ "$OUT/d34/$c-gt" && gts+=("$OUT/d34/$c-gt"); done
  if [ ${#gts[@]} -gt 0 ]; then
    echo "## 3. the 34 pairs, from the truth: against PnP and the unsmoothed from-truth end"
    cmp "$B/sim24-bp-gt" "${gts[@]}" --baseline $B/pnp --line 0.75 --out "$OUT/d34/cmp-gt-pnp"; sec "$OUT/d34/cmp-gt-pnp"
    cmp "${gts[@]}" --baseline $B/sim24-bp-gt --out "$OUT/d34/cmp-gt-b"; sec "$OUT/d34/cmp-gt-b"
  fi
  defs=(); for c in c4210 c8421 b4 s4c both; do done_ "$OUT/d34/$c-def" && defs+=("$OUT/d34/$c-def"); done
  if [ ${#defs[@]} -gt 0 ]; then
    echo "## 3b. the 34 pairs, the defaults: against PnP and the unsmoothed defaults"
    cmp "$B/sim24-bp-def" "${defs[@]}" --baseline $B/pnp --line 0.85 --out "$OUT/d34/cmp-def-pnp"; sec "$OUT/d34/cmp-def-pnp"
    cmp "${defs[@]}" --baseline $B/sim24-bp-def --out "$OUT/d34/cmp-def-b"; sec "$OUT/d34/cmp-def-b"
  fi
  for c in c4210 c8421 s4c both; do
    if done_ "$OUT/h150/$c-pnp"; then
      echo "## 4. holo-150's 102, $c"
      g=; done_ "$OUT/h150/$c-gt" && g=",$OUT/h150/$c-gt"
      tab rows --pnp $PNP --gt0 $O150/sim24-bp-gt --twin $O150/sim24-bp-pnp "unsmoothed=$O150/sim24-bp-pnp,$O150/sim24-bp-gt" "$c=$OUT/h150/$c-pnp$g"
      cmp "$O150/sim24-bp-pnp" "$OUT/h150/$c-pnp" --baseline $PNP --line 0.75 --out "$OUT/h150/cmp-$c-pnp"; sec "$OUT/h150/cmp-$c-pnp"
      cmp "$OUT/h150/$c-pnp" --baseline $O150/sim24-bp-pnp --out "$OUT/h150/cmp-$c-pnp-b"; sec "$OUT/h150/cmp-$c-pnp-b"
    fi
    if done_ "$OUT/h150/$c-def"; then
      cmp "$O150/sim24-bp-def" "$OUT/h150/$c-def" --baseline $PNP --line 0.85 --out "$OUT/h150/cmp-$c-def"; sec "$OUT/h150/cmp-$c-def"
      cmp "$OUT/h150/$c-def" --baseline $O150/sim24-bp-def --out "$OUT/h150/cmp-$c-def-b"; sec "$OUT/h150/cmp-$c-def-b"
    fi
    for n in "$OUT"/{d34,h150}/nrf24-$c-{pnp,def}; do done_ "$n" || continue
      st=${n##*-}; echo "## 5. the Nerfels 24 + bp, $n"
      # the unsmoothed twins (session 15's from the truth and defaults, basin16's from PnP), on the same pairs
      case $n in */d34/*) g0=$B/nrf24-bp-gt; tw=$B/nrf24-bp-$st; pp=$B/pnp ;;
                 *)       g0=$NB/h150-nrf24-bp-gt; tw=$NB/h150-nrf24-bp-$st; pp=$PNP; [ $st = pnp ] && tw=$NPNP ;; esac
      [ $st = def ] && line=0.85 || line=0.75
      cmp "$tw" "$n" --baseline $pp --line $line --out "$n-cmp-pnp"; sec "$n-cmp-pnp"
      cmp "$n" --baseline "$tw" --out "$n-cmp-b"; sec "$n-cmp-b"
      if [ $st = pnp ]; then tab rows --pnp $PNP --gt0 $g0 --twin "$tw" "unsmoothed=$tw,$g0" "$c=$n"; fi
    done
  done
  echo "## stops and CPU"
  for r in "$OUT"/d34/*-{pnp,gt,def} "$OUT"/h150/*-{pnp,gt,def}; do done_ "$r" || continue
    echo "$r: $(cpu "$r") CPU s"; done
  PYTHONPATH=$PWD "$PY" scripts/refine_stops.py $(for r in "$OUT"/d34/*-{pnp,gt,def} "$OUT"/h150/*-{pnp,gt,def}; do
    done_ "$r" && echo "$r/results.json"; done) ;;
*) echo "unknown part $part" >&2; exit 2 ;;
esac; done
