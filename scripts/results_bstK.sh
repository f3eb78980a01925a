#!/usr/bin/env bash
# docs/results.md §3.64: brightness + Student-t with 24 patches on redkitchen (kitchen-20, PnP's 19
# solves of 20; SIFT through the shared match cache).  The bst* grid of session 15:
#   brightness   b0 (none, least squares: preset=noise), bp (brightness=patch + robust_photo=student-t),
#                bf (brightness=frame-rgb + robust_photo=student-t)
#   patches      n6 (default), n24 (--option n_select=24)
#   starts       gt (photometric only from the truth: goal 1), pnp (photometric only from PnP),
#                def (the defaults, the joint `fast` LM, from PnP, with the brightness options: goal 2)
#   renderers    nrf (nerfels, shipped redkitchen model, shared inversion cache), sim (the oracle), pl (planar)
#   solver       plain LM; s4c (the secant LM of §3.47) for the best plain configuration
# Runs are runs/bK/K-<ren><n>-<b>[-s4c]-<start>.  The b0 gt / def runs of nrf and sim are session 14's
# (§3.60, /work/runs14-saved/nselpatch/np14/K-{nrf,sim}{6,24}-{gt,def}), linked when present (their first
# 3 pairs were rerun on today's main: PARTS=check) and rerun into runs/bK otherwise.
#   bash scripts/results_bstK.sh                           # PARTS="check nrf sim pl" then report
# §3.64 ran: PARTS="check nrf"; PARTS=sim NS=24 STARTS="gt def"; PARTS=pl (STARTS gt def pnp);
#   PARTS=long (LONGCFG nrf24-bp, pl24-bp with LONGN=10, sim24-bp); PARTS=report
#   PARTS=sim NS=24 STARTS="gt def" bash scripts/results_bstK.sh   # a part of the grid (BRI="b0 bp bf" too)
#   PARTS=s4c S4CCFG="nrf24-bp" bash scripts/results_bstK.sh   # s4c for one configuration, three starts
#   PARTS=more MORE=20 MORECFG="nrf24-bp" bash scripts/results_bstK.sh   # 20 more pairs of kitchen-250 (+ PnP, the b0 twin)
#   PARTS=long LONGN=5 bash scripts/results_bstK.sh       # 150 iterations on pairs the 50-iteration walk capped
#   PARTS=report bash scripts/results_bstK.sh             # the comparisons, stops, start agreement, CPU s
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/bK}
mkdir -p "$OUT"
D=../shared/data; P=/work/runs9/pairs; PNP=/work/runs9/base/K-pnp
SAVED=${SAVED:-/work/runs14-saved/nselpatch/np14}
C=(--match-cache /work/cache/7scenes-redkitchen-sift --workers 1 --threads 1 --no-progress --features sift)
KIT=("$D/7scenes-redkitchen" --pairs "$P/kitchen-20.csv" "${C[@]}")
PHOTO=(--option preset=noise --option reprojection=false)
S4C=(--option lm_fd_schedule=0.004 --option lm_jacobian=central-differences --option lm_fd_step=0.001)
N=(env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite)

ren() { case $1 in
  nrf) echo "--method nerfels --model assets/models/7scenes-redkitchen/model.pt --inversion-cache /work/cache/inv-kitchen" ;;
  sim) echo "--method simulated" ;;
  pl)  echo "--method planar" ;; esac; }
bri() { case $1 in
  b0) ;; bp) echo "--option brightness=patch --option robust_photo=student-t" ;;
  bf) echo "--option brightness=frame-rgb --option robust_photo=student-t" ;;
  bpo) echo "--option brightness=patch" ;; bto) echo "--option robust_photo=student-t" ;; esac; }
nsel() { [ "$1" = 6 ] || echo "--option n_select=$1"; }
st() { case $1 in gt) echo "${PHOTO[*]} --start gt" ;; pnp) echo "${PHOTO[*]}" ;; def) ;; esac; }
# run REN N B START [s4c]: one eval of the grid on kitchen-20 (EXTRA=... appends options, PAIRSET a pairs file)
run() {
  local r=$1 n=$2 b=$3 s=$4 x=${5:-}
  local name="K-$r$n-$b${x:+-$x}-$s" old="$SAVED/K-$r$n-$s"
  if [ "$b" = b0 ] && [ -z "$x" ] && [ "$s" != pnp ] && [ -d "$old" ] && [ ! -e "$OUT/$name" ]; then
    ln -s "$old" "$OUT/$name"; echo "linked $OUT/$name -> $old"; return; fi
  # shellcheck disable=SC2046
  ev "$OUT/$name" "${KIT[@]}" $(ren "$r") $(nsel "$n") $(bri "$b") $(st "$s") ${x:+"${S4C[@]}"}
}
cmpt() { local o=${*: -1}; "${N[@]}" "$@" > /dev/null; echo "== $o"; sed -n '/^| run |  | pairs/,$p' "$o/table.md" | grep -E '^\| |Holm'; }
have() { for r in "$@"; do grep -q '"complete": true' "$OUT/$r/results.json" 2>/dev/null && echo "$OUT/$r"; done; return 0; }

