#!/usr/bin/env bash
# docs/results.md §3.71 (session 16, helper render16): what in the Nerfels' render holds them at
# 1.3x PnP on HoloLens.  24 Nerfels + bp (brightness=patch + robust_photo=student-t), photometric only
# from the truth (GT), holo-22 (22 PnP solves), SIFT through the shared match cache, the shipped model
# with the shared inversion cache.  The 2 x 2 of geometry (the Nerfels' density / the reference depth's
# splatted points) x colour (the Nerfels' / the reference image's), all on the Nerfels' own centres and
# query pixels (`--option geometry=field|depth --option appearance=field|reference`;
# nerfels.solve.nerfel_patches.ReferenceColourPatches, nerfels.solve.splat.depth_patches);
# §3.67's step 2 on HoloLens (the Nerfels on the rows the oracle's coverage keeps, scripts/redk_patches.py
# refine ... masked); then levers on the half that carries the gap, one at a time.
# Baselines (session 15, saved; their first 3 pairs reproduced bit for bit on today's main):
#   /work/runs15-saved/bstH/bH/nrf24-bp-gt (the Nerfels), sim24-bp-gt (the oracle), h150-nrf24-bp-gt.
#   bash scripts/results_render16.sh [check] [hyb] [masked] [lev] [i200] [report]   (default: these; resumable)
#   H150N=25 H150TAG=depth25 H150OPTS="--option inversion_preset=depth" bash scripts/results_render16.sh h150
#   (docs/results.md §3.71 table 3: the first 25 of holo-150's 102, cut for time; `report` then adds it)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/r16}
WHAT=${*:-check hyb masked lev i200 report}   # also: h150 (H150N, H150OPTS, H150TAG)
mkdir -p "$OUT"
has() { [[ " $WHAT " == *" $1 "* ]]; }
B=/work/runs9/base; S15=/work/runs15-saved/bstH/bH; P=/work/runs9/pairs
D=(../shared/data/hololens-000 --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress)
NRF=(--method nerfels --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens)
BP=(--option brightness=patch --option robust_photo=student-t)
GT=(--option preset=noise --option reprojection=false --start gt --option n_select=24 "${BP[@]}")
H22=(--pairs "$P/holo-22.csv")
RP=(nice -n 10 env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$PWD "$PY" scripts/redk_patches.py)
HM=(--model assets/models/hololens-000/model.pt --match-cache /work/cache/hololens-000-sift
    --inversion-cache /work/cache/inv-hololens --n 24 --option brightness=patch --option robust_photo=student-t)
head -4 "$P/holo-22.csv" > "$OUT/h3.csv"
CMP=(env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite)

if has check; then  # the saved baselines on today's tree: first 3 pairs
  ev "$OUT/chk-nrf24-bp-gt" "${D[@]}" --pairs "$OUT/h3.csv" "${NRF[@]}" "${GT[@]}"
  ev "$OUT/chk-sim24-bp-gt" "${D[@]}" --pairs "$OUT/h3.csv" --method simulated "${GT[@]}"
  [[ -f "$OUT/ref3/oracle-on-N/results.json" ]] || "${RP[@]}" refine ../shared/data/hololens-000 "$OUT/h3.csv" "$OUT/ref3" \
    "${HM[@]}" --variants plain,oracle-on-N > "$OUT/ref3.log" 2>&1
fi
if has hyb; then  # geometry x appearance on the Nerfels' centres and pixels (field/field = the saved Nerfels run)
  for ga in "field reference" "depth field" "depth reference"; do
    set -- $ga
    ev "$OUT/g$1-a$2" "${D[@]}" "${H22[@]}" "${NRF[@]}" "${GT[@]}" --option geometry=$1 --option appearance=$2
  done
fi
if has masked; then  # §3.67 step 2: the Nerfels on the rows the oracle's coverage keeps at the truth
  [[ -f "$OUT/ref22/masked/results.json" ]] && grep -q '"complete": true' "$OUT/ref22/masked/results.json" || \
    "${RP[@]}" refine ../shared/data/hololens-000 "$P/holo-22.csv" "$OUT/ref22" "${HM[@]}" --variants masked \
      > "$OUT/ref22.log" 2>&1
fi
if has lev; then  # levers, one at a time (LEVERS: names below)
  for l in ${LEVERS:-c48 raw pv b48 depth}; do
    case $l in
      c48)   o=(--option render_coarse=48) ;;
      b48)   o=(--option bake_resolution=48) ;;
      raw)   o=(--option bake_density=raw) ;;
      mlp)   o=(--option renderer=mlp) ;;
      depth) o=(--option inversion_preset=depth) ;;
      it16)  o=(--option inversion_iters=16) ;;
      pv)    o=(--option bake_colour=per_voxel) ;;
      vs)    o=(--option view_from=start) ;;
      *) echo "unknown lever $l"; exit 2 ;;
    esac
    ev "$OUT/lev-$l" "${D[@]}" "${H22[@]}" "${NRF[@]}" "${GT[@]}" "${o[@]}"
  done
fi
if has i200; then  # the splat-based hybrids stop at the 50-iteration cap on 14-15 of 22 pairs: the same with 200
  for ga in ${I200:-depth-field depth-reference}; do  # geometry-appearance
    set -- ${ga/-/ }
    ev "$OUT/g$1-a$2-i200" "${D[@]}" "${H22[@]}" "${NRF[@]}" "${GT[@]}" --option geometry=$1 --option appearance=$2 \
      --option iters=200
  done
