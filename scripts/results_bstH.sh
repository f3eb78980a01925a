#!/usr/bin/env bash
# docs/results.md §3.63: brightness + Student-t with 24 Nerfels on HoloLens (session 15, helper bstH).
# §3.31's mechanism (a brightness model with the Student-t kernel) combined with §3.57's 24 Nerfels
# and §3.47's secant, on holo-22 (the grid) and holo-150's 102 PnP solves (the best nerfels row).
# Tags: b0 = no brightness, least squares (session 14's saved runs); bp = brightness=patch +
# robust_photo=student-t; bf = brightness=frame-rgb + robust_photo=student-t; (bpa = brightness=patch
# alone, bst = student-t alone).  Starts: gt (photometric only from the truth, goal 1), pnp
# (photometric only from PnP), def (the defaults from PnP with the options added, goal 2).
#   bash scripts/results_bstH.sh                      # PARTS="nrf sim pl" (holo-22)
#   PARTS=h150 BEST=bp bash scripts/results_bstH.sh   # holo-150-ok: 24 Nerfels, BEST from the truth and in the defaults
#   PARTS=s4c BEST=bp bash scripts/results_bstH.sh    # the secant s4c with 24 and BEST (S4CSTARTS="gt pnp def")
#   PARTS=i200 BEST=bp bash scripts/results_bstH.sh   # simulated, 24, BEST from the truth with iters=200 (the cap)
#   PARTS=capi200 BEST=bp bash scripts/results_bstH.sh   # the Nerfels' capped pairs (24, BEST, from the truth) with iters=200
#   PARTS=alone bash scripts/results_bstH.sh          # brightness=patch alone, student-t alone, 24, from the truth
#   PARTS=report bash scripts/results_bstH.sh         # every table of §3.63 (complete runs only)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/bH}
mkdir -p "$OUT"
B=/work/runs9/base
S22=${S22:-/work/runs14-saved/nsel22/n22}        # the b0 nerfels runs of §3.57
SNP=${SNP:-/work/runs14-saved/nselpatch/np14}     # the b0 simulated / planar runs of §3.60
S150=${S150:-/work/runs14-saved/nsel150/n150}     # the b0 nerfels runs of §3.58
REF=${REF:-/work/runs15/ref/H22-ref-poses.json}   # helper pframe's per-frame reference, if it appears
D=(../shared/data/hololens-000 --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress)
H22=(--pairs /work/runs9/pairs/holo-22.csv)
H150=(--pairs /work/runs9/pairs/holo-150-ok.csv)
NRF=(--method nerfels --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens)
PHOTO=(--option preset=noise --option reprojection=false)
S4C=(--option lm_fd_schedule=0.004 --option lm_jacobian=central-differences --option lm_fd_step=0.001)
BEST=${BEST:-bp}
opts() { case $1 in
  bp)  echo "--option brightness=patch --option robust_photo=student-t" ;;
  bf)  echo "--option brightness=frame-rgb --option robust_photo=student-t" ;;
  bpa) echo "--option brightness=patch" ;;
  bst) echo "--option robust_photo=student-t" ;;
  b0)  echo "" ;;
esac; }
start() { case $1 in gt) echo "${PHOTO[*]} --start gt" ;; pnp) echo "${PHOTO[*]}" ;; def) echo "" ;; esac; }
# one run: OUT/<renderer><n>-<b>-<start>[-s4c]
run() {  # run RENDERER N B START [s4c]
  local r=$1 n=$2 b=$3 st=$4 m=()
  case $r in nrf) m=("${NRF[@]}") ;; sim) m=(--method simulated) ;; pl) m=(--method planar) ;; esac
  local extra=() tag="$OUT/$r$n-$b-$st"
  if [ "${5:-}" = s4c ]; then extra=("${S4C[@]}"); tag="$tag-s4c"; fi
  # shellcheck disable=SC2046
  ev "$tag" "${D[@]}" "${H22[@]}" "${m[@]}" $(start "$st") $(opts "$b") --option n_select="$n" "${extra[@]}"
}
for part in ${PARTS:-nrf sim pl}; do case $part in
nrf) for n in ${NRFN:-24 6}; do for st in ${NRFSTARTS:-gt def pnp}; do for b in bp bf; do run nrf $n $b $st; done; done; done ;;
sim) for n in ${SIMN:-24 6}; do for st in gt def; do for b in bp bf; do run sim $n $b $st; done; done; done ;;
pl)  for st in gt def; do for b in bp bf; do run pl 24 $b $st; done; done ;;
alone) for b in bpa bst; do run nrf 24 $b gt; done ;;
i200) # the oracle's bp / bf rows from the truth ran into the 50-iteration cap on 18-19 of 22 pairs: 200
  # shellcheck disable=SC2046
  for b in ${I200B:-$BEST}; do ev "$OUT/sim24-$b-gt-i200" "${D[@]}" "${H22[@]}" --method simulated $(start gt) $(opts "$b") \
    --option n_select=24 --option iters=200; done ;;