for part in ${PARTS:-check nrf sim pl report}; do case $part in
check)  # today's main against session 14's saved b0 runs, on kitchen-20's first 3 pairs
  head -4 "$P/kitchen-20.csv" > "$OUT/kitchen-3.csv"
  for c in "nrf 6 gt" "nrf 24 def" "sim 24 gt"; do set -- $c
    # shellcheck disable=SC2046
    ev "$OUT/check-K-$1$2-$3" "$D/7scenes-redkitchen" --pairs "$OUT/kitchen-3.csv" "${C[@]}" $(ren "$1") $(nsel "$2") $(st "$3")
    "$PY" /work/notes/agree.py "$SAVED/K-$1$2-$3" "$OUT/check-K-$1$2-$3"; done ;;
nrf|sim)  # goal 1 first (from the truth), then the defaults, then photometric only from PnP
  for s in ${STARTS:-gt def pnp}; do for n in ${NS:-24 6}; do for b in ${BRI:-b0 bp bf}; do
    [ "$s" != pnp ] || [ "$part" != sim ] || [ "$n" = 24 ] || continue  # the oracle from PnP: 24 only
    run "$part" "$n" "$b" "$s"; done; done; done ;;
pl)  for s in ${STARTS:-gt def}; do for b in ${BRI:-b0 bp bf}; do run pl 24 "$b" "$s"; done; done ;;
s4c) for c in ${S4CCFG:-nrf24-bp}; do r=${c%%[0-9]*}; rest=${c#"$r"}; n=${rest%%-*}; b=${rest#*-}
       for s in ${S4CSTARTS:-gt def pnp}; do run "$r" "$n" "$b" "$s" s4c; done; done ;;
long)  # do the capped walks go on?  LONGN pairs (default 5) that both LONGCFG (default nrf24-bp) and its
  # b0 twin from the truth ended at the 50-iteration cap (the cheapest by their refine seconds), rerun
  # with --option iters=150 (K-<cfg>-i150-gt, and the b0 twin's)
  c=${LONGCFG:-nrf24-bp}; r=${c%%[0-9]*}; rest=${c#"$r"}; n=${rest%%-*}; b=${rest#*-}
  "$PY" - "$OUT/K-$r$n-$b-gt/results.json" "$OUT/K-$r$n-b0-gt/results.json" "${LONGN:-5}" "$P/kitchen-20.csv" \
      > "$OUT/kitchen-cap-$c.csv" <<'PYEOF'
import json, sys
runs = [{(p["ref"], p["query"]): p for p in json.load(open(f))["pairs"] if p["status"] == "ok"} for f in sys.argv[1:3]]
both = [k for k in runs[0] if k in runs[1] and not any(r[k]["extras"]["refine"]["converged"] for r in runs)]
both.sort(key=lambda k: sum(r[k]["seconds"]["refine"] for r in runs))
keep, rows = set(both[:int(sys.argv[3])]), open(sys.argv[4]).read().splitlines()
print(rows[0])
for row in rows[1:]:
    if tuple(row.split(",")[:2]) in keep: print(row)
PYEOF
  KC=("$D/7scenes-redkitchen" --pairs "$OUT/kitchen-cap-$c.csv" "${C[@]}")
  for bb in "$b" b0; do
    # shellcheck disable=SC2046
    ev "$OUT/K-$r$n-$bb-i150-gt" "${KC[@]}" $(ren "$r") $(nsel "$n") $(bri "$bb") $(st gt) --option iters=150; done ;;
more)  # MORE more pairs of kitchen-250 (its first 20 rows are kitchen-20; default 40): PnP, then each
  # configuration of MORECFG and its b0 twin from MORESTARTS.  A folder starts as a copy of the kitchen-20
  # run's records (eval resumes them: the same config; the saved b0 runs' model_path, the same file under
  # session 14's worktree, rewritten to this one's), so only the new pairs run.
  M=$((20 + ${MORE:-40})); head -n $((M + 1)) "$P/kitchen-250.csv" > "$OUT/kitchen-$M.csv"
  KM=("$D/7scenes-redkitchen" --pairs "$OUT/kitchen-$M.csv" "${C[@]}")
  seed() {  # seed NEW OLD: NEW/results.json from OLD's records, marked incomplete
    [ -e "$1/results.json" ] || [ ! -f "$2/results.json" ] && return 0
    mkdir -p "$1"; "$PY" - "$2/results.json" "$1/results.json" "$PWD/assets/models/7scenes-redkitchen/model.pt" <<'PYEOF'
import json, sys
d = json.load(open(sys.argv[1])); d["complete"] = False
if d["config"].get("model_path"): d["config"]["model_path"] = sys.argv[3]
json.dump(d, open(sys.argv[2], "w"), indent=1)
PYEOF
  }
  seed "$OUT/K$M-pnp" "$PNP"; ev "$OUT/K$M-pnp" "${KM[@]}" --method pnp
  for c in ${MORECFG:-nrf24-bp}; do r=${c%%[0-9]*}; rest=${c#"$r"}; n=${rest%%-*}; b=${rest#*-}
    for s in ${MORESTARTS:-gt}; do for bb in "$b" b0; do
      seed "$OUT/K$M-$r$n-$bb-$s" "$OUT/K-$r$n-$bb-$s"
      # shellcheck disable=SC2046
      ev "$OUT/K$M-$r$n-$bb-$s" "${KM[@]}" $(ren "$r") $(nsel "$n") $(bri "$bb") $(st "$s"); done; done; done ;;
report)
  for r in nrf sim pl; do for s in gt pnp def; do
    line=0.75; [ "$s" = def ] && line=0.85
    R=$(have K-"$r"{6,24}-{b0,bp,bf,bpo,bto}-"$s" K-"$r"{6,24}-{b0,bp,bf}-s4c-"$s")
    [ -n "$R" ] || continue
    cmpt $PNP $R --baseline $PNP --line $line --out "$OUT/cmp-$r-$s-pnp"
    for n in 6 24; do B0=$(have K-"$r$n-b0-$s"); O=$(have K-"$r$n"-{bp,bf,bpo,bto}-"$s" K-"$r$n"-{b0,bp,bf}-s4c-"$s")
      [ -n "$B0" ] && [ -n "$O" ] && cmpt $O --baseline "$B0" --out "$OUT/cmp-$r$n-$s-b0"; done
    for b in b0 bp bf; do A=$(have K-"$r"6-"$b-$s"); Z=$(have K-"$r"24-"$b-$s")
      [ -n "$A" ] && [ -n "$Z" ] && cmpt "$Z" --baseline "$A" --out "$OUT/cmp-$r-$b-$s-n6"; done
    echo "== table: $r from $s (line $line)"
    "$PY" scripts/bstK_table.py --line $line --pnp "$OUT/cmp-$r-$s-pnp/compare.json" \
      $(for f in "$OUT"/cmp-"$r"{6,24}-"$s"-b0/compare.json; do [ -f "$f" ] && echo "--b0 $f"; done) $R
  done; done
  echo "== the two starts: final poses from the truth against from PnP (agree.py)"
  for r in nrf sim pl; do for n in 6 24; do for b in b0 bp bf; do for x in "" "-s4c"; do
    A=$(have "K-$r$n-$b$x-gt"); Z=$(have "K-$r$n-$b$x-pnp")
    [ -n "$A" ] && [ -n "$Z" ] && { echo "-- K-$r$n-$b$x"; "$PY" /work/notes/agree.py "$A" "$Z"; }; done; done; done; done
  echo "== how far the runs from PnP moved PnP's pose (agree.py against PnP)"
  for d in $(have K-{nrf,sim,pl}{6,24}-{b0,bp,bf}{,-s4c}-{pnp,def}); do
    echo "-- $d"; "$PY" /work/notes/agree.py $PNP "$d" | tail -1; done
  echo "== 150 iterations against 50, on the pairs the 50-iteration walks capped (long)"
  for d in $(have K-{nrf,sim,pl}{6,24}-{b0,bp,bf}-i150-gt); do f=${d%-i150-gt}-gt
    cmpt "$d" --baseline "$f" --out "$OUT/cmp-$(basename "$d")-i50"
    cmpt $PNP "$d" --baseline $PNP --line 0.75 --out "$OUT/cmp-$(basename "$d")-pnp"
    "$PY" /work/notes/agree.py "$f" "$d"; done
  echo "== how they stopped"
  "$PY" scripts/refine_stops.py $(for d in "$OUT"/K-*; do [ -f "$d/results.json" ] && echo "$d/results.json"; done)
  for M in $(cd "$OUT" && ls -d K[0-9]*-pnp 2>/dev/null | sed 's/^K\([0-9]*\)-pnp$/\1/'); do
    K=$(have K"$M"-{nrf,sim,pl}{6,24}-{b0,bp,bf}-{gt,pnp,def})
    [ -n "$K" ] || continue
    cmpt "$OUT/K$M-pnp" $K --baseline "$OUT/K$M-pnp" --line 0.75 --out "$OUT/cmp-k$M-pnp"
    for d in $K; do case $d in *-b0-*) ;; *) t=${d/-bp-/-b0-}; t=${t/-bf-/-b0-}
      [ -n "$(have "${t#"$OUT"/}")" ] && cmpt "$d" --baseline "$t" --out "$OUT/cmp-k$M-$(basename "$d")-b0";; esac; done
  done
  echo "== CPU s (user + sys, whole run)"
  for t in "$OUT"/*.time; do r=${t%.time}; [ -f "$r/results.json" ] && echo "$(basename "$r"): $(cpu "$r")"; done
  for t in "$SAVED"/K-*.time; do echo "(saved) $(basename "${t%.time}"): $(cpu "${t%.time}")"; done ;;
esac; done