fi
if has h150; then  # the best lever (H150LEVER: its options) on holo-150's 102 PnP solves, from the truth
  # shellcheck disable=SC2206
  o=(${H150OPTS:?set H150OPTS to the lever\'s options, e.g. "--option render_coarse=48"})
  # H150N: the first H150N of the 102 pairs only (cut for the session's time)
  h150=$P/holo-150-ok.csv
  if [[ -n "${H150N:-}" ]]; then head -n $((H150N + 1)) "$P/holo-150-ok.csv" > "$OUT/holo-150-ok-$H150N.csv"; h150=$OUT/holo-150-ok-$H150N.csv; fi
  ev "$OUT/h150-${H150TAG:-lev}" "${D[@]}" --pairs "$h150" "${NRF[@]}" "${GT[@]}" "${o[@]}"
fi
if has report; then
  N=$S15/nrf24-bp-gt; S=$S15/sim24-bp-gt; SON=$OUT/gdepth-areference
  HY=("$OUT/gfield-areference" "$OUT/gdepth-afield" "$SON" "$OUT/ref22/masked")
  LV=(); for l in c48 raw pv b48 depth; do [[ -f "$OUT/lev-$l/results.json" ]] && LV+=("$OUT/lev-$l"); done
  # table 1: the 2 x 2 and the oracle against PnP, the Nerfels (N) and the oracle on their footprint (S@N)
  "${CMP[@]}" "$N" "$S" "${HY[@]}" --baseline $B/H-pnp --line 0.75 --out "$OUT/cmp-pnp" > /dev/null
  "${CMP[@]}" "$S" "${HY[@]}" --baseline "$N" --out "$OUT/cmp-n" > /dev/null
  "${CMP[@]}" "$OUT/gdepth-afield" "$N" "$OUT/gfield-areference" "$S" "$OUT/ref22/masked" --baseline "$SON" \
    --out "$OUT/cmp-son" > /dev/null
  "${CMP[@]}" "$OUT/gdepth-afield" --baseline "$OUT/gfield-areference" --out "$OUT/cmp-hyb" > /dev/null
  T=(env PYTHONPATH=$PWD "$PY" scripts/render16_table.py)
  echo "== table 1 (holo-22, 24 + bp, from the truth)"
  "${T[@]}" --run "$N" --run "$S" "${HY[@]/#/--run=}" --against PnP="$OUT/cmp-pnp" --against N="$OUT/cmp-n" \
    --against S@N="$OUT/cmp-son" --cpu
  "${T[@]}" --run "$OUT/gdepth-afield" --against "the other hybrid=$OUT/cmp-hyb"
  for r in "$S" "$OUT/gdepth-afield" "$N" "$OUT/gfield-areference"; do "$PY" /work/notes/agree.py "$SON" "$r" | tail -1; done
  "$PY" /work/notes/agree.py "$N" "$OUT/gfield-areference" | tail -1
  # table 2: the levers
  if [[ ${#LV[@]} -gt 0 ]]; then
    "${CMP[@]}" "${LV[@]}" --baseline $B/H-pnp --line 0.75 --out "$OUT/cmp-lev-pnp" > /dev/null
    "${CMP[@]}" "${LV[@]}" --baseline "$N" --out "$OUT/cmp-lev-n" > /dev/null
    "${CMP[@]}" "${LV[@]}" --baseline "$SON" --out "$OUT/cmp-lev-son" > /dev/null
    echo "== table 2 (levers)"
    "${T[@]}" "${LV[@]/#/--run=}" --against PnP="$OUT/cmp-lev-pnp" --against N="$OUT/cmp-lev-n" \
      --against S@N="$OUT/cmp-lev-son" --cpu
    for r in "${LV[@]}"; do "$PY" /work/notes/agree.py "$r" "$N" | tail -1; done
  fi
  "$PY" scripts/stop_split.py $B/H-pnp "$N" "$S" "${HY[@]:0:3}" "${LV[@]}" | grep '^|'
  for g in gdepth-afield gdepth-areference; do  # 200 iterations against 50
    [[ -f "$OUT/$g-i200/results.json" ]] || continue
    "$PY" /work/notes/agree.py "$OUT/$g-i200" "$OUT/$g" | tail -1
    "$PY" scripts/stop_split.py $B/H-pnp "$OUT/$g-i200" | tail -1
  done
  for c in cmp-pnp cmp-n cmp-son cmp-lev-pnp cmp-lev-n cmp-lev-son; do
    [[ -f "$OUT/$c/table.md" ]] && echo "$c: $(grep Holm "$OUT/$c/table.md")"
  done
  # table 3: holo-150 (the cut H150N run against the saved Nerfels on the same pairs)
  for h in "$OUT"/h150-*/; do
    h=${h%/}; [[ -f "$h/results.json" && $h != *-N ]] || continue
    # the saved Nerfels on the run's own pairs (a cut run holds the first H150N of the 102)
    on_pairs_of "$S15/h150-nrf24-bp-gt/results.json" "$h/results.json" "$h-N/results.json"
    "${CMP[@]}" "$h-N" "$h" --baseline $B/H150-pnp --line 0.75 --out "$h-cmp-pnp" > /dev/null
    "${CMP[@]}" "$h" --baseline "$h-N" --out "$h-cmp-n" > /dev/null
    echo "== table 3: $h"
    "${T[@]}" --run "$h-N" --run "$h" --against PnP="$h-cmp-pnp" --against N="$h-cmp-n" --cpu
    "$PY" /work/notes/agree.py "$h" "$h-N" | tail -1
    "$PY" scripts/stop_split.py $B/H150-pnp "$h-N" "$h" | grep '^|'
  done
fi