capi200) # the Nerfels' pairs that ran into the 50-iteration cap (24, BEST, from the truth), again with 200
  cap="$OUT/cap/holo-22-$BEST-24cap.csv"; mkdir -p "$OUT/cap"
  "$PY" -c 'import csv, json, sys
p = json.load(open(sys.argv[1]))["pairs"]
cap = {(x["ref"], x["query"]) for x in p if x["status"] == "ok" and not x["extras"]["refine"].get("converged")}
rows = list(csv.DictReader(open(sys.argv[2])))
w = csv.DictWriter(open(sys.argv[3], "w", newline=""), fieldnames=list(rows[0])); w.writeheader()
w.writerows(r for r in rows if (r["ref"], r["query"]) in cap)' "$OUT/nrf24-$BEST-gt/results.json" /work/runs9/pairs/holo-22.csv "$cap"
  # shellcheck disable=SC2046
  ev "$OUT/cap/nrf24-$BEST-gt-i200" "${D[@]}" --pairs "$cap" "${NRF[@]}" $(start gt) $(opts "$BEST") --option n_select=24 \
    --option iters=200 ;;
s4c) for st in ${S4CSTARTS:-gt def pnp}; do run nrf 24 "$BEST" "$st" s4c; done ;;
h150)
  for st in ${H150STARTS:-gt def}; do
    # shellcheck disable=SC2046
    ev "$OUT/h150-nrf24-$BEST-$st" "${D[@]}" "${H150[@]}" "${NRF[@]}" $(start "$st") $(opts "$BEST") --option n_select=24
  done ;;
