#!/usr/bin/env bash
# docs/results.md §3.57: more Nerfels (n_select=N; the paper's 6 by default) on HoloLens holo-22, the
# HoloLens twin of scripts/results_nselect.sh (§3.56's exact room).  Goal 1 (photometric only, from
# the truth), from PnP, goal 2 (the defaults), and the secant s4c of §3.47 with the best N.
#   bash scripts/results_nsel22.sh                 # PARTS="gt pnp def" (n 6, 24, 12; the defaults 6, 24)
#   G=12x8 NS=48 PARTS=gt bash scripts/results_nsel22.sh   # 48 on a 12x8 grid, from the truth
#   PARTS=s4c S4CN="6 24" S4CSTARTS="gt pnp def" bash scripts/results_nsel22.sh   # s4c (§3.47) with each n (default BEST=24)
#   PARTS=report bash scripts/results_nsel22.sh    # the comparisons and the per-pair table
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/n22}
mkdir -p "$OUT"
B=/work/runs9/base; REF=${REF:-/work/runs14/ref/H-ref-poses.json}
H=(../shared/data/hololens-000 --pairs /work/runs9/pairs/holo-22.csv --features sift --match-cache /work/cache/hololens-000-sift
   --workers 1 --threads 1 --method nerfels --model assets/models/hololens-000/model.pt
   --inversion-cache /work/cache/inv-hololens --no-progress)
PHOTO=(--option preset=noise --option reprojection=false)
S4C=(--option lm_fd_schedule=0.004 --option lm_jacobian=central-differences --option lm_fd_step=0.001)
NS=${NS:-"6 24 12"}; BEST=${BEST:-24}
sel() { if [ "$1" -gt 48 ] || [ -n "${G:-}" ]; then echo "--option n_select=$1 --option grid=${G:-12x8}"; else echo "--option n_select=$1"; fi; }
tag() { if [ "$1" -gt 48 ] || [ -n "${G:-}" ]; then echo "n$1g${G:-12x8}"; else echo "n$1"; fi; }
N=(env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite)
cmpt() { local o=${*: -1}; "${N[@]}" "$@" > /dev/null; echo "== $o"; sed -n '/^| run |  | pairs/,$p' "$o/table.md" | grep -E '^\| |Holm'; }
for part in ${PARTS:-gt pnp def}; do case $part in
gt)  for n in $NS; do ev "$OUT/$(tag $n)-gt"  "${H[@]}" "${PHOTO[@]}" --start gt $(sel $n); done ;;
pnp) for n in $NS; do ev "$OUT/$(tag $n)-pnp" "${H[@]}" "${PHOTO[@]}" $(sel $n); done ;;
def) for n in ${NSDEF:-6 24}; do ev "$OUT/$(tag $n)-def" "${H[@]}" $(sel $n); done ;;
s4c) for n in ${S4CN:-$BEST}; do t=$(tag $n); for st in ${S4CSTARTS:-gt pnp def}; do case $st in
       gt)  ev "$OUT/$t-s4c-gt"  "${H[@]}" "${PHOTO[@]}" "${S4C[@]}" --start gt $(sel $n) ;;
       pnp) ev "$OUT/$t-s4c-pnp" "${H[@]}" "${PHOTO[@]}" "${S4C[@]}" $(sel $n) ;;
       def) ev "$OUT/$t-s4c-def" "${H[@]}" "${S4C[@]}" $(sel $n) ;;
     esac; done; done ;;
report)
  have() { for r in "$@"; do grep -q '"complete": true' "$OUT/$r/results.json" 2>/dev/null && echo "$OUT/$r"; done; return 0; }  # complete runs only
  G1=$(have n6-gt n12-gt n24-gt n48g12x8-gt n96g12x8-gt n6-s4c-gt n24-s4c-gt)
  P1=$(have n6-pnp n12-pnp n24-pnp n48g12x8-pnp n6-s4c-pnp n24-s4c-pnp)
  D1=$(have n6-def n24-def n48g12x8-def n24-s4c-def)
  cmpt $B/H-pnp $G1 $P1 --baseline $B/H-pnp --line 0.75 --out "$OUT/cmp-g1"
  cmpt $B/H-pnp $D1 --baseline $B/H-pnp --line 0.85 --out "$OUT/cmp-g2"
  cmpt $(have n12-gt n24-gt n48g12x8-gt) --baseline "$OUT/n6-gt" --out "$OUT/cmp-gt-n6"
  cmpt $(have n12-pnp n24-pnp n48g12x8-pnp) --baseline "$OUT/n6-pnp" --out "$OUT/cmp-pnp-n6"
  cmpt $(have n24-def n48g12x8-def) --baseline "$OUT/n6-def" --out "$OUT/cmp-def-n6"
  if [ -f "$OUT/n24-s4c-gt/results.json" ] && [ -f "$OUT/n6-s4c-gt/results.json" ]; then
    cmpt "$OUT/n24-s4c-gt" --baseline "$OUT/n6-s4c-gt" --out "$OUT/cmp-s4c-gt-n6"
    cmpt "$OUT/n6-s4c-gt" "$OUT/n24-s4c-gt" --baseline "$OUT/n6-gt" --out "$OUT/cmp-s4c-plain-gt"
    cmpt "$OUT/n24-s4c-gt" --baseline "$OUT/n24-gt" --out "$OUT/cmp-s4c-gt-plain24"; fi
  if [ -n "$(have n24-s4c-def)" ]; then cmpt "$OUT/n24-s4c-def" --baseline "$OUT/n24-def" --out "$OUT/cmp-s4c-def"; fi
  # s4c from PnP: compared on the pairs it has (§3.57 stopped it after the first pairs of the file)
  if [ -f "$OUT/n24-s4c-pnp/results.json" ]; then
    cmpt $B/H-pnp "$OUT/n24-s4c-pnp" --baseline $B/H-pnp --line 0.75 --out "$OUT/cmp-s4c-pnp"
    cmpt "$OUT/n24-s4c-pnp" --baseline "$OUT/n24-pnp" --out "$OUT/cmp-s4c-pnp-plain"; fi
  if [ -f "$REF" ]; then cmpt $B/H-pnp $G1 --baseline $B/H-pnp --line 0.75 --reference "$REF" --out "$OUT/cmp-g1-ref"; fi
  echo "== the two starts"
  "$PY" scripts/start_pull.py $B/H-pnp/results.json $(for n in 6 12 24; do have n$n-gt n$n-pnp; done | sed 's|$|/results.json|')
  echo "== how they stopped"
  "$PY" scripts/refine_stops.py $(for r in $G1 $P1 $D1; do echo $r/results.json; done)
  echo "== per pair, n6 against n24 (from the truth), and the others"
  "$PY" scripts/nsel22_pairs.py $B/H-pnp $(have n6-gt n24-gt n12-gt n48g12x8-gt n6-s4c-gt n24-s4c-gt)
  if [ -f "$OUT/n24-s4c-gt/results.json" ]; then "$PY" scripts/nsel22_pairs.py $B/H-pnp $(have n6-s4c-gt n24-s4c-gt); fi
  for r in $G1 $P1 $D1; do echo "$r: $(cpu "$r") CPU s over 22 pairs"; done ;;
esac; done