report)
  N=(env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite)
  cmpt() { local o=${*: -1}; "${N[@]}" "$@" > /dev/null; echo "== $o"; sed -n '/^| run |  | pairs/,$p' "$o/table.md" | grep -E '^\| |Holm'; }
  ok() { grep -q '"complete": true' "$1/results.json" 2>/dev/null; }
  have() { for r in "$@"; do ok "$r" && echo "$r"; done; return 0; }
  # the b0 twin of a run: session 14's saved runs (nerfels n6/n24 gt pnp def; simulated/planar gt def)
  b0() { case $1 in
    nrf) echo "$S22/n$2-$3" ;; sim) echo "$SNP/H-sim$2-$3" ;; pl) echo "$SNP/H-pl$2-$3" ;; esac; }
  for r in nrf sim pl; do for n in 6 24; do for st in gt pnp def; do
    runs=$(have "$OUT/$r$n-bp-$st" "$OUT/$r$n-bf-$st" "$OUT/$r$n-bpa-$st" "$OUT/$r$n-bst-$st" "$OUT/$r$n-bp-$st-s4c" "$OUT/$r$n-bf-$st-s4c")
    [ -n "$runs" ] || continue
    line=0.75; [ "$st" = def ] && line=0.85
    base=$(b0 $r $n $st)
    cmpt $B/H-pnp $(have "$base") $runs --baseline $B/H-pnp --line $line --out "$OUT/cmp-$r$n-$st-pnp"
    if ok "$base"; then cmpt $runs --baseline "$base" --out "$OUT/cmp-$r$n-$st-b0"; fi
    if [ "$r" = nrf ] && [ "$n" = 24 ] && ok "$S22/n24-s4c-$st"; then
      s=$(have "$OUT/nrf24-bp-$st-s4c" "$OUT/nrf24-bf-$st-s4c")
      [ -n "$s" ] && cmpt $s --baseline "$S22/n24-s4c-$st" --out "$OUT/cmp-nrf24-$st-s4c-b0"; fi
    if [ "$st" = gt ] && [ -f "$REF" ]; then
      cmpt $B/H-pnp $(have "$base") $runs --baseline $B/H-pnp --line 0.75 --reference "$REF" --out "$OUT/cmp-$r$n-gt-ref"; fi
  done; done; done
  # 24 against 6 with the same brightness / kernel
  for r in nrf sim; do for b in bp bf; do for st in gt pnp def; do
    ok "$OUT/${r}24-$b-$st" && ok "$OUT/${r}6-$b-$st" && cmpt "$OUT/${r}24-$b-$st" --baseline "$OUT/${r}6-$b-$st" --out "$OUT/cmp-$r-$b-$st-24v6"
  done; done; done
  # holo-150
  for st in gt def; do
    line=0.75; [ "$st" = def ] && line=0.85
    b150=$S150/${st}24
    for h in $(have "$OUT"/h150-nrf24-*-$st); do
      cmpt $S150/pnp $(have "$b150") "$h" --baseline $S150/pnp --line $line --out "$h-cmp-pnp"
      ok "$b150" && cmpt "$h" --baseline "$b150" --out "$h-cmp-b0"
    done
  done
  for h in $(have "$OUT"/sim24-b?-gt-i200); do
    cmpt $B/H-pnp "${h%-i200}" "$h" --baseline $B/H-pnp --line 0.75 --out "$h-cmp-pnp"
    cmpt "$h" --baseline "${h%-i200}" --out "$h-cmp-50"
  done
  for c in $(have "$OUT"/cap/nrf24-b?-gt-i200); do
    b=$(basename "$c"); b=${b%-gt-i200}
    "$PY" scripts/stop_split.py "$c" "$c"
    "$PY" /work/notes/agree.py "$OUT/$b-gt" "$c"
  done
  echo "== the two starts (from the truth, from PnP) and how far each moved"
  for r in nrf; do for n in 6 24; do for b in bp bf; do
    ok "$OUT/$r$n-$b-gt" && ok "$OUT/$r$n-$b-pnp" && "$PY" /work/notes/agree.py "$OUT/$r$n-$b-gt" "$OUT/$r$n-$b-pnp"
    ok "$OUT/$r$n-$b-gt-s4c" && ok "$OUT/$r$n-$b-pnp-s4c" && "$PY" /work/notes/agree.py "$OUT/$r$n-$b-gt-s4c" "$OUT/$r$n-$b-pnp-s4c"
  done; "$PY" /work/notes/agree.py "$S22/n$n-gt" "$S22/n$n-pnp"; done; done
  echo "== how they stopped"
  "$PY" scripts/refine_stops.py $(for r in "$OUT"/*/results.json; do case $r in */cmp-*) ;; *) echo "$r" ;; esac; done)
  if [ -f "$REF" ]; then
    echo "== goal 1 against helper pframe's per-frame reference ($REF)"
    "$PY" scripts/reference_drift.py "$REF" --run pnp=$B/H-pnp/results.json --pnp pnp \
      $(for r in $(have $S22/n6-gt $S22/n24-gt $S22/n24-s4c-gt "$OUT"/nrf{6,24}-b{p,f}-gt "$OUT"/nrf24-b{p,f}-gt-s4c); do
          echo "--run $(basename "$r")=$r/results.json"; done)
  fi
  echo "== the drift of the pairs at the 50-iteration cap and of the others"
  "$PY" scripts/stop_split.py $B/H-pnp $(for r in "$OUT"/{nrf,sim,pl}*; do ok "$r" && echo "$r"; done) \
    $(have $S22/n6-gt $S22/n24-gt $S22/n6-pnp $S22/n24-pnp $S22/n24-s4c-gt $S22/n24-s4c-pnp)
  for h in $(have "$OUT"/h150-nrf24-*-gt); do "$PY" scripts/stop_split.py $S150/pnp "$h" $(have $S150/gt24); done
  echo "== CPU s (user + system, over the run's pairs)"
  for t in "$OUT"/*.time; do r=${t%.time}; ok "$r" && echo "$(basename "$r"): $(cpu "$r")"; done ;;
esac; done
